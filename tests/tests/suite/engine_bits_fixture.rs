//! The memory plan moves bytes, not results: the integer engine's per-point u8 probabilities
//! on two bundled scans (one point in 16, at 0.2 m and 0.5 m) must equal, bit for bit,
//! `tests/fixtures/engine_bits/*.u8`, written by the engine as it was before per-level
//! capacities and the shared stem-map / scratch region (commit 4688af1, one buffer per
//! tensor, every level sized for `max_voxels`). Both capacity plans run: every level at the
//! point count (the conservative default) and every level at its own count, each with the
//! preprocessing in its own buffers and inside the network's index arena (`run_sharing`).
//!
//! Regenerate (only for a deliberate change of the numerics) with `TRAV_BLESS_ENGINE_BITS=1`
//! (its own variable: a blanket `TRAV_BLESS=1` must not overwrite the pre-change bits).
//! Re-blessed once since, for the head's exact decision (`trav_spec::sigmoid::Decision`):
//! 2 of the 23,776 bytes moved, both 161 -> 158 across the threshold 160, nothing else.
//! The bits are the compiled-in model's, so a new shipped default re-blesses them
//! (2026-12-22, 2026-12-25): from then on the file pins the current engine, and the two
//! capacity plans and `run_sharing` are still checked against the wide plan's bits.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use trav_core::Point;
use trav_core::engine::Engine;
use trav_core::preprocess::{Neighbour, PreprocessConfig};
use trav_core::workspace::NetworkCapacity;
use trav_host::cli::capacity::level_voxels;
use trav_host::pipeline::HostPreprocess;
use trav_host::pipeline::HostWorkspace;
use trav_host::pipeline::preprocess::preprocess;
use trav_tests::{data, fixture};

const SCANS: [&str; 2] = [
    "semantickitti/sequences/00/velodyne/000000.bin",
    "ouster/os1-64_frame0.bin",
];

/// One point in 16 of a bundled scan.
fn crop(rel: &str) -> Vec<Point> {
    let scan = trav_host::io::read_scan(&data(rel)).unwrap();
    scan.points.into_iter().step_by(16).collect()
}

fn probs(points: &[Point], voxel: f64, cap: NetworkCapacity) -> Vec<u8> {
    let model = &trav_core::weights::MODEL;
    let engine = Engine::new(model).unwrap();
    let mut ws = HostWorkspace::new(model.config, cap);
    let mut pre = HostPreprocess::for_points(points.len());
    let n = points.len();
    let (mut probs, mut labels) = (vec![0u8; n], vec![0u8; n]);
    engine
        .run(
            points,
            &PreprocessConfig::default(),
            &mut pre.buffers(),
            voxel,
            &mut ws.workspace().unwrap(),
            &mut probs,
            &mut labels,
        )
        .unwrap();
    // The same run with the preprocessing carved from the kernel-map words (the C ABI's
    // plan): the same bits.
    let mut shared_ws = HostWorkspace::sharing(model.config, cap, cap.max_points);
    let mut neighbours = vec![Neighbour::ZERO; 256];
    let (mut p2, mut l2) = (vec![0u8; n], vec![0u8; n]);
    engine
        .run_sharing(
            points,
            &PreprocessConfig::default(),
            n,
            &mut neighbours,
            voxel,
            &mut shared_ws.workspace().unwrap(),
            &mut p2,
            &mut l2,
        )
        .unwrap();
    assert!(
        p2 == probs && l2 == labels,
        "preprocessing in the index arena changed the bits"
    );
    probs
}

#[test]
fn probabilities_equal_the_engine_before_the_memory_plan() {
    let bless = std::env::var_os("TRAV_BLESS_ENGINE_BITS").is_some();
    for rel in SCANS {
        let points = crop(rel);
        let np = u32::try_from(points.len()).unwrap();
        for voxel in [0.2, 0.5] {
            let stem = rel.replace('/', "_");
            let path = fixture(&format!("engine_bits/{stem}_{voxel}.u8"));
            let wide = probs(&points, voxel, NetworkCapacity::new(np, np));
            if bless {
                std::fs::create_dir_all(path.parent().unwrap()).unwrap();
                std::fs::write(&path, &wide).unwrap();
            }
            let want = std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            assert!(
                wide == want,
                "{rel} at {voxel} m: bits differ from the fixture"
            );
            // Every level at exactly its own voxel count.
            let (features, _, _) = preprocess(&points, &PreprocessConfig::default()).unwrap();
            let v = level_voxels(&points, &features, voxel).unwrap();
            let tight = probs(&points, voxel, NetworkCapacity::per_level(np, v));
            assert!(
                tight == want,
                "{rel} at {voxel} m, tight capacities: bits differ"
            );
        }
    }
}
