//! `trav eval`: the paper's evaluation of per-point traversability over a labelled dataset.
//!
//! An [`Engine`] turns one scan into per-point probabilities (NaN where it has none); this
//! module runs engines over the scans of a dataset folder, in parallel chunks whose results
//! are merged in scan order (so a parallel run equals a serial one), and aggregates:
//!
//! - [`metrics`]: confusion counts and precision / recall / F1 / accuracy / IoU, per scan and
//!   averaged over scans (the authors' protocol) and pooled over all points;
//! - [`pr`]: precision-recall curves (scikit-learn's convention) and F1-optimal thresholds;
//! - [`studies`]: the rotation study (Figure 5) and the distance study (Figure 3);
//! - [`report`]: JSON and CSV of every number; [`plots`] and [`bev`]: PNGs.
//!
//! Points count when their label maps to traversable / not traversable and they lie within
//! [`EvalOptions::range_m`] (45 m) of the sensor (3-D distance, as the core's crop); ignored
//! labels, points beyond the range and labelled points without a prediction are counted and
//! left out.

pub mod bev;
pub mod metrics;
pub mod plots;
pub mod pr;
pub mod report;
pub mod studies;

use crate::io::{LabelMap, PlyColumn, ScanEntry, write_ply};
use crate::reference::FloatModel;
use anyhow::{Context, Result, anyhow, bail};
use metrics::{Confusion, Metrics};
use pr::{BestThreshold, ThresholdHistogram};
use rayon::prelude::*;
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use studies::{DistanceHistogram, RotationSummary};
use trav_core::Point;
use trav_core::preprocess::PreprocessConfig;

/// Distance bands of the distance study, metres: `[lo, hi)`.
pub const DISTANCE_BANDS: [(f64, f64); 4] = [(0.0, 10.0), (10.0, 20.0), (20.0, 30.0), (30.0, 45.0)];
/// Bins of the per-scan PR grid (thresholds `k / 512`).
pub const SCAN_GRID_BINS: usize = 512;
/// Bins of the pooled PR grid (thresholds `k / 65536`).
pub const POOLED_GRID_BINS: usize = 65536;
/// Scans processed per parallel chunk (results of a chunk are merged in scan order).
pub const CHUNK: usize = 32;

/// Confusion colours of Figure 6: TP green, TN purple, FP red, FN orange; ignored grey.
pub mod colors {
    /// True positive: traversable, called traversable.
    pub const TP: [u8; 3] = [0, 200, 0];
    /// True negative: not traversable, called not traversable.
    pub const TN: [u8; 3] = [128, 0, 160];
    /// False positive: called traversable, is not (the dangerous error).
    pub const FP: [u8; 3] = [230, 0, 0];
    /// False negative: traversable, called not traversable.
    pub const FN: [u8; 3] = [255, 150, 0];
    /// Ignored label, beyond the range, or no prediction.
    pub const IGNORED: [u8; 3] = [128, 128, 128];
}

/// Per-point confusion codes written to the PLY `confusion` column.
pub mod codes {
    /// True negative.
    pub const TN: u8 = 0;
    /// False positive.
    pub const FP: u8 = 1;
    /// False negative.
    pub const FN: u8 = 2;
    /// True positive.
    pub const TP: u8 = 3;
    /// Not scored (ignored label, beyond the range, no prediction).
    pub const IGNORED: u8 = 255;
}

/// One scan as an engine sees it.
#[derive(Clone, Copy, Debug)]
pub struct EvalScan<'a> {
    /// Where it came from (sequence and frame identify it).
    pub entry: &'a ScanEntry,
    /// Its points, in file order, rotated by `rotation_deg` about z.
    pub points: &'a [Point],
    /// Rotation applied to the points, degrees (0 for the scan as recorded).
    pub rotation_deg: f64,
}

/// Something that scores scans: the float reference, the int8 core, a baseline's output.
pub trait Engine: Sync {
    /// Name in reports (`float`, `int8`, `patchwork++`).
    fn name(&self) -> &str;
    /// Per-point probability of traversable, one per input point, NaN for dropped points.
    ///
    /// # Errors
    /// Whatever the engine fails on.
    fn probabilities(&self, scan: &EvalScan<'_>) -> Result<Vec<f32>>;
    /// Probability at or above which a point is called traversable.
    fn threshold(&self) -> f32;
    /// Whether rotated scans can be scored (a precomputed baseline cannot).
    fn supports_rotation(&self) -> bool {
        true
    }
}

/// The float reference MinkUNet (the pipeline of `trav infer`).
#[derive(Debug)]
pub struct FloatEngine {
    model: FloatModel,
    voxel: f64,
    threshold: f32,
    pre: PreprocessConfig,
}

impl FloatEngine {
    /// Loads a checkpoint (`.pth` / `.safetensors`), detecting the architecture.
    ///
    /// # Errors
    /// Unreadable checkpoint or unknown architecture.
    pub fn load(path: &Path, voxel: f64, threshold: f32, pre: PreprocessConfig) -> Result<Self> {
        let (model, _) = crate::cli::predict::load_float(path, None)?;
        Ok(Self {
            model,
            voxel,
            threshold,
            pre,
        })
    }
}

impl Engine for FloatEngine {
    fn name(&self) -> &str {
        "float"
    }

    fn probabilities(&self, scan: &EvalScan<'_>) -> Result<Vec<f32>> {
        let f =
            crate::cli::predict::float_forward(&self.model, scan.points, &self.pre, self.voxel)?;
        Ok(f.probs)
    }

    fn threshold(&self) -> f32 {
        self.threshold
    }
}

/// The int8 core (`trav_core::engine`, run by [`crate::cli::compare::run_int8`]): u8
/// probabilities as `u / 255`, NaN for dropped points; the threshold is the engine's
/// `threshold_u8 / 255`, so a point is traversable here exactly when the core labels it so.
#[derive(Debug)]
pub struct Int8Engine {
    model: trav_weights_gen::quantize::HostModel,
    voxel: f64,
    threshold_u8: u8,
    pre: PreprocessConfig,
}

impl Int8Engine {
    /// Quantises a checkpoint with its calibration (`<model>.calib.json` beside it unless
    /// `calib` is given); `threshold` overrides the plan's (rounded to `round(255 t)`).
    ///
    /// # Errors
    /// Unreadable checkpoint or calibration, quantisation errors.
    pub fn load(
        path: &Path,
        calib: Option<&Path>,
        voxel: f64,
        threshold: Option<f32>,
        pre: PreprocessConfig,
    ) -> Result<Self> {
        let plan = trav_weights_gen::quantize::load_plan_with(path, calib)
            .with_context(|| format!("int8 plan of {}", path.display()))?;
        let threshold_u8 = match threshold {
            Some(t) => (255.0 * f64::from(t)).round().clamp(0.0, 255.0) as u8,
            None => plan.threshold_u8,
        };
        Ok(Self {
            model: trav_weights_gen::quantize::HostModel::new(plan),
            voxel,
            threshold_u8,
            pre,
        })
    }
}

impl Engine for Int8Engine {
    fn name(&self) -> &str {
        "int8"
    }

    fn probabilities(&self, scan: &EvalScan<'_>) -> Result<Vec<f32>> {
        let convs = self.model.convs();
        let mut model = self.model.model(&convs);
        model.threshold_u8 = self.threshold_u8;
        let r = crate::cli::compare::run_int8(&model, scan.points, &self.pre, self.voxel)?;
        Ok(crate::cli::predict::int8_probs(&r.probs, &r.labels))
    }

    fn threshold(&self) -> f32 {
        f32::from(self.threshold_u8) / 255.0
    }
}

/// Per-point predictions of a baseline method read from files (see `tools/eval/`).
///
/// The index JSON is `{"method": "...", "scans": [{"sequence": "00", "frame": "000000",
/// "predictions": "rel/or/abs.npy"}, ...]}`; each `.npy` holds one float per point (1 ground
/// = traversable, 0 not, NaN none). Scans missing from the index score NaN everywhere.
#[derive(Debug)]
pub struct BaselineEngine {
    name: String,
    files: BTreeMap<(String, String), PathBuf>,
}

impl BaselineEngine {
    /// Reads the index.
    ///
    /// # Errors
    /// Unreadable or malformed index.
    pub fn load(index: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(index)
            .with_context(|| format!("reading {}", index.display()))?;
        let v: serde_json::Value =
            serde_json::from_str(&text).with_context(|| format!("parsing {}", index.display()))?;
        let method = v["method"]
            .as_str()
            .unwrap_or("baseline")
            .to_ascii_lowercase();
        let base = index.parent().unwrap_or(Path::new("."));
        let mut files = BTreeMap::new();
        let scans = v["scans"]
            .as_array()
            .ok_or_else(|| anyhow!("{}: no `scans` array", index.display()))?;
        for s in scans {
            let (Some(seq), Some(frame), Some(p)) = (
                s["sequence"].as_str(),
                s["frame"].as_str(),
                s["predictions"].as_str(),
            ) else {
                bail!(
                    "{}: scan entry without sequence / frame / predictions",
                    index.display()
                );
            };
            let p = PathBuf::from(p);
            let p = if p.is_absolute() { p } else { base.join(p) };
            files.insert((seq.to_string(), frame.to_string()), p);
        }
        Ok(Self {
            name: method,
            files,
        })
    }

    /// Number of scans in the index.
    pub fn len(&self) -> usize {
        self.files.len()
    }

    /// True when the index lists no scan.
    pub fn is_empty(&self) -> bool {
        self.files.is_empty()
    }
}

impl Engine for BaselineEngine {
    fn name(&self) -> &str {
        &self.name
    }

    fn probabilities(&self, scan: &EvalScan<'_>) -> Result<Vec<f32>> {
        if scan.rotation_deg != 0.0 {
            bail!("a precomputed baseline cannot score rotated scans");
        }
        let key = (scan.entry.sequence.clone(), scan.entry.frame.clone());
        let Some(path) = self.files.get(&key) else {
            return Ok(vec![f32::NAN; scan.points.len()]);
        };
        let v = crate::io::npy::read(path)
            .with_context(|| format!("reading {}", path.display()))?
            .to_f32()?;
        if v.len() != scan.points.len() {
            bail!(
                "{} holds {} predictions for {} points",
                path.display(),
                v.len(),
                scan.points.len()
            );
        }
        Ok(v)
    }

    fn threshold(&self) -> f32 {
        0.5
    }

    fn supports_rotation(&self) -> bool {
        false
    }
}

/// What to evaluate and what to write.
#[derive(Clone, Debug)]
pub struct EvalOptions {
    /// Metrics range, metres (45 in the paper).
    pub range_m: f64,
    /// Rotation step, degrees; 0 turns the rotation study off.
    pub rotation_step_deg: f64,
    /// Scans (the first ones) the rotation study runs on.
    pub rotation_scans: usize,
    /// Worker threads (1: serial).
    pub jobs: usize,
    /// Folder for per-scan PLY and bird's-eye PNGs; `None` writes none.
    pub out: Option<PathBuf>,
    /// Confusion PLY for at most this many scans (the first ones).
    pub ply_scans: usize,
    /// Bird's-eye PNGs for at most this many scans (the first ones).
    pub bev_scans: usize,
    /// Show a progress bar.
    pub progress: bool,
}

impl Default for EvalOptions {
    fn default() -> Self {
        Self {
            range_m: 45.0,
            rotation_step_deg: 15.0,
            rotation_scans: 10,
            jobs: 1,
            out: None,
            ply_scans: usize::MAX,
            bev_scans: 1,
            progress: false,
        }
    }
}

impl EvalOptions {
    /// The rotation angles, degrees: `0, step, 2 step, ...` below 360.
    pub fn angles(&self) -> Vec<f64> {
        if !(self.rotation_step_deg.is_finite() && self.rotation_step_deg > 0.0) {
            return Vec::new();
        }
        let mut v = Vec::new();
        let mut k = 0u32;
        loop {
            let a = f64::from(k) * self.rotation_step_deg;
            if a >= 360.0 - 1e-9 {
                break;
            }
            v.push(a);
            k += 1;
        }
        v
    }
}

/// One engine on one scan.
#[derive(Clone, Debug, Serialize)]
pub struct ScanResult {
    /// Engine name.
    pub engine: String,
    /// Sequence.
    pub sequence: String,
    /// Frame.
    pub frame: String,
    /// Points in the file.
    pub points: usize,
    /// Labelled points in range with a prediction: the points scored.
    pub scored: u64,
    /// Points in range whose label is ignored (or unknown).
    pub ignored_in_range: u64,
    /// Labelled points at or beyond the range (or non-finite).
    pub beyond_range: u64,
    /// Labelled points in range the engine gave no prediction (dropped by preprocessing).
    pub no_prediction: u64,
    /// Confusion at the engine's threshold.
    pub confusion: Confusion,
    /// Metrics of `confusion`.
    pub metrics: Metrics,
    /// F1-optimal threshold of this scan's exact PR curve.
    pub best: Option<BestThreshold>,
    /// Average precision of this scan.
    pub average_precision: f64,
    /// Confusion per distance band ([`DISTANCE_BANDS`]).
    pub bands: Vec<Confusion>,
    /// Confusion per rotation angle (empty when the scan is not in the rotation study).
    pub rotation: Vec<Confusion>,
    /// The scan's PR counts on the `1/512` grid.
    #[serde(skip)]
    pub grid: ThresholdHistogram,
    /// The scan's PR counts on the `1/65536` grid (merged into the pooled curve, then dropped).
    #[serde(skip)]
    pub pooled: Option<ThresholdHistogram>,
}

/// Everything measured, per engine, and per scan.
#[derive(Clone, Debug, Serialize)]
pub struct Evaluation {
    /// Engine names, in column order.
    pub engines: Vec<String>,
    /// Scans evaluated (with labels).
    pub scans: usize,
    /// Scans skipped for lack of labels.
    pub scans_without_labels: usize,
    /// Metrics range, metres.
    pub range_m: f64,
    /// Rotation angles, degrees.
    pub rotation_angles_deg: Vec<f64>,
    /// Scans in the rotation study.
    pub rotation_scans: usize,
    /// Per engine.
    pub summary: Vec<EngineSummary>,
    /// Distance study, engine-independent.
    pub distance: DistanceHistogram,
    /// Per scan and engine, scan-major.
    pub per_scan: Vec<ScanResult>,
    /// Bird's-eye PNGs and PLYs written.
    pub files: Vec<PathBuf>,
}

/// Counts of points left out of the metrics.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct PointCounts {
    /// Points scored.
    pub scored: u64,
    /// Ignored labels in range.
    pub ignored_in_range: u64,
    /// Labelled points beyond the range.
    pub beyond_range: u64,
    /// Labelled points in range without a prediction.
    pub no_prediction: u64,
}

/// Metrics of one distance band.
#[derive(Clone, Debug, Serialize)]
pub struct BandSummary {
    /// Lower edge, metres.
    pub lo_m: f64,
    /// Upper edge, metres.
    pub hi_m: f64,
    /// Scans with scored points in the band.
    pub scans: usize,
    /// Mean over those scans.
    pub per_scan_mean: Metrics,
    /// Pooled over all points of the band.
    pub pooled: Metrics,
    /// Pooled counts.
    pub confusion: Confusion,
}

/// PR-curve results of one engine.
#[derive(Clone, Debug, Serialize)]
pub struct PrSummary {
    /// Mean over scans of each scan's F1-optimal threshold (exact curves; the authors').
    pub per_scan_mean_best_threshold: f64,
    /// Mean over scans of each scan's best F1.
    pub per_scan_mean_best_f1: f64,
    /// Mean over scans of each scan's average precision.
    pub per_scan_mean_average_precision: f64,
    /// The grid threshold (`k/512`) maximising the mean over scans of F1.
    pub per_scan_mean_curve_best: Option<BestThreshold>,
    /// The grid threshold (`k/65536`) maximising F1 pooled over all points.
    pub pooled_best: Option<BestThreshold>,
    /// Mean per-scan curve on the `1/512` grid: thresholds.
    #[serde(skip)]
    pub mean_curve_thresholds: Vec<f64>,
    /// Mean per-scan precision on the grid.
    #[serde(skip)]
    pub mean_curve_precision: Vec<f64>,
    /// Mean per-scan recall on the grid.
    #[serde(skip)]
    pub mean_curve_recall: Vec<f64>,
    /// Mean per-scan F1 on the grid.
    #[serde(skip)]
    pub mean_curve_f1: Vec<f64>,
    /// Pooled counts on the `1/65536` grid.
    #[serde(skip)]
    pub pooled_hist: ThresholdHistogram,
}

/// Everything aggregated for one engine.
#[derive(Clone, Debug, Serialize)]
pub struct EngineSummary {
    /// Engine name.
    pub engine: String,
    /// Threshold used for the metrics.
    pub threshold: f32,
    /// Scans with scored points (the denominator of the per-scan means).
    pub scans: usize,
    /// Mean over scans (the authors' protocol).
    pub per_scan_mean: Metrics,
    /// Pooled over all scored points.
    pub pooled: Metrics,
    /// Pooled counts.
    pub confusion: Confusion,
    /// Points scored and left out.
    pub counts: PointCounts,
    /// PR curves and F1-optimal thresholds.
    pub pr: PrSummary,
    /// Distance bands.
    pub bands: Vec<BandSummary>,
    /// Rotation study (absent for engines that cannot score rotated scans, or when off).
    pub rotation: Option<RotationSummary>,
}

/// The scan's points rotated about z by `deg` degrees.
pub fn rotate_z(points: &[Point], deg: f64) -> Vec<Point> {
    let (s, c) = deg.to_radians().sin_cos();
    points
        .iter()
        .map(|p| {
            let (x, y) = (f64::from(p.x), f64::from(p.y));
            Point {
                x: (c * x - s * y) as f32,
                y: (s * x + c * y) as f32,
                z: p.z,
            }
        })
        .collect()
}

/// Range of a point from the sensor (3-D), `f64::INFINITY` for non-finite points.
pub fn distance(p: &Point) -> f64 {
    if !p.is_finite() {
        return f64::INFINITY;
    }
    let (x, y, z) = (f64::from(p.x), f64::from(p.y), f64::from(p.z));
    (x * x + y * y + z * z).sqrt()
}

/// A labelled scan read from disk.
struct LoadedScan {
    points: Vec<Point>,
    labels: Vec<u32>,
    targets: Vec<Option<bool>>,
    dist: Vec<f64>,
}

fn load(entry: &ScanEntry, map: &LabelMap) -> Result<Option<LoadedScan>> {
    let mut scan = crate::io::read_scan(&entry.scan)
        .with_context(|| format!("reading {}", entry.scan.display()))?;
    if scan.labels.is_none()
        && let Some(lp) = &entry.labels
    {
        scan.attach_labels(lp)?;
    }
    let Some(labels) = scan.labels.take() else {
        return Ok(None);
    };
    let targets = map.to_targets(&labels);
    let dist = scan.points.iter().map(distance).collect();
    Ok(Some(LoadedScan {
        points: scan.points,
        labels,
        targets,
        dist,
    }))
}

fn band_of(d: f64) -> Option<usize> {
    DISTANCE_BANDS
        .iter()
        .position(|&(lo, hi)| d >= lo && d < hi)
}

/// Scores one set of probabilities: per-point confusion codes and the scan's result.
fn score(
    engine: &dyn Engine,
    entry: &ScanEntry,
    scan: &LoadedScan,
    probs: &[f32],
    range: f64,
) -> Result<(ScanResult, Vec<u8>)> {
    if probs.len() != scan.points.len() {
        bail!(
            "engine {} gave {} probabilities for {} points",
            engine.name(),
            probs.len(),
            scan.points.len()
        );
    }
    let thr = engine.threshold();
    let mut r = ScanResult {
        engine: engine.name().to_string(),
        sequence: entry.sequence.clone(),
        frame: entry.frame.clone(),
        points: scan.points.len(),
        scored: 0,
        ignored_in_range: 0,
        beyond_range: 0,
        no_prediction: 0,
        confusion: Confusion::default(),
        metrics: Metrics::default(),
        best: None,
        average_precision: 0.0,
        bands: vec![Confusion::default(); DISTANCE_BANDS.len()],
        rotation: Vec::new(),
        grid: ThresholdHistogram::new(SCAN_GRID_BINS),
        pooled: Some(ThresholdHistogram::new(POOLED_GRID_BINS)),
    };
    let mut codes_out = vec![codes::IGNORED; probs.len()];
    let mut t_scored = Vec::new();
    let mut p_scored = Vec::new();
    for (i, ((&t, &d), &p)) in scan.targets.iter().zip(&scan.dist).zip(probs).enumerate() {
        let in_range = d < range;
        let Some(t) = t else {
            if in_range {
                r.ignored_in_range += 1;
            }
            continue;
        };
        if !in_range {
            r.beyond_range += 1;
            continue;
        }
        if p.is_nan() {
            r.no_prediction += 1;
            continue;
        }
        let pred = p >= thr;
        r.scored += 1;
        r.confusion.add(t, pred);
        if let Some(b) = band_of(d).and_then(|b| r.bands.get_mut(b)) {
            b.add(t, pred);
        }
        r.grid.add(t, p);
        if let Some(h) = r.pooled.as_mut() {
            h.add(t, p);
        }
        t_scored.push(t);
        p_scored.push(p);
        if let Some(c) = codes_out.get_mut(i) {
            *c = match (t, pred) {
                (true, true) => codes::TP,
                (false, false) => codes::TN,
                (false, true) => codes::FP,
                (true, false) => codes::FN,
            };
        }
    }
    r.metrics = r.confusion.metrics();
    let curve = pr::precision_recall_curve(&t_scored, &p_scored);
    r.best = curve.best_f1();
    r.average_precision = curve.average_precision();
    Ok((r, codes_out))
}

/// Colour of a confusion code.
pub fn color_of(code: u8) -> [u8; 3] {
    match code {
        codes::TP => colors::TP,
        codes::TN => colors::TN,
        codes::FP => colors::FP,
        codes::FN => colors::FN,
        _ => colors::IGNORED,
    }
}

/// File stem of a scan's outputs: `<sequence>_<frame>`.
pub fn scan_stem(entry: &ScanEntry) -> String {
    format!("{}_{}", entry.sequence, entry.frame)
}

struct ScanOut {
    results: Vec<ScanResult>,
    distance: DistanceHistogram,
    files: Vec<PathBuf>,
}

fn process(
    index: usize,
    entry: &ScanEntry,
    map: &LabelMap,
    engines: &[&dyn Engine],
    opts: &EvalOptions,
    angles: &[f64],
) -> Result<Option<ScanOut>> {
    let Some(scan) = load(entry, map)? else {
        return Ok(None);
    };
    let mut distance = DistanceHistogram::new(opts.range_m);
    distance.add_scan(&scan.targets, &scan.dist);
    let mut results = Vec::new();
    let mut files = Vec::new();
    for &engine in engines {
        let view = EvalScan {
            entry,
            points: &scan.points,
            rotation_deg: 0.0,
        };
        let probs = engine
            .probabilities(&view)
            .with_context(|| format!("engine {} on {}", engine.name(), entry.scan.display()))?;
        let (mut r, codes_v) = score(engine, entry, &scan, &probs, opts.range_m)?;
        if index < opts.rotation_scans && engine.supports_rotation() {
            for &a in angles {
                let c = if a == 0.0 {
                    r.confusion
                } else {
                    let pts = rotate_z(&scan.points, a);
                    let view = EvalScan {
                        entry,
                        points: &pts,
                        rotation_deg: a,
                    };
                    let p = engine.probabilities(&view)?;
                    score(engine, entry, &scan, &p, opts.range_m)?.0.confusion
                };
                r.rotation.push(c);
            }
        }
        if let Some(out) = &opts.out {
            let stem = format!("{}_{}", scan_stem(entry), sanitize(engine.name()));
            if index < opts.ply_scans {
                let dir = out.join("ply");
                std::fs::create_dir_all(&dir)
                    .with_context(|| format!("creating {}", dir.display()))?;
                let path = dir.join(format!("{stem}.ply"));
                let colors: Vec<[u8; 3]> = codes_v.iter().map(|&c| color_of(c)).collect();
                let target: Vec<u8> = scan
                    .targets
                    .iter()
                    .map(|t| match t {
                        Some(true) => 1,
                        Some(false) => 0,
                        None => 255,
                    })
                    .collect();
                write_ply(
                    &path,
                    &scan.points,
                    &colors,
                    &[
                        ("label", PlyColumn::U32(&scan.labels)),
                        ("target", PlyColumn::U8(&target)),
                        ("probability", PlyColumn::F32(&probs)),
                        ("confusion", PlyColumn::U8(&codes_v)),
                    ],
                )?;
                files.push(path);
            }
            if index < opts.bev_scans {
                let dir = out.join("bev");
                std::fs::create_dir_all(&dir)
                    .with_context(|| format!("creating {}", dir.display()))?;
                let path = dir.join(format!("{stem}.png"));
                let title = format!(
                    "{} {}/{} ({}), threshold {}",
                    engine.name(),
                    entry.sequence,
                    entry.frame,
                    r.metrics_line(),
                    engine.threshold()
                );
                bev::write_bev(&path, &scan.points, &codes_v, opts.range_m, &title)?;
                files.push(path);
            }
        }
        results.push(r);
    }
    Ok(Some(ScanOut {
        results,
        distance,
        files,
    }))
}

impl ScanResult {
    /// `F1 0.912, P 0.9, R 0.93`: a short line for titles.
    pub fn metrics_line(&self) -> String {
        format!(
            "F1 {:.3}, P {:.3}, R {:.3}",
            self.metrics.f1, self.metrics.precision, self.metrics.recall
        )
    }
}

/// Engine names as file-name parts (`patchwork++` -> `patchworkpp`).
pub fn sanitize(name: &str) -> String {
    name.chars()
        .map(|c| match c {
            '+' => 'p',
            c if c.is_ascii_alphanumeric() || c == '-' || c == '_' => c,
            _ => '_',
        })
        .collect()
}

/// Runs `engines` over `entries` and aggregates (see the module docs).
///
/// # Errors
/// Unreadable scans or labels, engine errors, unwritable outputs.
pub fn evaluate(
    entries: &[ScanEntry],
    map: &LabelMap,
    engines: &[&dyn Engine],
    opts: &EvalOptions,
) -> Result<Evaluation> {
    let angles = opts.angles();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(opts.jobs.max(1))
        .build()
        .context("starting the worker threads")?;
    let bar = if opts.progress {
        indicatif::ProgressBar::new(entries.len() as u64)
    } else {
        indicatif::ProgressBar::hidden()
    };
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{spinner} [{elapsed_precise}] {bar:40} {pos}/{len} scans ({eta} left)",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let mut per_scan: Vec<ScanResult> = Vec::new();
    let mut pooled: Vec<ThresholdHistogram> = engines
        .iter()
        .map(|_| ThresholdHistogram::new(POOLED_GRID_BINS))
        .collect();
    let mut distance = DistanceHistogram::new(opts.range_m);
    let mut files = Vec::new();
    let mut scans = 0usize;
    let mut without = 0usize;
    for (ci, chunk) in entries.chunks(CHUNK).enumerate() {
        let outs: Vec<Result<Option<ScanOut>>> = pool.install(|| {
            chunk
                .par_iter()
                .enumerate()
                .map(|(j, e)| {
                    let r = process(ci * CHUNK + j, e, map, engines, opts, &angles);
                    bar.inc(1);
                    r
                })
                .collect()
        });
        for o in outs {
            let Some(mut o) = o? else {
                without += 1;
                continue;
            };
            scans += 1;
            distance.merge(&o.distance);
            files.append(&mut o.files);
            for (k, mut r) in o.results.into_iter().enumerate() {
                if let (Some(h), Some(acc)) = (r.pooled.take(), pooled.get_mut(k)) {
                    acc.merge(&h);
                }
                per_scan.push(r);
            }
        }
    }
    bar.finish_and_clear();
    let summary = engines
        .iter()
        .enumerate()
        .map(|(k, e)| {
            let mine: Vec<&ScanResult> = per_scan
                .iter()
                .skip(k)
                .step_by(engines.len().max(1))
                .collect();
            summarize(*e, &mine, pooled.get(k), &angles)
        })
        .collect();
    Ok(Evaluation {
        engines: engines.iter().map(|e| e.name().to_string()).collect(),
        scans,
        scans_without_labels: without,
        range_m: opts.range_m,
        rotation_angles_deg: angles,
        rotation_scans: opts.rotation_scans.min(entries.len()),
        summary,
        distance,
        per_scan,
        files,
    })
}

fn summarize(
    engine: &dyn Engine,
    scans: &[&ScanResult],
    pooled: Option<&ThresholdHistogram>,
    angles: &[f64],
) -> EngineSummary {
    let scored: Vec<&&ScanResult> = scans.iter().filter(|r| r.scored > 0).collect();
    let mut confusion = Confusion::default();
    let mut counts = PointCounts::default();
    for r in scans {
        confusion = confusion.merged(r.confusion);
        counts.scored += r.scored;
        counts.ignored_in_range += r.ignored_in_range;
        counts.beyond_range += r.beyond_range;
        counts.no_prediction += r.no_prediction;
    }
    let per_scan_mean = Metrics::mean(scored.iter().map(|r| &r.metrics));
    let n = scored.len().max(1) as f64;
    let bests: Vec<BestThreshold> = scored.iter().filter_map(|r| r.best).collect();
    let nb = bests.len().max(1) as f64;
    // Mean per-scan curve on the grid.
    let mut mt = Vec::new();
    let mut mp = vec![0.0; SCAN_GRID_BINS];
    let mut mr = vec![0.0; SCAN_GRID_BINS];
    let mut mf = vec![0.0; SCAN_GRID_BINS];
    for r in &scored {
        let (t, p, rc) = r.grid.grid_curve();
        mt = t;
        for i in 0..SCAN_GRID_BINS {
            let (pi, ri) = (
                p.get(i).copied().unwrap_or(0.0),
                rc.get(i).copied().unwrap_or(0.0),
            );
            if let (Some(a), Some(b), Some(c)) = (mp.get_mut(i), mr.get_mut(i), mf.get_mut(i)) {
                *a += pi;
                *b += ri;
                *c += if pi + ri > 0.0 {
                    2.0 * pi * ri / (pi + ri)
                } else {
                    0.0
                };
            }
        }
    }
    for v in [&mut mp, &mut mr, &mut mf] {
        for x in v.iter_mut() {
            *x /= n;
        }
    }
    let mean_best = if scored.is_empty() {
        None
    } else {
        let mut best: Option<BestThreshold> = None;
        for i in 0..mt.len() {
            let f = mf.get(i).copied().unwrap_or(0.0);
            if best.is_none_or(|b| f > b.f1) {
                best = Some(BestThreshold {
                    threshold: mt.get(i).copied().unwrap_or(0.0),
                    f1: f,
                    precision: mp.get(i).copied().unwrap_or(0.0),
                    recall: mr.get(i).copied().unwrap_or(0.0),
                });
            }
        }
        best
    };
    let pooled_hist = pooled
        .cloned()
        .unwrap_or_else(|| ThresholdHistogram::new(POOLED_GRID_BINS));
    let pr = PrSummary {
        per_scan_mean_best_threshold: bests.iter().map(|b| b.threshold).sum::<f64>() / nb,
        per_scan_mean_best_f1: bests.iter().map(|b| b.f1).sum::<f64>() / nb,
        per_scan_mean_average_precision: scored.iter().map(|r| r.average_precision).sum::<f64>()
            / n,
        per_scan_mean_curve_best: mean_best,
        pooled_best: pooled_hist.best_f1(),
        mean_curve_thresholds: mt,
        mean_curve_precision: mp,
        mean_curve_recall: mr,
        mean_curve_f1: mf,
        pooled_hist,
    };
    let bands = DISTANCE_BANDS
        .iter()
        .enumerate()
        .map(|(b, &(lo, hi))| {
            let cs: Vec<Confusion> = scans
                .iter()
                .filter_map(|r| r.bands.get(b).copied())
                .filter(|c| c.total() > 0)
                .collect();
            let pooled_c = cs.iter().fold(Confusion::default(), |a, &c| a.merged(c));
            let ms: Vec<Metrics> = cs.iter().map(Confusion::metrics).collect();
            BandSummary {
                lo_m: lo,
                hi_m: hi,
                scans: cs.len(),
                per_scan_mean: Metrics::mean(&ms),
                pooled: pooled_c.metrics(),
                confusion: pooled_c,
            }
        })
        .collect();
    let rotation = if engine.supports_rotation() && !angles.is_empty() {
        RotationSummary::from_scans(angles, scans.iter().map(|r| r.rotation.as_slice()))
    } else {
        None
    };
    EngineSummary {
        engine: engine.name().to_string(),
        threshold: engine.threshold(),
        scans: scored.len(),
        per_scan_mean,
        pooled: confusion.metrics(),
        confusion,
        counts,
        pr,
        bands,
        rotation,
    }
}
