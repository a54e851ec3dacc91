//! Hand-made corruptions of the `tiny` blob, each with a valid CRC, that `Model::parse` must
//! refuse with one specific [`Error`] variant: the program is decoded (header, tensor table,
//! ops), one field is changed, and the blob is rebuilt around the re-encoded program.

use crate::common;

use ctadepth_converter::blob::{AlignedBytes, BlobWriter};
use ctadepth_runtime::format::{BlobView, ItemRef};
use ctadepth_runtime::kernels::{Buffer, KernelError};
use ctadepth_runtime::model::{Error, Model};
use ctadepth_runtime::program::{Op, ProgramHeader, StreamPlan, TensorDesc, TENSOR_RECORD_LEN};
use std::sync::OnceLock;

/// A decoded blob: program header, tensors and ops, plus what is needed to rebuild the blob.
#[derive(Clone)]
struct Program {
    header: ProgramHeader,
    /// The stream plan (format 3), re-encoded after the header.
    stream: Option<StreamPlan>,
    tensors: Vec<TensorDesc>,
    ops: Vec<Op>,
    data: Vec<u8>,
    config: ctadepth_runtime::ModelConfig,
    arena_bytes: u64,
    arena_align: u32,
    /// Written instead of the number of ops when set.
    op_count: Option<u32>,
}

impl Program {
    fn decode(blob: &[u8]) -> Self {
        let aligned = AlignedBytes::copy_from(blob);
        let view = BlobView::parse(aligned.as_slice()).unwrap();
        let (header, rest) = postcard::take_from_bytes::<ProgramHeader>(view.program()).unwrap();
        let (stream, rest) = postcard::take_from_bytes::<Option<StreamPlan>>(rest).unwrap();
        let (table, mut rest) = rest.split_at(header.tensor_count as usize * TENSOR_RECORD_LEN);
        let tensors = table
            .chunks_exact(TENSOR_RECORD_LEN)
            .map(|r| TensorDesc::decode(r.try_into().unwrap()).unwrap())
            .collect();
        let mut ops = Vec::new();
        for _ in 0..header.op_count {
            let (op, r) = postcard::take_from_bytes::<Op>(rest).unwrap();
            ops.push(op);
            rest = r;
        }
        assert!(rest.is_empty());
        Program {
            header,
            stream,
            tensors,
            ops,
            data: view.data().to_vec(),
            config: view.config().clone(),
            arena_bytes: view.meta().arena_bytes,
            arena_align: view.meta().arena_align,
            op_count: None,
        }
    }

    /// The blob again, with a valid CRC (the data section keeps its item offsets).
    fn encode(&self) -> Vec<u8> {
        let mut header = self.header.clone();
        header.tensor_count = self.tensors.len() as u32;
        header.op_count = self.op_count.unwrap_or(self.ops.len() as u32);
        let mut program = postcard::to_allocvec(&header).unwrap();
        program.extend_from_slice(&postcard::to_allocvec(&self.stream).unwrap());
        for t in &self.tensors {
            program.extend_from_slice(&t.encode());
        }
        for op in &self.ops {
            program.extend_from_slice(&postcard::to_allocvec(op).unwrap());
        }
        let mut w = BlobWriter::new(self.config.clone(), self.arena_bytes, self.arena_align);
        if !self.data.is_empty() {
            let r = w.add_item(&self.data, 64).unwrap();
            assert_eq!(r.offset, 0);
        }
        w.finish(&program).unwrap()
    }

    fn parse(&self) -> Result<(), Error> {
        let blob = AlignedBytes::copy_from(&self.encode());
        Model::parse(blob.as_slice()).map(|_| ())
    }

    /// Index of the first op matching `f`.
    fn find(&self, f: impl Fn(&Op) -> bool) -> usize {
        self.ops.iter().position(f).expect("no such op in the tiny program")
    }
}

/// The tiny program, converted once for all the tests.
fn tiny() -> Program {
    static TINY: OnceLock<Program> = OnceLock::new();
    TINY.get_or_init(|| Program::decode(&common::convert().lowered.blob))
        .clone()
}

#[test]
fn the_unchanged_program_round_trips() {
    let p = tiny();
    assert_eq!(p.parse(), Ok(()));
}

#[test]
fn tensor_outside_the_arena() {
    let mut p = tiny();
    let i = p.tensors.iter().position(|t| t.bytes > 0).unwrap();
    p.tensors[i].offset = p.arena_bytes as u32;
    assert_eq!(p.parse(), Err(Error::TensorOutOfArena(i as u32)));
}

#[test]
fn tensor_with_a_wrong_size() {
    let mut p = tiny();
    let i = p.tensors.iter().position(|t| t.bytes > 16).unwrap();
    p.tensors[i].bytes -= 16;
    assert_eq!(p.parse(), Err(Error::TensorSize(i as u32)));
}

#[test]
fn op_reading_a_tensor_before_it_is_written() {
    let mut p = tiny();
    let frames: Vec<u32> = p.header.frames.iter().map(|f| f.1).collect();
    // A conv whose input is written by an earlier op, moved to the front.
    let k = p.find(|o| matches!(o, Op::Conv { input, .. } if !frames.contains(input)));
    let Op::Conv { input, .. } = p.ops[k] else {
        unreachable!()
    };
    let op = p.ops.remove(k);
    p.ops.insert(0, op);
    assert_eq!(p.parse(), Err(Error::ReadBeforeWrite { op: 0, tensor: input }));
}

#[test]
fn output_overlapping_an_input() {
    let mut p = tiny();
    let k = p.find(|o| matches!(o, Op::Conv { .. }));
    let Op::Conv { input, .. } = p.ops[k] else {
        unreachable!()
    };
    if let Op::Conv { output, .. } = &mut p.ops[k] {
        *output = input;
    }
    assert_eq!(
        p.parse(),
        Err(Error::OutputOverlapsInput {
            op: k as u32,
            tensor: input
        })
    );
}

#[test]
fn tensor_index_past_the_table() {
    let mut p = tiny();
    let k = p.find(|o| matches!(o, Op::Conv { .. }));
    let past = p.tensors.len() as u32;
    if let Op::Conv { input, .. } = &mut p.ops[k] {
        *input = past;
    }
    assert_eq!(
        p.parse(),
        Err(Error::TensorIndex {
            op: k as u32,
            tensor: past
        })
    );
}

#[test]
fn invalid_multiplier() {
    let mut p = tiny();
    let k = p.find(|o| matches!(o, Op::RequantS8 { .. } | Op::RequantS16S8 { .. }));
    match &mut p.ops[k] {
        Op::RequantS8 { multiplier, .. } | Op::RequantS16S8 { multiplier, .. } => {
            // Below 2^30 and not zero: not a normalised Q31 mantissa.
            multiplier.mantissa = 12345;
        }
        _ => unreachable!(),
    }
    assert_eq!(p.parse(), Err(Error::Multiplier(k as u32)));
}

#[test]
fn invalid_multiplier_in_a_conv_item() {
    let mut p = tiny();
    let k = p.find(|o| matches!(o, Op::Conv { .. }));
    let Op::Conv { multipliers, .. } = p.ops[k] else {
        unreachable!()
    };
    let at = multipliers.offset as usize;
    p.data[at..at + 4].copy_from_slice(&7i32.to_le_bytes());
    assert_eq!(p.parse(), Err(Error::Multiplier(k as u32)));
}

#[test]
fn item_with_a_wrong_length() {
    let mut p = tiny();
    let k = p.find(|o| matches!(o, Op::Conv { .. }));
    let Op::Conv { bias, .. } = p.ops[k] else {
        unreachable!()
    };
    if let Op::Conv { bias, .. } = &mut p.ops[k] {
        bias.len -= 4;
    }
    assert_eq!(
        p.parse(),
        Err(Error::ItemLength {
            op: k as u32,
            expected: bias.len as usize,
            found: bias.len as usize - 4
        })
    );
}

#[test]
fn trailing_program_bytes() {
    // An op count one short leaves the last op's bytes behind.
    let mut p = tiny();
    p.op_count = Some(p.ops.len() as u32 - 1);
    assert_eq!(p.parse(), Err(Error::TrailingProgramBytes));
}

#[test]
fn header_inputs_inconsistent() {
    // One frame input fewer than the configuration's offsets.
    let mut p = tiny();
    p.header.frames.pop();
    assert_eq!(p.parse(), Err(Error::Inputs));
}

#[test]
fn stream_plan_with_too_few_slots() {
    let mut p = tiny();
    p.stream.as_mut().expect("convert writes a stream plan").slots = 2;
    assert_eq!(
        p.parse(),
        Err(Error::StreamPlan(ctadepth_runtime::stream::StreamPlanError::Slots {
            slots: 2,
            span: 4
        }))
    );
}

#[test]
fn stream_plan_ring_over_the_tensors() {
    let mut p = tiny();
    p.stream.as_mut().unwrap().cache_offset = 0;
    assert_eq!(
        p.parse(),
        Err(Error::StreamPlan(ctadepth_runtime::stream::StreamPlanError::Region))
    );
}

#[test]
fn a_program_without_a_stream_plan_still_runs_in_full() {
    let mut p = tiny();
    p.stream = None;
    let blob = AlignedBytes::copy_from(&p.encode());
    let model = Model::parse(blob.as_slice()).unwrap();
    assert!(model.stream_plan().is_none());
}

/// The first Winograd conv of the tiny program of the 2-D (`ConvWinograd`: every 3x3 stride-1
/// conv, `--conv auto`) or the 1-D kind (`ConvWinograd1d`: the GRU's 1x5 and 5x1 convs): its
/// index, direct weights, transformed weights and transformed bias.
fn winograd_op(p: &Program, one_d: bool) -> (usize, ItemRef, ItemRef, ItemRef) {
    let k = p.find(|o| match o {
        Op::ConvWinograd { .. } => !one_d,
        Op::ConvWinograd1d { .. } => one_d,
        _ => false,
    });
    match p.ops[k] {
        Op::ConvWinograd {
            weights,
            transformed_weights,
            transformed_bias,
            ..
        }
        | Op::ConvWinograd1d {
            weights,
            transformed_weights,
            transformed_bias,
            ..
        } => (k, weights, transformed_weights, transformed_bias),
        _ => unreachable!(),
    }
}

/// A transformed weight that is not the transform of the direct weights, or a direct weight
/// changed under its transform, is refused: the Winograd and direct paths could disagree.
#[test]
fn winograd_weights_that_are_not_the_transform() {
    for (one_d, direct) in [(false, false), (false, true), (true, false), (true, true)] {
        let mut p = tiny();
        let (k, weights, transformed, _) = winograd_op(&p, one_d);
        // The second transformed entry (position 0 of output channel 0, input channel 1), or
        // the first direct weight.
        let at = if direct {
            weights.offset as usize
        } else {
            transformed.offset as usize + 2
        };
        p.data[at] = p.data[at].wrapping_add(1);
        match p.parse() {
            Err(Error::Kernel {
                op,
                error: KernelError::WinogradMismatch { .. },
            }) => assert_eq!(op, k as u32),
            other => panic!("1-D {one_d}, direct {direct}: {other:?}"),
        }
    }
}

/// A Winograd bias that is not `bias − z_in · Σ w` is refused.
#[test]
fn winograd_bias_that_is_not_the_transform() {
    for one_d in [false, true] {
        let mut p = tiny();
        let (k, _, _, transformed_bias) = winograd_op(&p, one_d);
        let at = transformed_bias.offset as usize + 4;
        p.data[at] ^= 1;
        assert_eq!(
            p.parse(),
            Err(Error::Kernel {
                op: k as u32,
                error: KernelError::WinogradMismatch {
                    buffer: Buffer::TransformedBias,
                    index: 1
                }
            })
        );
    }
}

/// `ConvWinograd` exists from format version 4 on, `ConvWinograd1d` from 5 on: a blob of the
/// version before (CRC resealed) with one is refused at the first such op.
#[test]
fn winograd_op_in_an_older_blob() {
    use ctadepth_runtime::format::{body_checksum, Header, HEADER_LEN};
    for (one_d, version) in [(false, 3), (true, 4)] {
        let p = tiny();
        let (k, _, _, _) = winograd_op(&p, one_d);
        let mut bytes = p.encode();
        let mut h = Header::decode(bytes[..HEADER_LEN].try_into().unwrap());
        h.version = version;
        h.crc32 = body_checksum(version, &bytes[HEADER_LEN..]);
        bytes[..HEADER_LEN].copy_from_slice(&h.encode());
        let blob = AlignedBytes::copy_from(&bytes);
        assert_eq!(Model::parse(blob.as_slice()).map(|_| ()), Err(Error::Param(k as u32)));
    }
}

/// A `ConvWinograd1d` whose kernel is not 1x5 or 5x1 (1x1, 3x3, 1x3) is refused.
#[test]
fn winograd_1d_op_with_another_kernel() {
    let p = tiny();
    let (k, _, _, _) = winograd_op(&p, true);
    let Op::ConvWinograd1d { kernel, .. } = p.ops[k] else {
        unreachable!()
    };
    assert!(kernel == (1, 5) || kernel == (5, 1), "{kernel:?}");
    for bad in [(1, 1), (3, 3), (1, 3)] {
        let mut p = p.clone();
        if let Op::ConvWinograd1d { kernel, .. } = &mut p.ops[k] {
            *kernel = bad;
        }
        assert_eq!(p.parse(), Err(Error::Param(k as u32)), "{bad:?}");
    }
}
