//! Static memory planner: every intermediate tensor gets a fixed offset in one caller-provided
//! arena, planned offline from its live interval.
//!
//! The placement is greedy by size over live intervals (as TensorFlow Lite Micro's
//! `GreedyMemoryPlanner`): buffers are taken largest first and each goes to the lowest aligned
//! offset that does not overlap any already-placed buffer whose lifetime intersects its own. The
//! already-placed buffers are kept sorted by offset, so finding that offset is one scan of the
//! gaps between the conflicting ones.
//!
//! Lifetimes are inclusive op-index intervals `[first, last]`: a buffer is written by op `first`
//! and read for the last time by op `last`, so two buffers conflict when the intervals share at
//! least one op (an op's inputs and its output are live together).
//!
//! The largest sum of live buffer sizes over the ops ([`ArenaPlan::peak_live_bytes`]) is a lower
//! bound of any arena: the buffers live at that op are pairwise in conflict, so disjoint.

use crate::graph::{Act, Graph, Op, TensorId};

/// One buffer to place: its size in bytes, the first op index that writes it and the last op
/// index that reads it (inclusive); alignment in bytes (power of two).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Buffer {
    /// Size in bytes (0 is allowed: the buffer occupies nothing and conflicts with nothing).
    pub size: usize,
    /// Index of the op that writes the buffer.
    pub first: usize,
    /// Index of the last op that reads the buffer (inclusive, `>= first`).
    pub last: usize,
    /// Required alignment of the offset in bytes, a power of two.
    pub align: usize,
}

impl Buffer {
    /// Whether the two live intervals share at least one op.
    pub fn lifetime_intersects(&self, other: &Buffer) -> bool {
        self.first <= other.last && other.first <= self.last
    }
}

/// The placement: offset per buffer (same order as the input), total arena bytes (a multiple of
/// the largest alignment), and the op index where the live set is largest, with its bytes.
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
pub struct ArenaPlan {
    /// Byte offset of each buffer in the arena, in the order of the input buffers.
    pub offsets: Vec<usize>,
    /// Arena size in bytes: the end of the highest buffer rounded up to the largest alignment.
    pub arena_bytes: usize,
    /// The first op index at which the sum of live buffer sizes is largest (0 when empty).
    pub peak_op: usize,
    /// That sum: a lower bound of `arena_bytes`.
    pub peak_live_bytes: usize,
}

/// A violation found by [`verify`] (or an invalid buffer).
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum PlanError {
    /// The plan does not have one offset per buffer.
    #[error("the plan has {offsets} offsets for {buffers} buffers")]
    LengthMismatch {
        /// Number of buffers.
        buffers: usize,
        /// Number of offsets in the plan.
        offsets: usize,
    },
    /// A buffer's alignment is not a power of two.
    #[error("buffer {index}: alignment {align} is not a power of two")]
    BadAlignment {
        /// Index of the buffer.
        index: usize,
        /// Its alignment.
        align: usize,
    },
    /// A buffer's lifetime ends before it starts.
    #[error("buffer {index}: lifetime [{first}, {last}] ends before it starts")]
    BadLifetime {
        /// Index of the buffer.
        index: usize,
        /// First op.
        first: usize,
        /// Last op.
        last: usize,
    },
    /// An offset is not a multiple of its buffer's alignment.
    #[error("buffer {index}: offset {offset} is not aligned to {align}")]
    Misaligned {
        /// Index of the buffer.
        index: usize,
        /// Its offset.
        offset: usize,
        /// Its alignment.
        align: usize,
    },
    /// A buffer ends past the arena.
    #[error("buffer {index}: ends at byte {end}, past the arena of {arena_bytes} bytes")]
    OutOfArena {
        /// Index of the buffer.
        index: usize,
        /// Offset plus size (saturating).
        end: usize,
        /// The plan's arena size.
        arena_bytes: usize,
    },
    /// Two buffers live at the same op share bytes.
    #[error("buffers {a} and {b} are live together and overlap in the arena")]
    Overlap {
        /// The lower buffer index.
        a: usize,
        /// The higher buffer index.
        b: usize,
    },
}

fn align_up(x: usize, align: usize) -> usize {
    x.div_ceil(align) * align
}

/// The first op index where the sum of live buffer sizes is largest, and that sum (`(0, 0)` for
/// no buffers). Buffers with `first > last` are ignored.
pub fn live_peak(buffers: &[Buffer]) -> (usize, usize) {
    let Some(ops) = buffers.iter().filter(|b| b.first <= b.last).map(|b| b.last + 1).max() else {
        return (0, 0);
    };
    let mut starts = vec![0usize; ops];
    let mut ends = vec![0usize; ops];
    for b in buffers.iter().filter(|b| b.first <= b.last) {
        starts[b.first] += b.size;
        ends[b.last] += b.size;
    }
    let (mut live, mut peak_op, mut peak) = (0usize, 0usize, 0usize);
    for op in 0..ops {
        live += starts[op];
        if live > peak {
            (peak_op, peak) = (op, live);
        }
        live -= ends[op];
    }
    (peak_op, peak)
}

/// Greedy by size (largest first, ties by first use then index, so the result is deterministic):
/// place each buffer at the lowest aligned offset that does not overlap any already-placed buffer
/// whose live interval intersects its own.
///
/// Runs in O(n²) time in the worst case (each buffer scans the placed ones once, in offset
/// order). Buffers of size 0 are put at offset 0.
///
/// # Panics
/// If a buffer's alignment is not a power of two or its lifetime ends before it starts
/// ([`verify`] reports these as errors instead).
pub fn plan(buffers: &[Buffer]) -> ArenaPlan {
    for (i, b) in buffers.iter().enumerate() {
        assert!(
            b.align.is_power_of_two(),
            "buffer {i}: alignment {} is not a power of two",
            b.align
        );
        assert!(
            b.first <= b.last,
            "buffer {i}: lifetime [{}, {}] is empty",
            b.first,
            b.last
        );
    }
    let mut order: Vec<usize> = (0..buffers.len()).collect();
    order.sort_by_key(|&i| (std::cmp::Reverse(buffers[i].size), buffers[i].first, i));

    let mut offsets = vec![0usize; buffers.len()];
    // Placed non-empty buffers as (offset, index), sorted.
    let mut placed: Vec<(usize, usize)> = Vec::with_capacity(buffers.len());
    for &i in &order {
        let b = &buffers[i];
        if b.size == 0 {
            continue;
        }
        let mut candidate = 0usize;
        for &(offset, j) in &placed {
            let p = &buffers[j];
            if !b.lifetime_intersects(p) {
                continue;
            }
            // `placed` is sorted by offset: every later conflict starts at or after this one.
            if candidate + b.size <= offset {
                break;
            }
            candidate = candidate.max(align_up(offset + p.size, b.align));
        }
        offsets[i] = candidate;
        let at = placed.partition_point(|&e| e < (candidate, i));
        placed.insert(at, (candidate, i));
    }

    let max_align = buffers.iter().map(|b| b.align).max().unwrap_or(1);
    let end = buffers
        .iter()
        .zip(&offsets)
        .map(|(b, &o)| o + b.size)
        .max()
        .unwrap_or(0);
    let (peak_op, peak_live_bytes) = live_peak(buffers);
    ArenaPlan {
        offsets,
        arena_bytes: align_up(end, max_align),
        peak_op,
        peak_live_bytes,
    }
}

/// Checks a plan: every pair of buffers with intersecting lifetimes occupies disjoint byte
/// ranges, every offset is aligned, every buffer fits inside `arena_bytes`. Returns the first
/// violation: per buffer in order (alignment and lifetime valid, offset aligned, inside the
/// arena), then the overlapping pair `(a, b)` with the smallest `a`, then the smallest `b`.
///
/// Empty buffers never overlap anything. The peak fields of the plan are not checked.
pub fn verify(buffers: &[Buffer], plan: &ArenaPlan) -> Result<(), PlanError> {
    if plan.offsets.len() != buffers.len() {
        return Err(PlanError::LengthMismatch {
            buffers: buffers.len(),
            offsets: plan.offsets.len(),
        });
    }
    for (index, (b, &offset)) in buffers.iter().zip(&plan.offsets).enumerate() {
        if !b.align.is_power_of_two() {
            return Err(PlanError::BadAlignment { index, align: b.align });
        }
        if b.first > b.last {
            return Err(PlanError::BadLifetime {
                index,
                first: b.first,
                last: b.last,
            });
        }
        if offset % b.align != 0 {
            return Err(PlanError::Misaligned {
                index,
                offset,
                align: b.align,
            });
        }
        let end = offset.saturating_add(b.size);
        if end > plan.arena_bytes {
            return Err(PlanError::OutOfArena {
                index,
                end,
                arena_bytes: plan.arena_bytes,
            });
        }
    }
    // Sweep over the buffers sorted by offset: a pair overlaps iff the later-starting one starts
    // before the earlier one ends. Collect every conflicting pair's minimum so the reported pair
    // does not depend on the sweep order.
    let mut by_offset: Vec<usize> = (0..buffers.len()).filter(|&i| buffers[i].size > 0).collect();
    by_offset.sort_by_key(|&i| (plan.offsets[i], i));
    let mut first: Option<(usize, usize)> = None;
    for (k, &i) in by_offset.iter().enumerate() {
        let end_i = plan.offsets[i] + buffers[i].size;
        for &j in &by_offset[k + 1..] {
            if plan.offsets[j] >= end_i {
                break;
            }
            if buffers[i].lifetime_intersects(&buffers[j]) {
                let pair = (i.min(j), i.max(j));
                if first.is_none_or(|f| pair < f) {
                    first = Some(pair);
                }
            }
        }
    }
    match first {
        Some((a, b)) => Err(PlanError::Overlap { a, b }),
        None => Ok(()),
    }
}

/// Buffers of the graph's tensors for a given element size per tensor (bytes per element; e.g. 1
/// for int8, 2 for int16/uint16), using [`Graph::last_uses`] (a tensor never read lives until the
/// end when it is a named output (`graph.outputs`), else only during its producing op). Graph
/// inputs ([`Op::Input`]) live from op 0. Named outputs live to the end.
///
/// Buffer `i` is tensor `TensorId(i)`; op indices are indices in [`Graph::nodes`].
pub fn graph_buffers(graph: &Graph, bytes_per_element: impl Fn(TensorId) -> usize, align: usize) -> Vec<Buffer> {
    let n = graph.tensors.len();
    // (index of the producing op, whether it is a graph input) per tensor.
    let mut producer: Vec<(usize, bool)> = vec![(0, true); n];
    for (i, node) in graph.nodes.iter().enumerate() {
        producer[node.output.0] = (i, matches!(node.op, Op::Input));
    }
    let mut is_output = vec![false; n];
    for (_, t) in &graph.outputs {
        is_output[t.0] = true;
    }
    let end = graph.nodes.len().saturating_sub(1);
    let last_uses = graph.last_uses();
    graph
        .tensors
        .iter()
        .enumerate()
        .map(|(t, info)| {
            // Graph inputs (and tensors without a producer, if any) are there from the start.
            let (op, input) = producer[t];
            let first = if input { 0 } else { op };
            let last = if is_output[t] { end } else { last_uses[t].unwrap_or(op) };
            let elements: usize = info.shape.iter().product();
            Buffer {
                size: elements * bytes_per_element(TensorId(t)),
                first,
                last: last.max(first),
                align,
            }
        })
        .collect()
}

/// The plan the int8 lowering is expected to make, as an estimate for `ctadepth inspect` until
/// the lowering exists: 1 byte per element, except the CTA attention matrices (outputs of
/// [`Op::AttentionMatrix`], 2 bytes: uint16 probabilities) and GRU hidden states (outputs of
/// [`Op::GruUpdate`] and of the context nets' tanh ([`Op::Activation`]`(`[`Act::Tanh`]`)` nodes),
/// 2 bytes: int16); alignment 16.
///
/// The buffers are those of [`graph_buffers`] (buffer `i` is tensor `TensorId(i)`).
pub fn estimate_int8_arena(graph: &Graph) -> (Vec<Buffer>, ArenaPlan) {
    let mut bytes = vec![1usize; graph.tensors.len()];
    for node in &graph.nodes {
        if matches!(
            node.op,
            Op::AttentionMatrix { .. } | Op::GruUpdate | Op::Activation(Act::Tanh)
        ) {
            bytes[node.output.0] = 2;
        }
    }
    let buffers = graph_buffers(graph, |t| bytes[t.0], 16);
    let plan = plan(&buffers);
    (buffers, plan)
}
