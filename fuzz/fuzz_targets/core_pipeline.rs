//! cargo-fuzz target: `trav_tests::fuzz::core_pipeline` (see `fuzz/Cargo.toml`).
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    trav_tests::fuzz::core_pipeline(data);
});
