//! Runs the exactness fixture's tiny network `RUNS` times on one core on kernel path `PATH`, for
//! counting executed instructions under emulation (`scripts/arm64_insn_count.sh`: the
//! difference between 2 runs and 1 run is one inference, without the blob checks and frame
//! loading). Prints the address of a marker function so the counter can map the
//! position-independent binary's addresses to its symbols.
//!
//! `cargo run --release --features std --example count_tiny -- PATH RUNS`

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
    if args.len() != 3 {
        eprintln!("usage: count_tiny PATH RUNS   (PATH: reference, neon, dotprod, avx2, auto)");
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
    let exact = Exact::load();
    let model = Model::parse(exact.blob()).unwrap();
    let frames = exact.frame_refs();
    let (h, w) = model.input_size();
    let mut arena = vec![0u128; model.arena_bytes().div_ceil(16).max(1)];
    let (mut inv, mut depth) = (vec![0f32; h * w], vec![0f32; h * w]);
    let options = RunOptions {
        kernels,
        workers: &SingleCore,
    };
    for _ in 0..runs {
        let mut out = Output::new(&mut inv, &mut depth);
        Engine::run_with(
            &model,
            as_bytes_mut(&mut arena),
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
            _ => continue,
        };
        let (i, y) = (model.tensor(input).unwrap(), model.tensor(output).unwrap());
        conv_macs += y.h as u64 * y.w as u64 * y.c as u64 * kernel.0 as u64 * kernel.1 as u64 * i.c as u64;
    }
    println!("anchor {:x}", ctadepth_count_anchor());
    println!("conv_macs {conv_macs}");
    println!(
        "path {} runs {runs} inverse_depth {:016x}",
        kernels.name(),
        fnv1a(&inv_bytes)
    );
}
