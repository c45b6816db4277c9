//! The core preprocessing against Open3D 0.20 on the bundled real scans.
//!
//! Goldens: `tests/fixtures/open3d/<scan>/{features.npy, meta.json}`, written by
//! `tools/reference/make_open3d_goldens.py` (the authors' `dataloader2f.py` pipeline:
//! `voxel_down_sample_and_trace(0.03)`, `estimate_normals(Hybrid(0.15, 40))`,
//! `orient_normals_to_align_with_direction()`, Z min-max normalised in float64).
//!
//! Asserted: the same dropped rows and counts (no return, outside the crop), the same number
//! of 3 cm cells and of cells with fewer than 3 neighbours (Open3D's `n_z == 1` cells); per kept
//! point `|n_z - n_z(Open3D)| <= 0.02` for at least 99 % of them and `Z` within 1e-6.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::indexing_slicing)]

use serde_json::Value;
use trav_core::point::StridedPoints;
use trav_core::preprocess::{PreprocessConfig, preprocess};
use trav_host::io::{npy, read_scan};
use trav_host::pipeline::HostPreprocess;
use trav_tests::{fixture, repo_root};

struct Golden {
    features: Vec<[f32; 2]>,
    meta: Value,
}

fn golden(name: &str) -> Golden {
    let dir = fixture(&format!("open3d/{name}"));
    let meta: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("meta.json")).unwrap()).unwrap();
    let arr = npy::read(&dir.join("features.npy")).unwrap();
    assert_eq!(arr.shape.len(), 2);
    assert_eq!(arr.shape[1], 2);
    let flat = arr.to_f32().unwrap();
    let features = flat.chunks_exact(2).map(|c| [c[0], c[1]]).collect();
    Golden { features, meta }
}

fn meta_u64(m: &Value, key: &str) -> u64 {
    m[key]
        .as_u64()
        .ok_or_else(|| format!("meta.json lacks {key}"))
        .unwrap()
}

fn check(name: &str) {
    let g = golden(name);
    let scan_path = repo_root().join(g.meta["scan"].as_str().unwrap());
    let scan = read_scan(&scan_path).unwrap();
    let n = scan.points.len();
    assert_eq!(n as u64, meta_u64(&g.meta, "n_input"));
    assert_eq!(g.features.len(), n);

    // The golden's crop rule is the core's default.
    let rule = g.meta["crop_rule"].as_str().unwrap();
    assert!(
        rule.contains("< 45.0") && rule.contains("float64"),
        "{rule}"
    );
    let config = PreprocessConfig::new();

    let mut host = HostPreprocess::for_points(n);
    let mut out = vec![[0.0f32; 2]; n];
    let s = preprocess(&scan.points[..], &config, &mut host.buffers(), &mut out).unwrap();

    assert_eq!(u64::from(s.kept), meta_u64(&g.meta, "n_kept"), "kept");
    assert_eq!(
        u64::from(s.dropped_no_return),
        meta_u64(&g.meta, "n_no_return"),
        "no return"
    );
    assert_eq!(
        u64::from(s.dropped_outside_crop),
        meta_u64(&g.meta, "n_outside_crop"),
        "crop"
    );
    assert_eq!(s.dropped_non_finite, 0);
    assert_eq!(
        u64::from(s.cells),
        meta_u64(&g.meta, "n_cells"),
        "3 cm cells"
    );
    assert_eq!(
        u64::from(s.degenerate_cells),
        meta_u64(&g.meta, "n_cells_hybrid_neighbourhood_lt_3"),
        "cells with < 3 neighbours"
    );
    let nz_one = host.cell_nz()[..s.cells as usize]
        .iter()
        .filter(|&&v| v == 1.0)
        .count();
    // Open3D counts n_z == 1 in f64; in f32 a few more round to 1.
    assert!(
        nz_one as u64 >= meta_u64(&g.meta, "n_cells_nz_eq_1"),
        "cells with n_z == 1"
    );
    assert_eq!(s.z_min, g.meta["z_min"].as_f64().unwrap());
    assert_eq!(s.z_max, g.meta["z_max"].as_f64().unwrap());

    let (mut kept, mut within, mut exact) = (0usize, 0usize, 0usize);
    let (mut max_nz, mut max_z) = (0.0f32, 0.0f32);
    for (i, (ours, want)) in out.iter().zip(&g.features).enumerate() {
        let dropped = want[0].is_nan();
        assert_eq!(
            ours[0].is_nan(),
            dropped,
            "row {i}: dropped in one and not the other"
        );
        assert_eq!(ours[1].is_nan(), want[1].is_nan(), "row {i}");
        if dropped {
            continue;
        }
        kept += 1;
        let d = (ours[0] - want[0]).abs();
        max_nz = max_nz.max(d);
        within += usize::from(d <= 0.02);
        exact += usize::from(ours[0].to_bits() == want[0].to_bits());
        let dz = (ours[1] - want[1]).abs();
        max_z = max_z.max(dz);
        assert!(dz <= 1e-6, "row {i}: Z {} vs {}", ours[1], want[1]);
    }
    let share = within as f64 / kept as f64;
    println!(
        "{name}: {kept} kept points, |n_z - Open3D| <= 0.02 for {:.4} % (bit-identical {:.4} %), \
         max |dn_z| {max_nz:e}, max |dZ| {max_z:e}; {} cells, {} with < 3 neighbours",
        100.0 * share,
        100.0 * exact as f64 / kept as f64,
        s.cells,
        s.degenerate_cells
    );
    // Achieved on both scans: every feature bit-identical to Open3D's. Keep a margin for
    // platforms whose libm rounds acos/cos differently.
    assert!(
        exact as f64 >= 0.999 * kept as f64,
        "{name}: bit-identical share dropped"
    );
    assert!(
        share >= 0.99,
        "{name}: only {:.3} % of kept points within 0.02",
        100.0 * share
    );

    // The zero-copy view of the raw .bin records gives the same bits.
    if scan_path.extension().is_some_and(|e| e == "bin") {
        let bytes = std::fs::read(&scan_path).unwrap();
        let view = StridedPoints::kitti(&bytes).unwrap();
        let mut out2 = vec![[0.0f32; 2]; n];
        let s2 = preprocess(&view, &config, &mut host.buffers(), &mut out2).unwrap();
        assert_eq!(s, s2);
        for (a, b) in out.iter().zip(&out2) {
            assert_eq!(a[0].to_bits(), b[0].to_bits());
            assert_eq!(a[1].to_bits(), b[1].to_bits());
        }
    }
}

#[test]
fn kitti00_000000_matches_open3d() {
    check("kitti00_000000");
}

#[test]
fn rellis00000_000104_matches_open3d() {
    check("rellis00000_000104");
}
