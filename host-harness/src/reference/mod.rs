//! The float (f32) reference MinkUNet the integer core is validated against.
//!
//! - [`geometry`]: stride levels and kernel maps of a scan, built with `trav_core::sparse`;
//! - [`model`]: weights from a [`trav_weights_gen::Checkpoint`], the forward pass, MAC count;
//! - [`voxelize_owned`]: `trav_core::voxel::voxelize` with heap buffers;
//!
//! Host only: this module allocates freely and is never part of the robot build. It does not
//! read files.

pub mod gemm;
pub mod geometry;
pub mod model;

pub use geometry::{Geometry, Table};
pub use model::{Features, FloatModel, Output, macs, slice_to_points};

use anyhow::{Result, anyhow};
use trav_core::Point;
use trav_core::voxel::{self, Slot, VoxelBuffers, VoxelCoord, VoxelStats};

/// Voxels of one scan at one voxel size, owned.
#[derive(Clone, Debug)]
pub struct Voxels {
    /// Level-0 coordinates, first-occurrence order.
    pub coords: Vec<VoxelCoord>,
    /// Averaged features `[n_voxels][2]`.
    pub features: Vec<[f32; 2]>,
    /// Voxel of every input point, `trav_core::voxel::NO_VOXEL` for dropped points.
    pub point_to_voxel: Vec<u32>,
    /// Counts.
    pub stats: VoxelStats,
}

/// Runs `trav_core::voxel::voxelize` with buffers sized for the worst case (one voxel per
/// point).
///
/// # Errors
/// Any error of `voxelize`.
pub fn voxelize_owned(points: &[Point], features: &[[f32; 2]], voxel_size: f64) -> Result<Voxels> {
    let n = points.len();
    let max_v = u32::try_from(n.max(1)).map_err(|_| anyhow!("too many points"))?;
    let mut slots = vec![Slot::EMPTY; VoxelBuffers::slots_len(max_v)];
    let mut coords = vec![VoxelCoord::default(); n.max(1)];
    let mut feats = vec![[0.0f32; 2]; n.max(1)];
    let mut counts = vec![0u32; n.max(1)];
    let mut p2v = vec![0u32; n];
    let stats = voxel::voxelize(
        points,
        features,
        voxel_size,
        VoxelBuffers {
            slots: &mut slots,
            coords: &mut coords,
            features: &mut feats,
            counts: &mut counts,
            point_to_voxel: &mut p2v,
        },
    )
    .map_err(|e| anyhow!("voxelize: {e}"))?;
    let nv = stats.voxels as usize;
    coords.truncate(nv);
    feats.truncate(nv);
    Ok(Voxels {
        coords,
        features: feats,
        point_to_voxel: p2v,
        stats,
    })
}

impl Voxels {
    /// The averaged features as a `[n][2]` matrix for the network.
    pub fn feature_matrix(&self) -> Features {
        Features {
            n: self.features.len(),
            c: 2,
            data: self
                .features
                .iter()
                .flat_map(|f| f.iter().copied())
                .collect(),
        }
    }
}
