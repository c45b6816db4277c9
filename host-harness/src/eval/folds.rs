//! Leave-one-sequence-out cross-validation of the choices made after training: which card
//! (voxel size, calibration, number format) and which threshold to ship.
//!
//! Each sequence of the evaluated scans is one fold. For fold `s`, the candidate and the
//! threshold (on the per-scan `1/512` PR grid, [`super::SCAN_GRID_BINS`]) that maximise the
//! mean per-scan F1 over the scans of every *other* sequence are chosen, and that choice is
//! scored on the scans of `s` alone, which chose nothing. The mean and spread over folds is
//! the estimate of how well "choose on what you have, ship, meet a new place" works, which
//! one validation set cannot give. A baseline engine without a threshold (Patchwork++) is
//! scored on the same folds, side by side.
//!
//! What this does not remove: a fold whose sequence trained the checkpoint
//! ([`FoldRow::trained_on_fold`], from the card's `training_data`) scores the network on its
//! own training scans. Those folds are flagged and summarised apart; only the untrained
//! folds say anything about unseen places. Per-fold checkpoints remove it: a candidate with
//! a [`Candidate::fold`] was trained without that sequence, and where a fold has such
//! candidates only they compete for it (the shared checkpoints compete for the others).
//!
//! Pure arithmetic over [`ScanResult`]s; reads and writes nothing.

use super::ScanResult;
use super::metrics::mean_std;
use super::studies::Spread;
use serde::Serialize;
use std::collections::BTreeSet;

/// One candidate of the selection: one network engine of one card, with its per-scan
/// results.
#[derive(Clone, Debug)]
pub struct Candidate<'a> {
    /// Name (card and engine).
    pub name: String,
    /// Voxel size, metres.
    pub voxel: f64,
    /// Sequences any of whose scans trained the checkpoint.
    pub trained_sequences: BTreeSet<String>,
    /// The sequence this checkpoint was trained without, for that fold alone (`None`: a
    /// shared checkpoint, a candidate for every fold without a per-fold one).
    pub fold: Option<String>,
    /// Its result on every evaluated scan.
    pub scans: Vec<&'a ScanResult>,
}

/// One fold: one sequence held out of the choice.
#[derive(Clone, Debug, Serialize)]
pub struct FoldRow {
    /// The held-out sequence.
    pub sequence: String,
    /// Its scans.
    pub scans: usize,
    /// The candidate chosen on the other sequences.
    pub chosen: String,
    /// Its voxel size, metres.
    pub voxel: f64,
    /// The threshold chosen on the other sequences.
    pub threshold: f64,
    /// Mean per-scan F1 of the choice on the other sequences (what chose it).
    pub selection_f1: f64,
    /// Mean per-scan F1 of the choice on the held-out sequence.
    pub f1: f64,
    /// Mean per-scan precision there.
    pub precision: f64,
    /// Mean per-scan recall there.
    pub recall: f64,
    /// The baseline's mean per-scan F1 on the held-out sequence (`None`: no baseline).
    pub baseline_f1: Option<f64>,
    /// Whether the chosen candidate's checkpoint was trained on scans of this sequence.
    pub trained_on_fold: bool,
}

/// The cross-validation of one engine kind (`float` or `int8`).
#[derive(Clone, Debug, Serialize)]
pub struct FoldsReport {
    /// Engine kind whose candidates were compared.
    pub engine: String,
    /// Candidate names, in order.
    pub candidates: Vec<String>,
    /// Baseline engine, if any.
    pub baseline: Option<String>,
    /// One row per sequence.
    pub folds: Vec<FoldRow>,
    /// Spread of the held-out F1 over every fold.
    pub f1: Spread,
    /// Spread of the held-out F1 over the folds the checkpoint was not trained on.
    pub f1_untrained: Spread,
    /// Spread of the baseline's F1 over every fold.
    pub baseline_f1: Option<Spread>,
    /// Spread of the baseline's F1 over the untrained folds.
    pub baseline_f1_untrained: Option<Spread>,
    /// Folds where the choice beats the baseline.
    pub wins: usize,
}

/// Per-scan F1, precision and recall at every grid threshold.
struct GridScores {
    sequence: String,
    f1: Vec<f64>,
    precision: Vec<f64>,
    recall: Vec<f64>,
}

fn grid_scores(r: &ScanResult) -> GridScores {
    let (_, p, rc) = r.grid.grid_curve();
    let f1 = p
        .iter()
        .zip(&rc)
        .map(|(&p, &r)| {
            if p + r > 0.0 {
                2.0 * p * r / (p + r)
            } else {
                0.0
            }
        })
        .collect();
    GridScores {
        sequence: r.sequence.clone(),
        f1,
        precision: p,
        recall: rc,
    }
}

fn mean_at<'a>(
    scans: impl Iterator<Item = &'a GridScores>,
    k: usize,
    f: fn(&GridScores) -> &[f64],
) -> (f64, usize) {
    let mut sum = 0.0;
    let mut n = 0;
    for s in scans {
        if let Some(v) = f(s).get(k) {
            sum += v;
            n += 1;
        }
    }
    (if n > 0 { sum / n as f64 } else { f64::NAN }, n)
}

/// Leave-one-sequence-out cross-validation over `candidates` (at least one, all scored on
/// the same scans), with `baseline`'s per-scan results side by side. `None` when there are
/// fewer than two sequences or no candidate.
pub fn cross_validate(
    engine: &str,
    candidates: &[Candidate<'_>],
    baseline: Option<(&str, &[&ScanResult])>,
) -> Option<FoldsReport> {
    let grids: Vec<Vec<GridScores>> = candidates
        .iter()
        .map(|c| c.scans.iter().map(|r| grid_scores(r)).collect())
        .collect();
    let sequences: BTreeSet<String> = candidates
        .first()?
        .scans
        .iter()
        .map(|r| r.sequence.clone())
        .collect();
    if sequences.len() < 2 {
        return None;
    }
    let bins = grids
        .iter()
        .flat_map(|g| g.iter().map(|s| s.f1.len()))
        .max()
        .unwrap_or(0);
    let mut folds = Vec::new();
    for held in &sequences {
        let per_fold = candidates.iter().any(|c| c.fold.as_ref() == Some(held));
        let eligible = |c: &Candidate<'_>| match &c.fold {
            Some(f) => f == held,
            None => !per_fold,
        };
        // (mean F1 on the other sequences, candidate, k); ties keep the first candidate and
        // the lowest threshold.
        let mut best: Option<(f64, usize, usize)> = None;
        for (ci, g) in grids.iter().enumerate() {
            if !candidates.get(ci).is_some_and(eligible) {
                continue;
            }
            for k in 0..bins {
                let (f1, n) = mean_at(g.iter().filter(|s| &s.sequence != held), k, |s| &s.f1);
                if n > 0 && best.is_none_or(|(b, _, _)| f1 > b) {
                    best = Some((f1, ci, k));
                }
            }
        }
        let Some((selection_f1, ci, k)) = best else {
            // Only other folds' checkpoints: nothing may be scored on this one.
            continue;
        };
        let (cand, g) = (candidates.get(ci)?, grids.get(ci)?);
        let on_fold = || g.iter().filter(|s| &s.sequence == held);
        let (f1, scans) = mean_at(on_fold(), k, |s| &s.f1);
        let (precision, _) = mean_at(on_fold(), k, |s| &s.precision);
        let (recall, _) = mean_at(on_fold(), k, |s| &s.recall);
        let baseline_f1 = baseline.and_then(|(_, rs)| {
            let v: Vec<f64> = rs
                .iter()
                .filter(|r| &r.sequence == held)
                .map(|r| r.metrics.f1)
                .collect();
            (!v.is_empty()).then(|| mean_std(&v).0)
        });
        folds.push(FoldRow {
            sequence: held.clone(),
            scans,
            chosen: cand.name.clone(),
            voxel: cand.voxel,
            threshold: k as f64 / bins.max(1) as f64,
            selection_f1,
            f1,
            precision,
            recall,
            baseline_f1,
            trained_on_fold: cand.trained_sequences.contains(held),
        });
    }
    if folds.is_empty() {
        return None;
    }
    let spread = |rows: &mut dyn Iterator<Item = &FoldRow>, f: fn(&FoldRow) -> Option<f64>| {
        let v: Vec<f64> = rows.filter_map(f).collect();
        Spread::of(&v)
    };
    let untrained = || folds.iter().filter(|r| !r.trained_on_fold);
    let has_baseline = baseline.is_some();
    Some(FoldsReport {
        engine: engine.to_string(),
        candidates: candidates.iter().map(|c| c.name.clone()).collect(),
        baseline: baseline.map(|(n, _)| n.to_string()),
        f1: spread(&mut folds.iter(), |r| Some(r.f1)),
        f1_untrained: spread(&mut untrained(), |r| Some(r.f1)),
        baseline_f1: has_baseline.then(|| spread(&mut folds.iter(), |r| r.baseline_f1)),
        baseline_f1_untrained: has_baseline.then(|| spread(&mut untrained(), |r| r.baseline_f1)),
        wins: folds
            .iter()
            .filter(|r| r.baseline_f1.is_some_and(|b| r.f1 > b))
            .count(),
        folds,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::metrics::{Confusion, Metrics};
    use crate::eval::pr::ThresholdHistogram;

    fn candidate<'a>(
        name: &str,
        voxel: f64,
        scans: &'a [ScanResult],
        trained: &[&str],
        fold: Option<&str>,
    ) -> Candidate<'a> {
        Candidate {
            name: name.into(),
            voxel,
            trained_sequences: trained.iter().map(|s| s.to_string()).collect(),
            fold: fold.map(str::to_string),
            scans: scans.iter().collect(),
        }
    }

    /// A scan whose positives score `pos` and negatives `neg` (10 points each).
    fn scan(seq: &str, pos: f32, neg: f32, baseline_f1: f64) -> ScanResult {
        let mut grid = ThresholdHistogram::new(512);
        for _ in 0..10 {
            grid.add(true, pos);
            grid.add(false, neg);
        }
        ScanResult {
            engine: "int8".into(),
            sequence: seq.into(),
            frame: "000000".into(),
            points: 20,
            scored: 20,
            ignored_in_range: 0,
            beyond_range: 0,
            no_prediction: 0,
            confusion: Confusion::default(),
            metrics: Metrics {
                f1: baseline_f1,
                ..Metrics::default()
            },
            best: None,
            average_precision: 0.0,
            bands: Vec::new(),
            rotation: Vec::new(),
            classes: Vec::new(),
            grid,
            pooled: None,
        }
    }

    #[test]
    fn each_fold_is_chosen_without_its_own_scans() {
        // Sequences a and b separate at any threshold in (0.3, 0.6]; c's positives score
        // 0.5, so a threshold chosen on a + b alone (the lowest separating one, 0.3 + 1/512)
        // still separates c, while c's own choice would not matter. Fold c must come out
        // perfect, and the thresholds chosen for a and b must separate c's scans (0.5 > t).
        let results = [
            scan("a", 0.9, 0.3, 0.5),
            scan("b", 0.8, 0.2, 0.5),
            scan("c", 0.5, 0.1, 0.9),
        ];
        let cand = candidate("m/int8", 0.2, &results, &["a"], None);
        let base: Vec<&ScanResult> = results.iter().collect();
        let rep = cross_validate("int8", &[cand], Some(("pw", &base))).expect("three folds");
        assert_eq!(rep.folds.len(), 3);
        let c = &rep.folds[2];
        assert_eq!(c.sequence, "c");
        assert!(c.threshold > 0.3 && c.threshold <= 0.5, "{}", c.threshold);
        assert_eq!(c.f1, 1.0);
        assert!(rep.folds[0].trained_on_fold && !c.trained_on_fold);
        // Baseline 0.5 on a and b, 0.9 on c: the choice (1.0 everywhere) wins all three.
        assert_eq!(rep.wins, 3);
        assert_eq!(rep.f1_untrained.mean, 1.0);
        let b = rep.baseline_f1_untrained.expect("baseline");
        assert!((b.mean - 0.7).abs() < 1e-12);
    }

    #[test]
    fn a_threshold_that_fits_the_other_folds_can_fail_the_held_out_one() {
        // a and b want a threshold above 0.6 (their negatives score 0.6); c's positives
        // score 0.55, so the choice made without c misses every positive of c.
        let results = [
            scan("a", 0.9, 0.6, 0.0),
            scan("b", 0.9, 0.6, 0.0),
            scan("c", 0.55, 0.1, 0.0),
        ];
        let cand = candidate("m", 0.2, &results, &[], None);
        let rep = cross_validate("int8", &[cand], None).expect("folds");
        let c = &rep.folds[2];
        assert!(c.threshold > 0.6);
        assert_eq!(c.f1, 0.0);
        assert_eq!(c.selection_f1, 1.0);
        assert!(rep.baseline_f1.is_none());
    }

    #[test]
    fn a_fold_with_its_own_checkpoint_is_scored_with_that_one_only() {
        // The shared checkpoint trained on every sequence and separates all of them; the
        // checkpoint trained without `a` misses a's positives (0.4 under any threshold
        // chosen on b and c). Fold a must be scored with its own checkpoint, not the
        // better shared one; folds b and c, which have none, with the shared one.
        let shared = [
            scan("a", 0.9, 0.1, 0.5),
            scan("b", 0.9, 0.1, 0.5),
            scan("c", 0.9, 0.1, 0.5),
        ];
        let without_a = [
            scan("a", 0.4, 0.1, 0.5),
            scan("b", 0.9, 0.5, 0.5),
            scan("c", 0.9, 0.5, 0.5),
        ];
        let cands = [
            candidate("shared", 0.2, &shared, &["a", "b", "c"], None),
            candidate("fold-a", 0.2, &without_a, &["b", "c"], Some("a")),
        ];
        let rep = cross_validate("int8", &cands, None).expect("folds");
        let a = &rep.folds[0];
        assert_eq!((a.sequence.as_str(), a.chosen.as_str()), ("a", "fold-a"));
        assert!(a.threshold >= 0.5, "{}", a.threshold);
        assert_eq!(a.f1, 0.0);
        assert!(!a.trained_on_fold);
        assert!(
            rep.folds[1..]
                .iter()
                .all(|f| f.chosen == "shared" && f.trained_on_fold)
        );
        assert_eq!(rep.f1_untrained.mean, 0.0);
        // Only per-fold checkpoints, none for b or c: those folds are not scored at all.
        let rep = cross_validate("int8", &cands[1..], None).expect("fold a");
        assert_eq!(rep.folds.len(), 1);
    }

    #[test]
    fn the_better_candidate_on_the_other_folds_is_chosen() {
        let weak = [scan("a", 0.6, 0.6, 0.0), scan("b", 0.6, 0.6, 0.0)];
        let strong = [scan("a", 0.9, 0.1, 0.0), scan("b", 0.9, 0.1, 0.0)];
        let cands = [
            candidate("weak", 0.5, &weak, &[], None),
            candidate("strong", 0.2, &strong, &[], None),
        ];
        let rep = cross_validate("int8", &cands, None).expect("folds");
        assert!(
            rep.folds
                .iter()
                .all(|f| f.chosen == "strong" && f.voxel == 0.2)
        );
        let one = [scan("a", 0.9, 0.1, 0.0)];
        let single = candidate("x", 0.2, &one, &[], None);
        assert!(
            cross_validate("int8", &[single], None).is_none(),
            "one sequence: no folds"
        );
    }
}
