//! Runs the exactness fixture's tiny network `RUNS` times on one core on kernel path `PATH`, for
//! counting executed instructions under emulation (`scripts/arm64_insn_count.sh`: the
//! difference between 2 runs and 1 run is one inference, without the blob checks and frame
//! loading). Prints the address of a marker function so the counter can map the
//! position-independent binary's addresses to its symbols.
//!
//! An optional third argument picks the input frames (for `scripts/arm64_timing_spread.sh`, the
//! spread of the count over inputs): `fixture` (the default), `zeros`, `full` (every byte 255),
//! `noise:SEED` (uniform bytes from a xorshift seeded with SEED), `dark` (the fixture frames / 16)
//! or `reordered` (the fixture frames' contents in reverse order of their offsets).
//!
//! `cargo run --release --features std --example count_tiny -- PATH RUNS [KIND]`

#[path = "../tests/support/fixture.rs"]
mod fixture;

use ctadepth_runtime::engine::{Engine, Output, RunOptions};
use ctadepth_runtime::kernels::path::{KernelChoice, Kernels};
use ctadepth_runtime::model::Model;
use ctadepth_runtime::program::Op;
use ctadepth_runtime::workers::SingleCore;
use fixture::{as_bytes_mut, fnv1a, Exact};

/// The marker whose run-time address `main` prints (never inlined, so it has a symbol).
#[inline(never)]
#[no_mangle]
pub extern "C" fn ctadepth_count_anchor() -> usize {
    ctadepth_count_anchor as *const () as usize
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if args.len() != 3 && args.len() != 4 {
        eprintln!(
            "usage: count_tiny PATH RUNS [KIND]   (PATH: reference, neon, dotprod, avx2, auto; \
             KIND: fixture, zeros, full, noise:SEED, dark, reordered)"
        );
        std::process::exit(2);
    }
    let choice = KernelChoice::parse(&args[1]).unwrap_or_else(|| {
        eprintln!("unknown kernel path {}", args[1]);
        std::process::exit(2)
    });
    let runs: usize = args[2].parse().expect("RUNS is a number");
    let kernels = Kernels::select(choice).unwrap_or_else(|e| {
        eprintln!("{e}");
        std::process::exit(3)
    });
    let mut exact = Exact::load();
    // Trimmed: the spread script pads every kind to one length, so that the process's stack (argv
    // sits above it) starts at the same address for every kind.
    let kind = args.get(3).map_or("fixture", |k| k.trim());
    replace_frames(&mut exact.frames, kind).unwrap_or_else(|| {
        eprintln!("unknown input kind {kind}");
        std::process::exit(2)
    });
    let model = Model::parse(exact.blob()).unwrap();
    let frames = exact.frame_refs();
    let (h, w) = model.input_size();
    // The arena at a 4096-byte boundary, wherever the allocator puts the vector: copies into it
    // take the same alignment paths whatever was allocated before (the input kinds differ).
    let mut storage = vec![0u128; model.arena_bytes().div_ceil(16).max(1) + 256];
    let skip = (4096 - storage.as_ptr() as usize % 4096) % 4096 / 16;
    let arena = &mut storage[skip..];
    let (mut inv, mut depth) = (vec![0f32; h * w], vec![0f32; h * w]);
    let options = RunOptions {
        kernels,
        workers: &SingleCore,
    };
    for _ in 0..runs {
        let mut out = Output::new(&mut inv, &mut depth);
        Engine::run_with(
            &model,
            as_bytes_mut(arena),
            &frames,
            exact.intrinsics,
            &mut out,
            &options,
        )
        .unwrap();
    }
    let inv_bytes: Vec<u8> = inv.iter().flat_map(|v| v.to_bits().to_le_bytes()).collect();
    let mut conv_macs = 0u64;
    for op in model.ops() {
        let (input, output, kernel) = match op {
            Ok(Op::Conv {
                input, output, kernel, ..
            }) => (input, output, kernel),
            Ok(Op::ConvWinograd { input, output, .. }) => (input, output, (3, 3)),
            Ok(Op::ConvWinograd1d {
                input, output, kernel, ..
            }) => (input, output, kernel),
            _ => continue,
        };
        let (i, y) = (model.tensor(input).unwrap(), model.tensor(output).unwrap());
        conv_macs += y.h as u64 * y.w as u64 * y.c as u64 * kernel.0 as u64 * kernel.1 as u64 * i.c as u64;
    }
    println!("anchor {:x}", ctadepth_count_anchor());
    println!("conv_macs {conv_macs}");
    // The hash's 16 hex digits by table, not `{:016x}`: formatting skips leading zero digits, so
    // its instruction count would depend on the hash (the spread script counts the whole process).
    let hash = fnv1a(&inv_bytes);
    let hex: String = (0..16)
        .rev()
        .map(|i| b"0123456789abcdef"[(hash >> (4 * i)) as usize & 15] as char)
        .collect();
    println!("path {} runs {runs} input {kind} inverse_depth {hex}", kernels.name());
}

/// Replaces the fixture frames' bytes by input kind `kind` (offsets and sizes kept); `None` for an
/// unknown kind.
fn replace_frames(frames: &mut [(i32, Vec<u8>)], kind: &str) -> Option<()> {
    match kind {
        "fixture" => {}
        "zeros" => frames.iter_mut().for_each(|(_, f)| f.fill(0)),
        "full" => frames.iter_mut().for_each(|(_, f)| f.fill(255)),
        "dark" => frames.iter_mut().for_each(|(_, f)| f.iter_mut().for_each(|v| *v /= 16)),
        "reordered" => {
            let mut contents: Vec<Vec<u8>> = frames.iter().map(|(_, f)| f.clone()).collect();
            contents.reverse();
            for ((_, f), c) in frames.iter_mut().zip(contents) {
                *f = c;
            }
        }
        _ => {
            let seed: u64 = kind.strip_prefix("noise:")?.parse().ok()?;
            // xorshift64*, never seeded with 0.
            let mut state = seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1;
            for (_, f) in frames.iter_mut() {
                for v in f.iter_mut() {
                    state ^= state >> 12;
                    state ^= state << 25;
                    state ^= state >> 27;
                    *v = (state.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 56) as u8;
                }
            }
        }
    }
    Some(())
}
