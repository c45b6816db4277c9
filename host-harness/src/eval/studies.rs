//! The rotation study (Figure 5) and the distance study (Figure 3).
//!
//! Rotation: each scan of the study is rotated about z by every angle and scored again;
//! per angle the metrics are averaged over the scans (the authors' protocol) and pooled, and
//! the spread of precision and recall over the angles is reported (max - min, population
//! standard deviation).
//!
//! Distance: a histogram of the 3-D distance to the sensor of every finite return within the
//! range, in [`DISTANCE_BIN_M`] bins, normalised to a probability density (integral 1), for
//! all returns and per class; the per-band metrics are in [`super::BandSummary`].

use super::metrics::{Confusion, Metrics, mean_std};
use serde::Serialize;

/// Width of a distance bin, metres.
pub const DISTANCE_BIN_M: f64 = 0.5;

/// Spread of one metric over the angles.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Spread {
    /// Smallest value.
    pub min: f64,
    /// Largest value.
    pub max: f64,
    /// `max - min`.
    pub max_minus_min: f64,
    /// Mean over the angles.
    pub mean: f64,
    /// Population standard deviation over the angles.
    pub std: f64,
}

impl Spread {
    /// The spread of `values` (zeros for none).
    pub fn of(values: &[f64]) -> Self {
        if values.is_empty() {
            return Self::default();
        }
        let min = values.iter().copied().fold(f64::INFINITY, f64::min);
        let max = values.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let (mean, std) = mean_std(values);
        Self {
            min,
            max,
            max_minus_min: max - min,
            mean,
            std,
        }
    }
}

/// The rotation study of one engine.
#[derive(Clone, Debug, Serialize)]
pub struct RotationSummary {
    /// Angles, degrees.
    pub angles_deg: Vec<f64>,
    /// Scans in the study.
    pub scans: usize,
    /// Per angle, mean over the scans.
    pub per_scan_mean: Vec<Metrics>,
    /// Per angle, pooled over the scans' points.
    pub pooled: Vec<Metrics>,
    /// Spread of the per-scan-mean precision over the angles.
    pub precision_spread: Spread,
    /// Spread of the per-scan-mean recall over the angles.
    pub recall_spread: Spread,
    /// Spread of the per-scan-mean F1 over the angles.
    pub f1_spread: Spread,
}

impl RotationSummary {
    /// Aggregates per-scan, per-angle confusions (scans with no rotation data are skipped);
    /// `None` when no scan has any.
    pub fn from_scans<'a>(
        angles: &[f64],
        scans: impl IntoIterator<Item = &'a [Confusion]>,
    ) -> Option<Self> {
        let scans: Vec<&[Confusion]> = scans
            .into_iter()
            .filter(|s| s.len() == angles.len() && s.iter().any(|c| c.total() > 0))
            .collect();
        if scans.is_empty() || angles.is_empty() {
            return None;
        }
        let mut per_scan_mean = Vec::new();
        let mut pooled = Vec::new();
        for a in 0..angles.len() {
            let cs: Vec<Confusion> = scans.iter().filter_map(|s| s.get(a).copied()).collect();
            let ms: Vec<Metrics> = cs.iter().map(Confusion::metrics).collect();
            per_scan_mean.push(Metrics::mean(&ms));
            pooled.push(
                cs.iter()
                    .fold(Confusion::default(), |x, &c| x.merged(c))
                    .metrics(),
            );
        }
        let col = |f: fn(&Metrics) -> f64| -> Vec<f64> { per_scan_mean.iter().map(f).collect() };
        Some(Self {
            angles_deg: angles.to_vec(),
            scans: scans.len(),
            precision_spread: Spread::of(&col(|m| m.precision)),
            recall_spread: Spread::of(&col(|m| m.recall)),
            f1_spread: Spread::of(&col(|m| m.f1)),
            per_scan_mean,
            pooled,
        })
    }
}

/// Counts of point distances in [`DISTANCE_BIN_M`] bins up to the range.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct DistanceHistogram {
    /// Bin width, metres.
    pub bin_m: f64,
    /// Every finite return within the range (any label).
    pub all: Vec<u64>,
    /// Traversable points.
    pub traversable: Vec<u64>,
    /// Not-traversable points.
    pub not_traversable: Vec<u64>,
}

impl DistanceHistogram {
    /// Empty bins covering `0..range_m`.
    pub fn new(range_m: f64) -> Self {
        let n = (range_m / DISTANCE_BIN_M).ceil().max(1.0) as usize;
        Self {
            bin_m: DISTANCE_BIN_M,
            all: vec![0; n],
            traversable: vec![0; n],
            not_traversable: vec![0; n],
        }
    }

    /// Counts the points of one scan (no-return slots at the origin are skipped).
    pub fn add_scan(&mut self, targets: &[Option<bool>], dist: &[f64]) {
        for (&t, &d) in targets.iter().zip(dist) {
            if !(d.is_finite() && d > 0.0) {
                continue;
            }
            let k = (d / self.bin_m).floor() as usize;
            if k >= self.all.len() {
                continue;
            }
            if let Some(c) = self.all.get_mut(k) {
                *c += 1;
            }
            let v = match t {
                Some(true) => &mut self.traversable,
                Some(false) => &mut self.not_traversable,
                None => continue,
            };
            if let Some(c) = v.get_mut(k) {
                *c += 1;
            }
        }
    }

    /// Adds another histogram of the same shape.
    pub fn merge(&mut self, o: &Self) {
        for (a, b) in [
            (&mut self.all, &o.all),
            (&mut self.traversable, &o.traversable),
            (&mut self.not_traversable, &o.not_traversable),
        ] {
            for (x, y) in a.iter_mut().zip(b) {
                *x += y;
            }
        }
    }

    /// Bin centres, metres.
    pub fn centres(&self) -> Vec<f64> {
        (0..self.all.len())
            .map(|k| (k as f64 + 0.5) * self.bin_m)
            .collect()
    }

    /// Counts normalised to a density (per metre, integral 1; zeros for no points).
    pub fn density(&self, counts: &[u64]) -> Vec<f64> {
        let total: u64 = counts.iter().sum();
        counts
            .iter()
            .map(|&c| {
                if total == 0 {
                    0.0
                } else {
                    c as f64 / (total as f64 * self.bin_m)
                }
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn density_integrates_to_one() {
        let mut h = DistanceHistogram::new(45.0);
        h.add_scan(
            &[Some(true), Some(false), None, Some(true), None],
            &[1.0, 2.2, 44.9, 45.0, 0.0],
        );
        assert_eq!(h.all.iter().sum::<u64>(), 3);
        assert_eq!(h.traversable.iter().sum::<u64>(), 1);
        let d = h.density(&h.all);
        let integral: f64 = d.iter().map(|v| v * h.bin_m).sum();
        assert!((integral - 1.0).abs() < 1e-12);
    }

    #[test]
    fn spread_of_values() {
        let s = Spread::of(&[0.9, 0.95, 0.92]);
        assert!((s.max_minus_min - 0.05).abs() < 1e-12);
        assert!(s.std > 0.0);
    }
}
