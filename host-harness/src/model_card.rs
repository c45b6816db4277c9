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

/// Whether `model` is the checkpoint compiled into the core (`trav_core::weights`), so its
/// quantised form needs no run-time quantisation.
pub fn is_compiled_in(model: &std::path::Path) -> bool {
    let compiled = PathBuf::from(trav_core::weights::MODEL_PATH);
    match (model.canonicalize(), compiled.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => false,
    }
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
}
