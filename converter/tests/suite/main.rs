//! The converter's integration tests, one binary (one link, one process whose threads share the
//! converted fixture and run the long tests side by side): each module is one concern, named
//! as the file was before (`cargo test -p ctadepth-converter --test suite int8_end_to_end::`).

mod common;
mod float_check;

mod blob_roundtrip;
mod checkpoint_errors;
mod conv_method;
mod conventions;
mod cta_broken_variants;
mod engine_paths;
mod float_fixtures;
mod graph_structure;
mod int8_end_to_end;
mod model_errors;
mod model_fuzz;
mod plan;
mod simulated_quant;
