//! Every bad input a user can give a `ctadepth` command ends the same way: a non-zero exit that
//! is not a panic, a short error naming the problem (one `Error:` line plus `caused by:` lines,
//! or clap's usage error), and no output file left behind.
//!
//! Inputs are the committed fixtures (`tests/fixtures/tiny/`, `tests/fixtures/exact/tiny.ctd`,
//! `models/`) and small broken copies of them made in a temporary folder. Every case fails
//! before the network runs (the one `eval` case that fails on its second sample runs the int8
//! engine once), so the file stays fast.

use ndarray::{Array3, ArrayD};
use ndarray_npy::{ReadNpyExt, WriteNpyExt};
use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use crate::FOREIGN_PATH;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn tiny() -> PathBuf {
    root().join("tests/fixtures/tiny")
}

fn ctadepth(args: &[String]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_ctadepth"))
        .args(args)
        // An input error must stay short even where backtraces are asked for.
        .env("RUST_BACKTRACE", "1")
        .output()
        .expect("run ctadepth")
}

/// The inputs of every case: the good ones, broken copies, and an empty output folder.
struct Env {
    _tmp: tempfile::TempDir,
    /// Emptied and checked after every case: outputs go here.
    out: PathBuf,
    /// A plain file: `plain/x` is a path inside a non-directory.
    plain: PathBuf,
    /// A directory passed where a file is expected.
    folder: PathBuf,
    /// A text file passed as a checkpoint or blob.
    text: PathBuf,
    weights: PathBuf,
    blob: PathBuf,
    truncated_blob: PathBuf,
    flipped_blob: PathBuf,
    /// The blob with its magic bytes broken.
    bad_magic_blob: PathBuf,
    /// The tiny weights under the `paper` preset's configuration (wrong preset).
    paper: PathBuf,
    /// The tiny weights configured for 128x384 (a network of another size).
    big: PathBuf,
    k: String,
    /// `.npy` frames: (3, 64, 64); float64; 4 channels; truncated; with a NaN.
    npy_small: PathBuf,
    npy_f64: PathBuf,
    npy_4ch: PathBuf,
    npy_truncated: PathBuf,
    npy_nan: PathBuf,
    /// Frame 0 as a PNG at twice the size of the other frames.
    png_2x: PathBuf,
    /// A copy of `models/test-sequence`.
    data: PathBuf,
    /// A copy whose frame 4 is not an image (split `two.txt`: frames 3 then 4; the first reads
    /// frames 0 to 3).
    data_corrupt: PathBuf,
    /// A copy whose calib.txt has a zero focal length.
    data_zero_focal: PathBuf,
}

fn copy_dir(from: &Path, to: &Path) {
    fs::create_dir_all(to).unwrap();
    for entry in fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let target = to.join(entry.file_name());
        if entry.file_type().unwrap().is_dir() {
            copy_dir(&entry.path(), &target);
        } else {
            fs::copy(entry.path(), &target).unwrap();
        }
    }
}

/// `src` (a safetensors checkpoint) with its configuration metadata changed by `edit`.
fn with_config(src: &Path, dst: &Path, edit: impl FnOnce(&mut serde_json::Value)) {
    let bytes = fs::read(src).unwrap();
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let mut header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + n]).unwrap();
    let meta = &mut header["__metadata__"]["ctadepth.config"];
    let mut config: serde_json::Value = serde_json::from_str(meta.as_str().unwrap()).unwrap();
    edit(&mut config);
    *meta = serde_json::Value::String(config.to_string());
    let mut text = header.to_string().into_bytes();
    text.resize(text.len().div_ceil(8) * 8, b' ');
    let mut out = (text.len() as u64).to_le_bytes().to_vec();
    out.extend_from_slice(&text);
    out.extend_from_slice(&bytes[8 + n..]);
    fs::write(dst, out).unwrap();
}

fn write_npy<D: ndarray::Dimension>(path: &Path, a: &ndarray::Array<f32, D>) {
    a.write_npy(fs::File::create(path).unwrap()).unwrap();
}

impl Env {
    fn new() -> Env {
        let tmp = tempfile::tempdir().unwrap();
        let p = |name: &str| tmp.path().join(name);
        let out = p("out");
        fs::create_dir(&out).unwrap();
        let plain = p("plain");
        fs::write(&plain, b"a plain file").unwrap();
        let folder = p("folder.safetensors");
        fs::create_dir(&folder).unwrap();
        let text = p("text.safetensors");
        fs::write(&text, b"not a checkpoint").unwrap();

        let weights = root().join("models/tiny-causal-sim.safetensors");
        let blob = root().join("tests/fixtures/exact/tiny.ctd");
        let bytes = fs::read(&blob).unwrap();
        let truncated_blob = p("truncated.ctd");
        fs::write(&truncated_blob, &bytes[..bytes.len() / 3]).unwrap();
        let flipped_blob = p("flipped.ctd");
        let mut flipped = bytes.clone();
        for i in [100, bytes.len() / 2, bytes.len() - 1] {
            flipped[i] ^= 0xff;
        }
        fs::write(&flipped_blob, flipped).unwrap();
        let bad_magic_blob = p("bad-magic.ctd");
        let mut bad_magic = bytes.clone();
        bad_magic[0] ^= 0xff;
        fs::write(&bad_magic_blob, bad_magic).unwrap();

        let paper = p("paper.safetensors");
        with_config(&weights, &paper, |c| {
            *c = serde_json::to_value(ctadepth_runtime::ModelConfig::paper()).unwrap();
        });
        let big = p("big.safetensors");
        with_config(&weights, &big, |c| {
            c["height"] = 128.into();
            c["width"] = 384.into();
        });

        let npy_small = p("small.npy");
        write_npy(&npy_small, &Array3::<f32>::zeros((3, 64, 64)));
        let npy_f64 = p("f64.npy");
        Array3::<f64>::zeros((3, 96, 288))
            .write_npy(fs::File::create(&npy_f64).unwrap())
            .unwrap();
        let npy_4ch = p("four.npy");
        write_npy(&npy_4ch, &Array3::<f32>::zeros((4, 96, 288)));
        let npy_truncated = p("truncated.npy");
        let frame0 = fs::read(tiny().join("frame0.npy")).unwrap();
        fs::write(&npy_truncated, &frame0[..frame0.len() / 2]).unwrap();
        let npy_nan = p("nan.npy");
        let mut a = ArrayD::<f32>::read_npy(&frame0[..]).unwrap();
        a[[0, 5, 7]] = f32::NAN;
        write_npy(&npy_nan, &a);
        let png_2x = p("frame0-2x.png");
        image::RgbImage::from_pixel(576, 192, image::Rgb([90, 120, 150]))
            .save(&png_2x)
            .unwrap();

        let data = p("data");
        copy_dir(&root().join("models/test-sequence"), &data);
        let data_corrupt = p("data-corrupt");
        copy_dir(&data, &data_corrupt);
        fs::write(data_corrupt.join("seq_0000/image/000004.png"), b"not a png").unwrap();
        fs::write(data_corrupt.join("two.txt"), "seq_0000 3\nseq_0000 4\n").unwrap();
        fs::write(data_corrupt.join("empty.txt"), "# no samples\n").unwrap();
        let data_zero_focal = p("data-zero-focal");
        copy_dir(&data, &data_zero_focal);
        fs::write(data_zero_focal.join("seq_0000/calib.txt"), "0 167.04 144 48\n").unwrap();

        let k = fs::read_to_string(tiny().join("intrinsics.txt"))
            .unwrap()
            .trim()
            .to_string();
        Env {
            _tmp: tmp,
            out,
            plain,
            folder,
            text,
            weights,
            blob,
            truncated_blob,
            flipped_blob,
            bad_magic_blob,
            paper,
            big,
            k,
            npy_small,
            npy_f64,
            npy_4ch,
            npy_truncated,
            npy_nan,
            png_2x,
            data,
            data_corrupt,
            data_zero_focal,
        }
    }

    /// `--frame` arguments for `offsets` (of -3..=0), the fixture frames except where `replace`
    /// says: the fixture's four frames (`frame-2.npy` .. `frame1.npy`) in time order at the
    /// bundled model's offsets -3..=0, as the exactness fixture maps them.
    fn frames_with(&self, offsets: &[i32], replace: &[(i32, &Path)]) -> Vec<String> {
        offsets
            .iter()
            .flat_map(|&o| {
                let path = replace
                    .iter()
                    .find(|r| r.0 == o)
                    .map_or_else(|| tiny().join(format!("frame{}.npy", o + 1)), |r| r.1.to_path_buf());
                ["--frame".to_string(), format!("{o}={}", path.display())]
            })
            .collect()
    }

    /// The four frames the bundled model reads.
    fn frames(&self) -> Vec<String> {
        self.frames_with(&[0, -1, -2, -3], &[])
    }

    /// An output path in the output folder.
    fn out(&self, name: &str) -> PathBuf {
        self.out.join(name)
    }
}

fn s(p: &Path) -> String {
    p.display().to_string()
}

/// What is wrong with the outcome of one case, if anything.
fn judge(o: &Output, key: &str, outputs: &[&Path], out_dir: &Path) -> Option<String> {
    let err = String::from_utf8_lossy(&o.stderr);
    let mut problems = Vec::new();
    match o.status.code() {
        None => problems.push(format!("killed by a signal ({:?})", o.status)),
        Some(0) => problems.push("exit code 0".into()),
        Some(101) => problems.push("exit code 101 (a panic)".into()),
        Some(_) => {}
    }
    if err.contains("panicked") {
        problems.push("stderr says `panicked`".into());
    }
    // Warnings before the error (split lines the dataset reader skipped) are not part of it.
    let lines: Vec<&str> = err
        .lines()
        .filter(|l| !l.trim().is_empty())
        .skip_while(|l| l.starts_with("warning: "))
        .collect();
    let short = match lines.first() {
        Some(first) if first.starts_with("Error: ") => {
            lines.len() <= 4 && lines[1..].iter().all(|l| l.starts_with("  caused by: "))
        }
        // clap: the error, a tip or two, the usage line, "For more information".
        Some(first) if first.starts_with("error: ") => lines.len() <= 6,
        _ => false,
    };
    if !short || lines.iter().any(|l| l.len() > 600) {
        problems.push("not a short error (one `Error:` line plus `caused by:` lines)".into());
    }
    if !err.contains(key) {
        problems.push(format!("stderr does not name `{key}`"));
    }
    for path in outputs {
        if path.exists() {
            problems.push(format!("output {} was left behind", path.display()));
        }
    }
    let left: Vec<String> = walk(out_dir);
    if !left.is_empty() {
        problems.push(format!("files left in the output folder: {left:?}"));
    }
    (!problems.is_empty()).then(|| format!("{}\n  stderr:\n{err}", problems.join("; ")))
}

/// Every entry under `dir`, relative names.
fn walk(dir: &Path) -> Vec<String> {
    let mut found = Vec::new();
    if let Ok(entries) = fs::read_dir(dir) {
        for e in entries.flatten() {
            found.push(e.file_name().to_string_lossy().into_owned());
            if e.path().is_dir() {
                found.extend(
                    walk(&e.path())
                        .into_iter()
                        .map(|n| format!("{}/{n}", e.file_name().to_string_lossy())),
                );
            }
        }
    }
    found
}

/// Runs cases and collects every failure, so one run reports the whole sweep.
struct Sweep<'e> {
    env: &'e Env,
    failures: Vec<String>,
    cases: usize,
}

impl<'e> Sweep<'e> {
    fn new(env: &'e Env) -> Self {
        Self {
            env,
            failures: Vec::new(),
            cases: 0,
        }
    }

    /// `args` must fail with an error naming `key`, leaving none of `outputs` (nor anything in
    /// the output folder).
    fn case(&mut self, name: &str, args: Vec<String>, key: &str, outputs: &[&Path]) {
        self.cases += 1;
        let o = ctadepth(&args);
        if let Some(problem) = judge(&o, key, outputs, &self.env.out) {
            self.failures
                .push(format!("[{name}] ctadepth {}\n  {problem}", args.join(" ")));
        }
        // The next case starts from an empty output folder whatever this one left.
        for entry in fs::read_dir(&self.env.out).unwrap().flatten() {
            let p = entry.path();
            let _ = if p.is_dir() {
                fs::remove_dir_all(&p)
            } else {
                fs::remove_file(&p)
            };
        }
    }

    fn finish(self) {
        println!("{} cases, {} failed", self.cases, self.failures.len());
        assert!(
            self.failures.is_empty(),
            "{} of {} cases failed:\n\n{}",
            self.failures.len(),
            self.cases,
            self.failures.join("\n\n")
        );
    }
}

fn args(v: &[&str]) -> Vec<String> {
    v.iter().map(|s| s.to_string()).collect()
}

fn cat(parts: &[Vec<String>]) -> Vec<String> {
    parts.concat()
}

#[test]
fn inspect_rejects_bad_files() {
    let e = Env::new();
    let mut sw = Sweep::new(&e);
    let missing = e.out("missing.safetensors");
    let inside = e.plain.join("x.safetensors");
    for (name, path, key) in [
        ("missing file", s(&missing), s(&missing)),
        ("directory", s(&e.folder), s(&e.folder)),
        ("path inside a file", s(&inside), s(&inside)),
        ("not safetensors", s(&e.text), s(&e.text)),
        ("wrong preset", s(&e.paper), s(&e.paper)),
        ("truncated blob", s(&e.truncated_blob), "truncated".into()),
        ("flipped blob", s(&e.flipped_blob), "corrupted".into()),
        (
            "blob with broken magic",
            s(&e.bad_magic_blob),
            "not a ctadepth blob".into(),
        ),
    ] {
        sw.case(name, args(&["inspect", &path]), &key, &[]);
    }
    sw.finish();
}

/// Cases every command that reads frames and intrinsics shares; `base` is the command with its
/// model flags, `tail` what follows the frames (outputs), `outputs` what must not be left.
fn frame_and_intrinsics_cases(sw: &mut Sweep, label: &str, base: &[String], tail: &[String], outputs: &[&Path]) {
    let e = sw.env;
    let k = ["--intrinsics".to_string(), e.k.clone()];
    let missing = e.out("missing.npy");
    let inside = e.plain.join("f.npy");
    let with = |replace: &[(i32, &Path)]| e.frames_with(&[0, -1, -2, -3], replace);
    let frame_cases: Vec<(&str, Vec<String>, String)> = vec![
        ("missing frame file", with(&[(0, &missing)]), s(&missing)),
        ("frame is a directory", with(&[(-1, &e.folder)]), s(&e.folder)),
        ("frame inside a file", with(&[(-2, &inside)]), s(&inside)),
        ("frame not an image", with(&[(0, &e.plain)]), s(&e.plain)),
        ("frame of the wrong size", with(&[(0, &e.npy_small)]), s(&e.npy_small)),
        ("frame of float64", with(&[(0, &e.npy_f64)]), s(&e.npy_f64)),
        ("frame of 4 channels", with(&[(0, &e.npy_4ch)]), s(&e.npy_4ch)),
        ("truncated frame", with(&[(0, &e.npy_truncated)]), s(&e.npy_truncated)),
        ("frame with NaN", with(&[(0, &e.npy_nan)]), s(&e.npy_nan)),
        ("frames of two sizes", with(&[(0, &e.png_2x)]), "all frames".into()),
        ("too few frames", e.frames_with(&[0, -1, -2], &[]), "frame -3".into()),
        (
            "an extra frame",
            cat(&[
                e.frames(),
                args(&["--frame", &format!("2={}", s(&tiny().join("frame1.npy")))]),
            ]),
            "frame 2".into(),
        ),
        (
            "duplicated offset",
            cat(&[
                e.frames(),
                args(&["--frame", &format!("0={}", s(&tiny().join("frame1.npy")))]),
            ]),
            "frame 0 is given twice".into(),
        ),
        (
            "duplicated offset as +0",
            cat(&[
                e.frames(),
                args(&["--frame", &format!("+0={}", s(&tiny().join("frame1.npy")))]),
            ]),
            "frame 0 is given twice".into(),
        ),
        (
            "offset not a number",
            cat(&[e.frames(), args(&["--frame", "a=x.npy"])]),
            "'a=x.npy'".into(),
        ),
        (
            "frame without a path",
            cat(&[e.frames(), args(&["--frame", "0="])]),
            "'0='".into(),
        ),
        (
            "frame without '='",
            cat(&[e.frames(), args(&["--frame", "x.npy"])]),
            "'x.npy'".into(),
        ),
    ];
    for (name, frames, key) in frame_cases {
        sw.case(
            &format!("{label}: {name}"),
            cat(&[base.to_vec(), frames, k.to_vec(), tail.to_vec()]),
            &key,
            outputs,
        );
    }
    for (name, intrinsics, key) in [
        ("NaN intrinsics", "nan,184.32,144,48", "fx"),
        ("infinite intrinsics", "167.04,inf,144,48", "fy"),
        ("zero focal length", "0,184.32,144,48", "focal"),
        ("negative focal length", "167.04,-184.32,144,48", "focal"),
        ("negative principal point", "167.04,184.32,-144,48", "cx"),
        ("too few intrinsics", "167.04,184.32,144", "found 3"),
        ("too many intrinsics", "167.04,184.32,144,48,1", "found 5"),
        ("empty intrinsics", "", "intrinsics"),
        ("intrinsics not numbers", "a,b,c,d", "fx"),
    ] {
        sw.case(
            &format!("{label}: {name}"),
            cat(&[
                base.to_vec(),
                e.frames(),
                args(&["--intrinsics", intrinsics]),
                tail.to_vec(),
            ]),
            key,
            outputs,
        );
    }
}

#[test]
fn run_float_rejects_bad_input() {
    let e = Env::new();
    let mut sw = Sweep::new(&e);
    let out = e.out("depth.npy");
    let png = e.out("depth.png");
    let tail = args(&["--out", &s(&out), "--png", &s(&png)]);
    let base = |w: &Path| args(&["run", "--weights", &s(w)]);
    let k = args(&["--intrinsics", &e.k]);
    let missing = e.out("missing.safetensors");
    for (name, w, key) in [
        ("missing checkpoint", &missing, s(&missing)),
        ("checkpoint is a directory", &e.folder, s(&e.folder)),
        ("not safetensors", &e.text, s(&e.text)),
        ("a blob as checkpoint", &e.blob, s(&e.blob)),
        ("wrong preset", &e.paper, s(&e.paper)),
        ("frames of another network size", &e.big, "[3, 128, 384]".into()),
    ] {
        sw.case(
            &format!("run --weights: {name}"),
            cat(&[base(w), e.frames(), k.clone(), tail.clone()]),
            &key,
            &[&out, &png],
        );
    }
    frame_and_intrinsics_cases(&mut sw, "run --weights", &base(&e.weights), &tail, &[&out, &png]);
    // Output paths that cannot be written; the good ones given beside them are not written either.
    let in_file = e.plain.join("d.npy");
    let dump = e.out("dump");
    for (name, t, key, outputs) in [
        (
            "--out inside a file",
            args(&["--out", &s(&in_file), "--png", &s(&png)]),
            "--out",
            vec![&in_file, &png],
        ),
        (
            "--out is a directory",
            args(&["--out", &s(&e.out), "--png", &s(&png)]),
            "--out",
            vec![&png],
        ),
        (
            "--png inside a file",
            args(&["--out", &s(&out), "--png", &s(&in_file)]),
            "--png",
            vec![&out, &in_file],
        ),
        (
            "--dump inside a file",
            args(&["--out", &s(&out), "--dump", &s(&e.plain.join("dump"))]),
            "--dump",
            vec![&out],
        ),
        (
            "--dump is a file",
            args(&["--out", &s(&out), "--dump", &s(&e.plain)]),
            "--dump",
            vec![&out],
        ),
        (
            "--png in a missing folder under a file",
            args(&[
                "--out",
                &s(&out),
                "--dump",
                &s(&dump),
                "--png",
                &s(&e.plain.join("a/b.png")),
            ]),
            "--png",
            vec![&out, &dump],
        ),
    ] {
        sw.case(
            &format!("run --weights: {name}"),
            cat(&[base(&e.weights), e.frames(), k.clone(), t]),
            key,
            &outputs.iter().map(|p| p.as_path()).collect::<Vec<_>>(),
        );
    }
    sw.case(
        "run --weights: --out and --png the same file",
        cat(&[
            base(&e.weights),
            e.frames(),
            k.clone(),
            args(&["--out", &s(&out), "--png", &s(&out)]),
        ]),
        "two outputs",
        &[&out],
    );
    sw.case(
        "run: neither --weights nor --model",
        cat(&[args(&["run"]), e.frames(), k.clone()]),
        "--weights",
        &[],
    );
    sw.case(
        "run: missing --intrinsics",
        cat(&[base(&e.weights), e.frames()]),
        "--intrinsics",
        &[],
    );
    sw.finish();
}

#[test]
fn run_int8_rejects_bad_input() {
    let e = Env::new();
    let mut sw = Sweep::new(&e);
    let out = e.out("depth.npy");
    let png = e.out("depth.png");
    let tail = args(&["--out", &s(&out), "--png", &s(&png)]);
    let base = |m: &Path| args(&["run", "--model", &s(m)]);
    let k = args(&["--intrinsics", &e.k]);
    let missing = e.out("missing.ctd");
    for (name, m, key) in [
        ("missing blob", &missing, s(&missing)),
        ("blob is a directory", &e.folder, s(&e.folder)),
        ("not a blob", &e.text, s(&e.text)),
        ("a checkpoint as blob", &e.weights, "CTADEPTH".into()),
        ("truncated blob", &e.truncated_blob, "truncated".into()),
        ("flipped bytes", &e.flipped_blob, "corrupted".into()),
    ] {
        sw.case(
            &format!("run --model: {name}"),
            cat(&[base(m), e.frames(), k.clone(), tail.clone()]),
            &key,
            &[&out, &png],
        );
    }
    frame_and_intrinsics_cases(&mut sw, "run --model", &base(&e.blob), &tail, &[&out, &png]);
    for (name, extra, key) in [
        ("--threads 0", args(&["--threads", "0"]), "--threads"),
        ("--threads not a number", args(&["--threads", "two"]), "--threads"),
        (
            "--threads beyond the scratch slots",
            args(&["--threads", "3"]),
            "scratch for 1 to 2",
        ),
        ("--threads beyond 64", args(&["--threads", "65"]), "--threads"),
        ("--kernels unknown", args(&["--kernels", "fast"]), "--kernels"),
        (
            "--kernels of the other architecture",
            args(&["--kernels", FOREIGN_PATH]),
            FOREIGN_PATH,
        ),
        ("--dump with --model", args(&["--dump", &s(&e.out("dump"))]), "--dump"),
    ] {
        sw.case(
            &format!("run --model: {name}"),
            cat(&[base(&e.blob), e.frames(), k.clone(), tail.clone(), extra]),
            key,
            &[&out, &png],
        );
    }
    let in_file = e.plain.join("d.npy");
    for (name, t, key) in [
        (
            "--out inside a file",
            args(&["--out", &s(&in_file), "--png", &s(&png)]),
            "--out",
        ),
        (
            "--out is a directory",
            args(&["--out", &s(&e.out), "--png", &s(&png)]),
            "--out",
        ),
        (
            "--png inside a file",
            args(&["--out", &s(&out), "--png", &s(&in_file)]),
            "--png",
        ),
        (
            "--png in a missing folder under a file",
            args(&["--out", &s(&out), "--png", &s(&e.plain.join("a/b.png"))]),
            "--png",
        ),
    ] {
        sw.case(
            &format!("run --model: {name}"),
            cat(&[base(&e.blob), e.frames(), k.clone(), t]),
            key,
            &[&out, &png, &in_file],
        );
    }
    sw.case(
        "run: --weights and --model",
        cat(&[
            base(&e.blob),
            args(&["--weights", &s(&e.weights)]),
            e.frames(),
            k.clone(),
        ]),
        "--weights",
        &[],
    );
    sw.finish();
}

#[test]
fn convert_rejects_bad_input() {
    let e = Env::new();
    let mut sw = Sweep::new(&e);
    let out = e.out("tiny.ctd");
    let report = e.out("report.json");
    let tail = args(&["--out", &s(&out), "--report", &s(&report)]);
    let base = |w: &Path| args(&["convert", "--weights", &s(w)]);
    let synth = args(&["--calib-synthetic", "1"]);
    let missing = e.out("missing.safetensors");
    for (name, w, key) in [
        ("missing checkpoint", &missing, s(&missing)),
        ("checkpoint is a directory", &e.folder, s(&e.folder)),
        (
            "checkpoint inside a file",
            &e.plain.join("w.safetensors"),
            s(&e.plain.join("w.safetensors")),
        ),
        ("not safetensors", &e.text, s(&e.text)),
        ("a blob as checkpoint", &e.blob, s(&e.blob)),
        ("wrong preset", &e.paper, s(&e.paper)),
    ] {
        sw.case(
            &format!("convert: {name}"),
            cat(&[base(w), synth.clone(), tail.clone()]),
            &key,
            &[&out, &report],
        );
    }
    // Calibration frames: the same frame and intrinsics cases as `run`.
    frame_and_intrinsics_cases(&mut sw, "convert --frame", &base(&e.weights), &tail, &[&out, &report]);
    let nodir = e.out("nodir");
    for (name, extra, key, outputs) in [
        (
            "--out in a missing folder",
            cat(&[synth.clone(), args(&["--out", &s(&nodir.join("t.ctd"))])]),
            "nodir",
            vec![nodir.clone()],
        ),
        (
            "--out inside a file",
            cat(&[synth.clone(), args(&["--out", &s(&e.plain.join("t.ctd"))])]),
            "--out",
            vec![],
        ),
        (
            "--out is a directory",
            cat(&[synth.clone(), args(&["--out", &s(&e.out)])]),
            "--out",
            vec![],
        ),
        (
            "--report in a missing folder",
            cat(&[
                synth.clone(),
                args(&["--out", &s(&out), "--report", &s(&nodir.join("r.json"))]),
            ]),
            "--report",
            vec![out.clone(), nodir.clone()],
        ),
        (
            "--calib-synthetic 0",
            cat(&[args(&["--calib-synthetic", "0"]), tail.clone()]),
            "--calib-synthetic",
            vec![],
        ),
        (
            "--calib-synthetic -1",
            cat(&[args(&["--calib-synthetic", "-1"]), tail.clone()]),
            "--calib-synthetic",
            vec![],
        ),
        (
            "--calib-synthetic not a number",
            cat(&[args(&["--calib-synthetic", "x"]), tail.clone()]),
            "--calib-synthetic",
            vec![],
        ),
        (
            "--calib-count 0",
            cat(&[args(&["--calib", &s(&e.data), "--calib-count", "0"]), tail.clone()]),
            "--calib-count",
            vec![],
        ),
        (
            "--clip unknown",
            cat(&[synth.clone(), args(&["--clip", "max"]), tail.clone()]),
            "clip method max",
            vec![],
        ),
        ("no calibration source", tail.clone(), "calibration source", vec![]),
        (
            "--calib missing",
            cat(&[args(&["--calib", &s(&e.out("nodata"))]), tail.clone()]),
            "nodata",
            vec![],
        ),
        (
            "--calib split missing",
            cat(&[args(&["--calib", &s(&e.data), "--calib-split", "nosuch"]), tail.clone()]),
            "nosuch",
            vec![],
        ),
        (
            "--calib split empty",
            cat(&[
                args(&[
                    "--calib",
                    &s(&e.data_corrupt),
                    "--calib-split",
                    &s(&e.data_corrupt.join("empty.txt")),
                ]),
                tail.clone(),
            ]),
            "no samples",
            vec![],
        ),
        (
            "--calib with a corrupt frame",
            cat(&[
                args(&["--calib", &s(&e.data_corrupt), "--calib-split", "test"]),
                tail.clone(),
            ]),
            "000004.png",
            vec![],
        ),
        (
            "--calib with zero focal length",
            cat(&[
                args(&["--calib", &s(&e.data_zero_focal), "--calib-split", "test"]),
                tail.clone(),
            ]),
            "calib.txt",
            vec![],
        ),
        (
            "--frame without --intrinsics",
            cat(&[e.frames(), tail.clone()]),
            "--intrinsics",
            vec![],
        ),
    ] {
        let mut outputs: Vec<&Path> = outputs.iter().map(PathBuf::as_path).collect();
        outputs.extend([out.as_path(), report.as_path()]);
        sw.case(
            &format!("convert: {name}"),
            cat(&[base(&e.weights), extra]),
            key,
            &outputs,
        );
    }
    sw.finish();
}

#[test]
fn validate_rejects_bad_input() {
    let e = Env::new();
    let mut sw = Sweep::new(&e);
    let json = e.out("v.json");
    let tail = args(&["--json", &s(&json)]);
    let base = |w: &Path, m: &Path| args(&["validate", "--weights", &s(w), "--model", &s(m)]);
    let k = args(&["--intrinsics", &e.k]);
    let missing_w = e.out("missing.safetensors");
    let missing_m = e.out("missing.ctd");
    for (name, w, m, key) in [
        ("missing checkpoint", &missing_w, &e.blob, s(&missing_w)),
        ("missing blob", &e.weights, &missing_m, s(&missing_m)),
        ("checkpoint is a directory", &e.folder, &e.blob, s(&e.folder)),
        ("blob is a directory", &e.weights, &e.folder, s(&e.folder)),
        ("not safetensors", &e.text, &e.blob, s(&e.text)),
        ("not a blob", &e.weights, &e.text, s(&e.text)),
        ("wrong preset", &e.paper, &e.blob, s(&e.paper)),
        (
            "checkpoint of another size",
            &e.big,
            &e.blob,
            "not the checkpoint the blob was converted from".into(),
        ),
        ("truncated blob", &e.weights, &e.truncated_blob, "truncated".into()),
        ("flipped bytes", &e.weights, &e.flipped_blob, "corrupted".into()),
    ] {
        sw.case(
            &format!("validate: {name}"),
            cat(&[base(w, m), e.frames(), k.clone(), tail.clone()]),
            &key,
            &[&json],
        );
    }
    frame_and_intrinsics_cases(&mut sw, "validate", &base(&e.weights, &e.blob), &tail, &[&json]);
    let nodir = e.out("nodir");
    for (name, extra, key) in [
        (
            "--json in a missing folder",
            args(&["--json", &s(&nodir.join("v.json"))]),
            "nodir",
        ),
        (
            "--json inside a file",
            args(&["--json", &s(&e.plain.join("v.json"))]),
            "--json",
        ),
        ("--json is a directory", args(&["--json", &s(&e.out)]), "--json"),
        (
            "--threads 0",
            cat(&[tail.clone(), args(&["--threads", "0"])]),
            "--threads",
        ),
        (
            "--threads beyond the scratch slots",
            cat(&[tail.clone(), args(&["--threads", "3"])]),
            "scratch for 1 to 2",
        ),
        (
            "--kernels unknown",
            cat(&[tail.clone(), args(&["--kernels", "gpu"])]),
            "--kernels",
        ),
    ] {
        sw.case(
            &format!("validate: {name}"),
            cat(&[base(&e.weights, &e.blob), e.frames(), k.clone(), extra]),
            key,
            &[&json, &nodir],
        );
    }
    sw.finish();
}

#[test]
fn bench_rejects_bad_input() {
    let e = Env::new();
    let mut sw = Sweep::new(&e);
    let json = e.out("b.json");
    let base = |m: &Path| args(&["bench", "--model", &s(m), "--runs", "1"]);
    let with_json = |m: &Path| cat(&[base(m), args(&["--json", &s(&json)])]);
    let missing = e.out("missing.ctd");
    for (name, m, key) in [
        ("missing blob", &missing, s(&missing)),
        ("blob is a directory", &e.folder, s(&e.folder)),
        ("blob inside a file", &e.plain.join("m.ctd"), s(&e.plain.join("m.ctd"))),
        ("not a blob", &e.text, s(&e.text)),
        ("a checkpoint as blob", &e.weights, "CTADEPTH".into()),
        ("truncated blob", &e.truncated_blob, "truncated".into()),
        ("flipped bytes", &e.flipped_blob, "corrupted".into()),
    ] {
        sw.case(&format!("bench: {name}"), with_json(m), &key, &[&json]);
    }
    let nodir = e.out("nodir");
    for (name, extra, key) in [
        ("--runs 0", args(&["--runs", "0"]), "--runs"),
        ("--runs negative", args(&["--runs", "-3"]), "--runs"),
        ("--runs not a number", args(&["--runs", "many"]), "--runs"),
        ("--threads 0", args(&["--threads", "0"]), "--threads"),
        (
            "--threads beyond the scratch slots",
            args(&["--threads", "3"]),
            "scratch for 1 to 2",
        ),
        (
            "--kernels of the other architecture",
            args(&["--kernels", FOREIGN_PATH]),
            FOREIGN_PATH,
        ),
        ("--peak-gmacs 0", args(&["--peak-gmacs", "0"]), "--peak-gmacs"),
        ("--peak-gmacs negative", args(&["--peak-gmacs", "-5"]), "--peak-gmacs"),
        ("--peak-gmacs NaN", args(&["--peak-gmacs", "NaN"]), "--peak-gmacs"),
        ("--peak-gmacs infinite", args(&["--peak-gmacs", "inf"]), "--peak-gmacs"),
        (
            "--peak-gmacs not a number",
            args(&["--peak-gmacs", "fast"]),
            "--peak-gmacs",
        ),
    ] {
        sw.case(
            &format!("bench: {name}"),
            cat(&[with_json(&e.blob), extra]),
            key,
            &[&json, &nodir],
        );
    }
    for (name, extra, key) in [
        (
            "--json in a missing folder",
            args(&["--json", &s(&nodir.join("b.json"))]),
            "nodir",
        ),
        (
            "--json inside a file",
            args(&["--json", &s(&e.plain.join("b.json"))]),
            "--json",
        ),
        ("--json is a directory", args(&["--json", &s(&e.out)]), "--json"),
    ] {
        sw.case(
            &format!("bench: {name}"),
            cat(&[base(&e.blob), extra]),
            key,
            &[&json, &nodir],
        );
    }
    sw.finish();
}

#[test]
fn eval_rejects_bad_input() {
    let e = Env::new();
    let mut sw = Sweep::new(&e);
    let json = e.out("eval.json");
    let png_dir = e.out("png");
    let data = s(&e.data);
    let tail = args(&["--json", &s(&json), "--png-dir", &s(&png_dir), "--limit", "2"]);
    let with_model = |m: &Path, d: &str, split: &str| args(&["eval", "--model", &s(m), "--data", d, "--split", split]);
    let missing_w = e.out("missing.safetensors");
    let missing_m = e.out("missing.ctd");
    let outputs = [json.as_path(), png_dir.as_path()];
    for (name, a, key) in [
        (
            "missing checkpoint",
            args(&["eval", "--weights", &s(&missing_w), "--data", &data, "--split", "test"]),
            s(&missing_w),
        ),
        (
            "checkpoint is a directory",
            args(&["eval", "--weights", &s(&e.folder), "--data", &data, "--split", "test"]),
            s(&e.folder),
        ),
        (
            "not safetensors",
            args(&["eval", "--weights", &s(&e.text), "--data", &data, "--split", "test"]),
            s(&e.text),
        ),
        (
            "wrong preset",
            args(&["eval", "--weights", &s(&e.paper), "--data", &data, "--split", "test"]),
            s(&e.paper),
        ),
        (
            "checkpoint of another size than the blob",
            args(&[
                "eval",
                "--weights",
                &s(&e.big),
                "--model",
                &s(&e.blob),
                "--data",
                &data,
                "--split",
                "test",
            ]),
            "not the checkpoint it was converted from".into(),
        ),
        ("missing blob", with_model(&missing_m, &data, "test"), s(&missing_m)),
        ("not a blob", with_model(&e.text, &data, "test"), s(&e.text)),
        (
            "truncated blob",
            with_model(&e.truncated_blob, &data, "test"),
            "truncated".into(),
        ),
        (
            "flipped bytes",
            with_model(&e.flipped_blob, &data, "test"),
            "corrupted".into(),
        ),
        (
            "neither --weights nor --model",
            args(&["eval", "--data", &data, "--split", "test"]),
            "--weights".into(),
        ),
        (
            "missing dataset",
            with_model(&e.blob, &s(&e.out("nodata")), "test"),
            "nodata".into(),
        ),
        (
            "dataset is a file",
            with_model(&e.blob, &s(&e.plain), "test"),
            s(&e.plain),
        ),
        ("missing split", with_model(&e.blob, &data, "nosuch"), "nosuch".into()),
        (
            "empty split",
            with_model(&e.blob, &s(&e.data_corrupt), &s(&e.data_corrupt.join("empty.txt"))),
            "no samples".into(),
        ),
        (
            "corrupt frame in the second sample",
            with_model(&e.blob, &s(&e.data_corrupt), &s(&e.data_corrupt.join("two.txt"))),
            "000004.png".into(),
        ),
        (
            "zero focal length in calib.txt",
            with_model(&e.blob, &s(&e.data_zero_focal), "test"),
            "calib.txt".into(),
        ),
    ] {
        sw.case(&format!("eval: {name}"), cat(&[a, tail.clone()]), &key, &outputs);
    }
    for (name, extra, key) in [
        ("--limit 0", args(&["--limit", "0"]), "--limit"),
        ("--limit negative", args(&["--limit", "-1"]), "--limit"),
        ("--limit not a number", args(&["--limit", "all"]), "--limit"),
        ("--min-depth negative", args(&["--min-depth", "-1"]), "--min-depth"),
        ("--min-depth zero", args(&["--min-depth", "0"]), "--min-depth"),
        ("--min-depth NaN", args(&["--min-depth", "NaN"]), "--min-depth"),
        ("--max-depth infinite", args(&["--max-depth", "inf"]), "--max-depth"),
        (
            "--max-depth below --min-depth",
            args(&["--min-depth", "50", "--max-depth", "10"]),
            "--max-depth",
        ),
        ("--max-depth not a number", args(&["--max-depth", "far"]), "--max-depth"),
        ("--protocol unknown", args(&["--protocol", "kitti"]), "--protocol"),
        ("--crop unknown", args(&["--crop", "half"]), "--crop"),
        (
            "--threads beyond the scratch slots",
            args(&["--threads", "3"]),
            "scratch for 1 to 2",
        ),
        ("--threads 0", args(&["--threads", "0"]), "--threads"),
    ] {
        sw.case(
            &format!("eval: {name}"),
            cat(&[with_model(&e.blob, &data, "test"), tail.clone(), extra]),
            key,
            &outputs,
        );
    }
    let json_arg = args(&["--json", &s(&json)]);
    let png_arg = args(&["--png-dir", &s(&png_dir)]);
    for (name, extra, key) in [
        (
            "--json inside a file",
            cat(&[png_arg.clone(), args(&["--json", &s(&e.plain.join("e.json"))])]),
            "--json",
        ),
        (
            "--json is a directory",
            cat(&[png_arg.clone(), args(&["--json", &s(&e.out)])]),
            "--json",
        ),
        (
            "--png-dir inside a file",
            cat(&[json_arg.clone(), args(&["--png-dir", &s(&e.plain.join("png"))])]),
            "--png-dir",
        ),
        (
            "--png-dir is a file",
            cat(&[json_arg.clone(), args(&["--png-dir", &s(&e.plain)])]),
            "--png-dir",
        ),
    ] {
        sw.case(
            &format!("eval: {name}"),
            cat(&[with_model(&e.blob, &data, "test"), args(&["--limit", "1"]), extra]),
            key,
            &outputs,
        );
    }
    sw.finish();
}
