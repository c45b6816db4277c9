//! `trav calibrate`: activation ranges of a model over calibration scans, written as the
//! `<model>.calib.json` the quantiser (`trav_weights_gen::quantize`, core `build.rs`) reads.
//!
//! Runs the float reference with per-layer dumps and feeds every quantisation point
//! (`trav_weights_gen::quantize::point_names`) to a `trav_weights_gen::calibrate::Collector`:
//! conv outputs after BN (and ReLU where one follows), block outputs after add + ReLU
//! (rebuilt from the dumps), input features and logits. Host only; the method is documented
//! in `trav_weights_gen::calibrate`.

use crate::cli::compare::{compare_with_float, float_scan};
use crate::cli::features::PreprocessArgs;
use crate::int8::HostModel;
use crate::pipeline::preprocess::{preprocess, read_points};
use crate::reference::{FloatModel, Geometry, voxelize_owned};
use anyhow::{Context, Result, anyhow, bail};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use trav_core::model::{LayerId, MinkUNetConfig};
use trav_weights_gen::Checkpoint;
use trav_weights_gen::calibrate::{Calibration, Collector, DEFAULT_PERCENTILE, Method};
use trav_weights_gen::quantize::{
    card_threshold, config_from_checkpoint, plan, relu_after, sidecars,
};

/// Arguments of `trav calibrate`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Checkpoint (`.safetensors` or `.pth`).
    #[arg(long)]
    pub model: PathBuf,
    /// Calibration scans.
    #[arg(required = true)]
    pub scans: Vec<PathBuf>,
    /// Output (default: `<model>.calib.json` beside the model).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Voxel size, metres.
    #[arg(long, default_value_t = 0.1)]
    pub voxel: f64,
    /// Percentile per tail; `100` is min-max.
    #[arg(long, default_value_t = DEFAULT_PERCENTILE)]
    pub percentile: f64,
    /// Range choice per tensor: `percentile` (clip each tail at `--percentile`), `mse`
    /// (least expected quantisation error), or `search`: every candidate of
    /// [`SEARCH_CANDIDATES`] is quantised and run by the int8 engine on the calibration
    /// scans, and the one whose labels agree best with the float network's is kept (the
    /// scores of all are stored in the file).
    #[arg(long, default_value = "percentile", value_parser = ["percentile", "mse", "search"])]
    pub method: String,
    /// Scans `--method search` scores the candidates on (default: the calibration scans).
    /// Scans not used for the histograms measure how the ranges carry over to new scenes:
    /// ranges fitted tightly to the calibration scans saturate elsewhere.
    #[arg(long, num_args = 1..)]
    pub search_scans: Vec<PathBuf>,
    /// Preprocessing options.
    #[command(flatten)]
    pub pre: PreprocessArgs,
}

fn relu(v: &[f32]) -> Vec<f32> {
    v.iter().map(|x| x.max(0.0)).collect()
}

/// Adds one scan's activations at every quantisation point to `col`.
///
/// # Errors
/// Preprocessing, voxelisation or forward errors.
pub fn collect_scan(
    model: &FloatModel,
    scan: &Path,
    voxel: f64,
    pre: &PreprocessArgs,
    col: &mut Collector,
) -> Result<()> {
    let points = read_points(scan)?;
    let (features, _, _) = preprocess(&points, &pre.config())?;
    let vox = voxelize_owned(&points, &features, voxel)?;
    let geom = Geometry::build(&vox.coords)?;
    let feats = vox.feature_matrix();
    let out = model.forward(&geom, &feats, true)?;
    let d = &out.dumps;
    let get = |id: LayerId| -> Result<&[f32]> {
        d.get(&id.to_string())
            .map(|f| f.data.as_slice())
            .ok_or_else(|| anyhow!("no dump for {id}"))
    };
    let ch = |c: usize| -> Vec<f32> { feats.data.iter().skip(c).step_by(2).copied().collect() };
    col.add("input.0", &ch(0));
    col.add("input.1", &ch(1));
    let cfg = model.config;
    // Block inputs are needed for identity residuals: keep the running stage input.
    let mut block_out: BTreeMap<(u8, u8), Vec<f32>> = BTreeMap::new();
    let mut stage_in: Vec<f32> = Vec::new();
    let mut skips: Vec<Vec<f32>> = Vec::new();
    for l in cfg.conv_layers() {
        let v = get(l.id)?;
        let name = l.id.to_string();
        if relu_after(l.id) {
            col.add(&name, &relu(v));
        } else {
            col.add(&name, v);
        }
        match l.id {
            LayerId::Stem => skips.push(relu(v)),
            LayerId::Down(_) => stage_in = relu(v),
            LayerId::Up(s) => {
                // cat(up, skip) row-wise.
                let up = relu(v);
                let skip = skips
                    .pop()
                    .ok_or_else(|| anyhow!("no skip for convtr{s}"))?;
                let cu = usize::from(l.c_out);
                let n = up.len() / cu.max(1);
                let cs = skip.len() / n.max(1);
                let mut cat = Vec::with_capacity(up.len() + skip.len());
                for i in 0..n {
                    cat.extend_from_slice(&up[i * cu..(i + 1) * cu]);
                    cat.extend_from_slice(&skip[i * cs..(i + 1) * cs]);
                }
                stage_in = cat;
            }
            LayerId::BlockConv {
                stage,
                block,
                conv: 2,
            }
            | LayerId::BlockDownsample { stage, block } => {
                let ds = LayerId::BlockDownsample { stage, block };
                let has_ds = cfg.conv_layers().any(|x| x.id == ds);
                if has_ds && matches!(l.id, LayerId::BlockConv { .. }) {
                    continue; // wait for the downsample branch
                }
                let h2 = get(LayerId::BlockConv {
                    stage,
                    block,
                    conv: 2,
                })?;
                let res: Vec<f32> = if has_ds {
                    get(ds)?.to_vec()
                } else {
                    stage_in.clone()
                };
                if res.len() != h2.len() {
                    bail!("residual shape in block{stage}.{block}");
                }
                let o: Vec<f32> = h2.iter().zip(&res).map(|(a, b)| (a + b).max(0.0)).collect();
                col.add(&format!("block{stage}.{block}"), &o);
                let last = cfg.layers.get(usize::from(stage - 1)).copied().unwrap_or(0);
                if block + 1 == last && stage <= 3 {
                    skips.push(o.clone());
                }
                stage_in = o.clone();
                block_out.insert((stage, block), o);
            }
            _ => {}
        }
    }
    col.scans.push(scan.display().to_string());
    Ok(())
}

/// Calibrates `model_path` over `scans`.
///
/// # Errors
/// Unreadable model or scans, forward errors.
pub fn calibrate(
    model_path: &Path,
    scans: &[PathBuf],
    voxel: f64,
    method: Method,
    pre: &PreprocessArgs,
) -> Result<Calibration> {
    Ok(collect(model_path, scans, voxel, pre)?.finish(method, voxel))
}

/// The histograms of every quantisation point of `model_path` over `scans`.
///
/// # Errors
/// Unreadable model or scans, forward errors.
pub fn collect(
    model_path: &Path,
    scans: &[PathBuf],
    voxel: f64,
    pre: &PreprocessArgs,
) -> Result<Collector> {
    collect_with(&load_float(model_path)?.1, scans, voxel, pre)
}

/// [`collect`] with the float network already loaded.
///
/// # Errors
/// Unreadable scans, forward errors.
pub fn collect_with(
    model: &FloatModel,
    scans: &[PathBuf],
    voxel: f64,
    pre: &PreprocessArgs,
) -> Result<Collector> {
    let mut col = Collector::default();
    for s in scans {
        collect_scan(model, s, voxel, pre, &mut col)
            .with_context(|| format!("calibrating on {}", s.display()))?;
    }
    Ok(col)
}

/// The checkpoint at `model_path` and its float network.
fn load_float(model_path: &Path) -> Result<(Checkpoint, FloatModel)> {
    let ck = trav_weights_gen::load(model_path)?;
    let config: MinkUNetConfig = config_from_checkpoint(&ck).map_err(|e| anyhow!("{e}"))?;
    let float = FloatModel::from_checkpoint(config, &ck)?;
    Ok((ck, float))
}

/// The methods `--method search` tries.
pub const SEARCH_CANDIDATES: [Method; 6] = [
    Method::Percentile(99.9),
    Method::Percentile(99.99),
    Method::Percentile(99.999),
    Method::Percentile(99.9999),
    Method::MinMax,
    Method::Mse,
];

/// One candidate's measured score in `--method search`.
#[derive(Clone, Debug, serde::Serialize)]
pub struct SearchScore {
    /// Method name.
    pub method: String,
    /// Its percentile (100 where none applies).
    pub percentile: f64,
    /// Mean over the calibration scans of the int8-float label agreement.
    pub agreement_mean: f64,
    /// Smallest per-scan agreement.
    pub agreement_min: f64,
    /// Mean |p_int8 - p_float|.
    pub mean_abs_prob_diff: f64,
}

/// Scores every [`SEARCH_CANDIDATES`] entry on `scans` with the int8 engine against the
/// float network and returns the best calibration (highest mean agreement, then lowest
/// mean |dp|) with all scores.
///
/// # Errors
/// Unreadable model or scans, quantisation or engine errors.
pub fn search(
    model_path: &Path,
    col: &Collector,
    scans: &[PathBuf],
    voxel: f64,
    pre: &PreprocessArgs,
) -> Result<(Calibration, Vec<SearchScore>)> {
    let (ck, float) = load_float(model_path)?;
    search_with(model_path, &ck, &float, col, scans, voxel, pre)
}

/// [`search`] with the checkpoint and its float network already loaded. The float pass
/// over each scan is made once and shared by every candidate.
///
/// # Errors
/// As [`search`].
pub fn search_with(
    model_path: &Path,
    ck: &Checkpoint,
    float: &FloatModel,
    col: &Collector,
    scans: &[PathBuf],
    voxel: f64,
    pre: &PreprocessArgs,
) -> Result<(Calibration, Vec<SearchScore>)> {
    let config = float.config;
    let floats = scans
        .iter()
        .map(|s| float_scan(float, s, voxel, pre))
        .collect::<Result<Vec<_>>>()?;
    let card: Option<serde_json::Value> = std::fs::read(sidecars(model_path).1)
        .ok()
        .and_then(|b| serde_json::from_slice(&b).ok());
    let threshold = card_threshold(card.as_ref());
    let mut best: Option<(Calibration, (f64, f64))> = None;
    let mut scores = Vec::new();
    for m in SEARCH_CANDIDATES {
        let cal = col.finish(m, voxel);
        let plan = plan(ck, &config, &cal.ranges(), threshold).map_err(|e| anyhow!("{e}"))?;
        let hm = HostModel::new(plan);
        let convs = hm.convs();
        let model = hm.model(&convs);
        let (mut sum, mut min, mut dp) = (0.0f64, 1.0f64, 0.0f64);
        for fs in &floats {
            let c = compare_with_float(fs, threshold, &model, voxel, pre)?;
            sum += c.agreement;
            min = min.min(c.agreement);
            dp += c.mean_abs_prob_diff;
        }
        let n = scans.len().max(1) as f64;
        let (name, pct) = m.describe();
        let score = SearchScore {
            method: name.into(),
            percentile: pct,
            agreement_mean: sum / n,
            agreement_min: min,
            mean_abs_prob_diff: dp / n,
        };
        println!(
            "  {name:>10} {pct:>9}: agreement mean {:.3} % min {:.3} %, mean|dp| {:.5}",
            100.0 * score.agreement_mean,
            100.0 * score.agreement_min,
            score.mean_abs_prob_diff
        );
        let key = (score.agreement_mean, -score.mean_abs_prob_diff);
        if best.as_ref().is_none_or(|(_, k)| key > *k) {
            best = Some((cal, key));
        }
        scores.push(score);
    }
    let (cal, _) = best.ok_or_else(|| anyhow!("no candidates"))?;
    Ok((cal, scores))
}

/// The method named on the command line (`percentile` at 100 is min-max).
pub fn method_of(name: &str, percentile: f64) -> Method {
    match name {
        "mse" => Method::Mse,
        _ if percentile >= 100.0 => Method::MinMax,
        _ => Method::Percentile(percentile),
    }
}

/// Runs `trav calibrate`.
///
/// # Errors
/// See [`calibrate`]; an unwritable output.
pub fn run(args: &Args) -> Result<()> {
    let (cal, scores) = if args.method == "search" {
        let (ck, float) = load_float(&args.model)?;
        let col = collect_with(&float, &args.scans, args.voxel, &args.pre)?;
        println!("searching {} candidates:", SEARCH_CANDIDATES.len());
        let score_on = if args.search_scans.is_empty() {
            &args.scans
        } else {
            &args.search_scans
        };
        let (mut cal, scores) = search_with(
            &args.model,
            &ck,
            &float,
            &col,
            score_on,
            args.voxel,
            &args.pre,
        )?;
        cal.rationale = format!(
            "{} (chosen by --method search: best mean int8-float label agreement on {} scan(s){})",
            cal.rationale,
            score_on.len(),
            if args.search_scans.is_empty() {
                ", the calibration scans"
            } else {
                " not used for the histograms"
            }
        );
        (cal, Some(scores))
    } else {
        let m = method_of(&args.method, args.percentile);
        (
            calibrate(&args.model, &args.scans, args.voxel, m, &args.pre)?,
            None,
        )
    };
    let out = args.out.clone().unwrap_or_else(|| sidecars(&args.model).0);
    let mut doc = serde_json::to_value(&cal)?;
    if let (Some(scores), Some(obj)) = (scores, doc.as_object_mut()) {
        obj.insert(
            "search".into(),
            serde_json::json!({
                "criterion": "mean int8-float label agreement",
                "scored_on": args.search_scans.iter().map(|p| p.display().to_string()).collect::<Vec<_>>(),
                "scores": scores,
            }),
        );
    }
    std::fs::write(&out, serde_json::to_vec_pretty(&doc)?)
        .with_context(|| format!("writing {}", out.display()))?;
    println!(
        "{}: {} tensors over {} scans ({} {}), wrote {}",
        args.model.display(),
        cal.tensors.len(),
        cal.scans.len(),
        cal.method,
        cal.percentile,
        out.display()
    );
    Ok(())
}
