//! The `ctadepth` command line end to end on the bundled `tiny` fixture.

use ndarray::ArrayD;
use ndarray_npy::ReadNpyExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use crate::FOREIGN_PATH;

fn fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/tiny")
}

fn intrinsics() -> String {
    std::fs::read_to_string(fixture().join("intrinsics.txt"))
        .unwrap()
        .trim()
        .to_string()
}

fn ctadepth(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_ctadepth"))
        .args(args)
        .output()
        .expect("run ctadepth")
}

fn frame_args(offsets: &[i32]) -> Vec<String> {
    offsets
        .iter()
        .flat_map(|o| {
            [
                "--frame".to_string(),
                format!("{o}={}", fixture().join(format!("frame{o}.npy")).display()),
            ]
        })
        .collect()
}

fn run_with(extra: &[&str], offsets: &[i32]) -> Output {
    let weights = fixture().join("weights.safetensors");
    let k = intrinsics();
    let mut args: Vec<String> = vec![
        "run".into(),
        "--weights".into(),
        weights.display().to_string(),
        "--intrinsics".into(),
        k,
    ];
    args.extend(frame_args(offsets));
    args.extend(extra.iter().map(|s| s.to_string()));
    let refs: Vec<&str> = args.iter().map(|s| s.as_str()).collect();
    ctadepth(&refs)
}

fn read(path: &Path) -> ArrayD<f32> {
    ArrayD::<f32>::read_npy(std::fs::File::open(path).unwrap()).unwrap()
}

fn rel_l2(a: &ArrayD<f32>, b: &ArrayD<f32>) -> f64 {
    let num: f64 = a.iter().zip(b).map(|(x, y)| (*x as f64 - *y as f64).powi(2)).sum();
    let den: f64 = b.iter().map(|y| (*y as f64).powi(2)).sum();
    (num / den.max(1e-30)).sqrt()
}

#[test]
fn run_writes_depth_png_and_a_dump_matching_the_reference() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("depth.npy");
    let png = tmp.path().join("depth.png");
    let dump = tmp.path().join("dump");
    let o = run_with(
        &[
            "--out",
            out.to_str().unwrap(),
            "--png",
            png.to_str().unwrap(),
            "--dump",
            dump.to_str().unwrap(),
        ],
        &[0, -1, 1, -2],
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let depth = read(&out);
    assert_eq!(depth.shape(), &[96, 288]);
    let img = image::open(&png).unwrap();
    assert_eq!((img.width(), img.height()), (288, 96));
    // Every file the reference wrote is in the dump, with the same shape and values.
    let expected = fixture().join("expected");
    let mut n = 0;
    for group in std::fs::read_dir(&expected).unwrap() {
        let group = group.unwrap().path();
        for file in std::fs::read_dir(&group).unwrap() {
            let file = file.unwrap().path();
            let rel = file.strip_prefix(&expected).unwrap();
            let got_path = dump.join(rel);
            assert!(got_path.exists(), "--dump wrote no {}", rel.display());
            let (got, want) = (read(&got_path), read(&file));
            assert_eq!(got.shape(), want.shape(), "{}", rel.display());
            let e = rel_l2(&got, &want);
            assert!(e <= 1e-4, "{}: rel L2 {e:.2e}", rel.display());
            n += 1;
        }
    }
    assert!(n >= 60, "compared {n} files");
    let want_depth = read(&expected.join("final/depth.npy"));
    assert!(rel_l2(&depth.into_shape_with_order(want_depth.shape()).unwrap(), &want_depth) < 1e-6);
}

#[test]
fn missing_and_extra_frames_are_errors() {
    let o = run_with(&[], &[0, -1, 1]);
    assert!(!o.status.success());
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("frame -2"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let tmp = tempfile::tempdir().unwrap();
    let extra = tmp.path().join("frame2.npy");
    std::fs::copy(fixture().join("frame1.npy"), &extra).unwrap();
    let mut args = frame_args(&[0, -1, 1, -2]);
    args.extend(["--frame".to_string(), format!("2={}", extra.display())]);
    let weights = fixture().join("weights.safetensors").display().to_string();
    let k = intrinsics();
    let mut all = vec!["run", "--weights", &weights, "--intrinsics", &k];
    all.extend(args.iter().map(|s| s.as_str()));
    let o = ctadepth(&all);
    assert!(!o.status.success());
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("frame 2"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
}

#[test]
fn bad_intrinsics_and_weights_are_errors() {
    let weights = fixture().join("weights.safetensors").display().to_string();
    let frames = frame_args(&[0, -1, 1, -2]);
    for (k, needle) in [("1,2,3", "intrinsics"), ("0,184,144,48", "focal")] {
        let mut all = vec!["run", "--weights", &weights, "--intrinsics", k];
        all.extend(frames.iter().map(|s| s.as_str()));
        let o = ctadepth(&all);
        assert!(!o.status.success(), "{k} accepted");
        let err = String::from_utf8_lossy(&o.stderr).to_lowercase();
        assert!(err.contains(needle), "{k}: {err}");
    }
    let tmp = tempfile::tempdir().unwrap();
    let bogus = tmp.path().join("bogus.safetensors");
    std::fs::write(&bogus, b"not a checkpoint").unwrap();
    let o = ctadepth(&["inspect", bogus.to_str().unwrap()]);
    assert!(!o.status.success());
}

#[test]
fn png_frames_of_another_size_are_resized() {
    // The fixture frames as 8-bit PNGs at twice the network size; intrinsics scale with them.
    let tmp = tempfile::tempdir().unwrap();
    let mut args = vec![
        "run".to_string(),
        "--weights".into(),
        fixture().join("weights.safetensors").display().to_string(),
    ];
    for o in [0, -1, 1, -2] {
        let a = read(&fixture().join(format!("frame{o}.npy")));
        let (h, w) = (a.shape()[1], a.shape()[2]);
        let img = image::RgbImage::from_fn(w as u32, h as u32, |x, y| {
            image::Rgb(std::array::from_fn(|c| {
                (a[[c, y as usize, x as usize]] * 255.0).round() as u8
            }))
        });
        let big = image::imageops::resize(&img, 2 * w as u32, 2 * h as u32, image::imageops::FilterType::Triangle);
        let path = tmp.path().join(format!("f{o}.png"));
        big.save(&path).unwrap();
        args.extend(["--frame".to_string(), format!("{o}={}", path.display())]);
    }
    let k: Vec<f32> = intrinsics()
        .split(',')
        .map(|v| v.parse::<f32>().unwrap() * 2.0)
        .collect();
    args.extend([
        "--intrinsics".to_string(),
        format!("{},{},{},{}", k[0], k[1], k[2], k[3]),
    ]);
    let out = tmp.path().join("d.npy");
    args.extend(["--out".to_string(), out.display().to_string()]);
    let refs: Vec<&str> = args.iter().map(|s| s.as_str()).collect();
    let o = ctadepth(&refs);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let got = read(&out);
    assert_eq!(got.shape(), &[96, 288]);
    // Quantised and resampled input: close to, not equal to, the float fixture's depth.
    let want = read(&fixture().join("expected/final/depth.npy"));
    let e = rel_l2(&got.into_shape_with_order(want.shape()).unwrap(), &want);
    assert!(e < 0.05, "rel L2 {e}");
}

#[test]
fn inspect_prints_config_parameters_and_macs() {
    let o = ctadepth(&["inspect", fixture().join("weights.safetensors").to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = String::from_utf8_lossy(&o.stdout);
    for needle in ["tiny", "96 x 288", "parameters", "mae", "refine_pose", "GMAC", "total"] {
        assert!(text.contains(needle), "missing {needle}:\n{text}");
    }
}

#[test]
fn inspect_prints_a_blobs_arena_and_largest_live_set() {
    let tmp = tempfile::tempdir().unwrap();
    let blob = tmp.path().join("tiny.ctd");
    let weights = fixture().join("weights.safetensors").display().to_string();
    let k = intrinsics();
    let frames = frame_args(&[0, -1, 1, -2]);
    let mut args = vec![
        "convert",
        "--weights",
        &weights,
        "--calib-synthetic",
        "1",
        "--intrinsics",
        &k,
    ];
    args.extend(frames.iter().map(|s| s.as_str()));
    args.extend(["--out", blob.to_str().unwrap()]);
    let o = ctadepth(&args);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let o = ctadepth(&["inspect", blob.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = String::from_utf8_lossy(&o.stdout);
    for needle in [
        "preset       tiny",
        "arena",
        "largest live set",
        "window_attention",
        "warp",
        "scratch      2 slots",
        "packed 16x4",
        // --conv auto: the 3x3 convs on F(2x2, 3x3), the GRU's 1x5 / 5x1 on F(4, 5).
        "conv_winograd  ",
        "conv_winograd_1d",
        "F(4, 5) (1x5, 5x1)",
        "conv mults",
    ] {
        assert!(text.contains(needle), "missing {needle}:\n{text}");
    }

    // bench on the same blob: latency line, profile with conv MACs, JSON written.
    let json = tmp.path().join("bench.json");
    let o = ctadepth(&[
        "bench",
        "--model",
        blob.to_str().unwrap(),
        "--runs",
        "2",
        "--threads",
        "2",
        "--json",
        json.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = String::from_utf8_lossy(&o.stdout);
    for needle in ["latency ms: min", "median", "p90", "conv", "GMAC/s", "% peak"] {
        assert!(text.contains(needle), "missing {needle}:\n{text}");
    }
    let report: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(report["runs_ms"].as_array().unwrap().len(), 2);
    assert!(report["profile"]
        .as_array()
        .unwrap()
        .iter()
        .any(|r| r["kind"] == "conv" && r["macs"].as_u64().unwrap() > 0));
    // The stream report: capture-to-depth = lag (this blob's +1 offset) x 100 ms + the frame.
    let stream = &report["stream"];
    assert_eq!(stream["lag_frames"], 1, "{stream}");
    assert_eq!(stream["camera_hz"], 10.0);
    let frames = stream["frame_ms"].as_array().unwrap();
    let c2d = stream["capture_to_depth_ms"].as_array().unwrap();
    assert_eq!(frames.len(), c2d.len());
    for (f, c) in frames.iter().zip(c2d) {
        assert!(
            (c.as_f64().unwrap() - f.as_f64().unwrap() - 100.0).abs() < 1e-9,
            "{f} {c}"
        );
    }
    assert!(text.contains("capture-to-depth ms at 10 Hz (lag 1 frame(s)"), "{text}");

    // Every path and thread count writes the same depth bytes; impossible requests are refused.
    let k = intrinsics();
    let frames = frame_args(&[0, -1, 1, -2]);
    let mut outputs = Vec::new();
    for (kernels, threads) in [("reference", "1"), ("auto", "2"), ("auto", "1")] {
        let out = tmp.path().join(format!("d_{kernels}_{threads}.npy"));
        let mut args = vec![
            "run",
            "--model",
            blob.to_str().unwrap(),
            "--kernels",
            kernels,
            "--threads",
            threads,
            "--intrinsics",
            &k,
        ];
        args.extend(frames.iter().map(|s| s.as_str()));
        args.extend(["--out", out.to_str().unwrap()]);
        let o = ctadepth(&args);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        outputs.push(std::fs::read(&out).unwrap());
    }
    assert!(
        outputs.windows(2).all(|w| w[0] == w[1]),
        "depth differs between kernel paths / thread counts"
    );
    for (flag, value, needle) in [
        ("--threads", "3", "scratch for 1 to 2"),
        ("--kernels", FOREIGN_PATH, FOREIGN_PATH),
    ] {
        let o = ctadepth(&["bench", "--model", blob.to_str().unwrap(), "--runs", "1", flag, value]);
        assert!(!o.status.success());
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains(needle) && !err.contains("panicked"), "{err}");
    }
}

#[test]
fn inspect_c_header_writes_the_blobs_sizes_as_c_defines() {
    let blob = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/exact/tiny.ctd");
    let bytes = std::fs::read(&blob).unwrap();
    let aligned = ctadepth_converter::blob::AlignedBytes::copy_from(&bytes);
    let model = ctadepth_runtime::model::Model::parse(aligned.as_slice()).unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let header = tmp.path().join("tiny_model.h");
    let o = ctadepth(&[
        "inspect",
        blob.to_str().unwrap(),
        "--c-header",
        header.to_str().unwrap(),
        "--c-prefix",
        "TINY",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // The usual report still goes to stdout.
    assert!(String::from_utf8_lossy(&o.stdout).contains("arena"));
    let text = std::fs::read_to_string(&header).unwrap();
    let (h, w) = model.input_size();
    let cache = model.stream_plan().unwrap().cache_bytes();
    for line in [
        "#ifndef TINY_H".to_string(),
        format!("#define TINY_BLOB_BYTES {}u", bytes.len()),
        format!("#define TINY_ARENA_BYTES {}u", model.arena_bytes()),
        format!("#define TINY_ARENA_ALIGN {}u", model.arena_align().max(4)),
        format!("#define TINY_CACHE_BYTES {cache}u"),
        format!("#define TINY_HEIGHT {h}u"),
        format!("#define TINY_WIDTH {w}u"),
        format!("#define TINY_FRAME_BYTES {}u", h * w * 3),
        format!("#define TINY_OUTPUT_FLOATS {}u", h * w),
        "#define TINY_FRAME_COUNT 4u".to_string(),
        // The bundled causal model: offsets -3..=0, lag 0.
        "#define TINY_FRAME_OFFSETS { -3, -2, -1, 0 }".to_string(),
        format!("#define TINY_POSE_COUNT {}u", model.header().poses.len()),
        "#define TINY_MAX_WORKERS 2u".to_string(),
        "#define TINY_STREAM_LAG 0u".to_string(),
        "#define TINY_STREAM_FIRST_REFERENCE 3u".to_string(),
        "#define TINY_STREAM_START_FRAMES 4u".to_string(),
    ] {
        assert!(text.lines().any(|l| l == line), "missing {line:?} in:\n{text}");
    }
    assert!(text.lines().all(|l| l.len() <= 103), "a line too long:\n{text}");

    // `-` prints the header instead of the report.
    let o = ctadepth(&["inspect", blob.to_str().unwrap(), "--c-header", "-"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        stdout.starts_with("/* Generated by `ctadepth inspect tiny.ctd --c-header`"),
        "{stdout}"
    );
    assert!(stdout.contains(&format!("#define MODEL_ARENA_BYTES {}u", model.arena_bytes())));
    assert!(!stdout.contains("largest live set"), "{stdout}");

    // Refused: a prefix that is no C identifier, a checkpoint.
    let o = ctadepth(&["inspect", blob.to_str().unwrap(), "--c-header", "-", "--c-prefix", "9A"]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("not a C identifier"));
    let weights = fixture().join("weights.safetensors");
    let o = ctadepth(&["inspect", weights.to_str().unwrap(), "--c-header", "-"]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("describes a blob"));
}
