//! Stable replay of the fuzz targets (`fuzz/`, run with cargo-fuzz on nightly): the committed
//! corpus of every target, then proptest-generated inputs, through the same bodies
//! (`trav_tests::fuzz`). A panic here is a fuzz finding.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use proptest::prelude::*;
use std::path::Path;
use trav_tests::fuzz;

fn corpus(target: &str) -> Vec<Vec<u8>> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../fuzz/corpus")
        .join(target);
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    assert!(!files.is_empty(), "{}: empty corpus", dir.display());
    files.iter().map(|f| std::fs::read(f).unwrap()).collect()
}

#[test]
fn corpora_replay_without_panics() {
    for c in corpus("scan_parsers") {
        fuzz::scan_parsers(&c);
    }
    for c in corpus("checkpoint_parsers") {
        fuzz::checkpoint_parsers(&c);
    }
    for c in corpus("core_pipeline") {
        fuzz::core_pipeline(&c);
    }
    for c in corpus("engine_run") {
        fuzz::engine_run(&c);
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

    #[test]
    fn random_bytes_never_panic_the_parsers(data in proptest::collection::vec(any::<u8>(), 0..600)) {
        fuzz::scan_parsers(&data);
        fuzz::checkpoint_parsers(&data);
    }

    #[test]
    fn random_scans_never_panic_the_core(data in proptest::collection::vec(any::<u8>(), 0..4000)) {
        fuzz::core_pipeline(&data);
    }
}

proptest! {
    // Each accepted input runs the network twice: fewer cases keep this to seconds.
    #![proptest_config(ProptestConfig { cases: 16, ..ProptestConfig::default() })]

    #[test]
    fn random_bytes_never_panic_the_c_abi(data in proptest::collection::vec(any::<u8>(), 0..2000)) {
        fuzz::engine_run(&data);
    }
}
