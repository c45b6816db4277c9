//! Precision-recall curves with scikit-learn's conventions, and threshold histograms.
//!
//! [`precision_recall_curve`] is `sklearn.metrics.precision_recall_curve` (scikit-learn 1.1
//! and later, `drop_intermediate=False`): thresholds are the distinct scores, ascending; a
//! point is positive when its score is `>=` the threshold; `precision` and `recall` have one
//! more element than `thresholds`, the last being `(1, 0)`; precision with no predicted
//! positive is 0, and recall is 1 everywhere when there is no positive target.
//!
//! [`ThresholdHistogram`] counts targets by score bin on a `1/bins` grid (bins a power of
//! two), so that the curve at the grid thresholds `k / bins` is exact and any number of
//! scans can be pooled in bounded memory; sums of counts do not depend on the order scans
//! are added in.

use serde::Serialize;

/// A precision-recall curve.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct PrCurve {
    /// Precision at each threshold, then 1.
    pub precision: Vec<f64>,
    /// Recall at each threshold, then 0.
    pub recall: Vec<f64>,
    /// The thresholds, ascending.
    pub thresholds: Vec<f64>,
}

/// The threshold of a curve that maximises F1.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct BestThreshold {
    /// The threshold (the lowest one where F1 ties).
    pub threshold: f64,
    /// F1 there.
    pub f1: f64,
    /// Precision there.
    pub precision: f64,
    /// Recall there.
    pub recall: f64,
}

fn f1_of(p: f64, r: f64) -> f64 {
    if p + r > 0.0 {
        2.0 * p * r / (p + r)
    } else {
        0.0
    }
}

impl PrCurve {
    /// The F1-optimal threshold (`np.argmax` of F1 over the points that have a threshold);
    /// `None` for an empty curve.
    pub fn best_f1(&self) -> Option<BestThreshold> {
        let mut best: Option<BestThreshold> = None;
        for ((&t, &p), &r) in self
            .thresholds
            .iter()
            .zip(&self.precision)
            .zip(&self.recall)
        {
            let f1 = f1_of(p, r);
            if best.is_none_or(|b| f1 > b.f1) {
                best = Some(BestThreshold {
                    threshold: t,
                    f1,
                    precision: p,
                    recall: r,
                });
            }
        }
        best
    }

    /// `sklearn.metrics.average_precision_score`: `-sum(diff(recall) * precision[:-1])`.
    pub fn average_precision(&self) -> f64 {
        let mut ap = 0.0;
        for i in 0..self.thresholds.len() {
            if let (Some(&r0), Some(&r1), Some(&p)) = (
                self.recall.get(i),
                self.recall.get(i + 1),
                self.precision.get(i),
            ) {
                ap -= (r1 - r0) * p;
            }
        }
        ap
    }
}

/// `sklearn.metrics.precision_recall_curve(targets, scores)`; NaN scores must be removed by
/// the caller (they are skipped here).
pub fn precision_recall_curve(targets: &[bool], scores: &[f32]) -> PrCurve {
    let mut pairs: Vec<(f32, bool)> = targets
        .iter()
        .zip(scores)
        .filter(|(_, s)| !s.is_nan())
        .map(|(&t, &s)| (s, t))
        .collect();
    if pairs.is_empty() {
        return PrCurve {
            precision: vec![1.0],
            recall: vec![0.0],
            thresholds: Vec::new(),
        };
    }
    pairs.sort_by(|a, b| b.0.total_cmp(&a.0));
    // Cumulative counts at the last index of each distinct score, descending.
    let mut tps = Vec::new();
    let mut fps = Vec::new();
    let mut thr = Vec::new();
    let mut tp = 0u64;
    let mut fp = 0u64;
    for (i, &(s, t)) in pairs.iter().enumerate() {
        if t {
            tp += 1;
        } else {
            fp += 1;
        }
        let last = pairs.get(i + 1).is_none_or(|n| n.0 != s);
        if last {
            tps.push(tp);
            fps.push(fp);
            thr.push(f64::from(s));
        }
    }
    curve_from_cumulative(&tps, &fps, thr)
}

/// The curve from cumulative counts ordered by descending threshold.
fn curve_from_cumulative(tps: &[u64], fps: &[u64], mut thresholds: Vec<f64>) -> PrCurve {
    let total_pos = tps.last().copied().unwrap_or(0);
    let mut precision: Vec<f64> = tps
        .iter()
        .zip(fps)
        .map(|(&t, &f)| {
            if t + f == 0 {
                0.0
            } else {
                t as f64 / (t + f) as f64
            }
        })
        .collect();
    let mut recall: Vec<f64> = tps
        .iter()
        .map(|&t| {
            if total_pos == 0 {
                1.0
            } else {
                t as f64 / total_pos as f64
            }
        })
        .collect();
    precision.reverse();
    recall.reverse();
    thresholds.reverse();
    precision.push(1.0);
    recall.push(0.0);
    PrCurve {
        precision,
        recall,
        thresholds,
    }
}

/// Counts of traversable / not-traversable targets by score bin of width `1 / bins`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ThresholdHistogram {
    pos: Vec<u64>,
    neg: Vec<u64>,
}

impl ThresholdHistogram {
    /// An empty histogram; `bins` is rounded up to a power of two (at least 2).
    pub fn new(bins: usize) -> Self {
        let b = bins.max(2).next_power_of_two();
        Self {
            pos: vec![0; b],
            neg: vec![0; b],
        }
    }

    /// Number of bins.
    pub fn bins(&self) -> usize {
        self.pos.len()
    }

    fn bin(&self, score: f32) -> usize {
        let b = self.pos.len();
        // Exact: `score * b` is exact in f64 for a power-of-two `b`.
        let k = (f64::from(score.clamp(0.0, 1.0)) * b as f64).floor() as usize;
        k.min(b - 1)
    }

    /// Counts one point (NaN scores are skipped).
    pub fn add(&mut self, target: bool, score: f32) {
        if score.is_nan() {
            return;
        }
        let k = self.bin(score);
        let v = if target { &mut self.pos } else { &mut self.neg };
        if let Some(c) = v.get_mut(k) {
            *c += 1;
        }
    }

    /// Adds another histogram of the same size (others are ignored).
    pub fn merge(&mut self, o: &Self) {
        if o.bins() != self.bins() {
            return;
        }
        for (a, b) in self.pos.iter_mut().zip(&o.pos) {
            *a += b;
        }
        for (a, b) in self.neg.iter_mut().zip(&o.neg) {
            *a += b;
        }
    }

    /// Points counted.
    pub fn total(&self) -> u64 {
        self.pos.iter().sum::<u64>() + self.neg.iter().sum::<u64>()
    }

    /// Precision and recall at every grid threshold `k / bins`, `k = 0..bins` (a point is
    /// positive when its score is `>= k / bins`), with the conventions of
    /// [`precision_recall_curve`]; `(thresholds, precision, recall)`.
    pub fn grid_curve(&self) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
        let b = self.bins();
        let total_pos: u64 = self.pos.iter().sum();
        let mut tp = 0u64;
        let mut fp = 0u64;
        let mut p = vec![0.0; b];
        let mut r = vec![0.0; b];
        for k in (0..b).rev() {
            tp += self.pos.get(k).copied().unwrap_or(0);
            fp += self.neg.get(k).copied().unwrap_or(0);
            if let (Some(pk), Some(rk)) = (p.get_mut(k), r.get_mut(k)) {
                *pk = if tp + fp == 0 {
                    0.0
                } else {
                    tp as f64 / (tp + fp) as f64
                };
                *rk = if total_pos == 0 {
                    1.0
                } else {
                    tp as f64 / total_pos as f64
                };
            }
        }
        let t = (0..b).map(|k| k as f64 / b as f64).collect();
        (t, p, r)
    }

    /// The F1-optimal grid threshold; `None` when nothing was counted.
    pub fn best_f1(&self) -> Option<BestThreshold> {
        if self.total() == 0 {
            return None;
        }
        let (t, p, r) = self.grid_curve();
        PrCurve {
            precision: p,
            recall: r,
            thresholds: t,
        }
        .best_f1()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn small_curve_by_hand() {
        // sklearn: precision_recall_curve([0, 0, 1, 1], [0.1, 0.4, 0.35, 0.8])
        let c = precision_recall_curve(&[false, false, true, true], &[0.1, 0.4, 0.35, 0.8]);
        let f = |v: &[f64]| {
            v.iter()
                .map(|x| (x * 1e6).round() / 1e6)
                .collect::<Vec<_>>()
        };
        assert_eq!(f(&c.precision), vec![0.5, 0.666667, 0.5, 1.0, 1.0]);
        assert_eq!(f(&c.recall), vec![1.0, 1.0, 0.5, 0.5, 0.0]);
        assert_eq!(
            c.thresholds,
            [0.1f32, 0.35, 0.4, 0.8].map(f64::from).to_vec()
        );
    }

    #[test]
    fn histogram_matches_exact_curve_on_grid_scores() {
        let scores: Vec<f32> = (0..64).map(|i| ((i * 37) % 64) as f32 / 64.0).collect();
        let targets: Vec<bool> = (0..64).map(|i| (i * 7) % 3 == 0).collect();
        let mut h = ThresholdHistogram::new(64);
        for (&t, &s) in targets.iter().zip(&scores) {
            h.add(t, s);
        }
        let (t, p, r) = h.grid_curve();
        let c = precision_recall_curve(&targets, &scores);
        assert_eq!(t, c.thresholds);
        assert_eq!(p, c.precision[..64].to_vec());
        assert_eq!(r, c.recall[..64].to_vec());
    }
}
