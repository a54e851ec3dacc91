//! The tiny exactness fixture (`tests/fixtures/exact/tiny.ctd` with the `tiny` frames and
//! intrinsics), loaded by `runtime/tests/support/fixture.rs`, and the Rust API's run of it:
//! the reference every C-API run is compared with; the camera-stream fixture
//! (`tests/fixtures/stream/`) and the Rust `Stream`'s run of it, for the streaming calls.
#![allow(dead_code)]

use std::path::PathBuf;

use ctadepth_runtime::engine::{Engine, Output, RunOptions};
use ctadepth_runtime::kernels::path::{KernelChoice, Kernels};
use ctadepth_runtime::model::Model;
use ctadepth_runtime::stream::Stream;
use ctadepth_runtime::workers::Workers;

/// The runtime's loader of the exactness fixture (blob, frames at the blob's offsets, intrinsics).
#[path = "../../../runtime/tests/support/fixture.rs"]
mod exact;

/// The repository's `tests/fixtures/`.
pub fn fixtures() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../tests/fixtures")
}

/// The blob at a 64-aligned address, the u8 HWC frames by offset and the intrinsics.
pub struct Fixture {
    storage: Vec<u128>,
    start: usize,
    len: usize,
    /// u8 HWC frames by offset (the blob's offsets, as `runtime/tests/support/fixture.rs` maps them).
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
        // The blob and frames as the runtime's own tests load them (one loader for both).
        let exact = exact::Exact::load();
        let blob = exact.blob().to_vec();
        let mut storage = vec![0u128; blob.len().div_ceil(16) + 4];
        let start = (64 - (storage.as_ptr() as usize % 64)) % 64;
        // SAFETY: u128 storage viewed as bytes: initialised, exclusively borrowed, same length.
        let bytes = unsafe { std::slice::from_raw_parts_mut(storage.as_mut_ptr().cast::<u8>(), storage.len() * 16) };
        bytes[start..start + blob.len()].copy_from_slice(&blob);
        let intrinsics_text = std::fs::read_to_string(fixtures().join("tiny/intrinsics.txt"))
            .unwrap()
            .trim()
            .to_string();
        let mut f = Self {
            storage,
            start,
            len: blob.len(),
            frames: exact.frames,
            intrinsics_text,
            intrinsics: exact.intrinsics,
            size: (0, 0),
        };
        f.size = Model::parse(f.blob()).unwrap().input_size();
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

/// An arena of `model` (u128 storage: 16-aligned, which every converted blob asks for at most).
pub fn arena_for(model: &Model<'_>) -> Vec<u128> {
    assert!(
        model.arena_align() <= 16,
        "the blob wants a {}-aligned arena",
        model.arena_align()
    );
    vec![0u128; model.arena_bytes().div_ceil(16)]
}

/// u128 storage viewed as bytes.
pub fn bytes_mut(storage: &mut [u128]) -> &mut [u8] {
    // SAFETY: initialised u128s viewed as bytes, exclusively borrowed, same length in bytes.
    unsafe { std::slice::from_raw_parts_mut(storage.as_mut_ptr().cast::<u8>(), storage.len() * 16) }
}

/// What a run wrote, as little-endian bytes.
pub fn result_of(out: &Output<'_>) -> Result {
    let n = out.pose_count;
    let poses: Vec<f32> = out.poses[..n].iter().flatten().copied().collect();
    let offsets: Vec<u8> = out.pose_offsets[..n].iter().flat_map(|o| o.to_le_bytes()).collect();
    Result {
        inverse_depth: le_f32(out.inverse_depth),
        depth: le_f32(out.depth),
        poses: le_f32(&poses),
        pose_offsets: offsets,
    }
}

fn options(workers: &dyn Workers) -> RunOptions<'_> {
    RunOptions {
        kernels: Kernels::select(KernelChoice::Auto).unwrap(),
        workers,
    }
}

/// Runs the fixture through the Rust API (`Engine::run_with`) on the auto kernel path.
pub fn rust_run(f: &Fixture, workers: &dyn Workers) -> Result {
    let model = Model::parse(f.blob()).unwrap();
    let mut arena = arena_for(&model);
    let (h, w) = f.size;
    let (mut inv, mut depth) = (vec![0f32; h * w], vec![0f32; h * w]);
    let mut out = Output::new(&mut inv, &mut depth);
    Engine::run_with(
        &model,
        bytes_mut(&mut arena),
        &f.frame_refs(),
        f.intrinsics,
        &mut out,
        &options(workers),
    )
    .unwrap();
    result_of(&out)
}

/// The camera-stream fixture: camera frames (u8 RGB HWC at the network size), their intrinsics
/// and, per reference frame, the FNV-1a 64 hashes of a full host run.
pub struct Camera {
    /// The frames of `frames.u8`, in camera order.
    pub frames: Vec<Vec<u8>>,
    /// The path of `frames.u8`.
    pub frames_path: PathBuf,
    /// `intrinsics.txt` as written (`fx,fy,cx,cy`).
    pub intrinsics_text: String,
    /// Its values, parsed with `f32::from_str`.
    pub intrinsics: [f32; 4],
    /// The `reference R inverse_depth HEX depth HEX poses HEX` lines of `hashes.txt`.
    pub hashes: Vec<String>,
}

impl Camera {
    /// Reads the fixture for a network input of `size` (height, width).
    pub fn load(size: (usize, usize)) -> Self {
        let dir = fixtures().join("stream");
        let frames_path = dir.join("frames.u8");
        let raw = std::fs::read(&frames_path).unwrap();
        let frame_len = size.0 * size.1 * 3;
        assert_eq!(raw.len() % frame_len, 0, "frames.u8 is not whole frames");
        let intrinsics_text = std::fs::read_to_string(dir.join("intrinsics.txt"))
            .unwrap()
            .trim()
            .to_string();
        let k: Vec<f32> = intrinsics_text.split(',').map(|v| v.parse().unwrap()).collect();
        let hashes = std::fs::read_to_string(dir.join("hashes.txt"))
            .unwrap()
            .lines()
            .filter(|l| l.starts_with("reference "))
            .map(str::to_string)
            .collect();
        Self {
            frames: raw.chunks_exact(frame_len).map(<[u8]>::to_vec).collect(),
            frames_path,
            intrinsics_text,
            intrinsics: [k[0], k[1], k[2], k[3]],
            hashes,
        }
    }
}

/// FNV-1a 64 of bytes (`hashes.txt` hashes the little-endian bytes of the f32 bits).
pub fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

/// The `hashes.txt` line of reference `r`'s result.
pub fn hash_line(r: u64, res: &Result) -> String {
    format!(
        "reference {r} inverse_depth {:016x} depth {:016x} poses {:016x}",
        fnv1a(&res.inverse_depth),
        fnv1a(&res.depth),
        fnv1a(&res.poses)
    )
}

/// Streams the camera through the Rust `Stream` on the auto kernel path, running every reference
/// as soon as it is ready: `(reference, result)` in order.
pub fn rust_stream(f: &Fixture, cam: &Camera, workers: &dyn Workers) -> Vec<(u64, Result)> {
    let model = Model::parse(f.blob()).unwrap();
    let mut storage = arena_for(&model);
    let arena = bytes_mut(&mut storage);
    let options = options(workers);
    let mut stream = Stream::new(&model).unwrap();
    let (h, w) = f.size;
    let mut results = Vec::new();
    for frame in &cam.frames {
        stream.encode_frame(&model, arena, frame, &options).unwrap();
        if let Some(r) = stream.ready_reference() {
            let (mut inv, mut depth) = (vec![0f32; h * w], vec![0f32; h * w]);
            let mut out = Output::new(&mut inv, &mut depth);
            stream
                .run_reference(&model, arena, r, cam.intrinsics, &mut out, &options)
                .unwrap();
            results.push((r, result_of(&out)));
        }
    }
    results
}
