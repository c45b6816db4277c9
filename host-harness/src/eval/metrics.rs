//! Binary confusion counts and the metrics of the paper, with scikit-learn's conventions.
//!
//! The positive class is "traversable". A ratio whose denominator is zero is 0, as
//! scikit-learn returns with `zero_division` left at its default (it warns). "MIOU" of the
//! authors is scikit-learn's binary `jaccard_score`: the IoU of the traversable class alone;
//! [`Metrics::mean_iou`] is the true mean of both classes' IoU (`jaccard_score(average="macro")`).

use serde::Serialize;

/// Counts of one binary confusion matrix.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct Confusion {
    /// Traversable, predicted traversable.
    pub tp: u64,
    /// Not traversable, predicted traversable (the dangerous error).
    pub fp: u64,
    /// Not traversable, predicted not traversable.
    pub tn: u64,
    /// Traversable, predicted not traversable.
    #[serde(rename = "fn")]
    pub fn_: u64,
}

fn ratio(a: u64, b: u64) -> f64 {
    if b == 0 { 0.0 } else { a as f64 / b as f64 }
}

impl Confusion {
    /// Counts one point.
    pub fn add(&mut self, target: bool, predicted: bool) {
        match (target, predicted) {
            (true, true) => self.tp += 1,
            (false, true) => self.fp += 1,
            (false, false) => self.tn += 1,
            (true, false) => self.fn_ += 1,
        }
    }

    /// The counts of `targets` against `predicted`, element by element.
    pub fn from_slices(targets: &[bool], predicted: &[bool]) -> Self {
        let mut c = Self::default();
        for (&t, &p) in targets.iter().zip(predicted) {
            c.add(t, p);
        }
        c
    }

    /// Sum of two matrices.
    pub fn merged(self, o: Self) -> Self {
        Self {
            tp: self.tp + o.tp,
            fp: self.fp + o.fp,
            tn: self.tn + o.tn,
            fn_: self.fn_ + o.fn_,
        }
    }

    /// Points counted.
    pub fn total(&self) -> u64 {
        self.tp + self.fp + self.tn + self.fn_
    }

    /// The metrics of these counts.
    pub fn metrics(&self) -> Metrics {
        let precision = ratio(self.tp, self.tp + self.fp);
        let recall = ratio(self.tp, self.tp + self.fn_);
        let f1 = ratio(2 * self.tp, 2 * self.tp + self.fp + self.fn_);
        let iou_traversable = ratio(self.tp, self.tp + self.fp + self.fn_);
        let iou_not_traversable = ratio(self.tn, self.tn + self.fp + self.fn_);
        Metrics {
            precision,
            recall,
            f1,
            accuracy: ratio(self.tp + self.tn, self.total()),
            iou_traversable,
            iou_not_traversable,
            mean_iou: 0.5 * (iou_traversable + iou_not_traversable),
        }
    }
}

/// The metrics of one confusion matrix (or their mean over scans).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Metrics {
    /// TP / (TP + FP).
    pub precision: f64,
    /// TP / (TP + FN).
    pub recall: f64,
    /// 2 TP / (2 TP + FP + FN).
    pub f1: f64,
    /// (TP + TN) / all.
    pub accuracy: f64,
    /// IoU of the traversable class: the authors' "MIOU" (`jaccard_score`, binary).
    pub iou_traversable: f64,
    /// IoU of the not-traversable class.
    pub iou_not_traversable: f64,
    /// Mean of both classes' IoU (`jaccard_score(average="macro")`).
    pub mean_iou: f64,
}

impl Metrics {
    /// Field names, in [`Metrics::values`] order (CSV headers).
    pub const NAMES: [&'static str; 7] = [
        "precision",
        "recall",
        "f1",
        "accuracy",
        "iou_traversable",
        "iou_not_traversable",
        "mean_iou",
    ];

    /// The values, in [`Metrics::NAMES`] order.
    pub fn values(&self) -> [f64; 7] {
        [
            self.precision,
            self.recall,
            self.f1,
            self.accuracy,
            self.iou_traversable,
            self.iou_not_traversable,
            self.mean_iou,
        ]
    }

    /// The element-wise mean over `items`, summed in order (zero for none).
    pub fn mean<'a>(items: impl IntoIterator<Item = &'a Metrics>) -> Metrics {
        let mut sum = [0.0f64; 7];
        let mut n = 0usize;
        for m in items {
            for (s, v) in sum.iter_mut().zip(m.values()) {
                *s += v;
            }
            n += 1;
        }
        if n > 0 {
            for s in &mut sum {
                *s /= n as f64;
            }
        }
        let [
            precision,
            recall,
            f1,
            accuracy,
            iou_traversable,
            iou_not_traversable,
            mean_iou,
        ] = sum;
        Metrics {
            precision,
            recall,
            f1,
            accuracy,
            iou_traversable,
            iou_not_traversable,
            mean_iou,
        }
    }
}

/// Per-scan mean and population standard deviation of a sequence of values.
pub fn mean_std(values: &[f64]) -> (f64, f64) {
    if values.is_empty() {
        return (0.0, 0.0);
    }
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    let var = values.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / n;
    (mean, var.sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hand_counted() {
        let c = Confusion {
            tp: 6,
            fp: 2,
            tn: 10,
            fn_: 4,
        };
        let m = c.metrics();
        assert!((m.precision - 0.75).abs() < 1e-12);
        assert!((m.recall - 0.6).abs() < 1e-12);
        assert!((m.f1 - 12.0 / 18.0).abs() < 1e-12);
        assert!((m.accuracy - 16.0 / 22.0).abs() < 1e-12);
        assert!((m.iou_traversable - 0.5).abs() < 1e-12);
        assert!((m.iou_not_traversable - 10.0 / 16.0).abs() < 1e-12);
        let z = Confusion::default().metrics();
        assert_eq!(z, Metrics::default());
    }
}
