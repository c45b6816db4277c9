//! cargo-fuzz target: `trav_tests::fuzz::core_geometry` on the tiny MinkUNet (see `fuzz/Cargo.toml`),
//! with the point-cloud mutator `trav_tests::fuzz::mutate_cloud` (libFuzzer's own mutation
//! for a third of the calls).
#![no_main]

use trav_tests::fuzz::{CloudLayout, mutate_cloud};

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    trav_tests::fuzz::core_geometry(data);
});

libfuzzer_sys::fuzz_mutator!(|data: &mut [u8], size: usize, max_size: usize, seed: u32| {
    let room = max_size.min(data.len());
    match mutate_cloud(&mut data[..room], size, seed, CloudLayout::Triples) {
        Some(n) => n,
        None => libfuzzer_sys::fuzzer_mutate(data, size, max_size),
    }
});
