//! Which model a run uses: the weights, card, calibration, voxel size and threshold, from
//! what the user named and the model card, or the model compiled into the core when the
//! default model's files are not there (an installed Python wheel, the ROS 2 node).
//!
//! Reads cards (`crate::model_card`); loads no weights and runs nothing.

use anyhow::{Result, bail};
use std::path::{Path, PathBuf};

/// What a run uses, after the model card filled in what the user left out.
#[derive(Clone, Debug)]
pub struct Resolved {
    /// The checkpoint (for [`Self::compiled_in`], the path the core was built from, which
    /// need not exist here).
    pub model: PathBuf,
    /// Voxel size, metres.
    pub voxel: f64,
    /// Probability threshold.
    pub threshold: f32,
    /// Where the threshold came from.
    pub source: &'static str,
    /// Whether the user gave the threshold.
    pub user_threshold: bool,
    /// The int8 calibration a named card gives (`None`: the one beside the weights).
    pub calibration: Option<PathBuf>,
    /// Whether the int8 engine takes [`Self::threshold`] instead of its calibrated model's
    /// own: the user gave it, or a named card did.
    pub int8_takes_threshold: bool,
    /// No model was named and the default model's files are not on this machine: the int8
    /// engine runs the model compiled into the core (`trav_core::weights`), its voxel size
    /// and threshold; the float engine cannot run (it needs the weights file).
    pub compiled_in: bool,
}

/// The model (default: the shipped one), voxel size and threshold of a run: what the user
/// gave, else the model card's. With no model named and the default model's files absent
/// (`crate::model_card::model_dir` has no weights), the compiled-in model's
/// ([`Resolved::compiled_in`]).
///
/// # Errors
/// An unreadable card, no voxel size anywhere, out-of-range values.
pub fn resolve_model(
    model: Option<&Path>,
    voxel: Option<f64>,
    threshold: Option<f32>,
) -> Result<Resolved> {
    if model.is_none() && !crate::model_card::default_model().is_file() {
        return compiled_in(voxel, threshold);
    }
    let named = model.map_or_else(crate::model_card::default_model, Path::to_path_buf);
    let mref = crate::model_card::ModelRef::resolve(&named)?;
    let card = mref.card.clone();
    let model = mref.weights.clone();
    let voxel = match (voxel, &card) {
        (Some(v), _) => v,
        (None, Some(c)) => c.voxel_size,
        (None, None) => bail!("{} has no model card: give --voxel", model.display()),
    };
    check_voxel(voxel)?;
    let user_threshold = threshold.is_some();
    let (threshold, source) = match (threshold, &card) {
        (Some(t), _) => (t, "--threshold"),
        (None, Some(c)) if mref.named_card => (c.threshold as f32, "the named model card"),
        (None, Some(c)) => (c.threshold as f32, "model card"),
        (None, None) => (0.5, "default 0.5, no model card"),
    };
    check_threshold(threshold)?;
    Ok(Resolved {
        model,
        voxel,
        threshold,
        source,
        user_threshold,
        calibration: mref.calibration,
        int8_takes_threshold: user_threshold || mref.named_card,
        compiled_in: false,
    })
}

/// The compiled-in model's run: its voxel size and threshold unless the user gave them.
fn compiled_in(voxel: Option<f64>, threshold: Option<f32>) -> Result<Resolved> {
    let voxel = voxel.unwrap_or(trav_core::weights::VOXEL_SIZE);
    check_voxel(voxel)?;
    let user_threshold = threshold.is_some();
    let (threshold, source) = match threshold {
        Some(t) => (t, "--threshold"),
        None => (
            trav_core::weights::THRESHOLD as f32,
            "the compiled-in model",
        ),
    };
    check_threshold(threshold)?;
    Ok(Resolved {
        model: PathBuf::from(trav_core::weights::MODEL_PATH),
        voxel,
        threshold,
        source,
        user_threshold,
        calibration: None,
        int8_takes_threshold: user_threshold,
        compiled_in: true,
    })
}

fn check_voxel(voxel: f64) -> Result<()> {
    if !(voxel.is_finite() && voxel > 0.0) {
        bail!("--voxel must be a positive number of metres");
    }
    Ok(())
}

fn check_threshold(threshold: f32) -> Result<()> {
    if !(0.0..=1.0).contains(&threshold) {
        bail!("--threshold must lie in [0, 1]");
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_compiled_in_model_needs_no_files() {
        let r = compiled_in(None, None).unwrap();
        assert!(r.compiled_in && !r.int8_takes_threshold && r.calibration.is_none());
        assert_eq!(r.voxel, trav_core::weights::VOXEL_SIZE);
        assert_eq!(r.threshold, trav_core::weights::THRESHOLD as f32);
        let r = compiled_in(Some(0.5), Some(0.4)).unwrap();
        assert!(r.int8_takes_threshold && r.user_threshold);
        assert_eq!((r.voxel, r.threshold), (0.5, 0.4));
        assert!(compiled_in(None, Some(1.5)).is_err());
        assert!(compiled_in(Some(-1.0), None).is_err());
    }
}
