//! The camera-stream fixture of `tests/fixtures/stream/`, which the bare-metal firmware image
//! (`firmware/`, `.ci/firmware`) streams and checks itself against:
//! - `frames.u8`: camera frames 0..N of `models/test-sequence/seq_0000/image` as u8 RGB HWC at the
//!   network size, one after the other (the PNGs decoded);
//! - `intrinsics.txt`: `fx,fy,cx,cy` of that sequence's `calib.txt`;
//! - `hashes.txt`: for every reference frame of the stream, FNV-1a 64 of the inverse depth, the
//!   depth and the poses (f32 bits, little endian) of a FULL `Engine::run_with` of the host engine
//!   on the bundled blob (`tests/fixtures/exact/tiny.ctd`) and the camera frames at its offsets.
//!
//! This test checks that the committed files are current (the PNGs decode to `frames.u8`, full
//! runs of the current blob give `hashes.txt`); with `CTADEPTH_BLESS=1` it writes them instead
//! (`scripts/exact_fixture.sh` does, after converting the blob).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use ctadepth_converter::host::HostArena;
use ctadepth_runtime::engine::{Engine, Output, RunOptions};
use ctadepth_runtime::kernels::path::{KernelChoice, Kernels};
use ctadepth_runtime::model::Model;
use ctadepth_runtime::workers::SingleCore;

/// Camera frames in the fixture: references 3..=5 for the bundled offsets -3..=0 (a stream of
/// six frames, two past the four-slot ring).
const FRAMES: usize = 6;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).to_path_buf()
}

fn fnv1a(values: &[f32]) -> u64 {
    values
        .iter()
        .flat_map(|v| v.to_bits().to_le_bytes())
        .fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
            (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3)
        })
}

/// The sequence's first [`FRAMES`] images as u8 RGB HWC, and its intrinsics.
fn camera(h: usize, w: usize) -> (Vec<Vec<u8>>, [f32; 4]) {
    let seq = root().join("models/test-sequence/seq_0000");
    let frames = (0..FRAMES)
        .map(|i| {
            let img = image::open(seq.join(format!("image/{i:06}.png"))).unwrap().to_rgb8();
            assert_eq!((img.height() as usize, img.width() as usize), (h, w), "frame {i}");
            img.into_raw()
        })
        .collect();
    let k: Vec<f32> = std::fs::read_to_string(seq.join("calib.txt"))
        .unwrap()
        .split_whitespace()
        .map(|v| v.parse().unwrap())
        .collect();
    (frames, [k[0], k[1], k[2], k[3]])
}

#[test]
fn the_stream_fixture_is_current() {
    let blob = std::fs::read(root().join("tests/fixtures/exact/tiny.ctd")).unwrap();
    // A blob in memory starts 64-aligned, as in flash.
    let mut stored = HostArena::new(blob.len() + 64);
    let bytes = stored.bytes_mut();
    let start = bytes.as_ptr().align_offset(64);
    bytes[start..start + blob.len()].copy_from_slice(&blob);
    let model = Model::parse(&bytes[start..start + blob.len()]).unwrap();
    let (h, w) = model.input_size();
    let (cam, k) = camera(h, w);
    let kernels = Kernels::select(KernelChoice::Auto).unwrap();
    let options = RunOptions {
        kernels,
        workers: &SingleCore,
    };
    let offsets: Vec<i32> = model.header().frames.iter().map(|f| f.0).collect();
    let (min, max) = (*offsets.iter().min().unwrap(), *offsets.iter().max().unwrap());
    let mut hashes = String::from(
        "# reference frame: FNV-1a 64 of the full host run's inverse depth, depth and poses (tests/suite/stream_fixture.rs)\n",
    );
    let mut arena = HostArena::new(model.arena_bytes());
    for r in (-min) as usize..FRAMES - max as usize {
        let frames: Vec<(i32, &[u8])> = offsets
            .iter()
            .map(|&o| (o, cam[(r as i64 + o as i64) as usize].as_slice()))
            .collect();
        let (mut inv, mut depth) = (vec![0f32; h * w], vec![0f32; h * w]);
        let mut out = Output::new(&mut inv, &mut depth);
        Engine::run_with(&model, arena.bytes_mut(), &frames, k, &mut out, &options).unwrap();
        let poses: Vec<f32> = out.poses[..out.pose_count].iter().flatten().copied().collect();
        writeln!(
            hashes,
            "reference {r} inverse_depth {:016x} depth {:016x} poses {:016x}",
            fnv1a(&inv),
            fnv1a(&depth),
            fnv1a(&poses)
        )
        .unwrap();
    }
    let dir = root().join("tests/fixtures/stream");
    let frames_u8: Vec<u8> = cam.concat();
    let intrinsics = format!("{},{},{},{}\n", k[0], k[1], k[2], k[3]);
    if std::env::var_os("CTADEPTH_BLESS").is_some() {
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("frames.u8"), &frames_u8).unwrap();
        std::fs::write(dir.join("intrinsics.txt"), &intrinsics).unwrap();
        std::fs::write(dir.join("hashes.txt"), &hashes).unwrap();
        eprintln!("wrote {}", dir.display());
        return;
    }
    let read = |name: &str| std::fs::read(dir.join(name)).unwrap_or_default();
    assert!(
        read("frames.u8") == frames_u8,
        "frames.u8 is not the sequence's PNGs: run scripts/exact_fixture.sh"
    );
    assert_eq!(String::from_utf8(read("intrinsics.txt")).unwrap(), intrinsics);
    assert_eq!(
        String::from_utf8(read("hashes.txt")).unwrap(),
        hashes,
        "hashes.txt is not the current blob's output: run scripts/exact_fixture.sh"
    );
}
