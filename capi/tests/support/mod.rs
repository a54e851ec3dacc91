//! The tiny exactness fixture (`tests/fixtures/exact/tiny.ctd` with the `tiny` frames and
//! intrinsics), loaded as `runtime/tests/support/fixture.rs` does, and the Rust API's run of it:
//! the reference every C-API run is compared with.
#![allow(dead_code)]

use std::path::PathBuf;

use ctadepth_runtime::engine::{Engine, Output, RunOptions};
use ctadepth_runtime::kernels::path::{KernelChoice, Kernels};
use ctadepth_runtime::model::Model;
use ctadepth_runtime::workers::Workers;

/// The repository's `tests/fixtures/`.
pub fn fixtures() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../tests/fixtures")
}

/// The blob at a 64-aligned address, the u8 HWC frames by offset and the intrinsics.
pub struct Fixture {
    storage: Vec<u128>,
    start: usize,
    len: usize,
    /// u8 HWC frames by offset (-2, -1, 0, 1).
    pub frames: Vec<(i32, Vec<u8>)>,
    /// `intrinsics.txt` as written (`fx,fy,cx,cy`).
    pub intrinsics_text: String,
    /// Its values, parsed with `f32::from_str`.
    pub intrinsics: [f32; 4],
    /// Network input height and width.
    pub size: (usize, usize),
}

impl Fixture {
    /// Reads the fixture.
    pub fn load() -> Self {
        let blob = std::fs::read(fixtures().join("exact/tiny.ctd")).unwrap();
        let mut storage = vec![0u128; blob.len().div_ceil(16) + 4];
        let start = (64 - (storage.as_ptr() as usize % 64)) % 64;
        // SAFETY: u128 storage viewed as bytes: initialised, exclusively borrowed, same length.
        let bytes = unsafe { std::slice::from_raw_parts_mut(storage.as_mut_ptr().cast::<u8>(), storage.len() * 16) };
        bytes[start..start + blob.len()].copy_from_slice(&blob);
        let intrinsics_text = std::fs::read_to_string(fixtures().join("tiny/intrinsics.txt"))
            .unwrap()
            .trim()
            .to_string();
        let k: Vec<f32> = intrinsics_text.split(',').map(|v| v.parse().unwrap()).collect();
        let mut f = Self {
            storage,
            start,
            len: blob.len(),
            frames: Vec::new(),
            intrinsics_text,
            intrinsics: [k[0], k[1], k[2], k[3]],
            size: (0, 0),
        };
        let (h, w) = Model::parse(f.blob()).unwrap().input_size();
        f.size = (h, w);
        f.frames = [-2, -1, 0, 1].into_iter().map(|o| (o, frame_u8(o, h, w))).collect();
        f
    }

    /// The blob bytes (64-aligned).
    pub fn blob(&self) -> &[u8] {
        // SAFETY: the storage holds `len` initialised bytes from byte `start` on.
        unsafe { std::slice::from_raw_parts(self.storage.as_ptr().cast::<u8>().add(self.start), self.len) }
    }

    /// The frames as the engine takes them.
    pub fn frame_refs(&self) -> Vec<(i32, &[u8])> {
        self.frames.iter().map(|(o, f)| (*o, f.as_slice())).collect()
    }
}

/// Fixture frame `offset` (float32 `(3, H, W)` .npy in [0, 1]) as u8 HWC, `round(255 · v)` clamped.
fn frame_u8(offset: i32, h: usize, w: usize) -> Vec<u8> {
    let name = format!("frame{offset}.npy");
    let raw = std::fs::read(fixtures().join("tiny").join(&name)).unwrap();
    assert_eq!(&raw[..6], b"\x93NUMPY", "{name} is not a .npy file");
    let header_len = u16::from_le_bytes([raw[8], raw[9]]) as usize;
    let header = std::str::from_utf8(&raw[10..10 + header_len]).unwrap();
    assert!(
        header.contains("'<f4'") && header.contains(&format!("(3, {h}, {w})")),
        "{name}: {header}"
    );
    let data: Vec<f32> = raw[10 + header_len..]
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect();
    assert_eq!(data.len(), 3 * h * w, "{name}: wrong element count");
    let mut out = Vec::with_capacity(3 * h * w);
    for p in 0..h * w {
        for c in 0..3 {
            out.push((255.0 * data[c * h * w + p]).round().clamp(0.0, 255.0) as u8);
        }
    }
    out
}

/// What a run writes, as the little-endian bytes the C program writes.
#[derive(Debug, PartialEq, Eq)]
pub struct Result {
    pub inverse_depth: Vec<u8>,
    pub depth: Vec<u8>,
    pub poses: Vec<u8>,
    pub pose_offsets: Vec<u8>,
}

/// Little-endian bytes of 32-bit values.
pub fn le_f32(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

/// Runs the fixture through the Rust API (`Engine::run_with`) on the auto kernel path.
pub fn rust_run(f: &Fixture, workers: &dyn Workers) -> Result {
    let model = Model::parse(f.blob()).unwrap();
    let mut arena = vec![0u128; model.arena_bytes().div_ceil(16)];
    assert!(
        model.arena_align() <= 16,
        "the blob wants a {}-aligned arena",
        model.arena_align()
    );
    // SAFETY: u128 storage viewed as bytes.
    let arena = unsafe { std::slice::from_raw_parts_mut(arena.as_mut_ptr().cast::<u8>(), arena.len() * 16) };
    let (h, w) = f.size;
    let (mut inv, mut depth) = (vec![0f32; h * w], vec![0f32; h * w]);
    let mut out = Output::new(&mut inv, &mut depth);
    let options = RunOptions {
        kernels: Kernels::select(KernelChoice::Auto).unwrap(),
        workers,
    };
    Engine::run_with(&model, arena, &f.frame_refs(), f.intrinsics, &mut out, &options).unwrap();
    let n = out.pose_count;
    let poses: Vec<f32> = out.poses[..n].iter().flatten().copied().collect();
    let offsets: Vec<u8> = out.pose_offsets[..n].iter().flat_map(|o| o.to_le_bytes()).collect();
    Result {
        inverse_depth: le_f32(&inv),
        depth: le_f32(&depth),
        poses: le_f32(&poses),
        pose_offsets: offsets,
    }
}
