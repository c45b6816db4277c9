//! trav's integration tests, one module per concern, linked into one test binary (one
//! link of the host harness, the core and its compiled-in weights instead of one per file).
//! Run one concern with `cargo test -p trav-tests --release --test suite MODULE::`.

mod default_model;
mod engine_bits_fixture;
mod engine_geometry;
mod eval;
mod ffi_header_fresh;
mod float_minkowski;
mod fuzz_replay;
mod int8_vs_float;
mod io_readers;
mod preprocess_errors;
mod preprocess_open3d;
mod voxelize_minkowski;
mod weights_import;
