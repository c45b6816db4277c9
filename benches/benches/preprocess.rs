//! Preprocessing of a real HDL-64 scan (SemanticKITTI 00/000000, 124,668 points), step by
//! step and whole, single-threaded.
//!
//! `cargo bench -p trav-benches --bench preprocess -- --warm-up-time 1 --measurement-time 5`
//!
//! Open3D 0.20 on one thread takes about 0.9-1.2 s for the same steps
//! (`tools/reference/bench_open3d.py`).
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;
use std::path::PathBuf;
use trav_core::point::StridedPoints;
use trav_core::preprocess::{PreprocessConfig, preprocess};
use trav_host::pipeline::HostPreprocess;

fn scan_path() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join("data/semantickitti/sequences/00/velodyne/000000.bin")
}

fn bench(c: &mut Criterion) {
    let bytes = std::fs::read(scan_path()).unwrap();
    let points = trav_host::io::read_scan(&scan_path()).unwrap().points;
    let n = points.len();
    let config = PreprocessConfig::new();
    let mut host = HostPreprocess::for_points(n);
    let mut out = vec![[0.0f32; 2]; n];

    // State each step starts from: the previous steps already run once.
    let mut b = host.buffers();
    let crop = b.crop(&points[..], &config).unwrap();
    let cells = b.downsample(&points[..], &config, &crop).unwrap();
    b.normals(&config, &crop, cells).unwrap();

    let mut g = c.benchmark_group("preprocess_kitti00_000000");
    g.sample_size(20);
    g.bench_function("crop", |bn| {
        bn.iter(|| black_box(b.crop(&points[..], &config).unwrap()))
    });
    g.bench_function("downsample_3cm", |bn| {
        bn.iter(|| black_box(b.downsample(&points[..], &config, &crop).unwrap()))
    });
    g.bench_function("normals_hybrid_0.15_40", |bn| {
        bn.iter(|| black_box(b.normals(&config, &crop, cells).unwrap()))
    });
    let knn = PreprocessConfig::paper_knn();
    g.bench_function("normals_knn_6", |bn| {
        bn.iter(|| black_box(b.normals(&knn, &crop, cells).unwrap()))
    });
    b.normals(&config, &crop, cells).unwrap();
    g.bench_function("features", |bn| {
        bn.iter(|| b.features(&points[..], &crop, black_box(&mut out)).unwrap())
    });
    g.bench_function("pipeline", |bn| {
        bn.iter(|| black_box(preprocess(&points[..], &config, &mut b, &mut out).unwrap()))
    });
    let view = StridedPoints::kitti(&bytes).unwrap();
    g.bench_function("pipeline_strided_bin", |bn| {
        bn.iter(|| black_box(preprocess(&view, &config, &mut b, &mut out).unwrap()))
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
