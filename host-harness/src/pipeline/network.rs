//! One scan's traversability with a loaded network, shared by `trav infer` (one scan or a
//! bag), the Python package and the ROS 2 node: the int8 core or the float reference,
//! loaded once, run per scan, giving what `trav infer` writes (probabilities with NaN for
//! dropped points, labels 1 / 0 / 255).
//!
//! Must not: read scans or write outputs (the front ends do).

use super::int8::run_int8_with;
use super::model::Resolved;
use super::preprocess::{Dropped, preprocess};
use super::{LABEL_DROPPED, LABEL_NOT_TRAVERSABLE, LABEL_TRAVERSABLE};
use crate::int8::HostModel;
use crate::reference::{FloatModel, Geometry, slice_to_points, voxelize_owned};
use anyhow::{Result, anyhow, bail};
use std::path::Path;
use trav_core::Point;
use trav_core::exec::Executor;
use trav_core::model::MinkUNetConfig;
use trav_core::preprocess::{PreprocessConfig, PreprocessStats};

/// Quantises `model` with `calib` (`None`: the calibration beside it; the int8 engine of
/// `trav infer`); `threshold` replaces the model's own.
///
/// # Errors
/// Unreadable model or calibration, or a plan error.
pub fn load_int8(model: &Path, calib: Option<&Path>, threshold: Option<f32>) -> Result<HostModel> {
    let mut plan = trav_weights_gen::quantize::load_plan_with(model, calib)?;
    if let Some(t) = threshold {
        plan.set_threshold(f64::from(t));
    }
    Ok(HostModel::new(plan))
}

/// Loads the float reference network of a checkpoint (`arch`: an architecture name, or
/// detected from the keys).
///
/// # Errors
/// Unreadable checkpoint, unknown architecture, weights that do not fit it.
pub fn load_float(model: &Path, arch: Option<&str>) -> Result<(FloatModel, MinkUNetConfig)> {
    let ck = trav_weights_gen::load(model)?;
    let config = match arch {
        Some(name) => {
            MinkUNetConfig::by_name(name).ok_or_else(|| anyhow!("unknown architecture `{name}`"))?
        }
        None => {
            trav_weights_gen::detect_architecture(&ck)
                .ok_or_else(|| anyhow!("cannot detect the architecture of {}", model.display()))?
                .1
        }
    };
    Ok((FloatModel::from_checkpoint(config, &ck)?, config))
}

/// The float network's forward pass over one scan.
#[derive(Debug)]
pub struct FloatForward {
    /// Per-point probability, NaN for dropped points.
    pub probs: Vec<f32>,
    /// Preprocessing counts.
    pub stats: PreprocessStats,
    /// Level-0 voxels.
    pub voxels: usize,
    /// The sparse geometry (for MAC counts).
    pub geom: Geometry,
}

/// Runs the float reference network on `points`.
///
/// # Errors
/// Preprocessing, voxelisation or network errors.
pub fn float_forward(
    model: &FloatModel,
    points: &[Point],
    pre: &PreprocessConfig,
    voxel: f64,
) -> Result<FloatForward> {
    let (features, stats, _) = preprocess(points, pre)?;
    let vox = voxelize_owned(points, &features, voxel)?;
    let geom = Geometry::build(&vox.coords)?;
    let probs = if vox.coords.is_empty() {
        // Nothing kept: no network to run.
        vec![f32::NAN; points.len()]
    } else {
        let out = model.forward(&geom, &vox.feature_matrix(), false)?;
        slice_to_points(&out.probs, &vox.point_to_voxel)
    };
    Ok(FloatForward {
        probs,
        stats,
        voxels: vox.coords.len(),
        geom,
    })
}

/// Labels of float probabilities: traversable at or above `threshold`, 255 for NaN.
pub fn float_labels(probs: &[f32], threshold: f32) -> Vec<u8> {
    probs
        .iter()
        .map(|&p| {
            if p.is_nan() {
                LABEL_DROPPED
            } else if p >= threshold {
                LABEL_TRAVERSABLE
            } else {
                LABEL_NOT_TRAVERSABLE
            }
        })
        .collect()
}

/// The int8 engine's probabilities as `trav infer` writes them: `u8 / 255`, NaN for
/// dropped points.
pub fn int8_probs(probs: &[u8], labels: &[u8]) -> Vec<f32> {
    probs
        .iter()
        .zip(labels)
        .map(|(&p, &l)| {
            if l == trav_core::engine::LABEL_DROPPED {
                f32::NAN
            } else {
                f32::from(p) / 255.0
            }
        })
        .collect()
}

/// The int8 model for `model` with `calib` (`None`: the one beside it) at `threshold`:
/// `None` when it is the checkpoint compiled into the core with its own calibration and
/// threshold (`trav_core::weights::MODEL`, bit-identical to the run-time quantiser: no
/// quantisation at start-up), else quantised now.
///
/// # Errors
/// As [`load_int8`].
pub fn int8_model(
    model: &Path,
    calib: Option<&Path>,
    threshold: Option<f32>,
) -> Result<Option<HostModel>> {
    if calib.is_none() && threshold.is_none() && crate::model_card::is_compiled_in(model) {
        return Ok(None);
    }
    load_int8(model, calib, threshold).map(Some)
}

/// Runs `f` on the int8 model `hm` describes (`None`: the compiled-in
/// `trav_core::weights::MODEL`, see [`int8_model`]).
pub fn with_int8_model<R>(
    hm: Option<&HostModel>,
    f: impl FnOnce(&trav_core::model::quantized::QuantizedModel<'_>) -> R,
) -> R {
    match hm {
        Some(h) => {
            let convs = h.convs();
            f(&h.model(&convs))
        }
        None => f(&trav_core::weights::MODEL),
    }
}

/// Probabilities in `[0, 1]` (NaN: dropped) as the u8 the int8 engine and the occupancy
/// grid use: `round(255 p)`, 0 for NaN.
pub fn probs_to_u8(probs: &[f32]) -> Vec<u8> {
    probs
        .iter()
        .map(|&p| {
            if p.is_nan() {
                0
            } else {
                (p * 255.0).round() as u8
            }
        })
        .collect()
}

/// A loaded network, either engine.
#[allow(clippy::large_enum_variant)]
pub enum Network {
    /// The int8 core with a quantised model (`None`: the compiled-in one) on the given
    /// kernels, and a threshold replacing the model's own ([`Network::set_threshold`]).
    Int8(Option<HostModel>, trav_core::kernels::Kernels, Option<f32>),
    /// The float reference network and its threshold.
    Float(FloatModel, MinkUNetConfig, f32),
}

/// One scan's result, the same whichever engine made it.
#[derive(Clone, Debug, PartialEq)]
pub struct Prediction {
    /// Per-point probability, NaN for dropped points (what `trav infer` writes to `.npy`).
    pub probs: Vec<f32>,
    /// Per-point u8 probability (the int8 engine's; `round(255 p)` for the float one), 0 for
    /// dropped points: the occupancy grid's input.
    pub probs_u8: Vec<u8>,
    /// 1 traversable, 0 not, 255 dropped.
    pub labels: Vec<u8>,
    /// Level-0 voxels.
    pub voxels: usize,
    /// Points the preprocessing dropped, by reason.
    pub dropped: Dropped,
    /// The instruction set the int8 convolutions ran on (`None`: the float engine).
    pub isa: Option<trav_core::kernels::Isa>,
}

impl Network {
    /// Loads `engine` (`int8` or `float`) from `model` (int8: with `calib`, `None` for the one
    /// beside it); `threshold` replaces the model's own
    /// (for the float engine it is required: the card's when the user gave none).
    ///
    /// # Errors
    /// Unknown engine, or the loaders' errors.
    pub fn load(
        engine: &str,
        model: &Path,
        calib: Option<&Path>,
        arch: Option<&str>,
        threshold: Option<f32>,
    ) -> Result<Self> {
        match engine {
            "int8" => Ok(Self::Int8(
                int8_model(model, calib, threshold)?,
                trav_core::kernels::Kernels::detect(),
                None,
            )),
            "float" => {
                let (m, c) = load_float(model, arch)?;
                let t = match threshold {
                    Some(t) => t,
                    None => crate::model_card::ModelCard::beside(model)?
                        .map_or(0.5, |c| c.threshold as f32),
                };
                Ok(Self::Float(m, c, t))
            }
            other => {
                bail!("engine `{other}` is not available; use `--engine int8` or `--engine float`")
            }
        }
    }

    /// Loads `engine` for a resolved run, with the threshold as `trav infer` applies it (the
    /// int8 engine keeps the calibrated model's own unless the user gave one).
    ///
    /// # Errors
    /// As [`Self::load`].
    pub fn for_run(engine: &str, run: &Resolved, arch: Option<&str>) -> Result<Self> {
        let t = (run.int8_takes_threshold || engine == "float").then_some(run.threshold);
        if run.compiled_in {
            // No weight files here: the model compiled into the core, at the user's
            // threshold if one was given (the same bits as quantising its files with it).
            return match engine {
                "int8" => Ok(Self::Int8(None, trav_core::kernels::Kernels::detect(), t)),
                "float" => bail!(
                    "the float engine needs the model's weights file, and {} is not here \
                     (name a model, or set TRAV_MODEL_DIR to a folder holding the shipped \
                     models); the int8 engine runs the compiled-in model without it",
                    crate::model_card::default_model().display()
                ),
                other => bail!(
                    "engine `{other}` is not available; use `--engine int8` or `--engine float`"
                ),
            };
        }
        Self::load(engine, &run.model, run.calibration.as_deref(), arch, t)
    }

    /// The same network with its int8 convolutions on `kern` (no effect on the float one).
    pub fn with_kernels(self, kern: trav_core::kernels::Kernels) -> Self {
        match self {
            Self::Int8(hm, _, t) => Self::Int8(hm, kern, t),
            other => other,
        }
    }

    /// Replaces the probability threshold from the next scan on (cheap: no quantisation;
    /// the int8 labels are those of the model quantised at `threshold`, bit for bit).
    ///
    /// # Errors
    /// A threshold outside `[0, 1]` (the network is unchanged).
    pub fn set_threshold(&mut self, threshold: f32) -> Result<()> {
        if !(0.0..=1.0).contains(&threshold) {
            bail!("the threshold must lie in [0, 1], not {threshold}");
        }
        match self {
            Self::Int8(_, _, t) => *t = Some(threshold),
            Self::Float(_, _, t) => *t = threshold,
        }
        Ok(())
    }

    /// The kernels the int8 convolutions run on (`None`: the float engine).
    pub fn isa(&self) -> Option<trav_core::kernels::Isa> {
        match self {
            Self::Int8(_, k, _) => Some(k.isa()),
            Self::Float(..) => None,
        }
    }

    /// Engine name.
    pub fn engine(&self) -> &'static str {
        match self {
            Self::Int8(..) => "int8",
            Self::Float(..) => "float",
        }
    }

    /// The probability threshold applied.
    pub fn threshold(&self) -> f32 {
        match self {
            Self::Int8(_, _, Some(t)) => *t,
            Self::Int8(Some(hm), _, None) => hm.plan.threshold as f32,
            Self::Int8(None, _, None) => trav_core::weights::THRESHOLD as f32,
            Self::Float(_, _, t) => *t,
        }
    }

    /// Runs on one scan.
    ///
    /// # Errors
    /// The engine's errors.
    pub fn predict(
        &self,
        points: &[Point],
        pre: &PreprocessConfig,
        voxel: f64,
        exec: &dyn Executor,
    ) -> Result<Prediction> {
        self.predict_at(points, pre, voxel, exec, None)
    }

    /// [`Self::predict`] with `threshold` replacing the network's own for this scan
    /// (`None`: its own; the int8 labels are those of the model quantised at it).
    ///
    /// # Errors
    /// The engine's errors, a threshold outside `[0, 1]`.
    pub fn predict_at(
        &self,
        points: &[Point],
        pre: &PreprocessConfig,
        voxel: f64,
        exec: &dyn Executor,
        threshold: Option<f32>,
    ) -> Result<Prediction> {
        if let Some(t) = threshold
            && !(0.0..=1.0).contains(&t)
        {
            bail!("the threshold must lie in [0, 1], not {t}");
        }
        match self {
            Self::Int8(hm, kern, own) => {
                let t = threshold.or(*own);
                let r = with_int8_model(hm.as_ref(), |model| match t {
                    Some(t) => {
                        let m = model.with_threshold(f64::from(t));
                        run_int8_with(&m, points, pre, voxel, exec, *kern)
                    }
                    None => run_int8_with(model, points, pre, voxel, exec, *kern),
                })?;
                Ok(Prediction {
                    probs: int8_probs(&r.probs, &r.labels),
                    probs_u8: r.probs,
                    labels: r.labels,
                    voxels: r.voxels as usize,
                    dropped: r.dropped,
                    isa: Some(r.isa),
                })
            }
            Self::Float(m, _, own) => {
                let f = float_forward(m, points, pre, voxel)?;
                let labels = float_labels(&f.probs, threshold.unwrap_or(*own));
                let probs_u8 = probs_to_u8(&f.probs);
                Ok(Prediction {
                    probs: f.probs,
                    probs_u8,
                    labels,
                    voxels: f.voxels,
                    dropped: Dropped::of(&f.stats),
                    isa: None,
                })
            }
        }
    }
}
