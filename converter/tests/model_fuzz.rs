//! Corrupted blobs: truncated, bit-flipped programs (CRC recomputed so the program decoder and
//! the validation see the garbage) and random programs never make `Model::parse` or
//! `Engine::run` panic.

mod common;

use ctadepth_converter::blob::{AlignedBytes, BlobWriter};
use ctadepth_converter::host::HostArena;
use ctadepth_runtime::engine::{Engine, Output};
use ctadepth_runtime::format::{body_checksum, Header, HEADER_LEN};
use ctadepth_runtime::model::{Error, Model};

fn recrc(bytes: &mut [u8]) {
    let mut h = Header::decode(bytes[..HEADER_LEN].try_into().unwrap());
    h.crc32 = body_checksum(h.version, &bytes[HEADER_LEN..]);
    bytes[..HEADER_LEN].copy_from_slice(&h.encode());
}

struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }
}

#[test]
fn corrupted_models_never_panic() {
    let fx = common::convert();
    let good = fx.lowered.blob.clone();
    let (_, u8_frames) = common::camera_frames();
    let frames: Vec<(i32, &[u8])> = u8_frames.iter().map(|(o, v)| (*o, v.as_slice())).collect();
    let k = common::intrinsics();
    let mut storage = HostArena::new(fx.lowered.report.arena_bytes * 2);
    let arena = storage.bytes_mut();
    let (h, w) = (
        fx.model.graph().tensors[0].shape[1],
        fx.model.graph().tensors[0].shape[2],
    );
    let (mut inv, mut depth) = (vec![0f32; h * w], vec![0f32; h * w]);
    let view = ctadepth_runtime::format::BlobView::parse(AlignedBytes::copy_from(&good).as_slice())
        .map(|v| {
            (
                v.program().as_ptr() as usize,
                v.program().len(),
                v.bytes().as_ptr() as usize,
            )
        })
        .unwrap();
    let prog_start = view.0 - view.2;
    let prog_len = view.1;
    let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
    let mut parsed = 0;
    // Every corrupted program that still validates is also run (a whole inference each), up to
    // MAX_RUNS of them, to bound the test's time.
    const MAX_RUNS: usize = 10;
    let mut try_run = |bytes: &[u8], parsed: &mut usize| {
        let b = AlignedBytes::copy_from(bytes);
        if let Ok(model) = Model::parse(b.as_slice()) {
            *parsed += 1;
            if *parsed <= MAX_RUNS {
                let mut out = Output::new(&mut inv, &mut depth);
                let _ = Engine::run(&model, arena, &frames, k, &mut out);
            }
        }
    };
    // Truncations: 500 cut points spread over the blob, plus the edges.
    let cuts = (0..1000)
        .map(|i| i * good.len() / 1000)
        .chain([1, 63, 64, 65, good.len() - 1]);
    for cut in cuts {
        assert!(Model::parse(AlignedBytes::copy_from(&good[..cut]).as_slice()).is_err());
    }
    // Bit flips in the program, CRC recomputed: 1000 corrupted programs.
    for _ in 0..1000 {
        let mut bytes = good.clone();
        for _ in 0..1 + rng.next() % 3 {
            let at = prog_start + (rng.next() as usize) % prog_len;
            bytes[at] ^= 1 << (rng.next() % 8);
        }
        recrc(&mut bytes);
        try_run(&bytes, &mut parsed);
    }
    eprintln!("{parsed} of 1000 bit-flipped programs still validated (the first {MAX_RUNS} ran without panicking)");
    // Random programs.
    let config = ctadepth_converter::Checkpoint::from_path(&common::dir().join("weights.safetensors"))
        .unwrap()
        .config;
    let lens = [0usize, 1, 7, 64, 500, 4096]
        .into_iter()
        .chain((0..500).map(|i| 1 + (i * 37) % 5000));
    for len in lens {
        let program: Vec<u8> = (0..len).map(|_| rng.next() as u8).collect();
        let blob = BlobWriter::new(config.clone(), 1024, 16).finish(&program).unwrap();
        let aligned = AlignedBytes::copy_from(&blob);
        assert!(
            Model::parse(aligned.as_slice()).is_err(),
            "random program of {len} bytes accepted"
        );
    }
    // Run-time errors.
    let b = AlignedBytes::copy_from(&good);
    let model = Model::parse(b.as_slice()).unwrap();
    let mut out = Output::new(&mut inv, &mut depth);
    let small = &mut arena[..10];
    assert!(matches!(
        Engine::run(&model, small, &frames, k, &mut out),
        Err(Error::ArenaTooSmall { .. })
    ));
    assert!(matches!(
        Engine::run(&model, &mut arena[..], &frames[1..], k, &mut out),
        Err(Error::Frames)
    ));
    assert!(matches!(
        Engine::run(&model, arena, &frames, [f32::NAN, 1.0, 1.0, 1.0], &mut out),
        Err(Error::BadIntrinsics)
    ));
    assert!(matches!(
        Engine::run(&model, &mut arena[1..], &frames, k, &mut out),
        Err(Error::ArenaMisaligned) | Err(Error::ArenaTooSmall { .. })
    ));
}
