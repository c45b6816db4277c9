//! cargo-fuzz target: `trav_tests::fuzz::engine_run`, `trav_engine_run` through the C ABI
//! (see `fuzz/Cargo.toml`).
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    trav_tests::fuzz::engine_run(data);
});
