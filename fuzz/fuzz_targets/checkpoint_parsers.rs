//! cargo-fuzz target: `trav_tests::fuzz::checkpoint_parsers` (see `fuzz/Cargo.toml`).
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    trav_tests::fuzz::checkpoint_parsers(data);
});
