//! Activation-range calibration: streaming histograms of every quantisation point over the
//! calibration scans, and the range chosen from them.
//!
//! Method: **percentile clipping** (default 99.99 % per tail, on a 4096-bin-per-sign
//! histogram whose bin width doubles as larger values arrive, so one pass suffices).
//! Why not the alternatives:
//! - naive min-max is set by a handful of outliers (a few voxels at the crop edge, single
//!   far-range returns with extreme normals), which would waste most of the 256 codes on
//!   values almost never seen;
//! - entropy (KL) calibration, TensorRT's default, is known to clip the long but real tails
//!   of LiDAR activations, which belong to sparse distant points: exactly the far-range
//!   obstacles that matter;
//! - 99.99 % keeps all but one value in 10^4 per tail inside the range (clipped values
//!   saturate rather than wrap) while ignoring isolated spikes.
//!
//! The host harness (`trav calibrate`) runs the float reference and feeds [`Collector`];
//! this module only accumulates numbers and writes the JSON stored beside the model
//! (`<model>.calib.json`). It reads no files.

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// Bins per sign of a [`Histogram`].
pub const BINS: usize = 4096;

/// Default percentile per tail.
pub const DEFAULT_PERCENTILE: f64 = 99.99;

/// A two-sided histogram with a bin width that doubles (merging bin pairs) when a value
/// beyond the covered range arrives.
#[derive(Clone, Debug, PartialEq)]
pub struct Histogram {
    width: f64,
    pos: Vec<u64>,
    neg: Vec<u64>,
    /// Smallest value seen.
    pub min: f64,
    /// Largest value seen.
    pub max: f64,
    /// Values seen (non-finite values are counted in `non_finite` instead).
    pub count: u64,
    /// Non-finite values skipped.
    pub non_finite: u64,
}

impl Default for Histogram {
    fn default() -> Self {
        Self::new()
    }
}

impl Histogram {
    /// Empty.
    pub fn new() -> Self {
        Self {
            width: 0.0,
            pos: vec![0; BINS],
            neg: vec![0; BINS],
            min: f64::INFINITY,
            max: f64::NEG_INFINITY,
            count: 0,
            non_finite: 0,
        }
    }

    fn grow(&mut self) {
        for h in [&mut self.pos, &mut self.neg] {
            for i in 0..BINS / 2 {
                h[i] = h[2 * i] + h[2 * i + 1];
            }
            for v in &mut h[BINS / 2..] {
                *v = 0;
            }
        }
        self.width *= 2.0;
    }

    /// Adds values.
    pub fn add(&mut self, values: &[f32]) {
        let m = values
            .iter()
            .filter(|v| v.is_finite())
            .fold(0.0f64, |m, &v| m.max(f64::from(v).abs()));
        if self.width == 0.0 && m > 0.0 {
            self.width = m / (BINS as f64) * 1.000_001;
        }
        while self.width > 0.0 && m >= self.width * BINS as f64 {
            self.grow();
        }
        for &v in values {
            if !v.is_finite() {
                self.non_finite += 1;
                continue;
            }
            let v = f64::from(v);
            self.min = self.min.min(v);
            self.max = self.max.max(v);
            self.count += 1;
            let (h, a) = if v >= 0.0 {
                (&mut self.pos, v)
            } else {
                (&mut self.neg, -v)
            };
            let i = if self.width > 0.0 {
                ((a / self.width) as usize).min(BINS - 1)
            } else {
                0
            };
            h[i] += 1;
        }
    }

    /// The magnitude below which `fraction` of all values of one sign lie... expressed over
    /// all values: the upper end `hi` such that at most `(1 - p) * count` values exceed it
    /// (upper bin edge), and likewise `lo` for the negative tail. Returns `(lo, hi)`, clamped
    /// to the observed `[min, max]`.
    pub fn percentile_range(&self, percentile: f64) -> (f64, f64) {
        if self.count == 0 {
            return (0.0, 0.0);
        }
        let p = (percentile / 100.0).clamp(0.0, 1.0);
        let allowed = ((1.0 - p) * self.count as f64).floor() as u64;
        let tail = |h: &[u64]| -> f64 {
            let mut above = 0u64;
            for i in (0..BINS).rev() {
                if above + h[i] > allowed {
                    return (i + 1) as f64 * self.width;
                }
                above += h[i];
            }
            0.0
        };
        let hi = tail(&self.pos).min(self.max.max(0.0));
        let lo = (-tail(&self.neg)).max(self.min.min(0.0));
        (lo, hi)
    }

    /// The expected squared error per value of quantising this tensor to 256 codes over
    /// `[lo, hi]` (`lo <= 0 <= hi`): values inside round to the nearest code (error
    /// `min(v^2, step^2 / 12)`: a value nearer zero than half a step lands on the exact zero
    /// code), values outside saturate (error `(|v| - bound)^2`). Each bin counts at its
    /// centre.
    pub fn quantisation_mse(&self, lo: f64, hi: f64) -> f64 {
        if self.count == 0 || self.width == 0.0 {
            return 0.0;
        }
        let step = (hi - lo) / 255.0;
        let rounding = step * step / 12.0;
        let side = |h: &[u64], bound: f64| -> f64 {
            let mut e = 0.0;
            for (i, &n) in h.iter().enumerate() {
                if n == 0 {
                    continue;
                }
                let v = (i as f64 + 0.5) * self.width;
                let err = if v > bound {
                    (v - bound) * (v - bound)
                } else {
                    (v * v).min(rounding)
                };
                e += n as f64 * err;
            }
            e
        };
        (side(&self.pos, hi) + side(&self.neg, -lo)) / self.count as f64
    }

    /// The range of least [`Histogram::quantisation_mse`] among the observed `[min, max]`
    /// scaled by `MSE_STEPS` factors from 1 down to 1/64 (log-spaced), both tails scaled
    /// together so the zero point stays put.
    pub fn mse_range(&self) -> (f64, f64) {
        let (lo0, hi0) = (self.min.min(0.0), self.max.max(0.0));
        if self.count == 0 || hi0 - lo0 <= 0.0 {
            return (lo0, hi0);
        }
        let mut best = (f64::INFINITY, lo0, hi0);
        for k in 0..MSE_STEPS {
            let a = libm::exp2(-6.0 * k as f64 / (MSE_STEPS - 1) as f64);
            let (lo, hi) = (lo0 * a, hi0 * a);
            let e = self.quantisation_mse(lo, hi);
            if e < best.0 {
                best = (e, lo, hi);
            }
        }
        (best.1, best.2)
    }
}

/// Candidate scalings of the observed range in [`Histogram::mse_range`].
pub const MSE_STEPS: usize = 241;

/// One tensor's calibration result.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TensorRange {
    /// Chosen lower end.
    pub lo: f64,
    /// Chosen upper end.
    pub hi: f64,
    /// Observed minimum.
    pub min: f64,
    /// Observed maximum.
    pub max: f64,
    /// Values seen.
    pub count: u64,
}

/// The calibration file stored beside a model.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Calibration {
    /// `"trav-calibration-1"`.
    pub format: String,
    /// `"percentile"` or `"minmax"`.
    pub method: String,
    /// Percentile per tail (for `percentile`).
    pub percentile: f64,
    /// Why this method (human-readable, stored with the data).
    pub rationale: String,
    /// Voxel size the calibration ran at, metres.
    pub voxel_size: f64,
    /// Scans used.
    pub scans: Vec<String>,
    /// Ranges by quantisation point (`trav_weights_gen::quantize::point_names`).
    pub tensors: BTreeMap<String, TensorRange>,
}

/// Range-selection method.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Method {
    /// Clip each tail at this percentile.
    Percentile(f64),
    /// Observed min and max.
    MinMax,
    /// Least expected quantisation error per tensor ([`Histogram::mse_range`]).
    Mse,
}

impl Method {
    /// The method's name in the calibration file and on the command line, and its
    /// percentile (`100` where none applies).
    pub fn describe(self) -> (&'static str, f64) {
        match self {
            Method::Percentile(p) => ("percentile", p),
            Method::MinMax => ("minmax", 100.0),
            Method::Mse => ("mse", 100.0),
        }
    }
}

/// Collects histograms by tensor name.
#[derive(Clone, Debug, Default)]
pub struct Collector {
    /// Histograms by name.
    pub hists: BTreeMap<String, Histogram>,
    /// Scans added.
    pub scans: Vec<String>,
}

impl Collector {
    /// Adds values of tensor `name`.
    pub fn add(&mut self, name: &str, values: &[f32]) {
        self.hists.entry(name.to_string()).or_default().add(values);
    }

    /// The calibration file.
    pub fn finish(&self, method: Method, voxel_size: f64) -> Calibration {
        let (name, pct) = method.describe();
        let tensors = self
            .hists
            .iter()
            .map(|(k, h)| {
                let (lo, hi) = match method {
                    Method::Percentile(p) => h.percentile_range(p),
                    Method::MinMax => (h.min.min(0.0), h.max.max(0.0)),
                    Method::Mse => h.mse_range(),
                };
                (
                    k.clone(),
                    TensorRange {
                        lo,
                        hi,
                        min: h.min,
                        max: h.max,
                        count: h.count,
                    },
                )
            })
            .collect();
        Calibration {
            format: "trav-calibration-1".into(),
            method: name.into(),
            percentile: pct,
            rationale: rationale(method).into(),
            voxel_size,
            scans: self.scans.clone(),
            tensors,
        }
    }
}

fn rationale(method: Method) -> &'static str {
    match method {
        Method::Percentile(_) => {
            "per-tensor percentile clipping of each tail: min-max is set by rare outliers \
             (crop-edge voxels, isolated far returns) and wastes codes; entropy calibration \
             clips the real long tails of sparse far-range LiDAR features"
        }
        Method::MinMax => "observed min and max: nothing saturates, the step is widest",
        Method::Mse => {
            "per-tensor range of least expected squared quantisation error (rounding inside, \
             saturation outside), searched over scalings of the observed range"
        }
    }
}

impl Calibration {
    /// The ranges the quantiser takes.
    pub fn ranges(&self) -> crate::quantize::Ranges {
        self.tensors
            .iter()
            .map(|(k, r)| (k.clone(), crate::quantize::Range { lo: r.lo, hi: r.hi }))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentile_clips_a_rare_outlier_and_minmax_does_not() {
        let mut c = Collector::default();
        let mut v: Vec<f32> = (0..100_000).map(|i| (i % 1000) as f32 / 1000.0).collect();
        v.push(500.0);
        c.add("t", &v);
        let p = c.finish(Method::Percentile(99.99), 0.1);
        let r = &p.tensors["t"];
        assert!(r.hi < 1.2 && r.hi > 0.9, "hi {}", r.hi);
        assert_eq!(r.max, 500.0);
        let m = c.finish(Method::MinMax, 0.1);
        assert_eq!(m.tensors["t"].hi, 500.0);
    }

    #[test]
    fn mse_clips_a_long_tail_and_keeps_a_uniform_range() {
        // Exponential values (a post-ReLU-like long tail): the least-error range clips the
        // sparse tail, and is no worse than min-max by its own measure.
        let mut h = Histogram::new();
        let v: Vec<f32> = (1..100_000).map(|i| -(i as f32 / 100_000.0).ln()).collect();
        h.add(&v);
        let (lo, hi) = h.mse_range();
        assert_eq!(lo, 0.0);
        assert!(hi < h.max && hi > 8.0, "hi {hi} max {}", h.max);
        assert!(h.quantisation_mse(lo, hi) < h.quantisation_mse(0.0, h.max));
        // Uniform values: clipping any of them costs more than the finer step saves.
        let mut u = Histogram::new();
        u.add(&(0..10_000).map(|i| i as f32 / 10_000.0).collect::<Vec<_>>());
        let (_, hi) = u.mse_range();
        assert!(hi > 0.97, "hi {hi}");
        assert!(u.quantisation_mse(0.0, hi) <= u.quantisation_mse(0.0, 0.5));
    }

    #[test]
    fn growing_keeps_counts() {
        let mut h = Histogram::new();
        h.add(&[0.5, -0.25]);
        h.add(&[1000.0, -3.0]);
        assert_eq!(h.count, 4);
        assert_eq!(h.pos.iter().sum::<u64>() + h.neg.iter().sum::<u64>(), 4);
        let (lo, hi) = h.percentile_range(100.0);
        assert!(hi >= 1000.0 && lo <= -3.0);
    }
}
