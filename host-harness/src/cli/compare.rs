//! `trav compare SCAN...`: the int8 engine (`trav_core::engine`) and the float reference on
//! the same scans, side by side: per-point label agreement, mean |probability difference|,
//! and F1 of each against the ground truth when the scan has labels.
//!
//! The int8 runner it uses lives in `crate::pipeline::int8`. This module measures; it changes
//! no model.

use crate::cli::features::PreprocessArgs;
use crate::int8::HostModel;
use crate::io::{LabelMap, dataset_for_path, read_labels};
use crate::pipeline::preprocess::{preprocess, read_points};
use crate::reference::{FloatModel, Geometry, slice_to_points, voxelize_owned};
use anyhow::Result;
use std::path::{Path, PathBuf};
use trav_core::Point;
use trav_core::engine::LABEL_DROPPED;
use trav_core::model::QuantizedModel;
use trav_weights_gen::quantize::load_plan_with;

use crate::pipeline::int8::{Int8Result, run_int8};

/// One scan, both engines.
#[derive(Clone, Debug, PartialEq)]
pub struct ScanComparison {
    /// Points with a prediction.
    pub kept: usize,
    /// Share of kept points with the same label.
    pub agreement: f64,
    /// Mean |p_int8 - p_float| over kept points (`p_int8 = u8 / 255`).
    pub mean_abs_prob_diff: f64,
    /// Largest |p_int8 - p_float|.
    pub max_abs_prob_diff: f64,
    /// F1 against ground truth (traversable positive), when labels exist.
    pub f1_int8: Option<f64>,
    /// Same for the float engine.
    pub f1_float: Option<f64>,
    /// int8 output bytes (probabilities then labels), for determinism checks.
    pub int8: Int8Result,
}

fn f1(pred: impl Iterator<Item = (bool, bool)>) -> Option<f64> {
    let (mut tp, mut fp, mut fnn, mut n) = (0u64, 0u64, 0u64, 0u64);
    for (p, t) in pred {
        n += 1;
        match (p, t) {
            (true, true) => tp += 1,
            (true, false) => fp += 1,
            (false, true) => fnn += 1,
            _ => {}
        }
    }
    if n == 0 {
        return None;
    }
    let d = 2 * tp + fp + fnn;
    Some(if d == 0 {
        1.0
    } else {
        2.0 * tp as f64 / d as f64
    })
}

/// The ground-truth targets of a scan, when it has a label file and a known dataset.
pub fn targets(scan: &Path) -> Option<Vec<Option<bool>>> {
    let lp = crate::io::scan::expected_labels_path(scan)?;
    let raw = read_labels(&lp).ok()?;
    let map = LabelMap::for_dataset(dataset_for_path(scan)?).ok()?;
    Some(map.to_targets(&raw))
}

/// Compares both engines on one scan.
///
/// # Errors
/// Unreadable scan, engine errors.
pub fn compare_scan(
    float: &FloatModel,
    threshold: f64,
    model: &QuantizedModel<'_>,
    scan: &Path,
    voxel: f64,
    pre: &PreprocessArgs,
) -> Result<ScanComparison> {
    compare_with_float(
        &float_scan(float, scan, voxel, pre)?,
        threshold,
        model,
        voxel,
        pre,
    )
}

/// One scan and the float network's per-point probabilities on it: the half of a
/// comparison that does not depend on the int8 model, so that several int8 models can be
/// compared against one float pass.
#[derive(Clone, Debug)]
pub struct FloatScan {
    /// The scan's path (its labels are found beside it).
    pub path: PathBuf,
    /// Its points.
    pub points: Vec<Point>,
    /// Float probability per input point, NaN for dropped points.
    pub probs: Vec<f32>,
}

/// Reads `scan` and runs the float network on it.
///
/// # Errors
/// Unreadable scans, preprocessing or forward errors.
pub fn float_scan(
    float: &FloatModel,
    scan: &Path,
    voxel: f64,
    pre: &PreprocessArgs,
) -> Result<FloatScan> {
    let points = read_points(scan)?;
    let (features, _, _) = preprocess(&points, &pre.config())?;
    let vox = voxelize_owned(&points, &features, voxel)?;
    let geom = Geometry::build(&vox.coords)?;
    let out = float.forward(&geom, &vox.feature_matrix(), false)?;
    Ok(FloatScan {
        path: scan.to_path_buf(),
        probs: slice_to_points(&out.probs, &vox.point_to_voxel),
        points,
    })
}

/// [`compare_scan`] against a float pass made before.
///
/// # Errors
/// Engine errors.
pub fn compare_with_float(
    fs: &FloatScan,
    threshold: f64,
    model: &QuantizedModel<'_>,
    voxel: f64,
    pre: &PreprocessArgs,
) -> Result<ScanComparison> {
    let (scan, pf) = (fs.path.as_path(), &fs.probs);
    let q = run_int8(model, &fs.points, &pre.config(), voxel)?;
    let (mut kept, mut same, mut sum, mut mx) = (0usize, 0usize, 0.0f64, 0.0f64);
    for ((&p, &qp), &ql) in pf.iter().zip(&q.probs).zip(&q.labels) {
        if p.is_nan() || ql == LABEL_DROPPED {
            continue;
        }
        kept += 1;
        let lf = f64::from(p) >= threshold;
        same += usize::from(lf == (ql == 1));
        let d = (f64::from(qp) / 255.0 - f64::from(p)).abs();
        sum += d;
        mx = mx.max(d);
    }
    let t = targets(scan);
    let (f1_int8, f1_float) = match &t {
        Some(t) => (
            f1(t.iter()
                .zip(&q.labels)
                .filter_map(|(t, &l)| Some((l == 1, (*t)?)).filter(|_| l != LABEL_DROPPED))),
            f1(t.iter().zip(pf).filter_map(|(t, &p)| {
                Some((f64::from(p) >= threshold, (*t)?)).filter(|_| !p.is_nan())
            })),
        ),
        None => (None, None),
    };
    Ok(ScanComparison {
        kept,
        agreement: if kept > 0 {
            same as f64 / kept as f64
        } else {
            1.0
        },
        mean_abs_prob_diff: if kept > 0 { sum / kept as f64 } else { 0.0 },
        max_abs_prob_diff: mx,
        f1_int8,
        f1_float,
        int8: q,
    })
}

/// Arguments of `trav compare`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Scans.
    #[arg(required = true)]
    pub scans: Vec<PathBuf>,
    /// Checkpoint with its `.calib.json` (and optional `.json` card) beside it, or a model
    /// card (`.json`: its weights, voxel size, threshold and calibration); default: the
    /// shipped model.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Calibration (default: the card's `calibration`, else `<model>.calib.json`).
    #[arg(long)]
    pub calib: Option<PathBuf>,
    /// Voxel size, metres; default: the model card's.
    #[arg(long)]
    pub voxel: Option<f64>,
    /// Preprocessing options.
    #[command(flatten)]
    pub pre: PreprocessArgs,
}

/// Runs `trav compare`.
///
/// # Errors
/// Unreadable model, calibration or scans; engine errors.
pub fn run(args: &Args) -> Result<()> {
    let run = crate::pipeline::resolve_model(args.model.as_deref(), args.voxel, None)?;
    let (model_path, voxel) = (&run.model, run.voxel);
    let calib = args.calib.clone().or_else(|| run.calibration.clone());
    let mut plan = load_plan_with(model_path, calib.as_deref())?;
    if run.int8_takes_threshold {
        // A named card's threshold (no --threshold here).
        plan.set_threshold(f64::from(run.threshold));
    }
    let threshold = plan.threshold;
    let ck = trav_weights_gen::load(model_path)?;
    let float = FloatModel::from_checkpoint(plan.config, &ck)?;
    let hm = HostModel::new(plan);
    let convs = hm.convs();
    let model = hm.model(&convs);
    println!(
        "{:<60} {:>8} {:>9} {:>10} {:>10} {:>8} {:>8}",
        "scan", "points", "agree %", "mean|dp|", "max|dp|", "F1 int8", "F1 f32"
    );
    let fmt = |x: Option<f64>| x.map_or("-".to_string(), |v| format!("{v:.4}"));
    for s in &args.scans {
        let c = compare_scan(&float, threshold, &model, s, voxel, &args.pre)?;
        println!(
            "{:<60} {:>8} {:>9.3} {:>10.5} {:>10.5} {:>8} {:>8}",
            s.display(),
            c.kept,
            100.0 * c.agreement,
            c.mean_abs_prob_diff,
            c.max_abs_prob_diff,
            fmt(c.f1_int8),
            fmt(c.f1_float)
        );
    }
    Ok(())
}
