//! `trav compare SCAN...`: the int8 engine (`trav_core::engine`) and the float reference on
//! the same scans, side by side: per-point label agreement, mean |probability difference|,
//! and F1 of each against the ground truth when the scan has labels.
//!
//! Also home of the host's int8 runner ([`run_int8`], [`HostWorkspace`]): the core engine
//! with its buffers lent from `Vec`s. This module measures; it changes no model.

use crate::cli::features::{HostPreprocess, PreprocessArgs, read_points};
use crate::int8::HostModel;
use crate::io::{LabelMap, dataset_for_path, read_labels};
use crate::reference::{FloatModel, Geometry, slice_to_points, voxelize_owned};
use anyhow::{Result, anyhow};
use std::path::{Path, PathBuf};
use trav_core::Point;
use trav_core::engine::{Engine, LABEL_DROPPED};
use trav_core::model::{MinkUNetConfig, QuantizedModel};
use trav_core::preprocess::{PreprocessCapacity, PreprocessConfig};
use trav_core::voxel::{Slot, VoxelCoord};
use trav_core::workspace::{Lengths, NetworkCapacity, Workspace, lengths};
use trav_weights_gen::quantize::load_plan_with;

/// The int8 engine's buffers as `Vec`s.
#[derive(Debug)]
pub struct HostWorkspace {
    config: MinkUNetConfig,
    cap: NetworkCapacity,
    slots: Vec<Slot>,
    coords: Vec<VoxelCoord>,
    index: Vec<u32>,
    act: Vec<i8>,
    wide: Vec<i32>,
    feats: Vec<[f32; 2]>,
    probs: Vec<u8>,
}

impl HostWorkspace {
    /// Buffers for `config` at `cap`.
    pub fn new(config: MinkUNetConfig, cap: NetworkCapacity) -> Self {
        Self::with_lengths(config, cap, lengths(&config, &cap))
    }

    /// Buffers for [`trav_core::engine::Engine::run_sharing`]: the index arena also holds
    /// the preprocessing of `cap.max_points` points and `max_cells` cells.
    pub fn sharing(config: MinkUNetConfig, cap: NetworkCapacity, max_cells: u32) -> Self {
        let l = trav_core::workspace::lengths_sharing(&config, &cap, max_cells);
        Self::with_lengths(config, cap, l)
    }

    fn with_lengths(config: MinkUNetConfig, cap: NetworkCapacity, l: Lengths) -> Self {
        Self {
            config,
            cap,
            slots: vec![Slot::EMPTY; l.slots],
            coords: vec![VoxelCoord::default(); l.coords],
            index: vec![0; l.index],
            act: vec![0; l.act],
            wide: vec![0; l.wide],
            feats: vec![[0.0; 2]; l.feats],
            probs: vec![0; l.probs],
        }
    }

    /// The core view.
    ///
    /// # Errors
    /// Never for buffers made by [`HostWorkspace::new`].
    pub fn workspace(&mut self) -> Result<Workspace<'_>> {
        Workspace::new(
            &self.config,
            self.cap,
            &mut self.slots,
            &mut self.coords,
            &mut self.index,
            &mut self.act,
            &mut self.wide,
            &mut self.feats,
            &mut self.probs,
        )
        .map_err(|e| anyhow!("workspace: {e}"))
    }
}

/// Per-point results of the int8 engine.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Int8Result {
    /// u8 probability per point (0 for dropped points).
    pub probs: Vec<u8>,
    /// 1 traversable, 0 not, [`LABEL_DROPPED`].
    pub labels: Vec<u8>,
    /// Level-0 voxels.
    pub voxels: u32,
    /// The instruction set the convolutions ran on.
    pub isa: trav_core::kernels::Isa,
}

/// Runs the int8 engine on `points`, with a workspace sized to this scan's voxel count.
///
/// # Errors
/// Any engine error.
pub fn run_int8(
    model: &QuantizedModel<'_>,
    points: &[Point],
    pre: &PreprocessConfig,
    voxel: f64,
) -> Result<Int8Result> {
    run_int8_with(
        model,
        points,
        pre,
        voxel,
        &trav_core::exec::Serial,
        trav_core::kernels::Kernels::detect(),
    )
}

/// [`run_int8`] with each layer's rows split over `exec` and the convolutions on `kern`'s
/// instruction set (the same bits for every executor and path, less time).
///
/// # Errors
/// Any engine error.
pub fn run_int8_with(
    model: &QuantizedModel<'_>,
    points: &[Point],
    pre: &PreprocessConfig,
    voxel: f64,
    exec: &dyn trav_core::exec::Executor,
    kern: trav_core::kernels::Kernels,
) -> Result<Int8Result> {
    let engine = Engine::new(model)
        .map_err(|e| anyhow!("model: {e}"))?
        .with_executor(exec)
        .with_kernels(kern);
    // Voxel capacity: the distinct voxels of the finite points, an upper bound of what the
    // engine keeps after the crop (the host can afford to size per scan; counting this way
    // avoids running the preprocessing twice).
    let n0 = distinct_voxels(points, voxel).max(1);
    let np = u32::try_from(points.len())?;
    let mut ws = HostWorkspace::new(model.config, NetworkCapacity::new(np, u32::try_from(n0)?));
    let mut hp = HostPreprocess::new(PreprocessCapacity::for_points(points.len()));
    let mut probs = vec![0u8; points.len()];
    let mut labels = vec![0u8; points.len()];
    let mut w = ws.workspace()?;
    let st = engine
        .run(
            points,
            pre,
            &mut hp.buffers(),
            voxel,
            &mut w,
            &mut probs,
            &mut labels,
        )
        .map_err(|e| anyhow!("int8 engine: {e}"))?;
    Ok(Int8Result {
        probs,
        labels,
        voxels: st.voxels.voxels,
        isa: st.isa,
    })
}

/// Distinct `floor(p / voxel)` cells of the finite points (an upper bound of the level-0
/// voxels of any crop of them).
fn distinct_voxels(points: &[Point], voxel: f64) -> usize {
    let mut cells: Vec<[i64; 3]> = points
        .iter()
        .filter(|p| p.x.is_finite() && p.y.is_finite() && p.z.is_finite())
        .map(|p| [p.x, p.y, p.z].map(|v| (f64::from(v) / voxel).floor() as i64))
        .collect();
    cells.sort_unstable();
    cells.dedup();
    cells.len()
}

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
    let (features, _, _) = crate::cli::features::preprocess(&points, &pre.config())?;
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
    let run = crate::cli::infer::resolve_model(args.model.as_deref(), args.voxel, None)?;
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
