//! `trav eval`: the paper's evaluation over a labelled dataset folder (see [`crate::eval`]).
//!
//! Wires the command line to [`crate::eval::evaluate`], then writes the JSON / CSV report,
//! the plots, and prints the summary table. Engines: `float` (the reference network),
//! `int8` (the integer core, with the model's calibration), or `both` side by side. A
//! Patchwork++ baseline (`tools/eval/patchwork_baseline.py`) is shown as an extra column
//! when its index is given with `--baseline` or found as `patchwork_baseline.json` in the
//! output folder.

use crate::eval::folds::{Candidate, FoldsReport, cross_validate};
use crate::eval::report::{RunInfo, Table1Row};
use crate::eval::{
    BaselineEngine, Engine, EvalOptions, Evaluation, FloatEngine, Int8Engine, ScanResult, evaluate,
};
use crate::io::{LabelMap, SequenceFilter, walk};
use crate::model_card::{ModelCard, ModelRef, default_model, is_card, model_dir};
use anyhow::{Context, Result, bail};
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::time::Instant;
use trav_core::preprocess::PreprocessConfig;

/// Name of the baseline index looked for in the output folder.
pub const BASELINE_INDEX: &str = "patchwork_baseline.json";

/// Arguments of `trav eval`.
#[derive(clap::Args, Debug, Clone)]
pub struct Args {
    /// Dataset whose label map applies: `semantickitti`, `rellis3d`, `semanticusl`.
    #[arg(long)]
    pub dataset: String,
    /// Dataset root (SemanticKITTI / RELLIS-3D layout, or a plain folder of scans + labels).
    #[arg(long)]
    pub root: PathBuf,
    /// Comma-separated sequences to keep (default: all).
    #[arg(long, default_value = "")]
    pub sequences: String,
    /// A label map file instead of the dataset's bundled one.
    #[arg(long)]
    pub label_map: Option<PathBuf>,
    /// Engine: `float` (reference network), `int8` (integer core) or `both`.
    #[arg(long, default_value = "float")]
    pub engine: String,
    /// Calibration of the int8 engine (default: `<model>.calib.json` beside the model).
    #[arg(long)]
    pub calib: Option<PathBuf>,
    /// Checkpoint (`.safetensors` / `.pth`), or a model card (`.json`: its weights, voxel
    /// size, threshold and calibration, e.g. `models/minkunet34c_v0.5.json`); default: the
    /// shipped model.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Voxel size, metres; default: the model card's, else 0.2.
    #[arg(long)]
    pub voxel: Option<f64>,
    /// Threshold; default: the model card's, else 0.5.
    #[arg(long)]
    pub threshold: Option<f32>,
    /// Metrics range, metres.
    #[arg(long, default_value_t = 45.0)]
    pub range: f64,
    /// Rotation study step, degrees (0 turns the study off).
    #[arg(long, default_value_t = 15.0)]
    pub rotation_step: f64,
    /// Scans (the first ones) in the rotation study.
    #[arg(long, default_value_t = 10)]
    pub rotation_scans: usize,
    /// Evaluate at most this many scans (the first ones in path order).
    #[arg(long)]
    pub max_scans: Option<usize>,
    /// Worker threads (default: all cores).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Confusion PLY for at most this many scans (default: every scan).
    #[arg(long)]
    pub ply_scans: Option<usize>,
    /// Bird's-eye PNGs for this many scans (the first ones).
    #[arg(long, default_value_t = 1)]
    pub bev_scans: usize,
    /// Baseline index written by `tools/eval/patchwork_baseline.py`.
    #[arg(long)]
    pub baseline: Option<PathBuf>,
    /// Also evaluate every model with a card in the model folder (Table 1 over voxel sizes).
    #[arg(long)]
    pub table: bool,
    /// Folder of the cards `--table` evaluates (default: the model folder, `models/` or
    /// `$TRAV_MODEL_DIR`).
    #[arg(long)]
    pub table_dir: Option<PathBuf>,
    /// Leave-one-sequence-out cross-validation of the choice of card and threshold: per
    /// sequence, the candidate (the model, and with `--table` every card) and the threshold
    /// that score best on the *other* sequences, scored on that one; mean and spread over
    /// folds beside the baseline (`folds.json`, `folds.csv`). Folds whose sequence trained
    /// the checkpoint are flagged and summarised apart. A card with a
    /// `cross_validation_fold` (`tools/train/folds.sh`) is the only candidate of its fold.
    #[arg(long)]
    pub folds: bool,
    /// No progress bar.
    #[arg(long)]
    pub no_progress: bool,
    /// Output folder.
    #[arg(long)]
    pub out: PathBuf,
}

/// A network's weights with the settings `trav eval` runs it with (also the batch driver's,
/// [`crate::batch`]).
pub(crate) struct ModelSpec {
    /// The weights.
    pub(crate) path: PathBuf,
    /// Voxel size, metres.
    pub(crate) voxel: f64,
    /// Threshold of the float engine.
    pub(crate) threshold: f32,
    /// Preprocessing.
    pub(crate) pre: PreprocessConfig,
}

/// A network engine of an evaluation (`Send`: the batch driver's workers hold them).
pub(crate) type NetEngine = Box<dyn Engine + Send>;

/// The settings of `model`, `voxel` and `threshold` overriding its card's.
pub(crate) fn spec_for(
    model: &ModelRef,
    voxel: Option<f64>,
    threshold: Option<f32>,
) -> Result<ModelSpec> {
    if !model.weights.is_file() {
        bail!(
            "model {} not found (give --model; the shipped default is {})",
            model.weights.display(),
            default_model().display()
        );
    }
    spec_with(&model.weights, model.card.as_ref(), voxel, threshold)
}

/// The settings of `card` (if any) for the weights at `path`, `voxel` and `threshold`
/// overriding the card's.
fn spec_with(
    path: &Path,
    card: Option<&ModelCard>,
    voxel: Option<f64>,
    threshold: Option<f32>,
) -> Result<ModelSpec> {
    let mut pre = PreprocessConfig::default();
    if let Some(c) = card {
        pre.crop_radius = c.preprocessing.crop_radius_m;
        pre.cell_size = c.preprocessing.cell_size_m;
        pre.normals = trav_core::preprocess::NormalSearch::Hybrid {
            radius: c.preprocessing.normal_radius_m,
            max_nn: c.preprocessing.normal_max_nn,
        };
    }
    let voxel = voxel.or(card.map(|c| c.voxel_size)).unwrap_or(0.2);
    if !(voxel.is_finite() && voxel > 0.0) {
        bail!("--voxel must be a positive number of metres");
    }
    let threshold = threshold
        .or(card.map(|c| c.threshold as f32))
        .unwrap_or(0.5);
    Ok(ModelSpec {
        path: path.to_path_buf(),
        voxel,
        threshold,
        pre,
    })
}

/// The network engines `--engine KIND` runs: `float`, `int8` (with `calib` and the int8
/// `threshold`) or `both`.
pub(crate) fn network_engines(
    kind: &str,
    spec: &ModelSpec,
    calib: Option<&Path>,
    threshold: Option<f32>,
) -> Result<Vec<NetEngine>> {
    let float = || -> Result<NetEngine> {
        Ok(Box::new(FloatEngine::load(
            &spec.path,
            spec.voxel,
            spec.threshold,
            spec.pre,
        )?))
    };
    let int8 = || -> Result<NetEngine> {
        Ok(Box::new(Int8Engine::load(
            &spec.path, calib, spec.voxel, threshold, spec.pre,
        )?))
    };
    match kind {
        "float" => Ok(vec![float()?]),
        "int8" => Ok(vec![int8()?]),
        "both" => Ok(vec![float()?, int8()?]),
        other => bail!("unknown engine `{other}` (float, int8, both)"),
    }
}

/// Runs `trav eval`.
///
/// # Errors
/// Bad arguments, a missing model, unreadable scans, engine errors, unwritable outputs.
pub fn run(args: &Args) -> Result<()> {
    let t0 = Instant::now();
    let map = match &args.label_map {
        Some(p) => LabelMap::from_file(p)?,
        None => LabelMap::for_dataset(&args.dataset)?,
    };
    let filter = SequenceFilter::parse(&args.sequences);
    let mut entries = walk(&args.root, &filter)?;
    entries.retain(|e| e.labels.is_some() || e.layout == crate::io::Layout::Plain);
    if let Some(n) = args.max_scans {
        entries.truncate(n);
    }
    if entries.is_empty() {
        bail!("no labelled scans under {}", args.root.display());
    }
    let model = ModelRef::resolve(&args.model.clone().unwrap_or_else(default_model))?;
    let spec = spec_for(&model, args.voxel, args.threshold)?;
    let calib = args.calib.clone().or_else(|| model.calibration.clone());
    let int8_threshold = args.threshold.or_else(|| model.card_threshold());
    let mut engines = network_engines(&args.engine, &spec, calib.as_deref(), int8_threshold)?;
    let baseline_path = args
        .baseline
        .clone()
        .or_else(|| Some(args.out.join(BASELINE_INDEX)).filter(|p| p.is_file()));
    if let Some(b) = &baseline_path {
        engines.push(Box::new(BaselineEngine::load(b)?));
    }
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let jobs = args.jobs.unwrap_or_else(|| {
        std::thread::available_parallelism()
            .map(std::num::NonZeroUsize::get)
            .unwrap_or(1)
    });
    let opts = EvalOptions {
        range_m: args.range,
        rotation_step_deg: args.rotation_step,
        rotation_scans: args.rotation_scans,
        jobs,
        out: Some(args.out.clone()),
        ply_scans: args.ply_scans.unwrap_or(usize::MAX),
        bev_scans: args.bev_scans,
        progress: !args.no_progress,
    };
    let refs: Vec<&dyn Engine> = engines.iter().map(|e| e.as_ref() as &dyn Engine).collect();
    let ev = evaluate(&entries, &map, &refs, &opts)?;
    let model_name = spec.path.display().to_string();
    let mut table1 = Table1Row::from_evaluation(&ev, &model_name, spec.voxel);
    let mut card_evals = vec![CardEval {
        name: model_name.clone(),
        voxel: spec.voxel,
        trained: trained_sequences(model.card.as_ref(), &args.dataset),
        fold: model
            .card
            .as_ref()
            .and_then(|c| c.cross_validation_fold.clone()),
        ev: ev.clone(),
    }];
    if args.table {
        let (rows, evals) = table_rows(args, &entries, &map, (&spec, calib.as_deref()), jobs)?;
        table1.extend(rows);
        card_evals.extend(evals);
    }
    let run = RunInfo {
        dataset: args.dataset.clone(),
        root: args.root.display().to_string(),
        sequences: args
            .sequences
            .split(',')
            .map(str::trim)
            .filter(|s| !s.is_empty())
            .map(str::to_string)
            .collect(),
        model: model_name,
        voxel: spec.voxel,
        threshold: spec.threshold,
        baseline: baseline_path.map(|p| p.display().to_string()),
        version: env!("CARGO_PKG_VERSION").to_string(),
    };
    let mut files = crate::eval::report::write_all(&args.out, &run, &ev, &table1)?;
    files.extend(crate::eval::plots::write_all(&ev, &args.out)?);
    print_summary(&ev, &table1);
    if args.folds {
        let reports = cross_validate_cards(&card_evals);
        if reports.is_empty() {
            bail!("--folds needs scans of at least two sequences and a network engine");
        }
        files.extend(crate::eval::report::write_folds(&args.out, &reports)?);
        print_folds(&reports);
    }
    println!(
        "{} scans in {:.1} s ({} threads); wrote {} files and {} PLY / PNG under {}",
        ev.scans,
        t0.elapsed().as_secs_f64(),
        jobs,
        files.len(),
        ev.files.len(),
        args.out.display()
    );
    Ok(())
}

/// Table-1 rows of every other model with a card in the model folder (`*.json` but not
/// the `*.calib.json` calibrations). Each row runs with its own card's voxel size,
/// threshold, preprocessing and calibration (`calibration`, beside the card; by default the
/// one beside the weights), so one set of weights can give rows at several voxel sizes or
/// number formats (the 16-bit card). The main run's model at its voxel size with its
/// calibration is not repeated; a card whose weights are absent (the cards of models the
/// repository does not carry) is skipped.
fn table_rows(
    args: &Args,
    entries: &[crate::io::ScanEntry],
    map: &LabelMap,
    (done, done_calib): (&ModelSpec, Option<&Path>),
    jobs: usize,
) -> Result<(Vec<Table1Row>, Vec<CardEval>)> {
    let dir = args.table_dir.clone().unwrap_or_else(model_dir);
    let mut cards: Vec<PathBuf> = std::fs::read_dir(&dir)
        .with_context(|| format!("listing {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| is_card(p))
        .collect();
    cards.sort();
    let mut rows = Vec::new();
    let mut evals = Vec::new();
    for card_path in cards {
        let model = ModelRef::resolve(&card_path)?;
        if !model.weights.is_file() {
            continue;
        }
        let spec = spec_for(&model, None, None)?;
        let same_calib = match (model.calibration.as_deref(), done_calib) {
            (None, None) => true,
            (Some(a), Some(b)) => same_file(a, b),
            _ => false,
        };
        if same_file(&model.weights, &done.path) && spec.voxel == done.voxel && same_calib {
            continue;
        }
        let engines = network_engines(
            &args.engine,
            &spec,
            model.calibration.as_deref(),
            Some(spec.threshold),
        )?;
        let refs: Vec<&dyn Engine> = engines.iter().map(|e| e.as_ref() as &dyn Engine).collect();
        let opts = EvalOptions {
            range_m: args.range,
            rotation_step_deg: 0.0,
            rotation_scans: 0,
            jobs,
            out: None,
            ply_scans: 0,
            bev_scans: 0,
            progress: !args.no_progress,
        };
        let ev = evaluate(entries, map, &refs, &opts)?;
        rows.extend(Table1Row::from_evaluation(
            &ev,
            &card_path.display().to_string(),
            spec.voxel,
        ));
        evals.push(CardEval {
            name: card_path.display().to_string(),
            voxel: spec.voxel,
            trained: trained_sequences(model.card.as_ref(), &args.dataset),
            fold: model
                .card
                .as_ref()
                .and_then(|c| c.cross_validation_fold.clone()),
            ev,
        });
    }
    rows.sort_by(|a, b| a.voxel.total_cmp(&b.voxel));
    Ok((rows, evals))
}

/// One card's evaluation, kept for the cross-validation.
struct CardEval {
    name: String,
    voxel: f64,
    trained: BTreeSet<String>,
    /// The sequence a per-fold checkpoint was trained without.
    fold: Option<String>,
    ev: Evaluation,
}

/// The sequences of `dataset` any of whose scans trained the card's checkpoint (its
/// `training_data` entries are `dataset/sequence/frame`).
fn trained_sequences(card: Option<&ModelCard>, dataset: &str) -> BTreeSet<String> {
    let Some(card) = card else {
        return BTreeSet::new();
    };
    card.training_data
        .iter()
        .filter_map(|s| {
            let mut parts = s.split('/');
            (parts.next() == Some(dataset))
                .then(|| parts.next().map(str::to_string))
                .flatten()
        })
        .collect()
}

/// One cross-validation per network engine kind (`float`, `int8`) over every card, with
/// the main run's baseline (the first non-network engine) side by side.
fn cross_validate_cards(cards: &[CardEval]) -> Vec<FoldsReport> {
    let network = |e: &str| e == "float" || e == "int8";
    let baseline: Option<(String, Vec<&ScanResult>)> = cards.first().and_then(|c| {
        let name = c.ev.engines.iter().find(|e| !network(e))?.clone();
        let rs = c.ev.per_scan.iter().filter(|r| r.engine == name).collect();
        Some((name, rs))
    });
    let mut reports = Vec::new();
    for kind in ["float", "int8"] {
        let candidates: Vec<Candidate<'_>> = cards
            .iter()
            .filter(|c| c.ev.engines.iter().any(|e| e == kind))
            .map(|c| Candidate {
                name: format!(
                    "{} ({kind})",
                    Path::new(&c.name)
                        .file_name()
                        .map_or(c.name.clone(), |f| f.to_string_lossy().into_owned())
                ),
                voxel: c.voxel,
                trained_sequences: c.trained.clone(),
                fold: c.fold.clone(),
                scans: c.ev.per_scan.iter().filter(|r| r.engine == kind).collect(),
            })
            .collect();
        if candidates.is_empty() {
            continue;
        }
        let b = baseline.as_ref().map(|(n, rs)| (n.as_str(), rs.as_slice()));
        if let Some(r) = cross_validate(kind, &candidates, b) {
            reports.push(r);
        }
    }
    reports
}

fn print_folds(reports: &[FoldsReport]) {
    for r in reports {
        let base = r.baseline.as_deref().unwrap_or("-");
        println!(
            "Leave-one-sequence-out ({}, {} candidates): fold, scans, chosen, threshold, F1 (P / R) on the fold, {base} F1",
            r.engine,
            r.candidates.len()
        );
        for f in &r.folds {
            println!(
                "  {:<6} {:>3} {:<40} {:.4} {:.4} ({:.4} / {:.4}) {}{}",
                f.sequence,
                f.scans,
                f.chosen,
                f.threshold,
                f.f1,
                f.precision,
                f.recall,
                f.baseline_f1.map_or("-".to_string(), |b| format!("{b:.4}")),
                if f.trained_on_fold {
                    "  [trained on]"
                } else {
                    ""
                }
            );
        }
        let line = |label: &str,
                    s: &crate::eval::studies::Spread,
                    b: Option<&crate::eval::studies::Spread>| {
            println!(
                "  {label}: F1 {:.4} +- {:.4} (min {:.4}); {base} {}",
                s.mean,
                s.std,
                s.min,
                b.map_or("-".to_string(), |b| format!(
                    "{:.4} +- {:.4}",
                    b.mean, b.std
                ))
            );
        };
        line("all folds", &r.f1, r.baseline_f1.as_ref());
        line(
            "untrained folds",
            &r.f1_untrained,
            r.baseline_f1_untrained.as_ref(),
        );
        println!("  beats {base} on {} of {} folds", r.wins, r.folds.len());
    }
}

fn same_file(a: &Path, b: &Path) -> bool {
    match (a.canonicalize(), b.canonicalize()) {
        (Ok(x), Ok(y)) => x == y,
        _ => a == b,
    }
}

fn print_summary(ev: &Evaluation, table1: &[Table1Row]) {
    println!(
        "{:<14} {:<14} {:>6} {:>7} {:>7} {:>7} {:>7} {:>9} {:>8}",
        "engine", "aggregation", "scans", "prec", "recall", "F1", "acc", "IoU trav", "mIoU(2)"
    );
    for s in &ev.summary {
        for (kind, m) in [("per-scan mean", &s.per_scan_mean), ("pooled", &s.pooled)] {
            println!(
                "{:<14} {:<14} {:>6} {:>7.4} {:>7.4} {:>7.4} {:>7.4} {:>9.4} {:>8.4}",
                s.engine,
                kind,
                s.scans,
                m.precision,
                m.recall,
                m.f1,
                m.accuracy,
                m.iou_traversable,
                m.mean_iou
            );
        }
        if let Some(b) = s.pr.per_scan_mean_curve_best {
            println!(
                "  {}: F1-optimal threshold: per-scan mean of bests {:.4} (F1 {:.4}); max of mean F1 {:.4} (F1 {:.4}); pooled {}",
                s.engine,
                s.pr.per_scan_mean_best_threshold,
                s.pr.per_scan_mean_best_f1,
                b.threshold,
                b.f1,
                s.pr.pooled_best.map_or("-".to_string(), |p| format!(
                    "{:.4} (F1 {:.4})",
                    p.threshold, p.f1
                ))
            );
        }
        if let Some(r) = &s.rotation {
            println!(
                "  {}: rotation over {} angles, {} scans: precision spread {:.4} (std {:.4}), recall spread {:.4} (std {:.4})",
                s.engine,
                r.angles_deg.len(),
                r.scans,
                r.precision_spread.max_minus_min,
                r.precision_spread.std,
                r.recall_spread.max_minus_min,
                r.recall_spread.std
            );
        }
        for b in &s.bands {
            println!(
                "  {}: {:>2}-{:<2} m: {} scans, F1 {:.4} per-scan mean, {:.4} pooled ({} points)",
                s.engine,
                b.lo_m,
                b.hi_m,
                b.scans,
                b.per_scan_mean.f1,
                b.pooled.f1,
                b.confusion.total()
            );
        }
        let mut worst: Vec<&crate::eval::ClassSummary> = s.classes.iter().collect();
        worst.sort_by(|a, b| b.share_of_errors.total_cmp(&a.share_of_errors));
        for c in worst.iter().take(5).filter(|c| c.share_of_errors > 0.0) {
            println!(
                "  {}: class {} {} ({}): recall of its side {:.4} over {} points, {:.1} % of the errors",
                s.engine,
                c.label,
                c.name.as_deref().unwrap_or("?"),
                if c.traversable {
                    "traversable"
                } else {
                    "not traversable"
                },
                c.recall,
                c.points,
                100.0 * c.share_of_errors
            );
        }
    }
    if table1.len() > 1 {
        println!("Table 1 (per-scan means): voxel, engine, F1 / Acc / MIOU(authors) / mIoU(2)");
        for r in table1 {
            println!(
                "  {:>5} {:<12} {:.3} / {:.3} / {:.3} / {:.3}",
                if r.voxel.is_nan() {
                    "-".to_string()
                } else {
                    r.voxel.to_string()
                },
                r.engine,
                r.f1,
                r.accuracy,
                r.miou_authors,
                r.mean_iou
            );
        }
    }
}
