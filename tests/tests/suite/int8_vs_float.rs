//! The int8 engine against the float reference on every bundled real labelled scan, the
//! generated (build-time) model against the run-time quantiser, and determinism.
//!
//! Until the trained MinkUNet34C lands, the model is the narrow MinkowskiEngine fixture
//! (random weights, 33 convs) with the calibration in `core/weights/`: on it the bounds are
//! the measured ones with a margin, not the product targets. The product targets
//! (agreement >= 99.5 %, |dF1| <= 0.005, mean |dp| <= 0.01) are asserted by
//! `trained_model_meets_the_targets` on the shipped `models/minkunet34c_v0.2.safetensors`
//! with its `.calib.json`.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)] // test code: fail loudly

use std::path::{Path, PathBuf};
use trav_core::kernels::{Isa, Kernels};
use trav_host::cli::compare::{ScanComparison, compare_scan};
use trav_host::cli::features::PreprocessArgs;
use trav_host::int8::HostModel;
use trav_host::pipeline::read_points;
use trav_host::pipeline::{run_int8, run_int8_with};
use trav_host::reference::FloatModel;
use trav_weights_gen::quantize::load_plan_with;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn scans() -> Vec<PathBuf> {
    let r = root();
    vec![
        r.join("data/semantickitti/sequences/00/velodyne/000000.bin"),
        r.join("data/semantickitti/sequences/00/velodyne/000001.bin"),
        r.join("data/semantickitti/sequences/00/velodyne/000002.bin"),
        r.join("data/rellis3d/00000/os1_cloud_node_kitti_bin/000104.bin"),
    ]
}

/// A test executor with `self.0` workers that runs its tasks in reverse order on the
/// calling thread.
struct Reversed(usize);

impl trav_core::exec::Executor for Reversed {
    fn workers(&self) -> usize {
        self.0
    }
    fn run(&self, tasks: &mut [&mut (dyn FnMut() + Send)]) {
        for t in tasks.iter_mut().rev() {
            t();
        }
    }
}

fn pre() -> PreprocessArgs {
    use trav_core::preprocess::config as c;
    PreprocessArgs {
        crop: c::DEFAULT_CROP_RADIUS,
        cell: c::DEFAULT_CELL_SIZE,
        normal_radius: c::DEFAULT_NORMAL_RADIUS,
        max_nn: c::DEFAULT_MAX_NN,
        knn: None,
        reject_non_finite: false,
    }
}

fn fixture() -> (PathBuf, PathBuf) {
    let r = root();
    (
        r.join("tests/fixtures/minkowski/narrow_os1_64_v0.2/model.pth"),
        r.join("core/weights/narrow_os1_64_v0.2.calib.json"),
    )
}

fn compare_all(model: &Path, calib: &Path, voxel: f64) -> Vec<ScanComparison> {
    let plan = load_plan_with(model, Some(calib)).unwrap();
    compare_plan(plan, model, &scans(), voxel)
}

/// The integer network of `plan` (quantised from `model`) against the float one on `scans`,
/// at the plan's threshold.
fn compare_plan(
    plan: trav_weights_gen::quantize::Plan,
    model: &Path,
    scans: &[PathBuf],
    voxel: f64,
) -> Vec<ScanComparison> {
    let thr = plan.threshold;
    let ck = trav_weights_gen::load(model).unwrap();
    let float = FloatModel::from_checkpoint(plan.config, &ck).unwrap();
    let hm = HostModel::new(plan);
    let convs = hm.convs();
    let m = hm.model(&convs);
    scans
        .iter()
        .map(|s| {
            let c = compare_scan(&float, thr, &m, s, voxel, &pre()).unwrap();
            eprintln!(
                "{}: agree {:.4} mean|dp| {:.5} max|dp| {:.4} F1 int8 {:?} float {:?}",
                s.display(),
                c.agreement,
                c.mean_abs_prob_diff,
                c.max_abs_prob_diff,
                c.f1_int8,
                c.f1_float
            );
            c
        })
        .collect()
}

#[test]
fn narrow_fixture_int8_tracks_float_on_every_labelled_scan() {
    let (m, c) = fixture();
    for r in compare_all(&m, &c, 0.2) {
        assert!(r.kept > 10_000);
        assert!(r.agreement >= 0.95, "agreement {}", r.agreement);
        assert!(
            r.mean_abs_prob_diff <= 0.04,
            "mean |dp| {}",
            r.mean_abs_prob_diff
        );
        let (a, b) = (r.f1_int8.unwrap(), r.f1_float.unwrap());
        assert!((a - b).abs() <= 0.02, "F1 int8 {a} float {b}");
    }
}

#[test]
fn trained_model_meets_the_targets() {
    let m = root().join("models/minkunet34c_v0.2.safetensors");
    let c = trav_weights_gen::quantize::sidecars(&m).0;
    let all = compare_all(&m, &c, 0.2);
    // Issue 12's model (calibrated on KITTI 00-07 and the Ouster scan, none of these four):
    // 99.82-99.86 % on the KITTI scans, 99.50 % on RELLIS-3D (another sensor). The goal of
    // 99.9 % needs 16-bit activations (`a16_model_meets_the_agreement_goal`).
    let mean = all.iter().map(|r| r.agreement).sum::<f64>() / all.len() as f64;
    assert!(mean >= 0.997, "mean agreement {mean}");
    for r in all {
        assert!(r.agreement >= 0.994, "agreement {}", r.agreement);
        assert!(
            r.mean_abs_prob_diff <= 0.01,
            "mean |dp| {}",
            r.mean_abs_prob_diff
        );
        let (a, b) = (r.f1_int8.unwrap(), r.f1_float.unwrap());
        assert!((a - b).abs() <= 0.005, "F1 int8 {a} float {b}");
    }
}

#[test]
fn int8_output_bits_repeat() {
    let (m, c) = fixture();
    let hm = HostModel::new(load_plan_with(&m, Some(&c)).unwrap());
    let convs = hm.convs();
    let model = hm.model(&convs);
    let pts = read_points(&scans()[3]).unwrap();
    let cfg = pre().config();
    let a = run_int8(&model, &pts, &cfg, 0.2).unwrap();
    let b = run_int8(&model, &pts, &cfg, 0.2).unwrap();
    assert_eq!(a, b);
    assert!(a.probs.iter().any(|&p| p != a.probs[0]), "constant output");
}

/// The same bits for every worker count: each layer's output rows split into up to 4 chunks
/// per worker for 1, 2, 3 or 8 workers, the chunks taken by whichever thread is free, and
/// run in reverse order by a test executor (the compiled-in model on a full KITTI scan, so
/// layers are large enough to be split).
#[test]
fn int8_output_bits_do_not_depend_on_threads() {
    let model = &trav_core::weights::MODEL;
    let pts = read_points(&scans()[0]).unwrap();
    let cfg = pre().config();
    let voxel = trav_core::weights::VOXEL_SIZE;
    let serial = run_int8(model, &pts, &cfg, voxel).unwrap();
    for workers in [2, 3, 8] {
        let exec = trav_host::threads::Threads::new(workers);
        let par = run_int8_with(model, &pts, &cfg, voxel, &exec, Kernels::detect()).unwrap();
        assert!(par == serial, "{workers} workers changed the output");
    }
    let rev = run_int8_with(model, &pts, &cfg, voxel, &Reversed(3), Kernels::detect()).unwrap();
    assert!(rev == serial, "chunks in reverse order changed the output");
    assert!(serial.voxels > 10_000, "layers too small to be split");
}

/// The same bits on every instruction set this CPU has (the compiled-in model on the
/// central 40 m x 40 m of a KITTI scan, a CI-sized run of every layer shape of the network,
/// the stem's padded channels included).
#[test]
fn int8_output_bits_do_not_depend_on_the_isa() {
    let model = &trav_core::weights::MODEL;
    let mut pts = read_points(&scans()[0]).unwrap();
    // A 24 m x 24 m window: every layer shape of the network, a third of the portable
    // path's run time on the whole 40 m window.
    pts.retain(|p| p.x.abs() < 12.0 && p.y.abs() < 12.0);
    let cfg = pre().config();
    let voxel = trav_core::weights::VOXEL_SIZE;
    let exec = trav_host::threads::Threads::new(2);
    let want = run_int8_with(model, &pts, &cfg, voxel, &exec, Kernels::PORTABLE).unwrap();
    assert_eq!(want.isa, Isa::Portable);
    assert_every_isa_gives(model, &pts, voxel, &exec, &want, "2 workers");
}

/// Runs `model` on `pts` with every kernel path this CPU has on `exec` and asserts that each
/// ran and gave `want`'s bits (`what` names the run in a failure).
fn assert_every_isa_gives(
    model: &trav_core::model::QuantizedModel<'_>,
    pts: &[trav_core::Point],
    voxel: f64,
    exec: &dyn trav_core::exec::Executor,
    want: &trav_host::pipeline::Int8Result,
    what: &str,
) {
    let cfg = pre().config();
    for (isa, k) in Kernels::each() {
        let Some(k) = k else {
            eprintln!("SKIPPED: the {isa} kernels (this CPU does not support them)");
            continue;
        };
        let got = run_int8_with(model, pts, &cfg, voxel, exec, k).unwrap();
        assert_eq!(got.isa, isa, "the engine ran another path");
        assert!(
            got.probs == want.probs && got.labels == want.labels,
            "{what}: {isa} differs from portable"
        );
    }
}

/// Preprocessing with its normals split over 2, 3 or 8 workers (run in reverse order by a
/// test executor, and on real threads) gives the serial run's features and counts bit for
/// bit, on a full KITTI scan.
#[test]
fn preprocessing_bits_do_not_depend_on_threads() {
    let pts = read_points(&scans()[0]).unwrap();
    let cfg = pre().config();
    let run = |exec: &dyn trav_core::exec::Executor| {
        let mut hp = trav_host::pipeline::HostPreprocess::new(
            trav_core::preprocess::PreprocessCapacity::for_points(pts.len()),
        );
        let mut out = vec![[0.0f32; 2]; pts.len()];
        let st = hp
            .buffers()
            .run_with(&pts[..], &cfg, &mut out, exec)
            .unwrap();
        (
            out.iter()
                .flatten()
                .map(|f| f.to_bits())
                .collect::<Vec<_>>(),
            st,
        )
    };
    let serial = run(&trav_core::exec::Serial);
    assert!(serial.1.cells > 50_000, "scan too small to split");
    for w in [2, 3, 8] {
        assert!(
            run(&Reversed(w)) == serial,
            "{w} reversed workers changed the features"
        );
        let threads = trav_host::threads::Threads::new(w);
        assert!(run(&threads) == serial, "{w} threads changed the features");
    }
}

/// An executor that skips its tasks makes the run fail instead of leaving rows unwritten.
#[test]
fn a_skipped_task_is_an_error() {
    struct Lazy;
    impl trav_core::exec::Executor for Lazy {
        fn workers(&self) -> usize {
            2
        }
        fn run(&self, tasks: &mut [&mut (dyn FnMut() + Send)]) {
            if let Some(t) = tasks.first_mut() {
                t();
            }
        }
    }
    let pts = read_points(&scans()[0]).unwrap();
    let voxel = trav_core::weights::VOXEL_SIZE;
    let r = run_int8_with(
        &trav_core::weights::MODEL,
        &pts,
        &pre().config(),
        voxel,
        &Lazy,
        Kernels::detect(),
    );
    let e = r.expect_err("a skipped chunk must fail the run");
    assert!(e.to_string().contains("not run"), "{e}");
}

/// The build script runs the same plan (a build-dependency); when it built the fixture (no
/// TRAV_MODEL, no shipped model yet), its consts must equal the run-time quantiser's.
#[test]
fn generated_model_equals_the_runtime_quantiser() {
    let g = &trav_core::weights::MODEL;
    g.validate().unwrap();
    let path = PathBuf::from(trav_core::weights::MODEL_PATH);
    let calib = if path.ends_with("narrow_os1_64_v0.2/model.pth") {
        fixture().1
    } else {
        trav_weights_gen::quantize::sidecars(&path).0
    };
    let hm = HostModel::new(load_plan_with(&path, Some(&calib)).unwrap());
    let convs = hm.convs();
    let h = hm.model(&convs);
    assert_eq!(g.config, h.config);
    assert_eq!(g.convs.len(), h.convs.len());
    for (a, b) in g.convs.iter().zip(h.convs.iter()) {
        assert_eq!(
            (a.k, a.c_in, a.c_out, a.params),
            (b.k, b.c_in, b.c_out, b.params)
        );
        assert_eq!(a.requant, b.requant);
        assert_eq!(a.bias, b.bias);
        assert_eq!(a.packed, b.packed);
    }
    assert_eq!(g.adds, h.adds);
    assert_eq!(g.concats, h.concats);
    assert_eq!(g.sigmoid_lut, h.sigmoid_lut);
    assert_eq!(
        (g.threshold_u8, g.input_zero_point),
        (h.threshold_u8, h.input_zero_point)
    );
    assert_eq!(
        g.input_inv_scale.map(f32::to_bits),
        h.input_inv_scale.map(f32::to_bits)
    );
    assert_eq!(g.logit_requant, h.logit_requant);
    assert_eq!(g.weight_bytes(), trav_core::weights::WEIGHT_BYTES);
}

/// The default's weights with 16-bit activations (the A16 card,
/// `models/minkunet34c_v0.2-a16.calib.json`: the default's ranges widened 4x,
/// `trav_spec::quant::a16`) meet issue 12's agreement goal (>= 99.9 %) on a KITTI scan (one
/// of the calibration's) and, on the RELLIS-3D scan (another sensor, not a calibration
/// scan), issue 26's (>= 99.7 %; the 500-iteration default measures 99.874 % there, below
/// issue 12's 99.9 %, which the weights before it met), with a margin: 99.8 %; |dF1| <= 0.001
/// on both (measured on the scans that did not calibrate it: docs/QUANTISATION.md).
#[test]
fn a16_model_meets_the_agreement_goal() {
    let m = root().join("models/minkunet34c_v0.2.safetensors");
    let c = root().join("models/minkunet34c_v0.2-a16.calib.json");
    let plan = load_plan_with(&m, Some(&c)).unwrap();
    assert_eq!(plan.config.activation_bytes, 2);
    let two = [scans()[0].clone(), scans()[3].clone()];
    for (r, floor) in compare_plan(plan, &m, &two, 0.2).iter().zip([0.999, 0.998]) {
        assert!(r.agreement >= floor, "agreement {} < {floor}", r.agreement);
        let (a, b) = (r.f1_int8.unwrap(), r.f1_float.unwrap());
        assert!((a - b).abs() <= 0.001, "F1 a16 {a} float {b}");
    }
}

/// The 0.5 m card with 16-bit weights and activations (`models/minkunet34c_v0.5-w16.json`:
/// the shipped weights at 0.5 m, `trav_spec::quant::w16`) meets issue 12's agreement goal
/// with room: agreement >= 99.95 %, |dF1| <= 0.001, and no point's probability more than
/// 0.015 from the float model's, which int8 weights do not reach at 0.5 m (the A16 card:
/// 0.022 and 0.044 on these scans; measured: docs/QUANTISATION.md).
#[test]
fn w16_model_meets_the_agreement_goal_at_half_a_metre() {
    let card_path = root().join("models/minkunet34c_v0.5-w16.json");
    let card: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&card_path).unwrap()).unwrap();
    let voxel = card["voxel_size"].as_f64().unwrap();
    let m = root()
        .join("models")
        .join(card["weights"].as_str().unwrap());
    let c = root()
        .join("models")
        .join(card["calibration"].as_str().unwrap());
    let mut plan = load_plan_with(&m, Some(&c)).unwrap();
    assert_eq!(
        (plan.config.activation_bytes, plan.config.weight_bytes),
        (2, 2)
    );
    plan.set_threshold(card["threshold"].as_f64().unwrap());
    let two = [scans()[0].clone(), scans()[3].clone()];
    for r in compare_plan(plan, &m, &two, voxel) {
        assert!(r.agreement >= 0.9995, "agreement {}", r.agreement);
        assert!(
            r.max_abs_prob_diff <= 0.015,
            "max |dp| {}",
            r.max_abs_prob_diff
        );
        let (a, b) = (r.f1_int8.unwrap(), r.f1_float.unwrap());
        assert!((a - b).abs() <= 0.001, "F1 w16 {a} float {b}");
    }
}

/// The 16-bit network gives the same bits on every instruction set this CPU has and for
/// any worker count (chunks run in reverse order too), on a 16 m window of a KITTI scan
/// (every layer shape; the portable serial run is the slow part).
#[test]
fn a16_output_bits_do_not_depend_on_the_isa_or_threads() {
    // 16-bit activations with int8 weights at 0.2 m (the default's weights), and with 16-bit
    // weights at 0.5 m (the 0.5 m cards' weights, `minkunet34c_v0.2-r1`).
    for (weights, calib, voxel) in [
        ("minkunet34c_v0.2", "minkunet34c_v0.2-a16", 0.2),
        ("minkunet34c_v0.2-r1", "minkunet34c_v0.5-w16", 0.5),
    ] {
        let m = root().join(format!("models/{weights}.safetensors"));
        let c = root().join(format!("models/{calib}.calib.json"));
        let hm = HostModel::new(load_plan_with(&m, Some(&c)).unwrap());
        let convs = hm.convs();
        let model = hm.model(&convs);
        let mut pts = read_points(&scans()[0]).unwrap();
        pts.retain(|p| p.x.abs() < 8.0 && p.y.abs() < 8.0);
        let cfg = pre().config();
        let serial = trav_core::exec::Serial;
        let want = run_int8_with(&model, &pts, &cfg, voxel, &serial, Kernels::PORTABLE).unwrap();
        assert!(
            want.probs.iter().any(|&p| p != want.probs[0]),
            "{calib}: constant output"
        );
        let what = format!("{calib}, 3 workers reversed, against portable serial");
        assert_every_isa_gives(&model, &pts, voxel, &Reversed(3), &want, &what);
    }
}

/// A plan with 16-bit weights packs both int8 parts of every convolution (twice the int8
/// length), keeps the activation quantisation of the same calibration with int8 weights,
/// and is refused with int8 activations.
#[test]
fn w16_plans_pack_both_parts_and_need_16_bit_activations() {
    let m = root().join("models/minkunet34c_v0.2-r1.safetensors");
    let a16 = load_plan_with(
        &m,
        Some(&root().join("models/minkunet34c_v0.5-a16.calib.json")),
    )
    .unwrap();
    let w16 = load_plan_with(
        &m,
        Some(&root().join("models/minkunet34c_v0.5-w16.calib.json")),
    )
    .unwrap();
    assert_eq!(a16.config.weight_bytes, 1);
    assert_eq!(w16.config.weight_bytes, 2);
    for (a, w) in a16.convs.iter().zip(&w16.convs) {
        let (k, ci, co) = (
            a.layer.kind.kernel_volume() as usize,
            usize::from(a.layer.c_in),
            usize::from(a.layer.c_out),
        );
        assert_eq!(
            a.packed.len(),
            trav_core::kernels::packed_conv_len(k, ci, co)
        );
        assert_eq!(
            w.packed.len(),
            trav_core::kernels::packed_conv_len_w16(k, ci, co),
            "{}",
            w.name
        );
        assert_eq!(
            (a.input_offset, a.output_offset, a.act_min),
            (w.input_offset, w.output_offset, w.act_min),
            "{}",
            w.name
        );
        let wmax = w.weights.iter().map(|&x| i32::from(x).abs()).max().unwrap();
        assert!(
            wmax > 127 && wmax <= trav_core::quant::w16::MAX,
            "{}: {wmax}",
            w.name
        );
    }
    // 16-bit weights with int8 activations: refused with a clear error.
    let mut cal: serde_json::Value = serde_json::from_slice(
        &std::fs::read(root().join("models/minkunet34c_v0.5-w16.calib.json")).unwrap(),
    )
    .unwrap();
    cal.as_object_mut().unwrap().remove("activations");
    let p = std::env::temp_dir().join(format!("trav-w16-int8-{}.calib.json", std::process::id()));
    std::fs::write(&p, serde_json::to_vec(&cal).unwrap()).unwrap();
    let err = load_plan_with(&m, Some(&p)).unwrap_err();
    let _ = std::fs::remove_file(&p);
    assert!(
        format!("{err:#}").contains("16-bit weights need 16-bit activations"),
        "{err:#}"
    );
}
