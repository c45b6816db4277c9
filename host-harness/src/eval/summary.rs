//! What `trav eval` reports: the per-scan results and their aggregation per engine (means
//! over scans, pooled counts, PR summaries, distance bands, the rotation study).
//!
//! Pure arithmetic over [`ScanResult`]s; reads and writes nothing.

use super::metrics::{Confusion, Metrics};
use super::pr::{BestThreshold, ThresholdHistogram};
use super::studies::{DistanceHistogram, RotationSummary};
use super::{DISTANCE_BANDS, Engine, POOLED_GRID_BINS, SCAN_GRID_BINS};
use serde::Serialize;
use std::path::PathBuf;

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
    /// Scored points per semantic class (raw label `& 0xFFFF`), ascending by label, and how
    /// many of them were called their class's side (traversable or not).
    pub classes: Vec<ClassCount>,
    /// The scan's PR counts on the `1/512` grid.
    #[serde(skip)]
    pub grid: ThresholdHistogram,
    /// The scan's PR counts on the `1/65536` grid (merged into the pooled curve, then dropped).
    #[serde(skip)]
    pub pooled: Option<ThresholdHistogram>,
}

/// Scored points of one semantic class on one scan (or pooled).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct ClassCount {
    /// Semantic label id (raw label `& 0xFFFF`).
    pub label: u32,
    /// Whether the label map calls the class traversable.
    pub traversable: bool,
    /// Scored points of the class.
    pub points: u64,
    /// Of them, called on the class's side (traversable for a traversable class, not
    /// traversable otherwise).
    pub correct: u64,
}

/// One semantic class of an engine, pooled over scans: where the errors are.
#[derive(Clone, Debug, Serialize)]
pub struct ClassSummary {
    /// Semantic label id.
    pub label: u32,
    /// Class name from the label map (`None` when it has none).
    pub name: Option<String>,
    /// Whether the class is traversable.
    pub traversable: bool,
    /// Scored points.
    pub points: u64,
    /// Called on the class's side.
    pub correct: u64,
    /// `correct / points`: the class's recall of its own side.
    pub recall: f64,
    /// This class's share of the engine's wrong calls.
    pub share_of_errors: f64,
}

/// Pools per-scan class counts into per-class summaries (names filled by the caller).
pub(super) fn pool_classes<'a>(
    scans: impl IntoIterator<Item = &'a ScanResult>,
) -> Vec<ClassSummary> {
    let mut by: std::collections::BTreeMap<u32, ClassCount> = std::collections::BTreeMap::new();
    for r in scans {
        for c in &r.classes {
            let e = by.entry(c.label).or_insert(ClassCount {
                label: c.label,
                traversable: c.traversable,
                ..ClassCount::default()
            });
            e.points += c.points;
            e.correct += c.correct;
        }
    }
    let errors: u64 = by
        .values()
        .map(|c| c.points - c.correct.min(c.points))
        .sum();
    by.into_values()
        .map(|c| ClassSummary {
            label: c.label,
            name: None,
            traversable: c.traversable,
            points: c.points,
            correct: c.correct,
            recall: if c.points > 0 {
                c.correct as f64 / c.points as f64
            } else {
                0.0
            },
            share_of_errors: if errors > 0 {
                (c.points - c.correct.min(c.points)) as f64 / errors as f64
            } else {
                0.0
            },
        })
        .collect()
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
    /// Per semantic class, pooled over scans.
    pub classes: Vec<ClassSummary>,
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

pub(super) fn summarize(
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
        classes: pool_classes(scans.iter().copied()),
    }
}
