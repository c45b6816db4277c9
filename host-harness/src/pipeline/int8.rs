//! The int8 core on the host: the engine (`trav_core::engine`) with its buffers lent from
//! `Vec`s sized to each scan ([`HostWorkspace`], [`run_int8_with`]).
//!
//! Must not: quantise (that is `trav_weights_gen::quantize`'s) or choose a model
//! (`super::model`, `super::network`).

use super::preprocess::{Dropped, HostPreprocess};
use anyhow::{Result, anyhow};
use trav_core::Point;
use trav_core::engine::Engine;
use trav_core::model::{MinkUNetConfig, QuantizedModel};
use trav_core::preprocess::{PreprocessCapacity, PreprocessConfig};
use trav_core::voxel::{Slot, VoxelCoord};
use trav_core::workspace::{Lengths, NetworkCapacity, Workspace, lengths};

/// The int8 engine's buffers as `Vec`s.
#[derive(Debug)]
pub struct HostWorkspace {
    config: MinkUNetConfig,
    cap: NetworkCapacity,
    slots: Vec<Slot>,
    coords: Vec<VoxelCoord>,
    index: Vec<u32>,
    act: Vec<i8>,
    wide: Vec<i32>,
    feats: Vec<[f32; 2]>,
    probs: Vec<u8>,
}

impl HostWorkspace {
    /// Buffers for `config` at `cap`.
    pub fn new(config: MinkUNetConfig, cap: NetworkCapacity) -> Self {
        Self::with_lengths(config, cap, lengths(&config, &cap))
    }

    /// Buffers for [`trav_core::engine::Engine::run_sharing`]: the index arena also holds
    /// the preprocessing of `cap.max_points` points and `max_cells` cells.
    pub fn sharing(config: MinkUNetConfig, cap: NetworkCapacity, max_cells: u32) -> Self {
        let l = trav_core::workspace::lengths_sharing(&config, &cap, max_cells);
        Self::with_lengths(config, cap, l)
    }

    fn with_lengths(config: MinkUNetConfig, cap: NetworkCapacity, l: Lengths) -> Self {
        Self {
            config,
            cap,
            slots: vec![Slot::EMPTY; l.slots],
            coords: vec![VoxelCoord::default(); l.coords],
            index: vec![0; l.index],
            act: vec![0; l.act],
            wide: vec![0; l.wide],
            feats: vec![[0.0; 2]; l.feats],
            probs: vec![0; l.probs],
        }
    }

    /// The core view.
    ///
    /// # Errors
    /// Never for buffers made by [`HostWorkspace::new`].
    pub fn workspace(&mut self) -> Result<Workspace<'_>> {
        Workspace::new(
            &self.config,
            self.cap,
            &mut self.slots,
            &mut self.coords,
            &mut self.index,
            &mut self.act,
            &mut self.wide,
            &mut self.feats,
            &mut self.probs,
        )
        .map_err(|e| anyhow!("workspace: {e}"))
    }
}

/// Per-point results of the int8 engine.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Int8Result {
    /// u8 probability per point (0 for dropped points).
    pub probs: Vec<u8>,
    /// 1 traversable, 0 not, [`super::LABEL_DROPPED`].
    pub labels: Vec<u8>,
    /// Level-0 voxels.
    pub voxels: u32,
    /// The instruction set the convolutions ran on.
    pub isa: trav_core::kernels::Isa,
    /// Points the preprocessing dropped, by reason.
    pub dropped: Dropped,
}

/// Runs the int8 engine on `points`, with a workspace sized to this scan's voxel count.
///
/// # Errors
/// Any engine error.
pub fn run_int8(
    model: &QuantizedModel<'_>,
    points: &[Point],
    pre: &PreprocessConfig,
    voxel: f64,
) -> Result<Int8Result> {
    run_int8_with(
        model,
        points,
        pre,
        voxel,
        &trav_core::exec::Serial,
        trav_core::kernels::Kernels::detect(),
    )
}

/// [`run_int8`] with each layer's rows split over `exec` and the convolutions on `kern`'s
/// instruction set (the same bits for every executor and path, less time).
///
/// # Errors
/// Any engine error.
pub fn run_int8_with(
    model: &QuantizedModel<'_>,
    points: &[Point],
    pre: &PreprocessConfig,
    voxel: f64,
    exec: &dyn trav_core::exec::Executor,
    kern: trav_core::kernels::Kernels,
) -> Result<Int8Result> {
    let engine = Engine::new(model)
        .map_err(|e| anyhow!("model: {e}"))?
        .with_executor(exec)
        .with_kernels(kern);
    // Voxel capacity: the distinct voxels of the finite points, an upper bound of what the
    // engine keeps after the crop (the host can afford to size per scan; counting this way
    // avoids running the preprocessing twice).
    let n0 = distinct_voxels(points, voxel).max(1);
    let np = u32::try_from(points.len())?;
    let mut ws = HostWorkspace::new(model.config, NetworkCapacity::new(np, u32::try_from(n0)?));
    let mut hp = HostPreprocess::new(PreprocessCapacity::for_points(points.len()));
    let mut probs = vec![0u8; points.len()];
    let mut labels = vec![0u8; points.len()];
    let mut w = ws.workspace()?;
    let st = engine
        .run(
            points,
            pre,
            &mut hp.buffers(),
            voxel,
            &mut w,
            &mut probs,
            &mut labels,
        )
        .map_err(|e| anyhow!("int8 engine: {e}"))?;
    Ok(Int8Result {
        probs,
        labels,
        voxels: st.voxels.voxels,
        isa: st.isa,
        dropped: Dropped::of(&st.preprocess),
    })
}

/// Distinct `floor(p / voxel)` cells of the finite points (an upper bound of the level-0
/// voxels of any crop of them).
fn distinct_voxels(points: &[Point], voxel: f64) -> usize {
    let mut cells: Vec<[i64; 3]> = points
        .iter()
        .filter(|p| p.x.is_finite() && p.y.is_finite() && p.z.is_finite())
        .map(|p| [p.x, p.y, p.z].map(|v| (f64::from(v) / voxel).floor() as i64))
        .collect();
    cells.sort_unstable();
    cells.dedup();
    cells.len()
}
