//! JSON and CSV of every number of an [`Evaluation`].
//!
//! Files written into the output folder:
//! - `eval.json`: the run parameters, the per-engine summaries (per-scan means and pooled
//!   metrics, counts, PR results, bands, rotation), the distance histogram, every scan's
//!   result and the Table-1 rows;
//! - `summary.csv`: one row per engine and aggregation (`per_scan_mean`, `pooled`);
//! - `per_scan.csv`: one row per scan and engine;
//! - `pr_pooled_<engine>.csv` (thresholds `k/65536`), `pr_mean_<engine>.csv` (mean of
//!   per-scan curves, thresholds `k/512`);
//! - `rotation.csv`, `distance_bands.csv`, `distance_density.csv`, `table1.csv`;
//! - `per_class.csv`: per engine and semantic class, pooled recall of its side and share
//!   of the errors;
//! - with `--folds`, [`write_folds`]: `folds.json` and `folds.csv`.

use super::folds::FoldsReport;
use super::metrics::{Confusion, Metrics};
use super::{Evaluation, sanitize};
use anyhow::{Context, Result};
use serde::Serialize;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// The run's parameters, as given or taken from the model card.
#[derive(Clone, Debug, Serialize)]
pub struct RunInfo {
    /// Dataset name (label map).
    pub dataset: String,
    /// Dataset root.
    pub root: String,
    /// Sequences kept (empty: all).
    pub sequences: Vec<String>,
    /// Model weights.
    pub model: String,
    /// Voxel size, metres.
    pub voxel: f64,
    /// Threshold of the network engines.
    pub threshold: f32,
    /// Baseline index used, if any.
    pub baseline: Option<String>,
    /// `trav` version.
    pub version: String,
}

/// One row of the Table-1-style table (F1 / Acc / mIoU, per-scan means as in the paper).
#[derive(Clone, Debug, Serialize)]
pub struct Table1Row {
    /// Model weights.
    pub model: String,
    /// Voxel size, metres.
    pub voxel: f64,
    /// Threshold used.
    pub threshold: f32,
    /// Engine.
    pub engine: String,
    /// Scans.
    pub scans: usize,
    /// Per-scan mean F1.
    pub f1: f64,
    /// Per-scan mean accuracy.
    pub accuracy: f64,
    /// Per-scan mean IoU of the traversable class (the authors' "MIOU").
    pub miou_authors: f64,
    /// Per-scan mean of both classes' IoU.
    pub mean_iou: f64,
    /// Pooled F1.
    pub pooled_f1: f64,
    /// Pooled accuracy.
    pub pooled_accuracy: f64,
    /// Pooled IoU of the traversable class.
    pub pooled_miou_authors: f64,
}

impl Table1Row {
    /// The rows of an evaluation (one per engine); a baseline (neither `float` nor `int8`)
    /// gets its own name as the model and a NaN voxel size (it has none).
    pub fn from_evaluation(ev: &Evaluation, model: &str, voxel: f64) -> Vec<Self> {
        ev.summary
            .iter()
            .map(|s| {
                let network = s.engine == "float" || s.engine == "int8";
                (s, network)
            })
            .map(|(s, network)| Self {
                model: if network {
                    model.to_string()
                } else {
                    s.engine.clone()
                },
                voxel: if network { voxel } else { f64::NAN },
                threshold: s.threshold,
                engine: s.engine.clone(),
                scans: s.scans,
                f1: s.per_scan_mean.f1,
                accuracy: s.per_scan_mean.accuracy,
                miou_authors: s.per_scan_mean.iou_traversable,
                mean_iou: s.per_scan_mean.mean_iou,
                pooled_f1: s.pooled.f1,
                pooled_accuracy: s.pooled.accuracy,
                pooled_miou_authors: s.pooled.iou_traversable,
            })
            .collect()
    }
}

/// What `eval.json` holds.
#[derive(Serialize)]
pub struct Report<'a> {
    /// Parameters.
    pub run: &'a RunInfo,
    /// How the numbers are computed.
    pub conventions: Conventions,
    /// Everything measured.
    #[serde(flatten)]
    pub evaluation: &'a Evaluation,
    /// Table-1 rows.
    pub table1: &'a [Table1Row],
}

/// Notes on how the numbers are computed, stored with them.
#[derive(Clone, Debug, Serialize)]
pub struct Conventions {
    /// Averaging.
    pub per_scan_mean: &'static str,
    /// Pooling.
    pub pooled: &'static str,
    /// The authors' MIOU.
    pub iou_traversable: &'static str,
    /// Both classes.
    pub mean_iou: &'static str,
    /// PR curves.
    pub pr_curve: &'static str,
}

impl Default for Conventions {
    fn default() -> Self {
        Self {
            per_scan_mean: "metrics computed per scan, then averaged over scans with scored points (the authors' protocol)",
            pooled: "metrics of one confusion matrix over all scored points of all scans",
            iou_traversable: "IoU of the traversable class: the authors' 'MIOU' (sklearn jaccard_score, binary)",
            mean_iou: "mean of the traversable and not-traversable IoU (sklearn jaccard_score average='macro')",
            pr_curve: "sklearn precision_recall_curve convention (score >= threshold is positive; zero-division 0); per-scan best thresholds from exact curves, averaged curves on a k/512 grid, pooled curve on a k/65536 grid",
        }
    }
}

fn metrics_header() -> String {
    Metrics::NAMES.join(",")
}

fn metrics_row(m: &Metrics) -> String {
    m.values()
        .iter()
        .map(|v| format!("{v}"))
        .collect::<Vec<_>>()
        .join(",")
}

fn conf_row(c: &Confusion) -> String {
    format!("{},{},{},{}", c.tp, c.fp, c.tn, c.fn_)
}

fn write(dir: &Path, name: &str, text: &str, files: &mut Vec<PathBuf>) -> Result<()> {
    let p = dir.join(name);
    std::fs::write(&p, text).with_context(|| format!("writing {}", p.display()))?;
    files.push(p);
    Ok(())
}

/// Writes `eval.json` and the CSVs into `dir`, returning their paths.
///
/// # Errors
/// I/O errors.
pub fn write_all(
    dir: &Path,
    run: &RunInfo,
    ev: &Evaluation,
    table1: &[Table1Row],
) -> Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let mut files = Vec::new();
    let report = Report {
        run,
        conventions: Conventions::default(),
        evaluation: ev,
        table1,
    };
    let json = serde_json::to_string_pretty(&report).context("serialising the report")?;
    write(dir, "eval.json", &json, &mut files)?;

    let mut s = format!(
        "engine,aggregation,scans,threshold,{},tp,fp,tn,fn\n",
        metrics_header()
    );
    for e in &ev.summary {
        let _ = writeln!(
            s,
            "{},per_scan_mean,{},{},{},,,,",
            e.engine,
            e.scans,
            e.threshold,
            metrics_row(&e.per_scan_mean)
        );
        let _ = writeln!(
            s,
            "{},pooled,{},{},{},{}",
            e.engine,
            e.scans,
            e.threshold,
            metrics_row(&e.pooled),
            conf_row(&e.confusion)
        );
    }
    write(dir, "summary.csv", &s, &mut files)?;

    let mut s = format!(
        "engine,sequence,frame,points,scored,ignored_in_range,beyond_range,no_prediction,tp,fp,tn,fn,{},best_threshold,best_f1,average_precision\n",
        metrics_header()
    );
    for r in &ev.per_scan {
        let (bt, bf) = r.best.map_or((f64::NAN, f64::NAN), |b| (b.threshold, b.f1));
        let _ = writeln!(
            s,
            "{},{},{},{},{},{},{},{},{},{},{},{},{}",
            r.engine,
            r.sequence,
            r.frame,
            r.points,
            r.scored,
            r.ignored_in_range,
            r.beyond_range,
            r.no_prediction,
            conf_row(&r.confusion),
            metrics_row(&r.metrics),
            bt,
            bf,
            r.average_precision
        );
    }
    write(dir, "per_scan.csv", &s, &mut files)?;

    for e in &ev.summary {
        let (t, p, r) = e.pr.pooled_hist.grid_curve();
        let mut s = String::from("threshold,precision,recall,f1\n");
        for ((t, p), r) in t.iter().zip(&p).zip(&r) {
            let f = if p + r > 0.0 {
                2.0 * p * r / (p + r)
            } else {
                0.0
            };
            let _ = writeln!(s, "{t},{p},{r},{f}");
        }
        write(
            dir,
            &format!("pr_pooled_{}.csv", sanitize(&e.engine)),
            &s,
            &mut files,
        )?;
        let mut s = String::from("threshold,mean_precision,mean_recall,mean_f1\n");
        for (((t, p), r), f) in
            e.pr.mean_curve_thresholds
                .iter()
                .zip(&e.pr.mean_curve_precision)
                .zip(&e.pr.mean_curve_recall)
                .zip(&e.pr.mean_curve_f1)
        {
            let _ = writeln!(s, "{t},{p},{r},{f}");
        }
        write(
            dir,
            &format!("pr_mean_{}.csv", sanitize(&e.engine)),
            &s,
            &mut files,
        )?;
    }

    let mut s = format!("engine,angle_deg,aggregation,scans,{}\n", metrics_header());
    for e in &ev.summary {
        let Some(rot) = &e.rotation else { continue };
        for (i, &a) in rot.angles_deg.iter().enumerate() {
            for (kind, m) in [
                ("per_scan_mean", rot.per_scan_mean.get(i)),
                ("pooled", rot.pooled.get(i)),
            ] {
                if let Some(m) = m {
                    let _ = writeln!(
                        s,
                        "{},{a},{kind},{},{}",
                        e.engine,
                        rot.scans,
                        metrics_row(m)
                    );
                }
            }
        }
    }
    write(dir, "rotation.csv", &s, &mut files)?;

    let mut s = format!(
        "engine,lo_m,hi_m,aggregation,scans,{},tp,fp,tn,fn\n",
        metrics_header()
    );
    for e in &ev.summary {
        for b in &e.bands {
            let _ = writeln!(
                s,
                "{},{},{},per_scan_mean,{},{},,,,",
                e.engine,
                b.lo_m,
                b.hi_m,
                b.scans,
                metrics_row(&b.per_scan_mean)
            );
            let _ = writeln!(
                s,
                "{},{},{},pooled,{},{},{}",
                e.engine,
                b.lo_m,
                b.hi_m,
                b.scans,
                metrics_row(&b.pooled),
                conf_row(&b.confusion)
            );
        }
    }
    write(dir, "distance_bands.csv", &s, &mut files)?;

    let d = &ev.distance;
    let (da, dt, dn) = (
        d.density(&d.all),
        d.density(&d.traversable),
        d.density(&d.not_traversable),
    );
    let mut s = String::from(
        "centre_m,density_all,density_traversable,density_not_traversable,count_all,count_traversable,count_not_traversable\n",
    );
    for (i, c) in d.centres().iter().enumerate() {
        let g = |v: &[f64]| v.get(i).copied().unwrap_or(0.0);
        let h = |v: &[u64]| v.get(i).copied().unwrap_or(0);
        let _ = writeln!(
            s,
            "{c},{},{},{},{},{},{}",
            g(&da),
            g(&dt),
            g(&dn),
            h(&d.all),
            h(&d.traversable),
            h(&d.not_traversable)
        );
    }
    write(dir, "distance_density.csv", &s, &mut files)?;

    let mut s = String::from(
        "model,voxel,threshold,engine,scans,f1,accuracy,miou_authors,mean_iou,pooled_f1,pooled_accuracy,pooled_miou_authors\n",
    );
    for r in table1 {
        let _ = writeln!(
            s,
            "{},{},{},{},{},{},{},{},{},{},{},{}",
            r.model,
            r.voxel,
            r.threshold,
            r.engine,
            r.scans,
            r.f1,
            r.accuracy,
            r.miou_authors,
            r.mean_iou,
            r.pooled_f1,
            r.pooled_accuracy,
            r.pooled_miou_authors
        );
    }
    write(dir, "table1.csv", &s, &mut files)?;

    let mut s =
        String::from("engine,label,name,traversable,points,correct,recall,share_of_errors\n");
    for e in &ev.summary {
        for c in &e.classes {
            let _ = writeln!(
                s,
                "{},{},{},{},{},{},{},{}",
                e.engine,
                c.label,
                c.name.as_deref().unwrap_or(""),
                c.traversable,
                c.points,
                c.correct,
                c.recall,
                c.share_of_errors
            );
        }
    }
    write(dir, "per_class.csv", &s, &mut files)?;
    Ok(files)
}

/// Writes `folds.json` (every [`FoldsReport`]) and `folds.csv` (one row per engine and
/// fold) into `dir`, returning their paths.
///
/// # Errors
/// I/O errors.
pub fn write_folds(dir: &Path, reports: &[FoldsReport]) -> Result<Vec<PathBuf>> {
    let mut files = Vec::new();
    let json = serde_json::to_string_pretty(reports).context("serialising the folds")?;
    write(dir, "folds.json", &json, &mut files)?;
    let mut s = String::from(
        "engine,sequence,scans,chosen,voxel,threshold,selection_f1,f1,precision,recall,baseline_f1,trained_on_fold\n",
    );
    for r in reports {
        for f in &r.folds {
            let _ = writeln!(
                s,
                "{},{},{},{},{},{},{},{},{},{},{},{}",
                r.engine,
                f.sequence,
                f.scans,
                f.chosen,
                f.voxel,
                f.threshold,
                f.selection_f1,
                f.f1,
                f.precision,
                f.recall,
                f.baseline_f1.map_or(String::new(), |b| b.to_string()),
                f.trained_on_fold
            );
        }
    }
    write(dir, "folds.csv", &s, &mut files)?;
    Ok(files)
}
