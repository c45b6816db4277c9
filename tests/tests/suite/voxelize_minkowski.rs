//! Voxelisation of `trav_core::voxel::voxelize` against MinkowskiEngine's quantisation
//! (`TensorField` with `UNWEIGHTED_AVERAGE`) on the golden fixtures under
//! `tests/fixtures/minkowski/*/`, and on a real scan with negative coordinates.
//!
//! A fixture folder holds `points.npy` (N x 3 f32), `features.npy` (N x 2 f32, NaN rows for
//! dropped points), `voxel_coords.npy` (M x 3 integer), `voxel_features.npy` (M x 2 f32),
//! `point_to_voxel.npy` (N, -1 or any negative for dropped points) and `meta.json` with
//! `voxel_size`. Voxel order may differ from ours: voxels are matched by coordinate.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)] // test code: fail loudly

use std::collections::HashMap;
use std::path::Path;
use trav_core::Point;
use trav_core::voxel::{NO_VOXEL, VoxelCoord};
use trav_host::io::npy;
use trav_host::reference::voxelize_owned;

fn fixture_dirs() -> Vec<std::path::PathBuf> {
    let root = trav_tests::fixture("minkowski");
    let Ok(rd) = std::fs::read_dir(&root) else {
        return Vec::new();
    };
    let mut dirs: Vec<_> = rd
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.join("voxel_coords.npy").is_file() && p.join("points.npy").is_file())
        .collect();
    dirs.sort();
    dirs
}

fn voxel_size(dir: &Path) -> f64 {
    let meta: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("meta.json")).unwrap()).unwrap();
    meta["voxel_size"].as_f64().unwrap()
}

fn points_of(a: &npy::Array) -> Vec<Point> {
    let v = a.to_f32().unwrap();
    v.chunks_exact(3)
        .map(|c| Point::new(c[0], c[1], c[2]))
        .collect()
}

fn check_dir(dir: &Path) {
    let v = voxel_size(dir);
    let pts = points_of(&npy::read(&dir.join("points.npy")).unwrap());
    let f = npy::read(&dir.join("features.npy"))
        .unwrap()
        .to_f32()
        .unwrap();
    let feats: Vec<[f32; 2]> = f.chunks_exact(2).map(|c| [c[0], c[1]]).collect();
    assert_eq!(feats.len(), pts.len(), "{dir:?}: features rows");
    let me_c = npy::read(&dir.join("voxel_coords.npy"))
        .unwrap()
        .to_i64()
        .unwrap();
    let me_f = npy::read(&dir.join("voxel_features.npy"))
        .unwrap()
        .to_f32()
        .unwrap();
    let me_p2v = npy::read(&dir.join("point_to_voxel.npy"))
        .unwrap()
        .to_i64()
        .unwrap();
    let me_coords: Vec<VoxelCoord> = me_c
        .chunks_exact(3)
        .map(|c| VoxelCoord::new(c[0] as i32, c[1] as i32, c[2] as i32))
        .collect();

    let ours = voxelize_owned(&pts, &feats, v).unwrap();
    assert_eq!(ours.coords.len(), me_coords.len(), "{dir:?}: voxel count");
    let me_index: HashMap<VoxelCoord, usize> =
        me_coords.iter().enumerate().map(|(i, &c)| (c, i)).collect();
    assert_eq!(
        me_index.len(),
        me_coords.len(),
        "{dir:?}: MinkowskiEngine coordinates unique"
    );
    // Same coordinate set, features within 1e-6.
    let mut ours_to_me = vec![0usize; ours.coords.len()];
    let mut worst = 0.0f32;
    for (i, c) in ours.coords.iter().enumerate() {
        let j = *me_index
            .get(c)
            .unwrap_or_else(|| panic!("{dir:?}: voxel {c:?} not in MinkowskiEngine's set"));
        ours_to_me[i] = j;
        for ch in 0..2 {
            let d = (ours.features[i][ch] - me_f[j * 2 + ch]).abs();
            worst = worst.max(d);
        }
    }
    assert!(
        worst <= 1e-6,
        "{dir:?}: averaged features differ by {worst}"
    );
    // Consistent point -> voxel maps.
    assert_eq!(me_p2v.len(), pts.len());
    let mut dropped = 0;
    for (i, (&ours_v, &me_v)) in ours.point_to_voxel.iter().zip(&me_p2v).enumerate() {
        if me_v < 0 {
            assert_eq!(
                ours_v, NO_VOXEL,
                "{dir:?}: point {i} dropped by MinkowskiEngine only"
            );
            dropped += 1;
        } else {
            assert_ne!(ours_v, NO_VOXEL, "{dir:?}: point {i} dropped by us only");
            assert_eq!(
                ours_to_me[ours_v as usize], me_v as usize,
                "{dir:?}: point {i} in another voxel"
            );
        }
    }
    let negative = ours
        .coords
        .iter()
        .filter(|c| c.x < 0 || c.y < 0 || c.z < 0)
        .count();
    println!(
        "{}: {} points, {} dropped, {} voxels ({} with a negative coordinate) at {v} m, max |dF| {worst:e}",
        dir.display(),
        pts.len(),
        dropped,
        ours.coords.len(),
        negative
    );
}

#[test]
fn voxelisation_equals_minkowski_on_fixtures() {
    let dirs = fixture_dirs();
    if dirs.is_empty() {
        eprintln!(
            "no MinkowskiEngine fixtures under tests/fixtures/minkowski yet: nothing compared"
        );
        return;
    }
    for d in &dirs {
        check_dir(d);
    }
}

/// On a real KITTI scan: half the coordinates are negative, and the f64 division puts a
/// point into a different voxel than an f32 division would somewhere in the scan; every point
/// of a voxel lies inside it.
#[test]
fn real_scan_negative_coordinates_floor_correctly() {
    let scan = trav_tests::data("semantickitti/sequences/00/velodyne/000000.bin");
    let bytes = std::fs::read(&scan).unwrap();
    let pts: Vec<Point> = bytes
        .chunks_exact(16)
        .map(|c| {
            let f = |k: usize| f32::from_le_bytes([c[k], c[k + 1], c[k + 2], c[k + 3]]);
            Point::new(f(0), f(4), f(8))
        })
        .collect();
    let feats: Vec<[f32; 2]> = pts.iter().map(|p| [p.z, 1.0]).collect();
    for v in [0.05f64, 0.2, 0.5] {
        let ours = voxelize_owned(&pts, &feats, v).unwrap();
        let neg = ours.coords.iter().filter(|c| c.x < 0).count();
        assert!(neg > ours.coords.len() / 10, "negative x voxels: {neg}");
        for (p, &vi) in pts.iter().zip(&ours.point_to_voxel) {
            let c = ours.coords[vi as usize];
            for (a, ci) in [(p.x, c.x), (p.y, c.y), (p.z, c.z)] {
                let q = f64::from(a) / v;
                assert!(
                    f64::from(ci) <= q && q < f64::from(ci) + 1.0,
                    "{a} / {v} in voxel {ci}"
                );
            }
        }
        // Averaged z of a voxel lies inside its z range (features averaged per voxel).
        for (c, f) in ours.coords.iter().zip(&ours.features) {
            let lo = f64::from(c.z) * v;
            assert!(f64::from(f[0]) >= lo - 1e-4 && f64::from(f[0]) < lo + v + 1e-4);
            assert_eq!(f[1], 1.0);
        }
        assert_eq!(ours.stats.voxelised as usize, pts.len());
    }
}
