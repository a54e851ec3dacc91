//! `Model::parse` + `Engine::run_with` on the small valid seed blob with up to 64 single-byte
//! patches in its header, meta record or program (see `ctadepth_fuzz::patch_target`).
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| ctadepth_fuzz::patch_target(data));
