//! Build script of the firmware image.
//!
//! - Parses the exactness fixture's blob (`tests/fixtures/exact/tiny.ctd`) with the host build of
//!   `ctadepth-runtime`, so the image's static arena is exactly `arena_bytes` long and the output
//!   buffers exactly `H·W`.
//! - Converts the four fixture frames (`tests/fixtures/tiny/frame{-2,-1,0,1}.npy`, float32
//!   `(3, H, W)` in [0, 1]) to u8 HWC exactly as `runtime/tests/support/fixture.rs` does
//!   (`round(255 · v)` clamped to 0..=255) and writes them to `OUT_DIR` for `include_bytes!`.
//! - Parses `tests/fixtures/tiny/intrinsics.txt` as the fixture does (`f32::from_str`) and emits
//!   the four values bit-exactly.
//! - Passes the linker script `link.ld`.

use std::env;
use std::fmt::Write as _;
use std::fs;
use std::path::{Path, PathBuf};

use ctadepth_runtime::model::Model;

/// Frame offsets of the fixture, in the order the engine is given them.
const OFFSETS: [i32; 4] = [-2, -1, 0, 1];

fn main() {
    let manifest = PathBuf::from(env::var("CARGO_MANIFEST_DIR").unwrap());
    let root = manifest.join("..");
    let exact = root.join("tests/fixtures/exact");
    let tiny = root.join("tests/fixtures/tiny");
    let out = PathBuf::from(env::var("OUT_DIR").unwrap());

    for p in [
        exact.join("tiny.ctd"),
        exact.join("tiny-hashes.txt"),
        tiny.join("intrinsics.txt"),
        manifest.join("link.ld"),
    ] {
        println!("cargo:rerun-if-changed={}", p.display());
    }
    for o in OFFSETS {
        println!("cargo:rerun-if-changed={}", tiny.join(format!("frame{o}.npy")).display());
    }
    println!("cargo:rerun-if-changed=build.rs");

    // The blob, copied to a 64-aligned start (the parser requires it).
    let blob = fs::read(exact.join("tiny.ctd")).unwrap();
    let mut storage = vec![0u128; blob.len().div_ceil(16) + 4];
    // SAFETY: u128 storage viewed as bytes: initialised, exclusively borrowed, same length.
    let bytes = unsafe { std::slice::from_raw_parts_mut(storage.as_mut_ptr().cast::<u8>(), storage.len() * 16) };
    let start = (64 - (bytes.as_ptr() as usize % 64)) % 64;
    bytes[start..start + blob.len()].copy_from_slice(&blob);
    let model = Model::parse(&bytes[start..start + blob.len()]).unwrap_or_else(|e| panic!("tiny.ctd: {e}"));
    let arena_bytes = model.arena_bytes();
    let arena_align = model.arena_align();
    assert!(
        arena_align <= 64,
        "the blob wants a {arena_align}-aligned arena, the image's arena is 64-aligned"
    );
    let (h, w) = model.input_size();

    for o in OFFSETS {
        fs::write(out.join(format!("frame{o}.u8")), frame_u8(&tiny, o, h, w)).unwrap();
    }

    let k: Vec<f32> = fs::read_to_string(tiny.join("intrinsics.txt"))
        .unwrap()
        .trim()
        .split(',')
        .map(|v| v.parse().unwrap())
        .collect();
    assert_eq!(k.len(), 4, "intrinsics.txt must hold fx,fy,cx,cy");

    let mut params = String::new();
    writeln!(params, "/// Arena bytes the fixture blob needs (`Model::arena_bytes`, read at build time).").unwrap();
    writeln!(params, "pub const ARENA_BYTES: usize = {arena_bytes};").unwrap();
    writeln!(params, "/// Arena alignment the fixture blob needs (`Model::arena_align`).").unwrap();
    writeln!(params, "pub const ARENA_ALIGN: usize = {arena_align};").unwrap();
    writeln!(params, "/// Network input height.").unwrap();
    writeln!(params, "pub const HEIGHT: usize = {h};").unwrap();
    writeln!(params, "/// Network input width.").unwrap();
    writeln!(params, "pub const WIDTH: usize = {w};").unwrap();
    writeln!(params, "/// Intrinsics `[fx, fy, cx, cy]` of `intrinsics.txt`, bit-exact.").unwrap();
    writeln!(
        params,
        "pub const INTRINSICS: [f32; 4] = [{}];",
        k.iter()
            .map(|v| format!("f32::from_bits(0x{:08x})", v.to_bits()))
            .collect::<Vec<_>>()
            .join(", ")
    )
    .unwrap();
    fs::write(out.join("params.rs"), params).unwrap();

    println!("cargo:rustc-link-arg-bins=-T{}", manifest.join("link.ld").display());
}

/// Fixture frame `offset` as u8 HWC, `round(255 · v)` clamped: the same arithmetic as
/// `runtime/tests/support/fixture.rs::frame_u8`.
fn frame_u8(tiny: &Path, offset: i32, h: usize, w: usize) -> Vec<u8> {
    let name = format!("frame{offset}.npy");
    let raw = fs::read(tiny.join(&name)).unwrap();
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
