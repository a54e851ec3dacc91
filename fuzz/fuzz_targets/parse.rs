//! `Model::parse` (and every accessor of a model it accepts) on arbitrary bytes, copied to a
//! 64-byte-aligned buffer; parsed once as given and once with the header CRC recomputed.
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| ctadepth_fuzz::parse_target(data));
