//! The stream plan (`ctadepth_runtime::stream`): one quantization for every frame's encoder, the
//! op ranges of the per-frame and per-reference parts, and the cache ring in the arena.
//!
//! Every frame's MAE encoder has the same weights; for a stream to give the same bytes as a full
//! run, each frame's encoder must also be the same *integer* program. So the converter gives the
//! tensors of all frames' encoders one set of quantization parameters: tensor `frame<o>/X` of
//! every offset `o` gets the union of the calibrated ranges of `frame<o'>/X` over all offsets.
//! After lowering, [`plan`] checks that the encoders are op-for-op alike (same op kinds, outputs
//! of the same type, shape and quantization) before it emits the plan.

use super::context::{perr, Q};
use super::LowerError;
use crate::calibrate::QuantParams;
use crate::graph::{Graph, GraphInput};
use ctadepth_runtime::program::{DType, Op, StreamFrame, StreamPlan, MAX_CACHE_SLOTS};
use std::collections::BTreeMap;

/// The offset of a per-frame tensor name `frame<o>/...` and the rest of the name after the `/`.
pub(super) fn frame_of(name: &str) -> Option<(i32, &str)> {
    let rest = name.strip_prefix("frame")?;
    let (o, tail) = rest.split_once('/')?;
    Some((o.parse().ok()?, tail))
}

/// Groups of tensors that are one tensor of the encoder on different frames (by name).
fn frame_groups(names: &[String]) -> Vec<Vec<usize>> {
    let mut groups: BTreeMap<&str, Vec<usize>> = BTreeMap::new();
    for (t, n) in names.iter().enumerate() {
        if let Some((_, tail)) = frame_of(n) {
            groups.entry(tail).or_default().push(t);
        }
    }
    groups.into_values().filter(|g| g.len() > 1).collect()
}

fn union(params: impl Iterator<Item = QuantParams>) -> Option<QuantParams> {
    let (mut lo, mut hi, mut any) = (f32::INFINITY, f32::NEG_INFINITY, false);
    for p in params {
        lo = lo.min(p.scale * (p.qmin - p.zero_point) as f32);
        hi = hi.max(p.scale * (p.qmax - p.zero_point) as f32);
        any = true;
    }
    any.then(|| QuantParams::asymmetric_i8(lo, hi))
}

/// Gives every int8 tensor of the per-frame encoders the union range of its group (see the
/// module documentation). `q` is the program tensors' parameters, `names` their names.
pub(super) fn tie_frame_quantization(names: &[String], q: &mut [Q]) {
    for group in frame_groups(names) {
        if group.iter().any(|&t| q[t].dtype != DType::I8) {
            continue;
        }
        let params = group.iter().map(|&t| QuantParams {
            scale: q[t].scale,
            zero_point: q[t].zp,
            qmin: -128,
            qmax: 127,
        });
        if let Some(p) = union(params) {
            for &t in &group {
                q[t].scale = p.scale;
                q[t].zp = p.zero_point;
            }
        }
    }
}

/// As [`tie_frame_quantization`], for the int8 ranges of int16 tensors (their int8 temporaries).
pub(super) fn tie_frame_params(names: &[String], params: &mut [Option<QuantParams>]) {
    for group in frame_groups(names) {
        let Some(p) = union(group.iter().filter_map(|&t| params[t])) else {
            continue;
        };
        for &t in &group {
            params[t] = Some(p);
        }
    }
}

/// Op range `[first, end)` of each frame's encoder, from `(frame offset, op range)` per lowered
/// encoder node.
pub(super) fn encoder_ranges(nodes: &[(i32, u32, u32)]) -> BTreeMap<i32, (u32, u32)> {
    let mut ranges: BTreeMap<i32, (u32, u32)> = BTreeMap::new();
    for &(o, a, b) in nodes.iter().filter(|n| n.1 < n.2) {
        let r = ranges.entry(o).or_insert((a, b));
        r.0 = r.0.min(a);
        r.1 = r.1.max(b);
    }
    ranges
}

fn frame_offset(gi: &GraphInput) -> Option<i32> {
    match gi {
        GraphInput::Frame(o) => Some(*o),
        GraphInput::Intrinsics => None,
    }
}

/// What [`plan`] needs of the lowered program.
pub(super) struct Program<'p> {
    pub graph: &'p Graph,
    pub names: &'p [String],
    pub q: &'p [Q],
    pub ops: &'p [Op],
    /// Every frame's encoder op range.
    pub encoders: &'p BTreeMap<i32, (u32, u32)>,
    /// Bytes of every program tensor.
    pub bytes: &'p [usize],
}

/// The stream plan for the cache ring at `cache_offset` (its slot offsets are multiples of
/// `align`), or an error naming why the program cannot stream.
pub(super) fn plan(p: &Program<'_>, cache_offset: usize, align: usize) -> Result<StreamPlan, LowerError> {
    let err = |why: String| perr("stream plan", why);
    let offsets: Vec<i32> = p.graph.inputs.iter().filter_map(|(gi, _)| frame_offset(gi)).collect();
    let encoder_frame = 0;
    let &(e0, e1) = p
        .encoders
        .get(&encoder_frame)
        .ok_or_else(|| err("no encoder ops for the reference frame".into()))?;
    // The encoders come first, one after the other: the per-reference part starts after the last.
    let reference_first_op = p.encoders.values().map(|r| r.1).max().unwrap_or(0);
    let encoder_ops: u32 = p.encoders.values().map(|r| r.1 - r.0).sum();
    if encoder_ops != reference_first_op || p.encoders.len() != offsets.len() {
        return Err(err(
            "the encoders are not the program's first ops, one range per frame".into()
        ));
    }
    let mut frames = heapless::Vec::new();
    for &o in &offsets {
        let input = p
            .graph
            .inputs
            .iter()
            .find(|(gi, _)| frame_offset(gi) == Some(o))
            .map(|(_, t)| t.0 as u32)
            .ok_or_else(|| err(format!("no input for frame {o}")))?;
        let (a, b) = p.encoders[&o];
        let features = p.ops[b as usize - 1]
            .output()
            .ok_or_else(|| err(format!("the encoder of frame {o} does not end in a tensor")))?;
        // Op for op alike the reference frame's encoder.
        if b - a != e1 - e0 {
            return Err(err(format!(
                "the encoder of frame {o} has {} ops, frame 0's {}",
                b - a,
                e1 - e0
            )));
        }
        for (i, j) in (a..b).zip(e0..e1) {
            let (x, y) = (&p.ops[i as usize], &p.ops[j as usize]);
            let alike = x.kind() == y.kind()
                && match (x.output(), y.output()) {
                    (Some(s), Some(t)) => p.q[s as usize] == p.q[t as usize],
                    (None, None) => true,
                    _ => false,
                };
            if !alike {
                let name = x.output().map(|t| p.names[t as usize].as_str()).unwrap_or("?");
                return Err(err(format!(
                    "op {i} ({name}) of frame {o}'s encoder differs from frame 0's op {j} (quantization)"
                )));
            }
        }
        frames
            .push(StreamFrame {
                offset: o,
                input,
                features,
            })
            .map_err(|_| err("too many frames".into()))?;
    }
    let enc = frames
        .iter()
        .find(|f| f.offset == encoder_frame)
        .ok_or_else(|| err("no reference frame".into()))?;
    let up = |x: usize| x.div_ceil(align) * align;
    let features_at = up(p.bytes[enc.input as usize]);
    let slot_bytes = up(features_at + p.bytes[enc.features as usize]);
    let (min, max) = (
        offsets.iter().min().copied().unwrap_or(0),
        offsets.iter().max().copied().unwrap_or(0),
    );
    let slots = (max - min + 1) as usize;
    if slots > MAX_CACHE_SLOTS {
        return Err(err(format!(
            "the frame offsets span {slots} frames, more than the {MAX_CACHE_SLOTS} cache slots a stream has"
        )));
    }
    let u32_of = |x: usize| u32::try_from(x).map_err(|_| err("the cache ring is past 4 GiB".into()));
    Ok(StreamPlan {
        encoder_frame,
        encoder_ops: (e0, e1),
        reference_first_op,
        cache_offset: u32_of(cache_offset)?,
        slot_bytes: u32_of(slot_bytes)?,
        slots: slots as u32,
        features_at: u32_of(features_at)?,
        frames,
    })
}
