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

#[test]
fn geometry_corpora_replay_without_panics() {
    // Each corpus keeps inputs of both kinds: the network is drawn from a hash of the bytes.
    for (target, runs) in [
        (
            "core_geometry",
            fuzz::geometry_runs_network as fn(&[u8]) -> bool,
        ),
        ("engine_geometry", fuzz::geometry_runs_network),
        ("differential", fuzz::differential_runs_network),
    ] {
        let c = corpus(target);
        assert!(c.iter().any(|x| runs(x)), "{target}: no network input");
        assert!(c.iter().any(|x| !runs(x)), "{target}: only network inputs");
    }
    let c = corpus("core_geometry");
    assert!(c.iter().any(|x| fuzz::geometry_sets_capacities(x)));
    assert!(c.iter().any(|x| !fuzz::geometry_sets_capacities(x)));
    for c in c {
        fuzz::core_geometry(&c);
    }
    for c in corpus("engine_geometry") {
        fuzz::engine_geometry(&c);
    }
    for c in corpus("differential") {
        fuzz::differential(&c);
    }
}

/// Eight steps of the point-cloud mutator from each committed seed, each result run
/// through its body: the mutator stays within its room and its inputs never panic a body.
#[test]
fn mutated_seeds_never_panic_the_geometry_targets() {
    use fuzz::CloudLayout;
    type Body = fn(&[u8]);
    let targets: [(&str, Body, CloudLayout); 3] = [
        ("core_geometry", fuzz::core_geometry, CloudLayout::Triples),
        (
            "engine_geometry",
            fuzz::engine_geometry,
            CloudLayout::Header,
        ),
        ("differential", fuzz::differential, CloudLayout::Triples),
    ];
    let mut mutated = 0;
    for (name, body, layout) in targets {
        for (i, seed) in corpus(name).into_iter().enumerate() {
            let mut data = seed.clone();
            let mut size = data.len();
            data.resize(4096, 0);
            for step in 0..8u32 {
                let s = (i as u32) << 16 | step;
                if let Some(n) = fuzz::mutate_cloud(&mut data, size, s, layout) {
                    assert!(n <= data.len(), "{name}: {n} past the room");
                    size = n;
                    mutated += 1;
                }
                body(&data[..size]);
            }
        }
    }
    assert!(mutated > 30, "{mutated} mutations");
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
    #![proptest_config(ProptestConfig { cases: 32, ..ProptestConfig::default() })]

    #[test]
    fn random_bytes_never_panic_the_geometry_targets(
        data in proptest::collection::vec(any::<u8>(), 0..1500)
    ) {
        fuzz::core_geometry(&data);
        fuzz::engine_geometry(&data);
        fuzz::differential(&data);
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
