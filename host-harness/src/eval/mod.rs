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
//! - [`folds`]: leave-one-sequence-out cross-validation of the card and threshold choice;
//! - [`report`]: JSON and CSV of every number; [`plots`] and [`bev`]: PNGs.
//!
//! Points count when their label maps to traversable / not traversable and they lie within
//! [`EvalOptions::range_m`] (45 m) of the sensor (3-D distance, as the core's crop); ignored
//! labels, points beyond the range and labelled points without a prediction are counted and
//! left out.

pub mod bev;
pub mod folds;
pub mod metrics;
pub mod plots;
pub mod pr;
pub mod report;
pub mod studies;

mod engines;
mod run;
mod summary;

pub use engines::{BaselineEngine, Engine, EvalScan, FloatEngine, Int8Engine};
pub use run::{EvalOptions, evaluate};
pub use summary::{
    BandSummary, ClassCount, ClassSummary, EngineSummary, Evaluation, PointCounts, PrSummary,
    ScanResult,
};

use crate::io::ScanEntry;
use trav_core::Point;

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
