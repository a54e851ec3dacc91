//! `Model::parse` + `Engine::run_with` on mutations of a small valid blob (CRC recomputed),
//! reference kernels and the auto-selected path, one core, fixed synthetic frames, arena
//! <= 64 MiB.
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| ctadepth_fuzz::run_target(data));
