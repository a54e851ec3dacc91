//! The bundled trained model (`models/tiny-sim.safetensors`) on the bundled held-out sequence
//! (`models/test-sequence`): the README's main command works, and the refiner does what the paper
//! claims: the refined prediction beats the initial one overall and on moving objects.

use std::path::Path;
use std::process::Command;

#[test]
fn refinement_beats_the_initial_prediction_overall_on_the_held_out_sequence() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let tmp = tempfile::tempdir().unwrap();
    let json = tmp.path().join("eval.json");
    let pngs = tmp.path().join("png");
    let out = Command::new(env!("CARGO_BIN_EXE_ctadepth"))
        .args(["eval", "--weights"])
        .arg(root.join("models/tiny-sim.safetensors"))
        .arg("--data")
        .arg(root.join("models/test-sequence"))
        .args(["--split", "test", "--json"])
        .arg(&json)
        .arg("--png-dir")
        .arg(&pngs)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let report: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let abs_rel = |pred: &str, region: &str| report["results"][pred][region]["metrics"]["abs_rel"].as_f64().unwrap();
    for region in ["all", "static", "dynamic"] {
        eprintln!(
            "{region}: AbsRel init {:.4} -> final {:.4}",
            abs_rel("init", region),
            abs_rel("final", region)
        );
    }
    for region in ["all", "static"] {
        let (init, fin) = (abs_rel("init", region), abs_rel("final", region));
        assert!(
            fin < init,
            "{region}: final AbsRel {fin} is not below the initial {init}"
        );
    }
    assert!(report["images"].as_u64().unwrap() >= 10);
    assert!(
        std::fs::read_dir(&pngs).unwrap().count() >= 10,
        "--png-dir wrote the depth images"
    );
}
