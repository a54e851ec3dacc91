//! The graph built from the presets against the spec's own figures (architecture.md sections 1
//! and 3): MACs per module, parameter count, schedule and output names.

use ctadepth_converter::graph::{build, Op};
use ctadepth_runtime::ModelConfig;

fn gmac(rows: &[(&str, u64)], module: &str) -> f64 {
    rows.iter().filter(|r| r.0 == module).map(|r| r.1).sum::<u64>() as f64 / 1e9
}

#[test]
fn paper_macs_match_the_spec_budget() {
    let g = build(&ModelConfig::paper());
    let rows = g.macs_by_module();
    for (m, v) in &rows {
        eprintln!("{m:>16}: {:8.2} GMAC", *v as f64 / 1e9);
    }
    let total: f64 = rows.iter().map(|r| r.1).sum::<u64>() as f64 / 1e9;
    eprintln!("total {total:.2}");
    // Spec section 3, I2 column (4 frames through MAE, 3 pose pairs, 3 LGE maps).
    let close = |a: f64, b: f64, tol: f64| (a - b).abs() <= tol * b;
    assert!(close(gmac(&rows, "mae"), 87.19, 0.01), "mae {}", gmac(&rows, "mae"));
    assert!(close(gmac(&rows, "depth_head"), 0.71, 0.01));
    assert!(close(gmac(&rows, "pose_head"), 4.35, 0.01));
    assert!(
        close(gmac(&rows, "context"), 12.30 + 26.05, 0.01),
        "context {}",
        gmac(&rows, "context")
    );
    assert!(close(gmac(&rows, "lge"), 4.73, 0.01));
    assert!(
        close(gmac(&rows, "refine_depth"), 135.38, 0.01),
        "depth {}",
        gmac(&rows, "refine_depth")
    );
    assert!(
        close(gmac(&rows, "refine_pose"), 273.94, 0.01),
        "pose {}",
        gmac(&rows, "refine_pose")
    );
    assert!(close(total, 555.8, 0.01), "total {total}");
}

#[test]
fn paper_parameter_count_matches_the_spec() {
    let g = build(&ModelConfig::paper());
    let params: usize = g
        .params
        .iter()
        .filter(|p| !p.key.contains("running_"))
        .map(|p| p.shape.iter().product::<usize>())
        .sum();
    eprintln!("parameters {params}");
    // Spec 0.1: about 36.4 M without the unused B5 up-mask.
    assert!((params as f64 - 36.4e6).abs() < 0.2e6, "{params}");
}

#[test]
fn schedule_is_unrolled_stage_by_stage() {
    let cfg = ModelConfig::tiny();
    let g = build(&cfg);
    let gru_updates = g.nodes.iter().filter(|n| n.op == Op::GruUpdate).count();
    // 2 passes per GRU step; 12 depth steps + 2 frames x 12 pose steps.
    assert_eq!(gru_updates, 2 * (12 + 24));
    let attn = g
        .nodes
        .iter()
        .filter(|n| matches!(n.op, Op::AttentionMatrix { .. }))
        .count();
    assert_eq!(attn, 3, "A_d and one A_p per refined frame, computed once");
    for name in [
        "init/invdepth",
        "init/pose-2",
        "stage3/pose1",
        "final/depth",
        "frame-2/e4",
        "frame1/feat",
    ] {
        assert!(g.output(name).is_some(), "{name}");
    }
    assert!(g.output("stage4/invdepth").is_none());
}

#[test]
fn other_offset_lists_build() {
    let mut cfg = ModelConfig::tiny();
    cfg.refine_offsets = heapless::Vec::from_slice(&[-1]).unwrap();
    cfg.lge_offsets = heapless::Vec::from_slice(&[-3, -2]).unwrap();
    cfg.validate().unwrap();
    let g = build(&cfg);
    assert!(g.output("frame-3/feat").is_some());
    assert!(
        g.output("context/pose-3_h0").is_none(),
        "LGE-only frames get no pose context"
    );
    assert!(g.output("stage1/pose-1").is_some());
}
