//! The bundled trained models on the bundled held-out sequence (`models/test-sequence`): the
//! README's main command works; the default model's (`tiny-causal-sim`) refined prediction beats
//! its initial one overall and on static pixels, and beats the initial prediction through the
//! same convex upsampler (`iter0+mask`: the iterations themselves pay); and the dynamic-object
//! loss pays: `tiny-sim` is better on moving objects than the same run trained with the spec's
//! loss alone (`models/tiny-sim-spec-loss.safetensors`).
//! models/README.md has the numbers on every held-out set, the decision log and the analysis.

use serde_json::Value;
use std::path::Path;
use std::process::Command;

/// `ctadepth eval` of a bundled checkpoint on the bundled sequence (with the ablation rows when
/// `ablations`, as the README's main command runs it); the JSON report.
fn eval(weights: &str, png_dir: Option<&Path>, ablations: bool) -> Value {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let tmp = tempfile::tempdir().unwrap();
    let json = tmp.path().join("eval.json");
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_ctadepth"));
    cmd.args(["eval", "--weights"])
        .arg(root.join("models").join(weights))
        .arg("--data")
        .arg(root.join("models/test-sequence"))
        .args(["--split", "test", "--json"])
        .arg(&json);
    if let Some(dir) = png_dir {
        cmd.arg("--png-dir").arg(dir);
    }
    if ablations {
        cmd.arg("--ablations");
    }
    let out = cmd.output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap()
}

/// The README's default model.
const DEFAULT: &str = "tiny-causal-sim.safetensors";

fn abs_rel(report: &Value, pred: &str, region: &str) -> f64 {
    report["results"][pred][region]["metrics"]["abs_rel"].as_f64().unwrap()
}

#[test]
fn refinement_beats_the_initial_prediction_and_the_upsampler_alone_on_the_held_out_sequence() {
    let tmp = tempfile::tempdir().unwrap();
    let pngs = tmp.path().join("png");
    let report = eval(DEFAULT, Some(&pngs), true);
    for region in ["all", "static", "dynamic"] {
        eprintln!(
            "{region}: AbsRel init {:.4} -> final {:.4}",
            abs_rel(&report, "init", region),
            abs_rel(&report, "final", region)
        );
    }
    for region in ["all", "static"] {
        let (init, fin) = (abs_rel(&report, "init", region), abs_rel(&report, "final", region));
        assert!(
            fin < init,
            "{region}: final AbsRel {fin} is not below the initial {init}"
        );
    }
    // The iterations themselves pay: final is 5 % better than the initial prediction through the
    // same convex upsampler.
    for region in ["all", "static"] {
        let (up, fin) = (
            abs_rel(&report, "iter0+mask", region),
            abs_rel(&report, "final", region),
        );
        eprintln!("{region}: AbsRel iter0+mask {up:.4} -> final {fin:.4}");
        assert!(
            fin < 0.95 * up,
            "{region}: final AbsRel {fin} is not 5 % below iter0+mask ({up})"
        );
    }
    assert!(report["images"].as_u64().unwrap() >= 10);
    assert!(
        std::fs::read_dir(&pngs).unwrap().count() >= 10,
        "--png-dir wrote the depth images"
    );
}

/// `tiny-sim` and `tiny-sim-spec-loss` are one training run's two branches (the same offsets,
/// the same references): with and without the dynamic-object and smoothness terms.
#[test]
fn the_dynamic_object_loss_makes_the_model_better_on_moving_objects() {
    let default = eval("tiny-sim.safetensors", None, false);
    let spec = eval("tiny-sim-spec-loss.safetensors", None, false);
    for pred in ["init", "final"] {
        let (d, s) = (abs_rel(&default, pred, "dynamic"), abs_rel(&spec, pred, "dynamic"));
        eprintln!("dynamic {pred}: tiny-sim {d:.4}, spec loss {s:.4}");
        assert!(d < s, "dynamic {pred}: tiny-sim {d} vs spec-loss model {s}");
    }
    let (d, s) = (abs_rel(&default, "final", "all"), abs_rel(&spec, "final", "all"));
    assert!(d < s, "all pixels, final: tiny-sim {d} vs spec-loss model {s}");
}
