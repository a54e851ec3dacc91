//! `ctadepth eval` end to end on tiny datasets built from the bundled `tiny` fixture frames.

use image::imageops::FilterType;
use image::{DynamicImage, GrayImage, ImageBuffer, Luma, RgbImage};
use ndarray::{Array3, ArrayD, Ix3};
use ndarray_npy::ReadNpyExt;
use serde_json::Value;
use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

const W: u32 = 288;
const H: u32 = 96;
/// The fixture's intrinsics at 96x288 (tests/fixtures/tiny/intrinsics.txt).
const K: [f32; 4] = [167.04, 184.32, 144.0, 48.0];

fn fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/tiny")
}

fn weights() -> String {
    fixture().join("weights.safetensors").display().to_string()
}

fn ctadepth(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_ctadepth"))
        .args(args)
        .output()
        .expect("run ctadepth")
}

fn text(o: &Output) -> String {
    format!(
        "status {:?}\nstdout:\n{}\nstderr:\n{}",
        o.status,
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// A fixture frame (float32 (3, 96, 288) in [0, 1]) as an 8-bit RGB image.
fn fixture_frame(offset: i32) -> RgbImage {
    let path = fixture().join(format!("frame{offset}.npy"));
    let a = ArrayD::<f32>::read_npy(fs::File::open(&path).unwrap()).unwrap();
    let a: Array3<f32> = a.into_dimensionality::<Ix3>().unwrap();
    assert_eq!(a.dim(), (3, H as usize, W as usize));
    RgbImage::from_fn(W, H, |x, y| {
        let px = |c: usize| (a[[c, y as usize, x as usize]].clamp(0.0, 1.0) * 255.0).round() as u8;
        image::Rgb([px(0), px(1), px(2)])
    })
}

/// Frames 0..=4 of a sequence: the fixture's -2, -1, 0, 1 and a copy of 1 as frame 2.
fn sequence_frames() -> Vec<RgbImage> {
    let mut v: Vec<RgbImage> = [-2, -1, 0, 1].iter().map(|&o| fixture_frame(o)).collect();
    v.push(v[3].clone());
    v
}

/// Synthetic ground truth at `w` x `h`: no depth in the top 30 % (sky), then a ground plane from
/// 60 m down to 4 m, and a patch beyond the 80 m cap.
fn synthetic_depth(w: u32, h: u32) -> ImageBuffer<Luma<u16>, Vec<u16>> {
    let sky = h * 3 / 10;
    ImageBuffer::from_fn(w, h, |x, y| {
        let d = if y < sky {
            0.0
        } else if x < w / 10 && y < sky + 5 {
            100.0
        } else {
            let t = (y - sky) as f32 / (h - 1 - sky) as f32;
            60.0 + (4.0 - 60.0) * t
        };
        Luma([(d * 256.0).round() as u16])
    })
}

/// A dynamic object: a rectangle in the lower middle.
fn synthetic_mask(w: u32, h: u32) -> GrayImage {
    GrayImage::from_fn(w, h, |x, y| {
        let dynamic = (w * 2 / 5..w * 3 / 5).contains(&x) && (h / 2..h * 4 / 5).contains(&y);
        Luma([if dynamic { 255 } else { 0 }])
    })
}

fn save(path: &Path, img: impl Into<DynamicImage>) {
    fs::create_dir_all(path.parent().unwrap()).unwrap();
    img.into().save(path).unwrap();
}

/// The simulator layout of docs/dataset.md: one sequence of five 96x288 frames, test split frame 2.
fn sim_dataset(root: &Path) {
    fs::create_dir_all(root.join("splits")).unwrap();
    fs::write(
        root.join("dataset.json"),
        r#"{"generator": "tests/suite/eval.rs", "seed": 0, "width": 288, "height": 96, "fps": 10, "sequences": 1, "frames": 5}"#,
    )
    .unwrap();
    fs::write(root.join("splits/test.txt"), "seq_0000 2\n").unwrap();
    let seq = root.join("seq_0000");
    fs::create_dir_all(&seq).unwrap();
    fs::write(seq.join("calib.txt"), format!("{} {} {} {}\n", K[0], K[1], K[2], K[3])).unwrap();
    let poses: String = (0..5)
        .map(|i| format!("1 0 0 0 0 1 0 0 0 0 1 {}\n", 0.5 * i as f32))
        .collect();
    fs::write(seq.join("poses.txt"), poses).unwrap();
    for (i, frame) in sequence_frames().iter().enumerate() {
        save(&seq.join(format!("image/{i:06}.png")), frame.clone());
        save(&seq.join(format!("depth/{i:06}.png")), synthetic_depth(W, H));
        save(&seq.join(format!("mask/{i:06}.png")), synthetic_mask(W, H));
    }
}

/// The KITTI raw layout at 100x300 (not the network size: frames are resized and intrinsics
/// scaled), frames 0..=4, improved ground truth for frame 2 only, and an Eigen split with frames 2
/// and 3 (3 is skipped).
fn kitti_dataset(root: &Path) -> PathBuf {
    let (w, h) = (300u32, 100u32);
    let date = root.join("2011_09_26");
    fs::create_dir_all(&date).unwrap();
    let sx = w as f32 / W as f32;
    let sy = h as f32 / H as f32;
    let (fx, fy, cx, cy) = (K[0] * sx, K[1] * sy, K[2] * sx, K[3] * sy);
    fs::write(
        date.join("calib_cam_to_cam.txt"),
        format!("S_rect_02: {w} {h}\nP_rect_02: {fx} 0 {cx} 44.8 0 {fy} {cy} 0.2 0 0 1 0.0027\n"),
    )
    .unwrap();
    let drive = date.join("2011_09_26_drive_0002_sync");
    for (i, frame) in sequence_frames().iter().enumerate() {
        let big = image::imageops::resize(frame, w, h, FilterType::Triangle);
        save(&drive.join(format!("image_02/data/{i:010}.png")), big);
    }
    save(
        &drive.join("proj_depth/groundtruth/image_02/0000000002.png"),
        synthetic_depth(w, h),
    );
    let split = root.join("eigen_test_files.txt");
    fs::write(
        &split,
        "2011_09_26/2011_09_26_drive_0002_sync 0000000002 l\n2011_09_26/2011_09_26_drive_0002_sync 0000000003 l\n",
    )
    .unwrap();
    split
}

fn read_json(path: &Path) -> Value {
    serde_json::from_str(&fs::read_to_string(path).unwrap()).unwrap()
}

/// Checks a metrics object: every value finite, errors non-negative, accuracies ordered in [0, 1].
fn check_metrics(m: &Value, what: &str) {
    let get = |k: &str| {
        m[k].as_f64()
            .unwrap_or_else(|| panic!("{what}: metric {k} missing or not a number: {m}"))
    };
    for k in [
        "abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3", "log10", "silog",
    ] {
        let v = get(k);
        assert!(v.is_finite() && v >= 0.0, "{what}: {k} = {v}");
    }
    let (a1, a2, a3) = (get("a1"), get("a2"), get("a3"));
    assert!(a1 <= a2 && a2 <= a3 && a3 <= 1.0, "{what}: {a1} {a2} {a3}");
    // Predictions and ground truth are clamped to [0.2, 80]: AbsRel < 400, RMSE < 80.
    assert!(get("abs_rel") < 400.0 && get("rmse") < 80.0, "{what}: {m}");
}

/// The prediction labels of a report, checked to be `init, stage1..stage<m>, final` (m ≥ 1).
fn predictions(r: &Value) -> Vec<String> {
    let v: Vec<String> = r["predictions"]
        .as_array()
        .unwrap_or_else(|| panic!("no predictions list: {r}"))
        .iter()
        .map(|p| p.as_str().unwrap().to_string())
        .collect();
    let m = v.len().saturating_sub(2);
    assert!(m >= 1, "{v:?}");
    let mut expected = vec!["init".to_string()];
    expected.extend((1..=m).map(|s| format!("stage{s}")));
    expected.push("final".into());
    assert_eq!(v, expected);
    v
}

#[test]
fn eval_on_a_sim_dataset_writes_json_and_pngs() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    sim_dataset(&data);
    let json = tmp.path().join("out/eval.json");
    let pngs = tmp.path().join("png");
    let o = ctadepth(&[
        "eval",
        "--weights",
        &weights(),
        "--data",
        data.to_str().unwrap(),
        "--split",
        "test",
        "--json",
        json.to_str().unwrap(),
        "--png-dir",
        pngs.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let r = read_json(&json);
    let preds = predictions(&r);
    // The tiny fixture has 3 stages.
    assert_eq!(preds.len(), 5);
    let stdout = String::from_utf8_lossy(&o.stdout);
    for row in &preds {
        let rows = stdout.lines().filter(|l| l.starts_with(row.as_str())).count();
        assert_eq!(rows, 3, "a table row {row} per region:\n{stdout}");
    }
    for header in [
        "AbsRel",
        "RMSElog",
        "d<1.25^3",
        "region all",
        "region static",
        "region dynamic",
    ] {
        assert!(stdout.contains(header), "no {header} in:\n{stdout}");
    }
    assert_eq!(r["protocol"], "dro");
    assert_eq!(r["median_scaling"], true);
    assert_eq!(r["crop"], "none", "sim data defaults to no crop");
    assert_eq!(r["layout"], "sim");
    assert_eq!(r["split"], "test");
    assert!(r["split_file"].as_str().unwrap().ends_with("test.txt"));
    assert!(r["checkpoint"].as_str().unwrap().ends_with("weights.safetensors"));
    assert_eq!(r["min_depth"].as_f64().unwrap() as f32, 0.2);
    assert_eq!(r["max_depth"], 80.0);
    assert_eq!(r["images"], 1);
    assert_eq!(r["network_size"], serde_json::json!([96, 288]));
    assert_eq!(r["frame_offsets"], serde_json::json!([0, -1, 1, -2]));
    assert_eq!(r["skipped"], serde_json::json!([]));
    for p in &preds {
        for region in ["all", "static", "dynamic"] {
            let rr = &r["results"][p][region];
            assert_eq!(rr["images"], 1, "{p}/{region}: {rr}");
            check_metrics(&rr["metrics"], &format!("{p}/{region}"));
        }
        let s = &r["scales"][p];
        assert_eq!(s["images"], 1);
        assert!(s["mean"].as_f64().unwrap() > 0.0 && s["std"] == 0.0, "{s}");
    }
    let img = &r["per_image"][0];
    assert_eq!(img["sample"], "seq_0000/000002");
    assert_eq!(img["line"], 1);
    assert!(img["final_scale"].as_f64().unwrap() > 0.0);
    let all = &r["results"]["final"]["all"]["metrics"];
    for k in ["abs_rel", "rmse", "a1"] {
        assert_eq!(img["final"]["all"][k], all[k], "one image: the mean is the image");
    }

    let png = pngs.join("seq_0000_000002.png");
    let pic = image::open(&png).unwrap_or_else(|e| panic!("{}: {e}", png.display()));
    assert_eq!(
        (pic.width(), pic.height()),
        (W, 3 * H + 8),
        "the camera frame above the prediction above the ground truth"
    );
    // The top panel is the reference camera frame.
    let camera = image::open(data.join("seq_0000/image/000002.png")).unwrap().to_rgb8();
    let top = image::imageops::resize(&camera, W, H, image::imageops::FilterType::Triangle);
    let pic = pic.to_rgb8();
    for (x, y, p) in top.enumerate_pixels() {
        assert_eq!(pic.get_pixel(x, y), p, "camera pixel ({x}, {y})");
    }
}

#[test]
fn eval_adabins_with_garg_crop_and_limit() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    sim_dataset(&data);
    // Two lines; --limit 1 keeps the first.
    fs::write(data.join("splits/test.txt"), "seq_0000 2\nseq_0000 2\n").unwrap();
    let json = tmp.path().join("eval.json");
    let o = ctadepth(&[
        "eval",
        "--weights",
        &weights(),
        "--data",
        data.to_str().unwrap(),
        "--split",
        data.join("splits/test.txt").to_str().unwrap(),
        "--protocol",
        "adabins",
        "--crop",
        "garg",
        "--limit",
        "1",
        "--json",
        json.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("SILog"), "adabins shows log10 and SILog:\n{stdout}");
    let r = read_json(&json);
    assert_eq!(r["protocol"], "adabins");
    assert_eq!(r["median_scaling"], false);
    assert_eq!(r["crop"], "garg");
    assert_eq!(r["min_depth"].as_f64().unwrap() as f32, 1e-3);
    assert_eq!(r["images"], 1);
    assert_eq!(r["scales"], serde_json::json!({}));
    assert!(r["per_image"][0]["final_scale"].is_null());
    for p in &predictions(&r) {
        check_metrics(&r["results"][p]["all"]["metrics"], p);
    }
}

#[test]
fn eval_on_a_kitti_raw_tree() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("kitti");
    let split = kitti_dataset(&root);
    let json = tmp.path().join("eval.json");
    let pngs = tmp.path().join("png");
    let o = ctadepth(&[
        "eval",
        "--weights",
        &weights(),
        "--data",
        root.to_str().unwrap(),
        "--split",
        split.to_str().unwrap(),
        "--json",
        json.to_str().unwrap(),
        "--png-dir",
        pngs.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("skipped split line 2"),
        "{}",
        text(&o)
    );
    let r = read_json(&json);
    assert_eq!(r["layout"], "kitti");
    assert_eq!(r["crop"], "garg", "KITTI defaults to the Garg crop");
    assert_eq!(r["images"], 1);
    assert_eq!(r["skipped"][0]["line"], 2);
    for p in &predictions(&r) {
        assert_eq!(r["results"][p]["all"]["images"], 1);
        check_metrics(&r["results"][p]["all"]["metrics"], p);
        for region in ["static", "dynamic"] {
            assert_eq!(r["results"][p][region]["images"], 0, "no mask in KITTI");
            assert!(r["results"][p][region]["metrics"].is_null());
        }
    }
    let png = pngs.join("2011_09_26_2011_09_26_drive_0002_sync_0000000002_l.png");
    let pic = image::open(&png).unwrap_or_else(|e| panic!("{}: {e}", png.display()));
    assert_eq!(
        (pic.width(), pic.height()),
        (300, 3 * 100 + 8),
        "the camera frame, the prediction and the ground truth at the ground truth's size"
    );
}

#[test]
fn eval_errors_name_the_file() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    sim_dataset(&data);
    let run = |extra: &[&str]| {
        let mut args = vec!["eval", "--weights"];
        let w = weights();
        args.push(&w);
        args.extend_from_slice(&["--data", data.to_str().unwrap()]);
        args.extend_from_slice(extra);
        ctadepth(&args)
    };
    // A split that does not exist.
    let o = run(&["--split", "val"]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("val.txt"), "{}", text(&o));
    // A missing neighbour image.
    fs::remove_file(data.join("seq_0000/image/000001.png")).unwrap();
    let o = run(&["--split", "test"]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("000001.png") && err.contains("not found"), "{}", text(&o));
    // A corrupt ground truth.
    sim_dataset(&data);
    fs::write(data.join("seq_0000/depth/000002.png"), b"garbage").unwrap();
    let o = run(&["--split", "test"]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("depth/000002.png") && err.contains("seq_0000/000002"),
        "{}",
        text(&o)
    );
    // Bad caps.
    sim_dataset(&data);
    let o = run(&["--split", "test", "--min-depth", "90"]);
    assert!(!o.status.success());
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("--min-depth"),
        "{}",
        text(&o)
    );
}

/// The fixture converted to an int8 blob (calibrated on two simulator frame sets).
fn fixture_blob(dir: &Path) -> PathBuf {
    let blob = dir.join("tiny.ctd");
    let o = ctadepth(&[
        "convert",
        "--weights",
        &weights(),
        "--calib-synthetic",
        "2",
        "--out",
        blob.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    blob
}

#[test]
fn eval_int8_blob_beside_and_without_the_float_network() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    sim_dataset(&data);
    let blob = fixture_blob(tmp.path());
    // `eval` on the test split with these predictor flags; the output and the JSON report.
    let eval_json = |predictors: &[&str], name: &str| {
        let json = tmp.path().join(name);
        let mut args = vec!["eval"];
        args.extend_from_slice(predictors);
        args.extend_from_slice(&["--data", data.to_str().unwrap(), "--split", "test"]);
        args.extend_from_slice(&["--json", json.to_str().unwrap()]);
        let o = ctadepth(&args);
        assert!(o.status.success(), "{}", text(&o));
        (o, read_json(&json))
    };
    let w = weights();
    let (o, both) = eval_json(&["--weights", &w, "--model", blob.to_str().unwrap()], "both.json");
    let labels: Vec<&str> = both["predictions"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p.as_str().unwrap())
        .collect();
    assert_eq!(labels, ["init", "stage1", "stage2", "stage3", "final", "final-int8"]);
    assert!(both["model"].as_str().unwrap().ends_with("tiny.ctd"));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert_eq!(
        stdout.lines().filter(|l| l.starts_with("final-int8")).count(),
        3,
        "{stdout}"
    );
    // The int8 path follows the float one closely (0.24 % mean inverse-depth error on this
    // fixture, tests int8_end_to_end), so the metrics must agree to well under 1 %.
    for region in ["all", "static", "dynamic"] {
        let f = &both["results"]["final"][region]["metrics"];
        let q = &both["results"]["final-int8"][region]["metrics"];
        check_metrics(q, &format!("final-int8/{region}"));
        for k in ["abs_rel", "rmse", "rmse_log"] {
            let (f, q) = (f[k].as_f64().unwrap(), q[k].as_f64().unwrap());
            assert!((f - q).abs() <= 0.01 * f, "{region} {k}: float {f} int8 {q}");
        }
    }

    // The blob alone: only the engine's prediction; no preset (blobs do not store one).
    let (_, alone) = eval_json(&["--model", blob.to_str().unwrap()], "int8.json");
    assert_eq!(alone["predictions"], serde_json::json!(["final-int8"]));
    assert_eq!(alone["preset"], Value::Null);
    assert_eq!(alone["checkpoint"], Value::Null);
    assert_eq!(alone["frame_offsets"], serde_json::json!([0, -1, 1, -2]));
    assert_eq!(
        alone["results"]["final-int8"], both["results"]["final-int8"],
        "the engine is deterministic"
    );
    assert!(alone["per_image"][0]["final_scale"].as_f64().unwrap() > 0.0);

    // A corrupt blob is named in the error.
    let bad = tmp.path().join("bad.ctd");
    let mut bytes = fs::read(&blob).unwrap();
    bytes.truncate(bytes.len() / 2);
    fs::write(&bad, bytes).unwrap();
    let o = ctadepth(&[
        "eval",
        "--model",
        bad.to_str().unwrap(),
        "--data",
        data.to_str().unwrap(),
        "--split",
        "test",
    ]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("bad.ctd"), "{}", text(&o));
    // Neither --weights nor --model.
    let o = ctadepth(&["eval", "--data", data.to_str().unwrap(), "--split", "test"]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--weights"), "{}", text(&o));
}

#[test]
fn eval_ablation_rows_score_the_parts_of_the_refiner() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    sim_dataset(&data);
    let json = tmp.path().join("eval.json");
    // The sharp-attention fixture: there CTA and LGE move the output (on `tiny` the rows are
    // uniform and switching them off changes little).
    let sharp = fixture().join("../tiny-sharp/weights.safetensors");
    let o = ctadepth(&[
        "eval",
        "--weights",
        sharp.to_str().unwrap(),
        "--data",
        data.to_str().unwrap(),
        "--split",
        "test",
        "--ablations",
        "--json",
        json.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let r = read_json(&json);
    let labels: Vec<&str> = r["predictions"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p.as_str().unwrap())
        .collect();
    assert_eq!(
        labels,
        [
            "init",
            "stage1",
            "stage2",
            "stage3",
            "final",
            "iter0+mask",
            "iter4+mask",
            "iter8+mask",
            "final-cta-off",
            "final-lge-off"
        ]
    );
    let abs_rel = |p: &str| r["results"][p]["all"]["metrics"]["abs_rel"].as_f64().unwrap();
    for p in &labels {
        check_metrics(&r["results"][p]["all"]["metrics"], p);
    }
    // Each row is its own prediction: the upsampler changes the initial one, and switching CTA
    // or LGE off changes the final one.
    for (a, b) in [
        ("iter0+mask", "init"),
        ("final-cta-off", "final"),
        ("final-lge-off", "final"),
        ("iter4+mask", "iter0+mask"),
    ] {
        assert_ne!(abs_rel(a), abs_rel(b), "{a} scores as {b}");
    }
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert_eq!(
        stdout.lines().filter(|l| l.starts_with("final-cta-off ")).count(),
        3,
        "{stdout}"
    );
    // Without the float network there is nothing to ablate.
    let o = ctadepth(&[
        "eval",
        "--model",
        "x.ctd",
        "--data",
        "d",
        "--split",
        "test",
        "--ablations",
    ]);
    assert!(!o.status.success());
    assert!(text(&o).contains("--weights"), "{}", text(&o));
}
