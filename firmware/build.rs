//! Build script of the firmware image.
//!
//! - Parses the exactness fixture's blob (`tests/fixtures/exact/tiny.ctd`) with the host build of
//!   `ctadepth-runtime`, so the image's static arena is exactly `arena_bytes` long (the stream
//!   plan's cache ring included) and the output buffers exactly `H·W`.
//! - Checks the camera-stream fixture (`tests/fixtures/stream/frames.u8`: u8 RGB HWC frames one
//!   after the other, linked into the image as they are) against the blob's input size and emits
//!   the frame count.
//! - Parses `tests/fixtures/stream/intrinsics.txt` (`f32::from_str`) and emits the four values
//!   bit-exactly.
//! - Passes the linker script `link.ld`.

use std::env;
use std::fmt::Write as _;
use std::fs;
use std::path::PathBuf;

use ctadepth_runtime::model::Model;

fn main() {
    let manifest = PathBuf::from(env::var("CARGO_MANIFEST_DIR").unwrap());
    let root = manifest.join("..");
    let exact = root.join("tests/fixtures/exact");
    let stream = root.join("tests/fixtures/stream");
    let out = PathBuf::from(env::var("OUT_DIR").unwrap());

    for p in [
        exact.join("tiny.ctd"),
        stream.join("frames.u8"),
        stream.join("hashes.txt"),
        stream.join("intrinsics.txt"),
        manifest.join("link.ld"),
    ] {
        println!("cargo:rerun-if-changed={}", p.display());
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

    let frame_bytes = h * w * 3;
    let frames_len = fs::metadata(stream.join("frames.u8")).unwrap().len() as usize;
    assert!(
        frames_len > 0 && frames_len.is_multiple_of(frame_bytes),
        "frames.u8 holds {frames_len} bytes, not whole {h}x{w} RGB frames"
    );

    let k: Vec<f32> = fs::read_to_string(stream.join("intrinsics.txt"))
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
    writeln!(params, "/// Camera frames in `frames.u8`.").unwrap();
    writeln!(params, "pub const CAMERA_FRAMES: usize = {};", frames_len / frame_bytes).unwrap();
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
