//! Float MinkUNet34C forward time per voxel size on a bundled KITTI scan, with synthetic
//! weights (`trav_weights_gen::synthetic`, re-exported as `trav_host::synthetic`). Few samples: at 5 cm one forward pass takes
//! seconds. Geometry (levels, kernel maps) is built outside the timed loop; the forward pass
//! and `macs` are printed for GMAC/s.
#![allow(missing_docs)] // criterion_group! generates an undocumented pub fn
#![allow(clippy::unwrap_used)] // a bench aborts on bad bundled data

use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;
use std::time::Duration;
use trav_core::model::MinkUNetConfig;
use trav_host::reference::{FloatModel, Geometry, macs, voxelize_owned};
use trav_host::synthetic;

const VOXELS: [f64; 5] = [0.05, 0.1, 0.2, 0.35, 0.5];

fn bench(c: &mut Criterion) {
    let pts = trav_benches::kitti_points_in_crop().unwrap();
    // Plausible features: n_z-like constant, Z from z.
    let feats: Vec<[f32; 2]> = pts.iter().map(|p| [0.9, (p.z + 3.0) / 6.0]).collect();
    let cfg = MinkUNetConfig::MINKUNET34C;
    let model =
        FloatModel::from_checkpoint(cfg, &synthetic::synthetic_checkpoint(&cfg, 0)).unwrap();
    let mut group = c.benchmark_group("float_forward_34c");
    group
        .sample_size(10)
        .warm_up_time(Duration::from_millis(1))
        .measurement_time(Duration::from_secs(1));
    for v in VOXELS {
        let vox = voxelize_owned(&pts, &feats, v).unwrap();
        let geom = Geometry::build(&vox.coords).unwrap();
        let x = vox.feature_matrix();
        println!(
            "{v} m: {} voxels, {:.3} GMACs",
            geom.len(0),
            macs(&cfg, &geom) as f64 / 1e9
        );
        group.bench_function(format!("{v}m"), |b| {
            b.iter(|| {
                model
                    .forward(black_box(&geom), black_box(&x), false)
                    .unwrap()
            })
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
