//! Model cards: the JSON file beside a model's weights that says how to use them.
//!
//! A model is only meaningful with the voxel size, threshold and preprocessing it was trained
//! with, so `trav` reads them from the card (`<weights stem>.json`) instead of asking the
//! user. This module reads and locates cards; it runs nothing.

use anyhow::{Context, Result};
use serde::Deserialize;
use std::path::{Path, PathBuf};

/// Preprocessing settings a model was trained with.
#[derive(Clone, Debug, Deserialize, PartialEq)]
pub struct CardPreprocessing {
    /// Range crop, metres.
    pub crop_radius_m: f64,
    /// Normal estimation grid, metres.
    #[serde(default = "default_cell")]
    pub cell_size_m: f64,
    /// Hybrid search radius of the normals, metres.
    pub normal_radius_m: f64,
    /// Neighbour cap of the normals.
    pub normal_max_nn: u32,
}

fn default_cell() -> f64 {
    0.03
}

/// The fields of a model card `trav` uses (the card holds more: training data, metrics).
#[derive(Clone, Debug, Deserialize, PartialEq)]
pub struct ModelCard {
    /// Architecture name (`MinkUNet34C`, ...).
    pub architecture: String,
    /// Voxel size, metres.
    pub voxel_size: f64,
    /// Probability above which a point is traversable.
    pub threshold: f64,
    /// Preprocessing the model expects.
    pub preprocessing: CardPreprocessing,
    /// File name of the weights, beside the card.
    #[serde(default)]
    pub weights: Option<String>,
    /// SHA-256 of the weights file.
    #[serde(default)]
    pub sha256: Option<String>,
    /// File name of the int8 calibration, beside the card (default: the weights'
    /// `<name>.calib.json`). Lets a card run shared weights at another voxel size with the
    /// calibration measured there.
    #[serde(default)]
    pub calibration: Option<String>,
    /// Validation metrics, as written by the training tool.
    #[serde(default)]
    pub validation: serde_json::Value,
    /// Scans the model was trained on.
    #[serde(default)]
    pub training_data: Vec<String>,
    /// The one sequence this checkpoint was trained without, by a recipe fixed in advance,
    /// for leave-one-sequence-out cross-validation (`tools/train/folds.sh`): `trav eval
    /// --folds` scores that fold with this checkpoint and no other.
    #[serde(default)]
    pub cross_validation_fold: Option<String>,
}

impl ModelCard {
    /// Reads a card.
    ///
    /// # Errors
    /// Unreadable file or missing fields.
    pub fn read(path: &Path) -> Result<Self> {
        let text =
            std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        serde_json::from_str(&text)
            .with_context(|| format!("parsing model card {}", path.display()))
    }

    /// The card beside a weights file (`m.safetensors` -> `m.json`), if there is one.
    ///
    /// # Errors
    /// A card that exists but cannot be read.
    pub fn beside(weights: &Path) -> Result<Option<Self>> {
        let card = weights.with_extension("json");
        if card.is_file() {
            Self::read(&card).map(Some)
        } else {
            Ok(None)
        }
    }
}

pub use trav_weights_gen::quantize::is_card;

/// A model as the user names it: by its weights (the card and calibration beside them), or
/// by a card, whose `weights` and `calibration` fields name files beside it. A card can so
/// run shared weights at another voxel size with its own threshold and calibration
/// (`models/minkunet34c_v0.5.json` runs the default weights at 0.5 m).
#[derive(Clone, Debug)]
pub struct ModelRef {
    /// The weights file.
    pub weights: PathBuf,
    /// The named card, or the one beside the weights.
    pub card: Option<ModelCard>,
    /// The int8 calibration the card names (`None`: the one beside the weights).
    pub calibration: Option<PathBuf>,
    /// Whether a card was named: its threshold then replaces the one the calibrated model
    /// takes from the card beside the weights.
    pub named_card: bool,
}

impl ModelRef {
    /// Resolves `path`: a card (`*.json`) or a weights file.
    ///
    /// # Errors
    /// An unreadable card (named, or beside the weights).
    pub fn resolve(path: &Path) -> Result<Self> {
        if is_card(path) {
            let card = ModelCard::read(path)?;
            let dir = path.parent().unwrap_or(Path::new("."));
            let weights = match &card.weights {
                Some(w) => dir.join(w),
                None => path.with_extension("safetensors"),
            };
            let calibration = card.calibration.as_ref().map(|c| dir.join(c));
            Ok(Self {
                weights,
                card: Some(card),
                calibration,
                named_card: true,
            })
        } else {
            let card = ModelCard::beside(path)?;
            let dir = path.parent().unwrap_or(Path::new("."));
            let calibration = card
                .as_ref()
                .and_then(|c| c.calibration.as_ref())
                .map(|c| dir.join(c));
            Ok(Self {
                weights: path.to_path_buf(),
                card,
                calibration,
                named_card: false,
            })
        }
    }

    /// The threshold a named card sets for the int8 engine too (`None` for weights: the
    /// calibrated model keeps its own).
    pub fn card_threshold(&self) -> Option<f32> {
        self.card
            .as_ref()
            .filter(|_| self.named_card)
            .map(|c| c.threshold as f32)
    }
}

/// File name of the shipped default model's weights in the model folder.
pub const DEFAULT_MODEL: &str = "minkunet34c_v0.2.safetensors";

/// The folder of shipped models: `$TRAV_MODEL_DIR`, else the repository's `models/`.
pub fn model_dir() -> PathBuf {
    std::env::var_os("TRAV_MODEL_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("..")
                .join("models")
        })
}

/// The shipped default model's weights path.
pub fn default_model() -> PathBuf {
    model_dir().join(DEFAULT_MODEL)
}

/// Whether `model`, with the calibration and card beside it, is what the core was built
/// from (`trav_core::weights`), so its quantised form needs no run-time quantisation: the
/// same weights, a calibration of the same SHA-256 and the same threshold. (A core built
/// from a named card, `TRAV_MODEL=card.json`, holds the same weights with another
/// calibration and threshold.)
pub fn is_compiled_in(model: &std::path::Path) -> bool {
    use sha2::{Digest, Sha256};
    use std::fmt::Write as _;
    let compiled = PathBuf::from(trav_core::weights::MODEL_PATH);
    let same_weights = match (model.canonicalize(), compiled.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => false,
    };
    if !same_weights {
        return false;
    }
    let (calib, card) = trav_weights_gen::quantize::sidecars(model);
    let Ok(bytes) = std::fs::read(&calib) else {
        return false;
    };
    let mut digest = String::with_capacity(64);
    for b in Sha256::digest(&bytes) {
        let _ = write!(digest, "{b:02x}");
    }
    let card: Option<serde_json::Value> = std::fs::read(&card)
        .ok()
        .and_then(|b| serde_json::from_slice(&b).ok());
    digest == trav_core::weights::CALIB_SHA256
        && trav_weights_gen::quantize::card_threshold(card.as_ref())
            == trav_core::weights::THRESHOLD
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_a_training_tool_card() {
        let dir = std::env::temp_dir().join(format!("trav-card-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let w = dir.join("m.safetensors");
        std::fs::write(&w, b"x").unwrap();
        std::fs::write(
            dir.join("m.json"),
            r#"{"architecture": "MinkUNet34C", "voxel_size": 0.2, "threshold": 0.6,
                "preprocessing": {"crop_radius_m": 45.0, "normal_radius_m": 0.15,
                "normal_max_nn": 40}, "validation": {"f1": 0.95}}"#,
        )
        .unwrap();
        let c = ModelCard::beside(&w).unwrap().unwrap();
        assert_eq!(c.voxel_size, 0.2);
        assert_eq!(c.threshold, 0.6);
        assert_eq!(c.preprocessing.cell_size_m, 0.03);
        assert!(
            ModelCard::beside(&dir.join("none.safetensors"))
                .unwrap()
                .is_none()
        );
        std::fs::write(dir.join("bad.json"), "{}").unwrap();
        assert!(ModelCard::beside(&dir.join("bad.safetensors")).is_err());
    }

    #[test]
    fn a_named_card_brings_its_weights_calibration_and_threshold() {
        let dir = std::env::temp_dir().join(format!("trav-ref-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let card = |voxel: f64, t: f64, extra: &str| {
            format!(
                r#"{{"architecture": "MinkUNet34C", "voxel_size": {voxel}, "threshold": {t},
                "preprocessing": {{"crop_radius_m": 45.0, "normal_radius_m": 0.15,
                "normal_max_nn": 40}}{extra}}}"#
            )
        };
        std::fs::write(dir.join("m.json"), card(0.2, 0.6, "")).unwrap();
        std::fs::write(
            dir.join("m_v0.5.json"),
            card(
                0.5,
                0.7,
                r#", "weights": "m.safetensors", "calibration": "m_v0.5.calib.json""#,
            ),
        )
        .unwrap();
        // Named by its card: the card's weights, calibration, voxel size and threshold.
        let r = ModelRef::resolve(&dir.join("m_v0.5.json")).unwrap();
        assert_eq!(r.weights, dir.join("m.safetensors"));
        assert_eq!(r.calibration, Some(dir.join("m_v0.5.calib.json")));
        assert_eq!(r.card.as_ref().map(|c| c.voxel_size), Some(0.5));
        assert_eq!(r.card_threshold(), Some(0.7));
        // Named by its weights: the card beside them, the calibration beside them.
        let w = ModelRef::resolve(&dir.join("m.safetensors")).unwrap();
        assert_eq!(w.weights, dir.join("m.safetensors"));
        assert_eq!(w.calibration, None);
        assert_eq!(w.card.as_ref().map(|c| c.voxel_size), Some(0.2));
        assert_eq!(w.card_threshold(), None);
        // A calibration file is not a card; a card without a weights field names its own stem.
        assert!(!is_card(&dir.join("m.calib.json")));
        let own = ModelRef::resolve(&dir.join("m.json")).unwrap();
        assert_eq!(own.weights, dir.join("m.safetensors"));
        assert!(ModelRef::resolve(&dir.join("absent.json")).is_err());
    }
}
