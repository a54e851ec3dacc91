//! The state shared by the op families' lowering: the program under construction ([`L`]), the
//! tensor parameters ([`Q`]) and the helpers that add data items and int8 views.

use super::{LowerError, LowerOptions};
use crate::blob::BlobWriter;
use crate::calibrate::QuantParams;
use crate::checkpoint::Checkpoint;
use crate::graph::{Graph, Node};
use ctadepth_runtime::format::ItemRef;
use ctadepth_runtime::program::{DType, Op};
use ctadepth_runtime::quant::Multiplier;
use std::collections::HashMap;

/// Storage format and quantization parameters of one program tensor.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) struct Q {
    /// Element type.
    pub(super) dtype: DType,
    /// Real step of one code.
    pub(super) scale: f32,
    /// Zero point (0 for every type but I8).
    pub(super) zp: i32,
    /// `[C, H, W]`.
    pub(super) shape: [usize; 3],
}

/// `q`, or a small default int8 range where the calibrated scale is degenerate.
pub(super) fn sanitize(q: QuantParams) -> QuantParams {
    if q.scale < 1e-8 {
        QuantParams::asymmetric_i8(-1e-2, 1e-2)
    } else {
        q
    }
}

/// The real values of the lowest and highest int8 code under `q`.
pub(super) fn real_range(q: &Q) -> (f32, f32) {
    (q.scale * (-128 - q.zp) as f32, q.scale * (127 - q.zp) as f32)
}

/// The lowering in progress: the program's tensors, ops and data items so far.
pub(super) struct L<'g> {
    /// The graph being lowered.
    pub(super) g: &'g Graph,
    /// Its weights.
    pub(super) ckpt: &'g Checkpoint,
    /// Parameters of every program tensor (graph tensors, then temporaries).
    pub(super) q: Vec<Q>,
    /// Name of every program tensor.
    pub(super) names: Vec<String>,
    /// The program's ops, in order.
    pub(super) ops: Vec<Op>,
    /// Data items of the blob (bytes, alignment), in the order they are added.
    pub(super) items: Vec<(Vec<u8>, u32)>,
    /// A writer that only hands out the item references the final blob will have.
    pub(super) probe: BlobWriter,
    /// The int8 temporary of an int16 tensor, once made ([`L::src8`]).
    pub(super) i8_of: HashMap<usize, u32>,
    /// Items already stored, by their bytes.
    pub(super) dedup: HashMap<Vec<u8>, ItemRef>,
    /// Every graph tensor's calibrated int8 parameters.
    pub(super) i8_params: Vec<Option<QuantParams>>,
    /// Largest kernel scratch need of any op so far (one worker's slot).
    pub(super) scratch: usize,
    /// Most per-channel constants any op stages.
    pub(super) staging_channels: usize,
    /// The lowering's choices.
    pub(super) options: LowerOptions,
}

/// A [`LowerError::Param`] of `node`.
pub(super) fn perr(node: &str, why: impl std::fmt::Display) -> LowerError {
    LowerError::Param {
        node: node.to_string(),
        why: why.to_string(),
    }
}

impl L<'_> {
    /// Stores `bytes` as a data item (once per distinct content) and returns its reference.
    pub(super) fn item(&mut self, bytes: Vec<u8>) -> Result<ItemRef, LowerError> {
        // Identical arrays (the refiner reuses its weights every iteration) are stored once.
        if let Some(r) = self.dedup.get(&bytes) {
            return Ok(*r);
        }
        let r = self.probe.add_item(&bytes, 16)?;
        self.dedup.insert(bytes.clone(), r);
        self.items.push((bytes, 16));
        Ok(r)
    }

    /// Stores `v` as a little-endian i32 data item.
    pub(super) fn item_i32(&mut self, v: &[i32]) -> Result<ItemRef, LowerError> {
        self.item(v.iter().flat_map(|x| x.to_le_bytes()).collect())
    }

    /// Adds a temporary tensor `name` with parameters `q`.
    pub(super) fn temp(&mut self, name: String, q: Q) -> u32 {
        self.q.push(q);
        self.names.push(name);
        (self.q.len() - 1) as u32
    }

    /// The fixed-point multiplier of `m` (an error names tensor `t`).
    pub(super) fn mult(&self, t: usize, m: f64) -> Result<Multiplier, LowerError> {
        Multiplier::from_real(m).map_err(|e| perr(&self.names[t], e))
    }

    /// An int8 view of tensor `t`: itself, or an int8 temporary (`target` params, else its own
    /// calibrated int8 range).
    pub(super) fn src8(&mut self, t: usize, target: Option<QuantParams>) -> Result<u32, LowerError> {
        let q = self.q[t];
        if q.dtype == DType::I8 {
            return Ok(t as u32);
        }
        if target.is_none() {
            if let Some(&c) = self.i8_of.get(&t) {
                return Ok(c);
            }
        }
        let p = match target {
            Some(p) => p,
            None => sanitize(self.i8_params[t].ok_or_else(|| LowerError::Uncalibrated(self.names[t].clone()))?),
        };
        let tq = Q {
            dtype: DType::I8,
            scale: p.scale,
            zp: p.zero_point,
            shape: q.shape,
        };
        let name = format!("{}.i8", self.names[t]);
        let out = self.temp(name, tq);
        let multiplier = self.mult(t, q.scale as f64 / p.scale as f64)?;
        self.ops.push(Op::RequantS16S8 {
            input: t as u32,
            output: out,
            multiplier,
        });
        if target.is_none() {
            self.i8_of.insert(t, out);
        }
        Ok(out)
    }

    /// The multiplier from `from`'s parameters to `to`'s, `None` where they are equal.
    pub(super) fn requant(&self, from: usize, to: usize) -> Result<Option<Multiplier>, LowerError> {
        let (a, b) = (self.q[from], self.q[to]);
        if a.scale == b.scale && a.zp == b.zp {
            Ok(None)
        } else {
            Ok(Some(self.mult(to, a.scale as f64 / b.scale as f64)?))
        }
    }
}

/// The tensors of the graph node being lowered.
pub(super) struct Io {
    /// The output tensor.
    pub(super) out: usize,
    /// Its name (for errors and the names of temporaries).
    pub(super) name: String,
    /// The input tensors, in the order the graph op defines.
    pub(super) ins: Vec<usize>,
}

impl Io {
    /// The tensors of `node`.
    pub(super) fn of(l: &L<'_>, node: &Node) -> Self {
        let out = node.output.0;
        Io {
            out,
            name: l.names[out].clone(),
            ins: node.inputs.iter().map(|t| t.0).collect(),
        }
    }

    /// The output as a program tensor index.
    pub(super) fn o32(&self) -> u32 {
        self.out as u32
    }
}
