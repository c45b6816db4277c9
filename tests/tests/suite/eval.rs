//! `trav eval` (`trav_host::eval`): metrics and PR curves against scikit-learn on the fixed
//! arrays of `tests/fixtures/eval/` (expected values written by
//! `tools/eval/sklearn_reference.py`), outputs written and read back, the evaluation over the
//! bundled SemanticKITTI and RELLIS-3D scans, a parallel run equal to a serial one, and a
//! baseline column from a predictions index.
//!
//! The network is the random-weight narrow fixture (`tests/fixtures/minkowski/narrow_os1_64_v0.2`):
//! its metrics mean nothing, but every stage runs.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use serde_json::Value;
use std::path::{Path, PathBuf};
use trav_host::eval::metrics::Confusion;
use trav_host::eval::pr::precision_recall_curve;
use trav_host::eval::{
    BaselineEngine, Engine, EvalOptions, Evaluation, FloatEngine, codes, evaluate, plots, report,
};
use trav_host::io::{LabelMap, SequenceFilter, read_labels, read_scan, walk};

fn narrow_model() -> PathBuf {
    trav_tests::fixture("minkowski/narrow_os1_64_v0.2/model.pth")
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("trav-eval-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn close(a: f64, b: f64, what: &str) {
    assert!((a - b).abs() <= 1e-12, "{what}: {a} vs sklearn {b}");
}

fn f64s(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

#[test]
fn metrics_and_pr_curves_equal_sklearn() {
    let arrays: Value = serde_json::from_str(
        &std::fs::read_to_string(trav_tests::fixture("eval/arrays.json")).unwrap(),
    )
    .unwrap();
    let expected: Value = serde_json::from_str(
        &std::fs::read_to_string(trav_tests::fixture("eval/expected_sklearn.json")).unwrap(),
    )
    .unwrap();
    let cases = expected["cases"].as_object().unwrap();
    assert!(cases.len() >= 5);
    for (name, e) in cases {
        let a = &arrays[name.as_str()];
        let targets: Vec<bool> = a["targets"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_u64().unwrap() == 1)
            .collect();
        let scores: Vec<f32> = f64s(&a["scores"]).iter().map(|&v| v as f32).collect();
        let thr = e["threshold"].as_f64().unwrap() as f32;
        let pred: Vec<bool> = scores.iter().map(|&s| s >= thr).collect();
        let c = Confusion::from_slices(&targets, &pred);
        assert_eq!(
            [c.tp, c.fp, c.tn, c.fn_],
            ["tp", "fp", "tn", "fn"].map(|k| e[k].as_u64().unwrap()),
            "{name}: confusion"
        );
        let m = c.metrics();
        for (k, v) in [
            ("precision", m.precision),
            ("recall", m.recall),
            ("f1", m.f1),
            ("accuracy", m.accuracy),
            ("iou_traversable", m.iou_traversable),
            ("mean_iou", m.mean_iou),
        ] {
            close(v, e[k].as_f64().unwrap(), &format!("{name}: {k}"));
        }
        let curve = precision_recall_curve(&targets, &scores);
        let (ep, er, et) = (
            f64s(&e["pr_precision"]),
            f64s(&e["pr_recall"]),
            f64s(&e["pr_thresholds"]),
        );
        // serde_json's default float parsing may land one float64 ulp off the written value.
        assert_eq!(curve.thresholds.len(), et.len(), "{name}: thresholds");
        for (i, (a, b)) in curve.thresholds.iter().zip(&et).enumerate() {
            close(*a, *b, &format!("{name}: thresholds[{i}]"));
        }
        assert_eq!(curve.precision.len(), ep.len(), "{name}: precision length");
        assert_eq!(curve.recall.len(), er.len(), "{name}: recall length");
        for (i, (a, b)) in curve.precision.iter().zip(&ep).enumerate() {
            close(*a, *b, &format!("{name}: precision[{i}]"));
        }
        for (i, (a, b)) in curve.recall.iter().zip(&er).enumerate() {
            close(*a, *b, &format!("{name}: recall[{i}]"));
        }
        let best = curve.best_f1().unwrap();
        close(best.threshold, e["best_threshold"].as_f64().unwrap(), name);
        close(best.f1, e["best_f1"].as_f64().unwrap(), name);
        if let Some(ap) = e.get("average_precision").and_then(Value::as_f64) {
            close(
                curve.average_precision(),
                ap,
                &format!("{name}: average precision"),
            );
        }
    }
}

fn png_size(path: &Path) -> (u32, u32) {
    let b = std::fs::read(path).unwrap();
    assert_eq!(
        &b[..8],
        b"\x89PNG\r\n\x1a\n",
        "{}: PNG signature",
        path.display()
    );
    assert_eq!(&b[12..16], b"IHDR");
    let w = u32::from_be_bytes([b[16], b[17], b[18], b[19]]);
    let h = u32::from_be_bytes([b[20], b[21], b[22], b[23]]);
    (w, h)
}

fn kitti() -> (Vec<trav_host::io::ScanEntry>, LabelMap) {
    let entries = walk(&trav_tests::data("semantickitti"), &SequenceFilter::all()).unwrap();
    assert_eq!(entries.len(), 3);
    (entries, LabelMap::for_dataset("semantickitti").unwrap())
}

fn float_engine() -> FloatEngine {
    FloatEngine::load(&narrow_model(), 0.2, 0.5, Default::default()).unwrap()
}

fn opts(jobs: usize, out: Option<PathBuf>) -> EvalOptions {
    EvalOptions {
        rotation_step_deg: 90.0,
        rotation_scans: 2,
        jobs,
        out,
        ..EvalOptions::default()
    }
}

fn same(a: &Evaluation, b: &Evaluation) {
    assert_eq!(
        serde_json::to_value(a).unwrap(),
        serde_json::to_value(b).unwrap()
    );
    for (x, y) in a.summary.iter().zip(&b.summary) {
        assert_eq!(x.pr.pooled_hist, y.pr.pooled_hist);
        assert_eq!(x.pr.mean_curve_f1, y.pr.mean_curve_f1);
    }
}

#[test]
fn parallel_run_equals_serial_run() {
    let (entries, map) = kitti();
    let e = float_engine();
    let engines: [&dyn Engine; 1] = [&e];
    let serial = evaluate(&entries, &map, &engines, &opts(1, None)).unwrap();
    let parallel = evaluate(&entries, &map, &engines, &opts(3, None)).unwrap();
    same(&serial, &parallel);
    assert_eq!(serial.scans, 3);
    assert_eq!(serial.per_scan.len(), 3);
    let frames: Vec<&str> = serial.per_scan.iter().map(|r| r.frame.as_str()).collect();
    assert_eq!(frames, ["000000", "000001", "000002"]);
    let rot = serial.summary[0].rotation.as_ref().unwrap();
    assert_eq!(rot.angles_deg, vec![0.0, 90.0, 180.0, 270.0]);
    assert_eq!(rot.scans, 2);
    // Angle 0 is the unrotated scan: its metrics are the per-scan mean of the first two scans.
    let m0 =
        trav_host::eval::metrics::Metrics::mean(serial.per_scan.iter().take(2).map(|r| &r.metrics));
    assert_eq!(rot.per_scan_mean[0], m0);
    // Pooled counts are the sum of the per-scan counts.
    let s = &serial.summary[0];
    let sum = serial
        .per_scan
        .iter()
        .fold(Confusion::default(), |a, r| a.merged(r.confusion));
    assert_eq!(s.confusion, sum);
    assert_eq!(s.counts.scored, sum.total());
    let band_total: u64 = s.bands.iter().map(|b| b.confusion.total()).sum();
    assert_eq!(band_total, sum.total());
}

#[test]
fn outputs_are_written_and_read_back() {
    let (entries, map) = kitti();
    let out = tmp("outputs");
    let e = float_engine();
    let engines: [&dyn Engine; 1] = [&e];
    let mut o = opts(2, Some(out.clone()));
    o.ply_scans = 2;
    let ev = evaluate(&entries[..2], &map, &engines, &o).unwrap();
    let run = report::RunInfo {
        dataset: "semantickitti".into(),
        root: "data/semantickitti".into(),
        sequences: vec![],
        model: narrow_model().display().to_string(),
        voxel: 0.2,
        threshold: 0.5,
        baseline: None,
        version: "test".into(),
    };
    let table = report::Table1Row::from_evaluation(&ev, "narrow", 0.2);
    report::write_all(&out, &run, &ev, &table).unwrap();
    let pngs = plots::write_all(&ev, &out).unwrap();
    assert_eq!(pngs.len(), 3);
    for p in &pngs {
        assert_eq!(
            png_size(p),
            (plots::PLOT_W, plots::PLOT_H),
            "{}",
            p.display()
        );
    }
    let bev = out.join("bev/00_000000_float.png");
    assert_eq!(
        png_size(&bev),
        (
            trav_host::eval::bev::BEV_SIZE,
            trav_host::eval::bev::BEV_SIZE + trav_host::eval::bev::BEV_STRIPS
        )
    );
    assert!(!out.join("bev/00_000001_float.png").exists());
    // JSON parses with the expected keys and agrees with the in-memory numbers.
    let j: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("eval.json")).unwrap()).unwrap();
    for k in [
        "run",
        "conventions",
        "engines",
        "summary",
        "per_scan",
        "distance",
        "table1",
        "rotation_angles_deg",
    ] {
        assert!(j.get(k).is_some(), "eval.json lacks {k}");
    }
    let s = &j["summary"][0];
    for k in [
        "per_scan_mean",
        "pooled",
        "confusion",
        "counts",
        "pr",
        "bands",
        "rotation",
    ] {
        assert!(s.get(k).is_some(), "summary lacks {k}");
    }
    for k in Metrics::NAMES {
        assert!(
            s["per_scan_mean"].get(k).is_some(),
            "per_scan_mean lacks {k}"
        );
    }
    assert_eq!(s["pooled"]["f1"].as_f64().unwrap(), ev.summary[0].pooled.f1);
    assert_eq!(s["bands"].as_array().unwrap().len(), 4);
    assert_eq!(j["per_scan"].as_array().unwrap().len(), 2);
    // CSVs: a header and one row per scan.
    let csv = std::fs::read_to_string(out.join("per_scan.csv")).unwrap();
    assert_eq!(csv.lines().count(), 3);
    assert!(csv.starts_with("engine,sequence,frame,"));
    let pooled = std::fs::read_to_string(out.join("pr_pooled_float.csv")).unwrap();
    assert_eq!(
        pooled.lines().count(),
        1 + trav_host::eval::POOLED_GRID_BINS
    );
    for f in [
        "summary.csv",
        "rotation.csv",
        "distance_bands.csv",
        "distance_density.csv",
        "table1.csv",
        "pr_mean_float.csv",
    ] {
        assert!(
            std::fs::read_to_string(out.join(f))
                .unwrap()
                .lines()
                .count()
                > 1,
            "{f}"
        );
    }
    // PLY: the points and labels of the scan, read back with the scan reader.
    for (i, entry) in entries[..2].iter().enumerate() {
        let ply = out.join(format!("ply/00_{}_float.ply", entry.frame));
        let back = read_scan(&ply).unwrap();
        let orig = read_scan(&entry.scan).unwrap();
        assert_eq!(back.points.len(), orig.points.len());
        assert!(
            back.points
                .iter()
                .zip(&orig.points)
                .all(|(a, b)| a.x.to_bits() == b.x.to_bits() && a.z.to_bits() == b.z.to_bits())
        );
        assert_eq!(
            back.labels.as_deref(),
            Some(
                read_labels(entry.labels.as_ref().unwrap())
                    .unwrap()
                    .as_slice()
            )
        );
        assert_eq!(ev.per_scan[i].points, back.points.len());
    }
    assert!(!out.join("ply/00_000002_float.ply").exists());
    let _ = std::fs::remove_dir_all(&out);
}

use trav_host::eval::metrics::Metrics;

/// A baseline whose predictions are the ground truth scores perfectly, and the count of
/// scans without predictions shows.
#[test]
fn baseline_column_from_an_index() {
    let (entries, map) = kitti();
    let dir = tmp("baseline");
    let mut scans = Vec::new();
    for e in &entries[..2] {
        let labels = read_labels(e.labels.as_ref().unwrap()).unwrap();
        let pred: Vec<f32> = map
            .to_targets(&labels)
            .iter()
            .map(|t| match t {
                Some(true) => 1.0,
                Some(false) => 0.0,
                None => f32::NAN,
            })
            .collect();
        let name = format!("{}_{}.npy", e.sequence, e.frame);
        trav_host::io::npy::write_f32(&dir.join(&name), &[pred.len()], &pred).unwrap();
        scans.push(
            serde_json::json!({"sequence": e.sequence, "frame": e.frame, "predictions": name}),
        );
    }
    let index = dir.join("patchwork_baseline.json");
    std::fs::write(
        &index,
        serde_json::to_string(&serde_json::json!({"method": "Patchwork++", "scans": scans}))
            .unwrap(),
    )
    .unwrap();
    let b = BaselineEngine::load(&index).unwrap();
    assert_eq!(b.len(), 2);
    assert!(!b.supports_rotation());
    let engines: [&dyn Engine; 1] = [&b];
    let ev = evaluate(&entries, &map, &engines, &opts(2, None)).unwrap();
    let s = &ev.summary[0];
    assert_eq!(s.engine, "patchwork++");
    assert_eq!(s.scans, 2, "the scan without predictions is not averaged");
    assert_eq!(s.per_scan_mean.f1, 1.0);
    assert_eq!(s.pooled.mean_iou, 1.0);
    assert_eq!(s.confusion.fp + s.confusion.fn_, 0);
    assert!(s.rotation.is_none());
    assert!(ev.per_scan[2].no_prediction > 0);
    assert_eq!(ev.per_scan[2].scored, 0);
    let _ = std::fs::remove_dir_all(&dir);
}

fn cli_args(dataset: &str, root: &str, out: &Path) -> trav_host::cli::eval::Args {
    trav_host::cli::eval::Args {
        dataset: dataset.into(),
        root: trav_tests::data(root),
        sequences: String::new(),
        label_map: None,
        engine: "float".into(),
        calib: None,
        model: Some(narrow_model()),
        voxel: Some(0.2),
        threshold: None,
        range: 45.0,
        rotation_step: 90.0,
        rotation_scans: 1,
        max_scans: None,
        jobs: Some(2),
        ply_scans: None,
        bev_scans: 1,
        baseline: None,
        table: false,
        table_dir: None,
        folds: false,
        no_progress: true,
        out: out.to_path_buf(),
    }
}

#[test]
fn trav_eval_over_the_bundled_scans() {
    for (dataset, root, frames) in [
        ("semantickitti", "semantickitti", 3usize),
        ("rellis3d", "rellis3d", 1),
    ] {
        let out = tmp(dataset);
        trav_host::cli::eval::run(&cli_args(dataset, root, &out)).unwrap();
        let j: Value =
            serde_json::from_str(&std::fs::read_to_string(out.join("eval.json")).unwrap()).unwrap();
        assert_eq!(j["scans"].as_u64().unwrap() as usize, frames, "{dataset}");
        assert_eq!(j["run"]["dataset"], dataset);
        let s = &j["summary"][0];
        let f1 = s["per_scan_mean"]["f1"].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&f1));
        assert!(
            s["counts"]["scored"].as_u64().unwrap() > 10_000,
            "{dataset}"
        );
        // Every scored point is counted under exactly one semantic class.
        let class_points: u64 = s["classes"]
            .as_array()
            .unwrap()
            .iter()
            .map(|c| c["points"].as_u64().unwrap())
            .sum();
        assert_eq!(
            class_points,
            s["counts"]["scored"].as_u64().unwrap(),
            "{dataset}"
        );
        assert_eq!(
            s["rotation"]["angles_deg"].as_array().unwrap().len(),
            4,
            "{dataset}"
        );
        let plys = std::fs::read_dir(out.join("ply")).unwrap().count();
        assert_eq!(plys, frames);
        for p in ["pr_curve.png", "rotation.png", "distance_density.png"] {
            assert_eq!(png_size(&out.join(p)), (plots::PLOT_W, plots::PLOT_H));
        }
        // Confusion codes of the PLY agree with the per-scan counts.
        let first = std::fs::read_dir(out.join("ply"))
            .unwrap()
            .map(|e| e.unwrap().path())
            .min()
            .unwrap();
        let bytes = std::fs::read(&first).unwrap();
        let hdr_end = bytes
            .windows(11)
            .position(|w| w == b"end_header\n")
            .unwrap()
            + 11;
        let n = j["per_scan"][0]["points"].as_u64().unwrap() as usize;
        // Row: xyz f32, rgb u8, label u32, target u8, probability f32, confusion u8.
        let row = 12 + 3 + 4 + 1 + 4 + 1;
        assert_eq!(bytes.len() - hdr_end, n * row);
        let mut tp = 0u64;
        let mut fp = 0u64;
        for r in 0..n {
            let at = hdr_end + r * row;
            let code = bytes[at + row - 1];
            let rgb = &bytes[at + 12..at + 15];
            assert_eq!(rgb, trav_host::eval::color_of(code));
            tp += u64::from(code == codes::TP);
            fp += u64::from(code == codes::FP);
        }
        assert_eq!(tp, j["per_scan"][0]["confusion"]["tp"].as_u64().unwrap());
        assert_eq!(fp, j["per_scan"][0]["confusion"]["fp"].as_u64().unwrap());
        let _ = std::fs::remove_dir_all(&out);
    }
}

#[test]
fn missing_model_and_unknown_engine_are_errors() {
    let out = tmp("errors");
    let mut a = cli_args("semantickitti", "semantickitti", &out);
    a.model = Some(out.join("none.safetensors"));
    let e = trav_host::cli::eval::run(&a).unwrap_err().to_string();
    assert!(e.contains("not found"), "{e}");
    let mut a = cli_args("semantickitti", "semantickitti", &out);
    a.engine = "gpu".into();
    assert!(trav_host::cli::eval::run(&a).is_err());
    let mut a = cli_args("nuscenes", "semantickitti", &out);
    a.max_scans = Some(1);
    assert!(trav_host::cli::eval::run(&a).is_err());
    let _ = std::fs::remove_dir_all(&out);
}

/// Both engines side by side: the int8 core (with the narrow fixture's calibration) next to
/// the float reference, close to it on the same scan.
#[test]
fn both_engines_side_by_side() {
    let out = tmp("both");
    let mut a = cli_args("semantickitti", "semantickitti", &out);
    a.engine = "both".into();
    a.calib = Some(trav_tests::repo_root().join("core/weights/narrow_os1_64_v0.2.calib.json"));
    a.max_scans = Some(1);
    a.rotation_step = 0.0;
    trav_host::cli::eval::run(&a).unwrap();
    let j: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("eval.json")).unwrap()).unwrap();
    assert_eq!(j["engines"], serde_json::json!(["float", "int8"]));
    let f = j["summary"][0]["pooled"]["f1"].as_f64().unwrap();
    let q = j["summary"][1]["pooled"]["f1"].as_f64().unwrap();
    assert!((f - q).abs() < 0.05, "float F1 {f}, int8 F1 {q}");
    assert!(j["summary"][0]["rotation"].is_null());
    assert!(out.join("ply/00_000000_int8.ply").is_file());
    assert_eq!(
        std::fs::read_to_string(out.join("table1.csv"))
            .unwrap()
            .lines()
            .count(),
        3
    );
    let _ = std::fs::remove_dir_all(&out);
}

/// `--table`: every card of the folder gives rows with its own voxel size, threshold and
/// calibration, also a card that shares the main model's weights at another voxel size; the
/// main model at its own voxel size is not repeated unless its card brings another
/// calibration (the 16-bit card's case), a card without weights is skipped, and the
/// `*.calib.json` files beside the cards are not read as cards.
#[test]
fn table_rows_follow_each_card() {
    let out = tmp("table");
    let cards = out.join("cards");
    std::fs::create_dir_all(&cards).unwrap();
    let weights = narrow_model();
    let calib = trav_tests::repo_root().join("core/weights/narrow_os1_64_v0.2.calib.json");
    let card_with = |voxel: f64, weights: &Path, calib: &Path| {
        serde_json::json!({
            "architecture": "MinkUNet14A",
            "voxel_size": voxel,
            "threshold": 0.5,
            "preprocessing": {"crop_radius_m": 45.0, "normal_radius_m": 0.15, "normal_max_nn": 40},
            "weights": weights.display().to_string(),
            "calibration": calib.display().to_string(),
        })
        .to_string()
    };
    let card = |voxel: f64, weights: &Path| card_with(voxel, weights, &calib);
    std::fs::write(cards.join("narrow_v0.5.json"), card(0.5, &weights)).unwrap();
    let other = cards.join("other.calib.json");
    std::fs::copy(&calib, &other).unwrap();
    std::fs::write(
        cards.join("narrow_v0.2_other.json"),
        card_with(0.2, &weights, &other),
    )
    .unwrap();
    std::fs::write(cards.join("narrow_v0.2.json"), card(0.2, &weights)).unwrap();
    std::fs::write(
        cards.join("absent_v0.1.json"),
        card(0.1, Path::new("absent.pth")),
    )
    .unwrap();
    std::fs::copy(&calib, cards.join("narrow_v0.5.calib.json")).unwrap();
    let mut a = cli_args("semantickitti", "semantickitti", &out);
    a.engine = "both".into();
    a.calib = Some(calib.clone());
    a.max_scans = Some(1);
    a.rotation_step = 0.0;
    a.bev_scans = 0;
    a.ply_scans = Some(0);
    a.table = true;
    a.table_dir = Some(cards);
    trav_host::cli::eval::run(&a).unwrap();
    let t = std::fs::read_to_string(out.join("table1.csv")).unwrap();
    let rows: Vec<Vec<&str>> = t.lines().skip(1).map(|l| l.split(',').collect()).collect();
    let got: Vec<(&str, &str)> = rows.iter().map(|r| (r[1], r[3])).collect();
    assert_eq!(
        got,
        [
            ("0.2", "float"),
            ("0.2", "int8"),
            ("0.2", "float"),
            ("0.2", "int8"),
            ("0.5", "float"),
            ("0.5", "int8")
        ],
        "{t}"
    );
    assert!(rows[2][0].ends_with("narrow_v0.2_other.json"), "{t}");
    assert!(rows[4][0].ends_with("narrow_v0.5.json"), "{t}");
    let _ = std::fs::remove_dir_all(&out);
}
