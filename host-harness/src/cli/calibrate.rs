//! `trav calibrate`: activation ranges of a model over calibration scans, written as the
//! `<model>.calib.json` the quantiser (`trav_weights_gen::quantize`, core `build.rs`) reads.
//!
//! Runs the float reference with per-layer dumps and feeds every quantisation point
//! (`trav_weights_gen::quantize::point_names`) to a `trav_weights_gen::calibrate::Collector`:
//! conv outputs after BN (and ReLU where one follows), block outputs after add + ReLU
//! (rebuilt from the dumps), input features and logits. Host only; the method is documented
//! in `trav_weights_gen::calibrate`.

use crate::cli::features::{PreprocessArgs, preprocess, read_points};
use crate::reference::{FloatModel, Geometry, voxelize_owned};
use anyhow::{Context, Result, anyhow, bail};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use trav_core::model::{LayerId, MinkUNetConfig};
use trav_weights_gen::calibrate::{Calibration, Collector, DEFAULT_PERCENTILE, Method};
use trav_weights_gen::quantize::{config_from_checkpoint, relu_after, sidecars};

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
    percentile: f64,
    pre: &PreprocessArgs,
) -> Result<Calibration> {
    let ck = trav_weights_gen::load(model_path)?;
    let config: MinkUNetConfig = config_from_checkpoint(&ck).map_err(|e| anyhow!("{e}"))?;
    let model = FloatModel::from_checkpoint(config, &ck)?;
    let mut col = Collector::default();
    for s in scans {
        collect_scan(&model, s, voxel, pre, &mut col)
            .with_context(|| format!("calibrating on {}", s.display()))?;
    }
    let method = if percentile >= 100.0 {
        Method::MinMax
    } else {
        Method::Percentile(percentile)
    };
    Ok(col.finish(method, voxel))
}

/// Runs `trav calibrate`.
///
/// # Errors
/// See [`calibrate`]; an unwritable output.
pub fn run(args: &Args) -> Result<()> {
    let cal = calibrate(
        &args.model,
        &args.scans,
        args.voxel,
        args.percentile,
        &args.pre,
    )?;
    let out = args.out.clone().unwrap_or_else(|| sidecars(&args.model).0);
    std::fs::write(&out, serde_json::to_vec_pretty(&cal)?)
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
