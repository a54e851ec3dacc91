//! The exactness fixture of `tests/fixtures/exact/` (the bundled tiny model as a blob, hashed op
//! by op), shared by `tests/network_hashes.rs`, `examples/count_tiny.rs` and the C API's tests
//! (`capi/tests/support`).
#![allow(dead_code)]

use std::path::PathBuf;

/// `tests/fixtures/exact/`.
pub fn dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../tests/fixtures/exact")
}

/// FNV-1a, 64 bits: enough to tell any changed byte (a regression check, not security).
pub fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| {
        (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

/// u128 storage viewed as bytes.
pub fn as_bytes_mut(v: &mut [u128]) -> &mut [u8] {
    // SAFETY: u128 storage viewed as bytes: initialised, exclusively borrowed, same length in bytes.
    unsafe { std::slice::from_raw_parts_mut(v.as_mut_ptr().cast::<u8>(), v.len() * 16) }
}

/// The blob, frames and intrinsics of the fixture.
pub struct Exact {
    storage: Vec<u128>,
    start: usize,
    len: usize,
    /// u8 HWC frames by offset (the blob's offsets; see `fixture_frames_at`).
    pub frames: Vec<(i32, Vec<u8>)>,
    /// fx, fy, cx, cy.
    pub intrinsics: [f32; 4],
}

impl Exact {
    /// Reads `tiny.ctd` (copied to a 64-aligned start, as a blob in flash is), the tiny
    /// fixture's frames and intrinsics.
    pub fn load() -> Self {
        let blob = std::fs::read(dir().join("tiny.ctd")).unwrap();
        let mut storage = vec![0u128; blob.len().div_ceil(16) + 4];
        let start = (64 - (storage.as_ptr() as usize % 64)) % 64;
        as_bytes_mut(&mut storage)[start..start + blob.len()].copy_from_slice(&blob);
        let k: Vec<f32> = std::fs::read_to_string(dir().join("../tiny/intrinsics.txt"))
            .unwrap()
            .trim()
            .split(',')
            .map(|v| v.parse().unwrap())
            .collect();
        let mut exact = Self {
            storage,
            start,
            len: blob.len(),
            frames: Vec::new(),
            intrinsics: [k[0], k[1], k[2], k[3]],
        };
        let (h, w) = ctadepth_runtime::model::Model::parse(exact.blob())
            .unwrap()
            .input_size();
        exact.frames = fixture_frames_at(&ctadepth_runtime::model::Model::parse(exact.blob()).unwrap(), h, w);
        exact
    }

    /// The blob bytes.
    pub fn blob(&self) -> &[u8] {
        // SAFETY: the storage holds `len` initialised bytes from byte `start` on.
        unsafe { std::slice::from_raw_parts(self.storage.as_ptr().cast::<u8>().add(self.start), self.len) }
    }

    /// The frames as the engine takes them.
    pub fn frame_refs(&self) -> Vec<(i32, &[u8])> {
        self.frames.iter().map(|(o, f)| (*o, f.as_slice())).collect()
    }
}

/// Fixture frame `offset` (a float32 `(3, H, W)` .npy in [0, 1]) as u8 HWC, `round(255 · v)`.
fn frame_u8(offset: i32, h: usize, w: usize) -> Vec<u8> {
    let name = format!("frame{offset}.npy");
    let raw = std::fs::read(dir().join("../tiny").join(&name)).unwrap();
    assert_eq!(&raw[..6], b"\x93NUMPY", "{name} is not a .npy file");
    let header_len = u16::from_le_bytes([raw[8], raw[9]]) as usize;
    let header = std::str::from_utf8(&raw[10..10 + header_len]).unwrap();
    assert!(
        header.contains("'<f4'") && header.contains(&format!("(3, {h}, {w})")),
        "{header}"
    );
    let data: Vec<f32> = raw[10 + header_len..]
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect();
    let mut out = Vec::with_capacity(3 * h * w);
    for p in 0..h * w {
        for c in 0..3 {
            out.push((255.0 * data[c * h * w + p]).round().clamp(0.0, 255.0) as u8);
        }
    }
    out
}

/// The tiny fixture's four frames (`frame-2.npy` .. `frame1.npy`, in time order) at the blob's
/// frame offsets in time order: the exactness checks need four different camera frames, not the
/// ones a float fixture took at those offsets (the bundled model reads -3..=0).
fn fixture_frames_at(model: &ctadepth_runtime::model::Model<'_>, h: usize, w: usize) -> Vec<(i32, Vec<u8>)> {
    let mut offsets: Vec<i32> = model.header().frames.iter().map(|&(o, _)| o).collect();
    offsets.sort_unstable();
    assert!(
        offsets.len() <= 4,
        "the tiny fixture has four frames; the blob reads {offsets:?}"
    );
    offsets
        .into_iter()
        .zip(-2..)
        .map(|(o, file)| (o, frame_u8(file, h, w)))
        .collect()
}
