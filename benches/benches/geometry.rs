//! The dry run against the run: `Engine::geometry` (preprocessing, voxelisation, the five
//! levels and every kernel map: what `trav_engine_geometry` does) and `Engine::run` (the same
//! and the int8 network) on the bundled SemanticKITTI 00/000000 scan (124,668 points) with the
//! compiled-in model, one thread, the CPU's fastest kernels, side by side in one run.
//!
//! `cargo bench -p trav-benches --bench geometry`
#![allow(missing_docs)] // criterion_group! generates an undocumented pub fn
#![allow(clippy::unwrap_used)] // a bench aborts on bad bundled data

use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;
use std::time::Duration;
use trav_core::engine::Engine;
use trav_core::preprocess::PreprocessConfig;
use trav_core::workspace::NetworkCapacity;
use trav_host::pipeline::{HostPreprocess, HostWorkspace};

fn bench(c: &mut Criterion) {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../data/semantickitti/sequences/00/velodyne/000000.bin"
    );
    let pts = trav_host::io::read_scan(std::path::Path::new(path))
        .unwrap()
        .points;
    let n = pts.len();
    let np = u32::try_from(n).unwrap();
    let model = &trav_core::weights::MODEL;
    let voxel = trav_core::weights::VOXEL_SIZE;
    let config = PreprocessConfig::default();
    let engine = Engine::new(model).unwrap();
    let mut ws = HostWorkspace::new(model.config, NetworkCapacity::new(np, np));
    let mut pre = HostPreprocess::for_points(n);
    let (mut probs, mut labels) = (vec![0u8; n], vec![0u8; n]);
    {
        let mut w = ws.workspace().unwrap();
        let (st, g) = engine
            .geometry(&pts, &config, &mut pre.buffers(), voxel, &mut w)
            .unwrap();
        println!(
            "kitti 00/000000: {} voxels per level {:?}, {} kernel-map pairs, isa {}",
            st.voxels.voxels,
            st.levels,
            g.pairs(),
            engine.kernels().isa()
        );
    }
    let mut group = c.benchmark_group("dry_run_kitti00_000000");
    group
        .sample_size(10)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(5));
    group.bench_function("geometry", |b| {
        b.iter(|| {
            let mut w = ws.workspace().unwrap();
            let r = engine.geometry(&pts, &config, &mut pre.buffers(), voxel, &mut w);
            black_box(r.map(|(st, _)| st).unwrap())
        })
    });
    group.bench_function("run", |b| {
        b.iter(|| {
            let mut w = ws.workspace().unwrap();
            let mut pb = pre.buffers();
            let r = engine.run(
                &pts,
                &config,
                &mut pb,
                voxel,
                &mut w,
                &mut probs,
                &mut labels,
            );
            black_box(r.unwrap())
        })
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
