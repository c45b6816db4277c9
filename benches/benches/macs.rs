//! MAC count of MinkUNet34C per voxel size on a bundled KITTI scan: the sum over the 63
//! convolutions of kernel-map pairs x C_in x C_out (`trav_host::reference::macs`). It prints
//! the counts and times the geometry build (levels + kernel maps) per voxel size.
//!
//! Points: `data/semantickitti/sequences/00/velodyne/000000.bin`, cropped to 45 m as preprocessing keeps them
//! (`trav_benches::kitti_points_in_crop`).
#![allow(missing_docs)] // criterion_group! generates an undocumented pub fn
#![allow(clippy::unwrap_used)] // a bench aborts on bad bundled data

use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;
use trav_core::model::MinkUNetConfig;
use trav_host::reference::{Geometry, macs, voxelize_owned};

const VOXELS: [f64; 5] = [0.05, 0.1, 0.2, 0.35, 0.5];

fn bench(c: &mut Criterion) {
    let pts = trav_benches::kitti_points_in_crop().unwrap();
    let feats = vec![[0.0f32; 2]; pts.len()];
    let cfg = MinkUNetConfig::MINKUNET34C;
    println!(
        "MinkUNet34C MACs on KITTI 00/000000 ({} points within 45 m):",
        pts.len()
    );
    println!("| voxel (m) | voxels L0 | L1 | L2 | L3 | L4 | GMACs |");
    println!("|---|---|---|---|---|---|---|");
    let mut group = c.benchmark_group("geometry");
    group.sample_size(10);
    for v in VOXELS {
        let vox = voxelize_owned(&pts, &feats, v).unwrap();
        let geom = Geometry::build(&vox.coords).unwrap();
        let m = macs(&cfg, &geom);
        println!(
            "| {v} | {} | {} | {} | {} | {} | {:.3} |",
            geom.len(0),
            geom.len(1),
            geom.len(2),
            geom.len(3),
            geom.len(4),
            m as f64 / 1e9
        );
        group.bench_function(format!("levels_and_kernel_maps_{v}m"), |b| {
            b.iter(|| Geometry::build(black_box(&vox.coords)).unwrap())
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
