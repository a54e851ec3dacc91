//! The static memory planner: hand cases, a randomized property test against a brute-force
//! reference of the greedy rule, `verify`'s error detection, and the arena of the real graphs.

use ctadepth_converter::graph::{build, Act, Graph, Node, Op, TensorId, TensorInfo};
use ctadepth_converter::plan::{
    estimate_int8_arena, graph_buffers, live_peak, plan, verify, ArenaPlan, Buffer, PlanError,
};
use ctadepth_runtime::ModelConfig;
use std::time::Instant;

fn buf(size: usize, first: usize, last: usize) -> Buffer {
    Buffer {
        size,
        first,
        last,
        align: 1,
    }
}

#[test]
fn disjoint_lifetimes_share_offset_zero() {
    let bs = [buf(100, 0, 1), buf(60, 2, 3), buf(80, 4, 4)];
    let p = plan(&bs);
    assert_eq!(p.offsets, vec![0, 0, 0]);
    assert_eq!(p.arena_bytes, 100);
    assert_eq!((p.peak_op, p.peak_live_bytes), (0, 100));
    verify(&bs, &p).unwrap();
}

#[test]
fn overlapping_lifetimes_do_not_overlap() {
    // Intervals touching at one op (3) are live together: an op's input and output.
    let bs = [buf(100, 0, 3), buf(60, 3, 5), buf(80, 1, 2)];
    let p = plan(&bs);
    verify(&bs, &p).unwrap();
    // Largest first at 0; 80 conflicts with it only; 60 conflicts with the 100 only.
    assert_eq!(p.offsets, vec![0, 100, 100]);
    assert_eq!(p.arena_bytes, 180);
    assert_eq!((p.peak_op, p.peak_live_bytes), (1, 180));
}

#[test]
fn gaps_between_placed_buffers_are_reused() {
    // A and C are placed at 0 and 100 (C conflicts with A); B (live with C only, not with A)
    // fits below C, in A's bytes.
    let bs = [buf(100, 0, 1), buf(50, 2, 3), buf(70, 1, 2)];
    let p = plan(&bs);
    verify(&bs, &p).unwrap();
    assert_eq!(p.offsets, vec![0, 0, 100]);
    assert_eq!(p.arena_bytes, 170);
}

#[test]
fn alignment_is_respected() {
    let bs = [
        Buffer {
            size: 3,
            first: 0,
            last: 2,
            align: 16,
        },
        Buffer {
            size: 5,
            first: 1,
            last: 2,
            align: 16,
        },
        Buffer {
            size: 1,
            first: 2,
            last: 2,
            align: 4,
        },
    ];
    let p = plan(&bs);
    verify(&bs, &p).unwrap();
    // 5 B at 0, 3 B at 16 (not 5), 1 B in the gap at 8 (aligned to 4 after the 5 B one).
    assert_eq!(p.offsets, vec![16, 0, 8]);
    for (b, &o) in bs.iter().zip(&p.offsets) {
        assert_eq!(o % b.align, 0);
    }
    assert_eq!(p.arena_bytes, 32, "rounded up to the largest alignment");
    assert_eq!(p.peak_live_bytes, 9);
}

#[test]
fn arena_equals_peak_for_simple_chains() {
    // x0 -> x1 -> ... : buffer i written by op i, read by op i + 1.
    for sizes in [vec![64usize; 10], vec![1000, 900, 700, 500, 300, 200, 100, 50]] {
        let bs: Vec<Buffer> = sizes.iter().enumerate().map(|(i, &s)| buf(s, i, i + 1)).collect();
        let p = plan(&bs);
        verify(&bs, &p).unwrap();
        assert_eq!(p.arena_bytes, p.peak_live_bytes, "{sizes:?}: {p:?}");
        assert_eq!(p.peak_op, 1);
    }
}

#[test]
fn empty_and_zero_sized_buffers() {
    let p = plan(&[]);
    assert_eq!(
        p,
        ArenaPlan {
            offsets: vec![],
            arena_bytes: 0,
            peak_op: 0,
            peak_live_bytes: 0
        }
    );
    let bs = [buf(0, 0, 5), buf(10, 0, 5), buf(0, 2, 3)];
    let p = plan(&bs);
    verify(&bs, &p).unwrap();
    assert_eq!(p.offsets, vec![0, 0, 0]);
    assert_eq!(p.arena_bytes, 10);
}

#[test]
fn ties_are_broken_by_first_use_then_index() {
    let bs = [buf(10, 1, 2), buf(10, 0, 2), buf(10, 1, 2)];
    let p = plan(&bs);
    assert_eq!(p.offsets, vec![10, 0, 20]);
}

#[test]
fn verify_detects_violations() {
    let bs = [buf(100, 0, 3), buf(60, 3, 5), buf(80, 4, 5)];
    let good = plan(&bs);
    verify(&bs, &good).unwrap();

    // Buffers 0 and 1 share op 3 and bytes 50..100.
    let overlap = ArenaPlan {
        offsets: vec![0, 50, 0],
        arena_bytes: 200,
        ..good.clone()
    };
    assert_eq!(verify(&bs, &overlap), Err(PlanError::Overlap { a: 0, b: 1 }));
    // 1 and 2 overlap in bytes but 0 and 2 only share bytes, not ops: the pair reported is (1, 2).
    let overlap = ArenaPlan {
        offsets: vec![0, 100, 120],
        arena_bytes: 200,
        ..good.clone()
    };
    assert_eq!(verify(&bs, &overlap), Err(PlanError::Overlap { a: 1, b: 2 }));

    let aligned = [
        Buffer { align: 8, ..bs[0] },
        Buffer { align: 8, ..bs[1] },
        Buffer { align: 8, ..bs[2] },
    ];
    let misaligned = ArenaPlan {
        offsets: vec![0, 100, 164],
        arena_bytes: 256,
        ..good.clone()
    };
    assert_eq!(
        verify(&aligned, &misaligned),
        Err(PlanError::Misaligned {
            index: 1,
            offset: 100,
            align: 8
        })
    );

    let short = ArenaPlan {
        arena_bytes: good.arena_bytes - 1,
        ..good.clone()
    };
    assert!(matches!(verify(&bs, &short), Err(PlanError::OutOfArena { .. })));
    let missing = ArenaPlan {
        offsets: vec![0, 100],
        ..good.clone()
    };
    assert_eq!(
        verify(&bs, &missing),
        Err(PlanError::LengthMismatch { buffers: 3, offsets: 2 })
    );
    let bad_align = [Buffer { align: 3, ..bs[0] }, bs[1], bs[2]];
    assert!(matches!(
        verify(&bad_align, &good),
        Err(PlanError::BadAlignment { index: 0, .. })
    ));
    let bad_life = [bs[0], buf(60, 5, 3), bs[2]];
    assert!(matches!(
        verify(&bad_life, &good),
        Err(PlanError::BadLifetime { index: 1, .. })
    ));
}

// ---- property test --------------------------------------------------------------------------

/// SplitMix64: deterministic, no dependency.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    fn below(&mut self, n: usize) -> usize {
        (self.next() % n as u64) as usize
    }
}

fn random_buffers(rng: &mut Rng) -> Vec<Buffer> {
    let n = rng.below(40);
    let ops = 1 + rng.below(30);
    let max_size = [4, 64, 5000][rng.below(3)];
    (0..n)
        .map(|_| {
            let first = rng.below(ops);
            let last = first + rng.below(ops - first).min([0, 2, 30][rng.below(3)]);
            Buffer {
                // Some equal sizes (ties) and some empty buffers.
                size: if rng.below(10) == 0 { 0 } else { 1 + rng.below(max_size) },
                first,
                last,
                align: 1 << rng.below(6),
            }
        })
        .collect()
}

/// The greedy rule written naively: the lowest valid offset is 0 or the aligned end of a
/// conflicting buffer, so try those.
fn reference_offsets(bs: &[Buffer]) -> Vec<usize> {
    let mut order: Vec<usize> = (0..bs.len()).collect();
    order.sort_by_key(|&i| (std::cmp::Reverse(bs[i].size), bs[i].first, i));
    let mut offsets: Vec<Option<usize>> = vec![None; bs.len()];
    for &i in &order {
        let b = bs[i];
        if b.size == 0 {
            offsets[i] = Some(0);
            continue;
        }
        let conflicts: Vec<(usize, usize)> = (0..bs.len())
            .filter_map(|j| {
                let o = offsets[j]?;
                let p = bs[j];
                (p.size > 0 && p.first <= b.last && b.first <= p.last).then_some((o, o + p.size))
            })
            .collect();
        let candidates = std::iter::once(0).chain(conflicts.iter().map(|&(_, e)| e.div_ceil(b.align) * b.align));
        let best = candidates
            .filter(|&c| conflicts.iter().all(|&(s, e)| c + b.size <= s || c >= e))
            .min()
            .unwrap();
        offsets[i] = Some(best);
    }
    offsets.into_iter().map(Option::unwrap).collect()
}

fn reference_peak(bs: &[Buffer]) -> usize {
    let ops = bs.iter().map(|b| b.last + 1).max().unwrap_or(0);
    (0..ops)
        .map(|op| {
            bs.iter()
                .filter(|b| b.first <= op && op <= b.last)
                .map(|b| b.size)
                .sum()
        })
        .max()
        .unwrap_or(0)
}

#[test]
fn random_buffer_sets_give_valid_deterministic_plans() {
    let mut rng = Rng(0x00C7_ADE9_7A11);
    let (mut total_arena, mut total_peak) = (0usize, 0usize);
    for case in 0..5000 {
        let bs = random_buffers(&mut rng);
        let p = plan(&bs);
        verify(&bs, &p).unwrap_or_else(|e| panic!("case {case}: {e} for {bs:?} -> {p:?}"));
        assert!(p.arena_bytes >= p.peak_live_bytes, "case {case}");
        let max_align = bs.iter().map(|b| b.align).max().unwrap_or(1);
        assert_eq!(p.arena_bytes % max_align, 0, "case {case}");
        assert_eq!(p.peak_live_bytes, reference_peak(&bs), "case {case}");
        assert_eq!(live_peak(&bs), (p.peak_op, p.peak_live_bytes));
        assert_eq!(p.offsets, reference_offsets(&bs), "case {case}: {bs:?}");
        // Same input, same plan; and the plan does not depend on anything but the input.
        assert_eq!(plan(&bs), p, "case {case}");
        assert_eq!(plan(&bs.clone()), p, "case {case}");
        total_arena += p.arena_bytes;
        total_peak += p.peak_live_bytes;
    }
    eprintln!(
        "random sets: sum arena / sum peak = {:.4}",
        total_arena as f64 / total_peak as f64
    );
}

#[test]
fn large_random_graph_plans_fast() {
    // 5,000 network-like buffers (mostly short-lived, some long skips), 2.6 times the paper graph.
    let mut rng = Rng(7);
    let bs: Vec<Buffer> = (0..5_000)
        .map(|i| Buffer {
            size: 16 * (1 + rng.below(100_000)),
            first: i,
            last: i + [1, 2, 5, 300][rng.below(4)].min(rng.below(5_000)),
            align: 16,
        })
        .collect();
    let start = Instant::now();
    let p = plan(&bs);
    let planned = start.elapsed();
    verify(&bs, &p).unwrap();
    eprintln!(
        "5k buffers: plan {planned:?}, arena/peak {:.4}",
        p.arena_bytes as f64 / p.peak_live_bytes as f64
    );
    assert!(planned.as_secs_f64() < 1.0, "{planned:?}");
}

#[test]
fn verify_finds_random_corruptions() {
    // Move one buffer onto another one it is live with: verify must report an overlap or
    // (if the new offset is not aligned) a misalignment.
    let mut rng = Rng(42);
    let mut detected = 0;
    for _ in 0..2000 {
        let bs = random_buffers(&mut rng);
        let mut p = plan(&bs);
        let pairs: Vec<(usize, usize)> = (0..bs.len())
            .flat_map(|i| (0..bs.len()).map(move |j| (i, j)))
            .filter(|&(i, j)| i != j && bs[i].size > 0 && bs[j].size > 0 && bs[i].lifetime_intersects(&bs[j]))
            .collect();
        if pairs.is_empty() {
            continue;
        }
        let (i, j) = pairs[rng.below(pairs.len())];
        p.offsets[i] = p.offsets[j];
        p.arena_bytes = p.arena_bytes.max(p.offsets[i] + bs[i].size);
        match verify(&bs, &p) {
            Err(PlanError::Overlap { .. }) | Err(PlanError::Misaligned { .. }) => detected += 1,
            other => panic!("corruption not detected: {other:?}"),
        }
    }
    assert!(detected > 500, "{detected}");
}

// ---- graphs ----------------------------------------------------------------------------------

#[test]
fn graph_buffers_lifetimes() {
    let t = |name: &str, shape| TensorInfo {
        name: name.into(),
        shape,
    };
    let node = |op, inputs: &[usize], output| Node {
        op,
        inputs: inputs.iter().map(|&i| TensorId(i)).collect(),
        output: TensorId(output),
        module: "test",
    };
    let g = Graph {
        tensors: vec![
            t("x", [2, 3, 4]),
            t("k", [4, 1, 1]),
            t("y", [2, 3, 4]),
            t("dead", [2, 3, 4]),
            t("h", [2, 3, 4]),
            t("out", [2, 3, 4]),
            t("tail", [1, 1, 1]),
        ],
        nodes: vec![
            node(Op::Zeros, &[], 2),
            node(Op::Input, &[], 0),
            node(Op::Input, &[], 1),
            node(Op::Gelu, &[2], 3),
            node(Op::Activation(Act::Tanh), &[0], 4),
            node(Op::Add(Act::None), &[4, 2], 5),
            node(Op::Activation(Act::Relu), &[5], 6),
        ],
        inputs: vec![],
        outputs: vec![("h".into(), TensorId(4))],
        params: vec![],
    };
    let bs = graph_buffers(&g, |id| if id.0 == 4 { 2 } else { 1 }, 16);
    let life: Vec<(usize, usize, usize)> = bs.iter().map(|b| (b.size, b.first, b.last)).collect();
    assert_eq!(
        life,
        vec![
            (24, 0, 4), // input: from op 0 to its last read
            (4, 0, 2),  // input never read: until its own op
            (24, 0, 5), // zeros, read by gelu and add
            (24, 3, 3), // never read, not an output: during its op
            (48, 4, 6), // named output, read at 5: to the end; 2 bytes per element
            (24, 5, 6),
            (1, 6, 6),
        ]
    );
    assert!(bs.iter().all(|b| b.align == 16));
    let (ebs, p) = estimate_int8_arena(&g);
    assert_eq!(ebs, bs, "tanh output is int16, the rest int8");
    verify(&ebs, &p).unwrap();
}

fn check_graph(name: &str, cfg: &ModelConfig) -> (usize, usize) {
    let g = build(cfg);
    let start = Instant::now();
    let (bs, p) = estimate_int8_arena(&g);
    let planned = start.elapsed();
    let start = Instant::now();
    verify(&bs, &p).unwrap();
    let verified = start.elapsed();
    assert_eq!(bs.len(), g.tensors.len());
    let mib = |b: usize| b as f64 / (1u64 << 20) as f64;
    let peak_tensor = &g.tensors[g.nodes[p.peak_op].output.0].name;
    let attn: usize = g
        .nodes
        .iter()
        .filter(|n| matches!(n.op, Op::AttentionMatrix { .. }))
        .map(|n| bs[n.output.0].size)
        .sum();
    eprintln!(
        "{name}: {} ops, {} tensors; int8 arena {} B ({:.2} MiB, {:.2} MB), largest live set {} B ({:.2} MiB, {:.2} MB) at op {} {peak_tensor}; arena/peak {:.4}; attention matrices {:.2} MB; plan {planned:?}, verify {verified:?}",
        g.nodes.len(),
        g.tensors.len(),
        p.arena_bytes,
        mib(p.arena_bytes),
        p.arena_bytes as f64 / 1e6,
        p.peak_live_bytes,
        mib(p.peak_live_bytes),
        p.peak_live_bytes as f64 / 1e6,
        p.peak_op,
        p.arena_bytes as f64 / p.peak_live_bytes as f64,
        attn as f64 / 1e6,
    );
    let mut live: Vec<usize> = (0..bs.len())
        .filter(|&i| bs[i].first <= p.peak_op && p.peak_op <= bs[i].last)
        .collect();
    live.sort_by_key(|&i| std::cmp::Reverse(bs[i].size));
    for &i in live.iter().take(8) {
        let b = bs[i];
        eprintln!(
            "  live at peak: {:>10} B  [{:>4}, {:>4}]  {}",
            b.size, b.first, b.last, g.tensors[i].name
        );
    }
    // For the report: the same graph if the named (dump) outputs were freed after their last
    // read instead of pinned to the end, and with int8 attention matrices as well.
    let last_uses = g.last_uses();
    let mut unpinned = bs.clone();
    for (i, node) in g.nodes.iter().enumerate() {
        let b = &mut unpinned[node.output.0];
        b.last = last_uses[node.output.0].unwrap_or(i).max(b.first);
    }
    let q = plan(&unpinned);
    verify(&unpinned, &q).unwrap();
    for node in g.nodes.iter().filter(|n| matches!(n.op, Op::AttentionMatrix { .. })) {
        unpinned[node.output.0].size /= 2;
    }
    let q8 = plan(&unpinned);
    eprintln!(
        "  outputs freed after last read: arena {:.2} MB, peak {:.2} MB; and int8 attention: arena {:.2} MB, peak {:.2} MB",
        q.arena_bytes as f64 / 1e6,
        q.peak_live_bytes as f64 / 1e6,
        q8.arena_bytes as f64 / 1e6,
        q8.peak_live_bytes as f64 / 1e6
    );
    assert!(p.arena_bytes >= p.peak_live_bytes);
    assert_eq!(p.arena_bytes % 16, 0);
    assert!(
        (p.arena_bytes as f64) <= 1.15 * p.peak_live_bytes as f64,
        "greedy should be close to the lower bound"
    );
    assert!(planned.as_secs_f64() < 2.0, "planning took {planned:?}");
    (p.arena_bytes, p.peak_live_bytes)
}

#[test]
fn tiny_graph_arena() {
    check_graph("tiny", &ModelConfig::tiny());
}

#[test]
fn paper_graph_arena() {
    let (arena, peak) = check_graph("paper", &ModelConfig::paper());
    // The three CTA matrices (uint16, 4800² each) are live together: 138 MB is a floor.
    assert!(peak >= 3 * 4800 * 4800 * 2, "{peak}");
    assert!(arena < 400_000_000, "{arena}");
}
