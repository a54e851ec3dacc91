//! `ctadepth convert`, `run --model` and `validate` end to end on the bundled `tiny` fixture.

use ndarray::ArrayD;
use ndarray_npy::ReadNpyExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/tiny")
}

fn weights() -> String {
    fixture().join("weights.safetensors").display().to_string()
}

fn intrinsics() -> String {
    std::fs::read_to_string(fixture().join("intrinsics.txt"))
        .unwrap()
        .trim()
        .to_string()
}

fn frame_args() -> Vec<String> {
    [-2, -1, 0, 1]
        .iter()
        .flat_map(|o| {
            [
                "--frame".to_string(),
                format!("{o}={}", fixture().join(format!("frame{o}.npy")).display()),
            ]
        })
        .collect()
}

fn ctadepth(args: &[String]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_ctadepth"))
        .args(args)
        .env_remove("RUST_BACKTRACE")
        .output()
        .expect("run ctadepth")
}

fn s(v: &[&str]) -> Vec<String> {
    v.iter().map(|x| x.to_string()).collect()
}

fn ok(out: &Output) -> String {
    let stdout = String::from_utf8_lossy(&out.stdout).to_string();
    assert!(
        out.status.success(),
        "stdout:\n{stdout}\nstderr:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    stdout
}

fn validate(model: &Path, weights: &str) -> Output {
    let mut args = s(&[
        "validate",
        "--weights",
        weights,
        "--model",
        &model.display().to_string(),
    ]);
    args.extend(s(&["--intrinsics", &intrinsics()]));
    args.extend(frame_args());
    ctadepth(&args)
}

#[test]
fn convert_run_validate() {
    let dir = tempfile::tempdir().unwrap();
    let w = weights();
    // Synthetic (simulator) calibration, no frames.
    let sim = dir.path().join("sim.ctd");
    let out = ok(&ctadepth(&s(&[
        "convert",
        "--weights",
        &w,
        "--calib-synthetic",
        "2",
        "--out",
        &sim.display().to_string(),
    ])));
    assert!(out.contains("of the float checkpoint"), "{out}");
    assert!(out.contains("worst SQNR"), "{out}");
    assert!(out.contains("arena "), "{out}");
    // Photometric variants of the fixture frames.
    let var = dir.path().join("var.ctd");
    let mut args = s(&[
        "convert",
        "--weights",
        &w,
        "--calib-synthetic",
        "2",
        "--intrinsics",
        &intrinsics(),
    ]);
    args.extend(frame_args());
    args.extend(s(&["--out", &var.display().to_string()]));
    ok(&ctadepth(&args));

    for model in [&sim, &var] {
        let depth = dir.path().join("depth.npy");
        let mut args = s(&[
            "run",
            "--model",
            &model.display().to_string(),
            "--intrinsics",
            &intrinsics(),
        ]);
        args.extend(frame_args());
        args.extend(s(&["--out", &depth.display().to_string()]));
        ok(&ctadepth(&args));
        let d = ArrayD::<f32>::read_npy(std::fs::File::open(&depth).unwrap()).unwrap();
        assert_eq!(d.ndim(), 2);
        assert!(d.iter().any(|v| *v > 0.0));

        let table = ok(&validate(model, &w));
        let line = table
            .lines()
            .find(|l| l.starts_with("final/invdepth "))
            .unwrap_or_else(|| panic!("no final/invdepth row:\n{table}"));
        let sqnr: f64 = line.split_whitespace().nth(1).unwrap().parse().unwrap();
        assert!(sqnr > 20.0, "{line}");
        assert!(table.contains("init/invdepth"), "{table}");
        assert!(table.contains("final inverse depth mean relative error"), "{table}");
    }
    // Graph order: frame tensors before the init head, the final tensors last.
    let table = ok(&validate(&var, &w));
    let pos = |n: &str| table.find(n).unwrap_or_else(|| panic!("{n} missing:\n{table}"));
    assert!(pos("frame0/e1") < pos("init/invdepth"));
    assert!(pos("init/invdepth") < pos("final/invdepth"));

    // Bad model path.
    let bad = validate(&dir.path().join("missing.ctd"), &w);
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("missing.ctd"));
    // Not a blob.
    let bad = validate(&fixture().join("frame0.npy"), &w);
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("frame0.npy"));
    // Wrong weights.
    let bad = validate(&var, &fixture().join("frame0.npy").display().to_string());
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("frame0.npy"));
}

#[test]
fn convert_calibrates_on_a_dataset() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    ctadepth_sim::dataset::write_dataset(
        &ctadepth_sim::dataset::DatasetConfig {
            out: data.clone(),
            sequences: 1,
            frames: 6,
            height: 96,
            width: 288,
            seed: 3,
            speed: 1.0,
            render: ctadepth_sim::render::RenderOptions {
                supersample: 1,
                threads: 2,
            },
            val: None,
            test: None,
            velocity: false,
        },
        |_| {},
    )
    .unwrap();
    let blob = dir.path().join("d.ctd");
    let out = ok(&ctadepth(&s(&[
        "convert",
        "--weights",
        &weights(),
        "--calib",
        &data.display().to_string(),
        "--calib-count",
        "1",
        "--out",
        &blob.display().to_string(),
    ])));
    assert!(out.contains("worst SQNR"), "{out}");
    assert!(blob.exists());
    // A missing split is an error that names it.
    let bad = ctadepth(&s(&[
        "convert",
        "--weights",
        &weights(),
        "--calib",
        &data.display().to_string(),
        "--calib-split",
        "nosuch",
        "--out",
        &blob.display().to_string(),
    ]));
    assert!(!bad.status.success());
}
