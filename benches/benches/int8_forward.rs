//! The int8 MinkUNet34C forward pass (the compiled-in model, `trav_core::weights::MODEL`) on
//! the bundled SemanticKITTI 00/000000 scan at the model's voxel size: kernel maps, every
//! convolution, adds, concats, the sigmoid. Preprocessing and voxelisation run once outside
//! the timed loop. Prints the voxel count and the network's MACs (present neighbour pairs
//! only) so GMAC/s can be read off the median. The same pass with 16-bit activations (the
//! default's weights with `models/minkunet34c_v0.2-a16.calib.json`, quantised at start-up)
//! runs beside it on every instruction set at 1 thread (`a16/...`), and so do the 0.5 m
//! cards on the scan at 0.5 m (their weights, `minkunet34c_v0.2-r1`): int8, 16-bit
//! activations, and 16-bit weights and activations (`kitti_0.5m/{int8,a16,w16}/...`).
#![allow(missing_docs)] // criterion_group! generates an undocumented pub fn
#![allow(clippy::unwrap_used)] // a bench aborts on bad bundled data

use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;
use std::time::Duration;
use trav_core::engine::Engine;
use trav_core::preprocess::config::PreprocessConfig;
use trav_core::workspace::NetworkCapacity;
use trav_host::pipeline::HostWorkspace;
use trav_host::reference::{Geometry, macs, voxelize_owned};
use trav_host::threads::Threads;

fn bench(c: &mut Criterion) {
    let pts = trav_benches::kitti_points_in_crop().unwrap();
    let (features, _, _) =
        trav_host::pipeline::preprocess::preprocess(&pts, &PreprocessConfig::new()).unwrap();
    let voxel = trav_core::weights::VOXEL_SIZE;
    let vox = voxelize_owned(&pts, &features, voxel).unwrap();
    let model = &trav_core::weights::MODEL;
    let geom = Geometry::build(&vox.coords).unwrap();
    let gmacs = macs(&model.config, &geom) as f64 / 1e9;
    let n0 = vox.coords.len();
    println!("int8 forward at {voxel} m: {n0} voxels, {gmacs:.3} GMACs");
    let cap = NetworkCapacity::new(
        u32::try_from(pts.len()).unwrap(),
        u32::try_from(n0).unwrap(),
    );
    let mut hw = HostWorkspace::new(model.config, cap);
    let mut group = c.benchmark_group("int8_forward_34c");
    group
        .sample_size(10)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(5));
    // Every supported instruction set at 1 thread, and the best one at the machine's core
    // count, side by side in one run. TRAV_BENCH_ISA=avx2,portable limits the paths.
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let mut runs: Vec<_> = trav_benches::bench_kernels()
        .into_iter()
        .map(|k| (k, 1))
        .collect();
    if let Some(&(best, _)) = runs.last()
        && cores > 1
    {
        runs.push((best, cores));
    }
    for (kern, threads) in runs {
        let exec = Threads::new(threads);
        let engine = Engine::new(model)
            .unwrap()
            .with_executor(&exec)
            .with_kernels(kern);
        let isa = engine.kernels().isa();
        group.bench_function(format!("kitti_{voxel}m/{isa}/threads={threads}"), |b| {
            b.iter(|| {
                let mut ws = hw.workspace().unwrap();
                let p = engine
                    .forward_voxels(black_box(&vox.coords), black_box(&vox.features), &mut ws)
                    .unwrap();
                black_box(p.first().copied())
            })
        });
    }
    // 16-bit activations (the shipped weights, the shipped ranges widened 4x) at 0.2 m; and the
    // 0.5 m cards, int8, A16 and 16-bit weights and activations (W16), on the same scan at
    // 0.5 m: every instruction set at 1 thread.
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let vox05 = voxelize_owned(&pts, &features, 0.5).unwrap();
    let cap05 = NetworkCapacity::new(
        u32::try_from(pts.len()).unwrap(),
        u32::try_from(vox05.coords.len()).unwrap(),
    );
    println!(
        "at 0.5 m: {} voxels, {:.3} GMACs",
        vox05.coords.len(),
        macs(&model.config, &Geometry::build(&vox05.coords).unwrap()) as f64 / 1e9
    );
    // (row, weights, calibration) under models/: the default's weights for its A16 card,
    // the 0.5 m cards' (`minkunet34c_v0.2-r1`) for theirs.
    let (default, r1) = ("minkunet34c_v0.2", "minkunet34c_v0.2-r1");
    let quantised = [
        ("a16", default, "minkunet34c_v0.2-a16", &vox, cap),
        ("int8", r1, "minkunet34c_v0.5", &vox05, cap05),
        ("a16", r1, "minkunet34c_v0.5-a16", &vox05, cap05),
        ("w16", r1, "minkunet34c_v0.5-w16", &vox05, cap05),
    ];
    for (name, weights, calib, v, cap) in quantised {
        let plan = trav_weights_gen::quantize::load_plan_with(
            &root.join(format!("models/{weights}.safetensors")),
            Some(&root.join(format!("models/{calib}.calib.json"))),
        )
        .unwrap();
        let hm = trav_host::int8::HostModel::new(plan);
        let convs = hm.convs();
        let m = hm.model(&convs);
        let mut hwq = HostWorkspace::new(m.config, cap);
        let at = if std::ptr::eq(v, &vox) { voxel } else { 0.5 };
        for kern in trav_benches::bench_kernels() {
            let engine = Engine::new(&m).unwrap().with_kernels(kern);
            let isa = engine.kernels().isa();
            group.bench_function(format!("kitti_{at}m/{name}/{isa}/threads=1"), |b| {
                b.iter(|| {
                    let mut ws = hwq.workspace().unwrap();
                    let p = engine
                        .forward_voxels(black_box(&v.coords), black_box(&v.features), &mut ws)
                        .unwrap();
                    black_box(p.first().copied())
                })
            });
        }
    }
    group.finish();
    // The geometry alone: levels and every kernel map (k5 and k3 sub-manifold, k2 down and
    // up), the serial part of a forward pass.
    let mut maps = c.benchmark_group("kernel_maps_34c");
    maps.sample_size(10)
        .warm_up_time(Duration::from_millis(300))
        .measurement_time(Duration::from_secs(3));
    maps.bench_function(format!("kitti_{voxel}m"), |b| {
        b.iter(|| Geometry::build(black_box(&vox.coords)).unwrap())
    });
    maps.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
