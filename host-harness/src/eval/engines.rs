//! The engines `trav eval` compares: the float reference, the int8 core and a baseline's
//! precomputed predictions, behind one [`Engine`] trait.
//!
//! Each turns one scan into per-point probabilities; none scores, aggregates or writes files
//! (that is [`super::run`] and [`super::summary`]).

use crate::io::ScanEntry;
use crate::reference::FloatModel;
use anyhow::{Context, Result, anyhow, bail};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use trav_core::Point;
use trav_core::preprocess::PreprocessConfig;

/// One scan as an engine sees it.
#[derive(Clone, Copy, Debug)]
pub struct EvalScan<'a> {
    /// Where it came from (sequence and frame identify it).
    pub entry: &'a ScanEntry,
    /// Its points, in file order, rotated by `rotation_deg` about z.
    pub points: &'a [Point],
    /// Rotation applied to the points, degrees (0 for the scan as recorded).
    pub rotation_deg: f64,
}

/// Something that scores scans: the float reference, the int8 core, a baseline's output.
pub trait Engine: Sync {
    /// Name in reports (`float`, `int8`, `patchwork++`).
    fn name(&self) -> &str;
    /// Per-point probability of traversable, one per input point, NaN for dropped points.
    ///
    /// # Errors
    /// Whatever the engine fails on.
    fn probabilities(&self, scan: &EvalScan<'_>) -> Result<Vec<f32>>;
    /// Probability at or above which a point is called traversable.
    fn threshold(&self) -> f32;
    /// Whether rotated scans can be scored (a precomputed baseline cannot).
    fn supports_rotation(&self) -> bool {
        true
    }
}

/// The float reference MinkUNet (the pipeline of `trav infer`).
#[derive(Debug)]
pub struct FloatEngine {
    model: FloatModel,
    voxel: f64,
    threshold: f32,
    pre: PreprocessConfig,
}

impl FloatEngine {
    /// Loads a checkpoint (`.pth` / `.safetensors`), detecting the architecture.
    ///
    /// # Errors
    /// Unreadable checkpoint or unknown architecture.
    pub fn load(path: &Path, voxel: f64, threshold: f32, pre: PreprocessConfig) -> Result<Self> {
        let (model, _) = crate::pipeline::network::load_float(path, None)?;
        Ok(Self {
            model,
            voxel,
            threshold,
            pre,
        })
    }
}

impl Engine for FloatEngine {
    fn name(&self) -> &str {
        "float"
    }

    fn probabilities(&self, scan: &EvalScan<'_>) -> Result<Vec<f32>> {
        let f = crate::pipeline::network::float_forward(
            &self.model,
            scan.points,
            &self.pre,
            self.voxel,
        )?;
        Ok(f.probs)
    }

    fn threshold(&self) -> f32 {
        self.threshold
    }
}

/// The int8 core (`trav_core::engine`, run by [`crate::pipeline::run_int8`]): u8
/// probabilities as `u / 255`, NaN for dropped points; the threshold is the engine's
/// `threshold_u8 / 255`, so a point is traversable here exactly when the core labels it so.
#[derive(Debug)]
pub struct Int8Engine {
    model: crate::int8::HostModel,
    voxel: f64,
    threshold_u8: u8,
    pre: PreprocessConfig,
}

impl Int8Engine {
    /// Quantises a checkpoint with its calibration (`<model>.calib.json` beside it unless
    /// `calib` is given); `threshold` overrides the plan's (`Plan::set_threshold`: its u8 form
    /// `round(255 t)` and its accumulator form).
    ///
    /// # Errors
    /// Unreadable checkpoint or calibration, quantisation errors.
    pub fn load(
        path: &Path,
        calib: Option<&Path>,
        voxel: f64,
        threshold: Option<f32>,
        pre: PreprocessConfig,
    ) -> Result<Self> {
        let mut plan = trav_weights_gen::quantize::load_plan_with(path, calib)
            .with_context(|| format!("int8 plan of {}", path.display()))?;
        if let Some(t) = threshold {
            plan.set_threshold(f64::from(t));
        }
        let threshold_u8 = plan.threshold_u8;
        Ok(Self {
            model: crate::int8::HostModel::new(plan),
            voxel,
            threshold_u8,
            pre,
        })
    }
}

impl Engine for Int8Engine {
    fn name(&self) -> &str {
        "int8"
    }

    fn probabilities(&self, scan: &EvalScan<'_>) -> Result<Vec<f32>> {
        let convs = self.model.convs();
        let model = self.model.model(&convs);
        let r = crate::pipeline::run_int8(&model, scan.points, &self.pre, self.voxel)?;
        Ok(crate::pipeline::network::int8_probs(&r.probs, &r.labels))
    }

    fn threshold(&self) -> f32 {
        f32::from(self.threshold_u8) / 255.0
    }
}

/// Per-point predictions of a baseline method read from files (see `tools/eval/`).
///
/// The index JSON is `{"method": "...", "scans": [{"sequence": "00", "frame": "000000",
/// "predictions": "rel/or/abs.npy"}, ...]}`; each `.npy` holds one float per point (1 ground
/// = traversable, 0 not, NaN none). Scans missing from the index score NaN everywhere.
#[derive(Debug)]
pub struct BaselineEngine {
    name: String,
    files: BTreeMap<(String, String), PathBuf>,
}

impl BaselineEngine {
    /// Reads the index.
    ///
    /// # Errors
    /// Unreadable or malformed index.
    pub fn load(index: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(index)
            .with_context(|| format!("reading {}", index.display()))?;
        let v: serde_json::Value =
            serde_json::from_str(&text).with_context(|| format!("parsing {}", index.display()))?;
        let method = v["method"]
            .as_str()
            .unwrap_or("baseline")
            .to_ascii_lowercase();
        let base = index.parent().unwrap_or(Path::new("."));
        let mut files = BTreeMap::new();
        let scans = v["scans"]
            .as_array()
            .ok_or_else(|| anyhow!("{}: no `scans` array", index.display()))?;
        for s in scans {
            let (Some(seq), Some(frame), Some(p)) = (
                s["sequence"].as_str(),
                s["frame"].as_str(),
                s["predictions"].as_str(),
            ) else {
                bail!(
                    "{}: scan entry without sequence / frame / predictions",
                    index.display()
                );
            };
            let p = PathBuf::from(p);
            let p = if p.is_absolute() { p } else { base.join(p) };
            files.insert((seq.to_string(), frame.to_string()), p);
        }
        Ok(Self {
            name: method,
            files,
        })
    }

    /// Number of scans in the index.
    pub fn len(&self) -> usize {
        self.files.len()
    }

    /// True when the index lists no scan.
    pub fn is_empty(&self) -> bool {
        self.files.is_empty()
    }
}

impl Engine for BaselineEngine {
    fn name(&self) -> &str {
        &self.name
    }

    fn probabilities(&self, scan: &EvalScan<'_>) -> Result<Vec<f32>> {
        if scan.rotation_deg != 0.0 {
            bail!("a precomputed baseline cannot score rotated scans");
        }
        let key = (scan.entry.sequence.clone(), scan.entry.frame.clone());
        let Some(path) = self.files.get(&key) else {
            return Ok(vec![f32::NAN; scan.points.len()]);
        };
        let v = crate::io::npy::read(path)
            .with_context(|| format!("reading {}", path.display()))?
            .to_f32()?;
        if v.len() != scan.points.len() {
            bail!(
                "{} holds {} predictions for {} points",
                path.display(),
                v.len(),
                scan.points.len()
            );
        }
        Ok(v)
    }

    fn threshold(&self) -> f32 {
        0.5
    }

    fn supports_rotation(&self) -> bool {
        false
    }
}
