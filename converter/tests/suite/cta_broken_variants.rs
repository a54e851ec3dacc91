//! The float fixture check (`float_fixtures.rs`: every named tensor within 1e-4 relative L2 of
//! PyTorch) catches a broken CTA attention on the `tiny-sharp` fixture: each of five mistakes
//! (uniform rows, the matrix transposed, the softmax over the wrong axis, no 1/sqrt(dqk), no G
//! term) is put into the float executor through its per-node hook, which replaces every CTA
//! attention matrix, and the check must then fail. On the default init (`tiny`) the rows are
//! uniform to 1e-4 and the same mistakes move the outputs by 1e-6 to 1e-4, which is why the sharp
//! fixture exists (the table printed with `--nocapture` shows both).

use crate::float_check;

use std::collections::HashMap;

use float_check::{checkpoint, inputs, model, worst_named_error};
use ndarray::Array3;

#[derive(Clone, Copy, Debug, PartialEq)]
enum Fault {
    Uniform,
    Transposed,
    SoftmaxOverQueries,
    NoScale,
    NoG,
}

const FAULTS: [Fault; 5] = [
    Fault::Uniform,
    Fault::Transposed,
    Fault::SoftmaxOverQueries,
    Fault::NoScale,
    Fault::NoG,
];

/// `A[i, j] = softmax_axis(scale · Σ_c q[c, i] k[c, j])` over `j` (rows) or over `i` (columns).
fn attention(q: &Array3<f32>, k: &Array3<f32>, scale: f32, over_queries: bool) -> Array3<f32> {
    let d = q.dim().0;
    let n = q.dim().1 * q.dim().2;
    let (q, k) = (q.as_slice().unwrap(), k.as_slice().unwrap());
    let mut a = Array3::<f32>::zeros((1, n, n));
    for i in 0..n {
        for j in 0..n {
            a[[0, i, j]] = scale * (0..d).map(|c| q[c * n + i] * k[c * n + j]).sum::<f32>();
        }
    }
    let softmax = |v: &mut [f32]| {
        let m = v.iter().fold(f32::NEG_INFINITY, |m, &x| m.max(x));
        let s: f64 = v
            .iter_mut()
            .map(|x| {
                *x = (*x - m).exp();
                *x as f64
            })
            .sum();
        v.iter_mut().for_each(|x| *x = (*x as f64 / s) as f32);
    };
    for r in 0..n {
        let mut line: Vec<f32> = if over_queries {
            (0..n).map(|i| a[[0, i, r]]).collect()
        } else {
            (0..n).map(|j| a[[0, r, j]]).collect()
        };
        softmax(&mut line);
        for (x, v) in line.into_iter().enumerate() {
            if over_queries {
                a[[0, x, r]] = v;
            } else {
                a[[0, r, x]] = v;
            }
        }
    }
    a
}

/// Worst named-tensor error against PyTorch and the final inverse depth's, with `fault` (or
/// none) in every CTA attention matrix; and the mean row maximum of the attention as computed.
fn run(set: &str, fault: Option<Fault>) -> (f64, String, f64, f64) {
    let ckpt = checkpoint(set);
    let scale = 1.0 / (ckpt.config.dqk as f32).sqrt();
    let m = model(&ckpt);
    let names: Vec<String> = m.graph().tensors.iter().map(|t| t.name.clone()).collect();
    let mut saved: HashMap<String, Array3<f32>> = HashMap::new();
    let (mut row_max_sum, mut rows) = (0.0f64, 0usize);
    let outputs = m
        .run_hooked(&inputs(&ckpt), |node, out| {
            let name = &names[node.output.0];
            let Some((cta, part)) = name.split_once('/') else {
                return;
            };
            if !cta.starts_with("cta_") {
                return;
            }
            if matches!(part, "theta" | "phi" | "q" | "k") {
                saved.insert(part.to_string(), out.clone());
                return;
            }
            if part != "attn" {
                return;
            }
            let n = out.dim().1;
            for i in 0..n {
                row_max_sum += (0..n).map(|j| out[[0, i, j]]).fold(0.0f32, f32::max) as f64;
            }
            rows += n;
            let (q, k) = (&saved["q"], &saved["k"]);
            match fault {
                None => {}
                Some(Fault::Uniform) => out.fill(1.0 / n as f32),
                Some(Fault::Transposed) => *out = out.clone().permuted_axes([0, 2, 1]).as_standard_layout().to_owned(),
                Some(Fault::SoftmaxOverQueries) => *out = attention(q, k, scale, true),
                Some(Fault::NoScale) => *out = attention(q, k, 1.0, false),
                Some(Fault::NoG) => *out = attention(&saved["theta"], &saved["phi"], scale, false),
            }
        })
        .unwrap();
    let (worst, name, _) = worst_named_error(set, &outputs);
    let want = float_check::read(&float_check::fixture_dir(set).join("expected/final/invdepth.npy"));
    let want: Vec<f32> = want.iter().copied().collect();
    let got: Vec<f32> = outputs["final/invdepth"].iter().copied().collect();
    (
        worst,
        name,
        float_check::rel_l2(&got, &want),
        row_max_sum / rows.max(1) as f64,
    )
}

#[test]
fn every_broken_attention_fails_the_float_check_on_the_sharp_fixture() {
    let (ok, _, _, sharpness) = run("tiny-sharp", None);
    eprintln!("tiny-sharp: mean CTA row maximum {sharpness:.3}; unbroken worst error {ok:.2e}");
    assert!(ok <= 1e-4, "the unbroken executor must pass ({ok:.2e})");
    assert!(
        sharpness > 0.1,
        "the sharp fixture's rows must be peaked (mean row max {sharpness:.3})"
    );
    let (_, _, _, uniform) = run("tiny", None);
    eprintln!("tiny: mean CTA row maximum {uniform:.4}");
    eprintln!(
        "{:<22} {:>26} {:>26}",
        "fault", "tiny-sharp worst (final)", "tiny worst (final)"
    );
    for fault in FAULTS {
        let (worst, name, fin, _) = run("tiny-sharp", Some(fault));
        let (tw, _, tfin, _) = run("tiny", Some(fault));
        eprintln!(
            "{:<22} {worst:>12.2e} ({fin:.2e}) {tw:>16.2e} ({tfin:.2e})   worst at {name}",
            format!("{fault:?}")
        );
        assert!(
            worst > 1e-4,
            "{fault:?} passes the float check on tiny-sharp (worst {worst:.2e} at {name})"
        );
    }
}
