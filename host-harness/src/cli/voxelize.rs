//! `trav voxelize`: counts of points kept and dropped (by reason), 3 cm cells and voxels at
//! scale `v`.

use super::features::{PreprocessArgs, print_stats};
use crate::pipeline::preprocess::{preprocess, read_points};
use anyhow::Result;
use std::path::PathBuf;
use trav_core::voxel::{Slot, VoxelBuffers, VoxelCoord, VoxelStats, voxelize};

/// Arguments of `trav voxelize`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Scan file (`.bin` KITTI / RELLIS-3D, `.ply`, `.pcd`).
    pub scan: PathBuf,
    /// Voxel size `v`, metres (the paper: 0.05, 0.1, 0.2, 0.35, 0.5).
    #[arg(long, default_value_t = 0.2)]
    pub voxel: f64,
    /// Preprocessing options.
    #[command(flatten)]
    pub pre: PreprocessArgs,
}

/// Level-0 voxelisation of `points` (with their `features`) at `voxel` in buffers that can
/// never overflow (one voxel per point): the counts and the voxel coordinates.
///
/// # Errors
/// The core's voxelisation error.
pub fn voxelize_owned(
    points: &[trav_core::Point],
    features: &[[f32; 2]],
    voxel: f64,
) -> Result<(VoxelStats, Vec<VoxelCoord>)> {
    let n = points.len();
    let max_voxels = u32::try_from(n).unwrap_or(u32::MAX - 1);
    let mut slots = vec![Slot::EMPTY; VoxelBuffers::slots_len(max_voxels)];
    let mut coords = vec![VoxelCoord::default(); n];
    let mut vfeat = vec![[0.0f32; 2]; n];
    let mut counts = vec![0u32; n];
    let mut p2v = vec![0u32; n];
    let vs = voxelize(
        points,
        features,
        voxel,
        VoxelBuffers {
            slots: &mut slots,
            coords: &mut coords,
            features: &mut vfeat,
            counts: &mut counts,
            point_to_voxel: &mut p2v,
        },
    )
    .map_err(|e| anyhow::anyhow!("voxelisation failed: {e}"))?;
    coords.truncate(vs.voxels as usize);
    Ok((vs, coords))
}

/// Runs `trav voxelize`.
///
/// # Errors
/// Reading the scan, preprocessing or voxelising it.
pub fn run(args: &Args) -> Result<()> {
    let config = args.pre.config();
    let points = read_points(&args.scan)?;
    let (features, stats, _) = preprocess(&points, &config)?;
    let (vs, _) = voxelize_owned(&points, &features, args.voxel)?;
    println!("scan {}", args.scan.display());
    print_stats(&stats, &config);
    println!(
        "voxels ({} m)           {:>9}  ({} points voxelised)",
        args.voxel, vs.voxels, vs.voxelised
    );
    Ok(())
}
