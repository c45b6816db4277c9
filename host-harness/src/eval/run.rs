//! Running engines over a dataset: reading each labelled scan, scoring every engine's
//! probabilities point by point, the rotation study's re-runs, the per-scan PLY / PNG
//! outputs, and the parallel chunks merged in scan order.
//!
//! Aggregation over scans is [`super::summary`]'s; the engines are [`super::engines`]'.

use super::metrics::{Confusion, Metrics};
use super::pr::ThresholdHistogram;
use super::studies::DistanceHistogram;
use super::summary::{ClassCount, ScanResult, summarize};
use super::{
    CHUNK, DISTANCE_BANDS, Engine, EvalScan, Evaluation, POOLED_GRID_BINS, SCAN_GRID_BINS, bev,
    codes, color_of, distance, pr, rotate_z, sanitize, scan_stem,
};
use crate::io::{LabelMap, PlyColumn, ScanEntry, write_ply};
use anyhow::{Context, Result, bail};
use rayon::prelude::*;
use std::path::PathBuf;
use trav_core::Point;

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
        classes: Vec::new(),
        grid: ThresholdHistogram::new(SCAN_GRID_BINS),
        pooled: Some(ThresholdHistogram::new(POOLED_GRID_BINS)),
    };
    let mut codes_out = vec![codes::IGNORED; probs.len()];
    let mut classes: std::collections::BTreeMap<u32, ClassCount> = Default::default();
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
        let label = scan.labels.get(i).map_or(0, |l| l & 0xFFFF);
        let c = classes.entry(label).or_insert(ClassCount {
            label,
            traversable: t,
            ..ClassCount::default()
        });
        c.points += 1;
        c.correct += u64::from(pred == t);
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
    r.classes = classes.into_values().collect();
    let curve = pr::precision_recall_curve(&t_scored, &p_scored);
    r.best = curve.best_f1();
    r.average_precision = curve.average_precision();
    Ok((r, codes_out))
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
            let mut s = summarize(*e, &mine, pooled.get(k), &angles);
            for c in &mut s.classes {
                c.name = map.name(c.label).map(str::to_string);
            }
            s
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
