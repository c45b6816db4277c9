//! `trav capacity`: the capacities a robot's engine needs, measured on its own scans.
//!
//! Runs the preprocessing and the voxelisation (and the coarsening of the network's five
//! levels) on every scan, prints the most points, 3 cm cells and voxels per level seen, the
//! capacities it recommends with a stated headroom, and last `workspace: N bytes`, what
//! `trav_workspace_size_levels` returns for them (`trav_core::arena::arena_bytes`, the one
//! sizing the C ABI uses). It runs no network and changes nothing.

use super::features::PreprocessArgs;
use super::voxelize::voxelize_owned;
use crate::pipeline::preprocess::{preprocess, read_points};
use anyhow::{Result, anyhow};
use std::fmt::Write as _;
use std::path::PathBuf;
use trav_core::Point;
use trav_core::arena::{ArenaLens, arena_bytes};
use trav_core::preprocess::PreprocessConfig;
use trav_core::sparse::{LEVELS, Level};
use trav_core::voxel::map::slots_for;
use trav_core::voxel::{Slot, VoxelCoord};
use trav_core::workspace::NetworkCapacity;

/// Arguments of `trav capacity`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Scan files (`.bin` KITTI / RELLIS-3D, `.ply`, `.pcd`): a representative set of the
    /// robot's own sensor.
    #[arg(required = true)]
    pub scans: Vec<PathBuf>,
    /// Voxel size, metres (default: the compiled-in model's).
    #[arg(long, default_value_t = trav_core::weights::VOXEL_SIZE)]
    pub voxel: f64,
    /// Headroom over the most seen, percent (capacity = ceil(most * (1 + headroom / 100))).
    #[arg(long, default_value_t = 25.0)]
    pub headroom: f64,
    /// Preprocessing options.
    #[command(flatten)]
    pub pre: PreprocessArgs,
}

/// The most points, cells and voxels per level seen over a set of scans.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Peak {
    /// Scans measured.
    pub scans: usize,
    /// Points of a scan.
    pub points: u32,
    /// 3 cm cells after the crop.
    pub cells: u32,
    /// Voxels at stride 1, 2, 4, 8, 16.
    pub voxels: [u32; LEVELS],
}

/// Capacities for an engine, with the bytes of its workspace.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Recommended {
    /// `trav_capacities.max_cells`.
    pub cells: u32,
    /// Points and voxels per level (`trav_capacities.max_points`, `.max_voxels`, then
    /// `trav_level_capacities.max_voxels`).
    pub net: NetworkCapacity,
    /// `trav_workspace_size_levels` of these capacities.
    pub workspace_bytes: usize,
    /// `trav_workspace_size` of the same `trav_capacities` with the coarse levels at their
    /// conservative default (each sized like level 0).
    pub conservative_bytes: usize,
}

/// Voxels at every level of one preprocessed scan (`features` from the preprocessing).
///
/// # Errors
/// A voxelisation or coarsening error (buffers are sized so that none overflows).
pub fn level_voxels(points: &[Point], features: &[[f32; 2]], voxel: f64) -> Result<[u32; LEVELS]> {
    let (vs, coords) = voxelize_owned(points, features, voxel)?;
    let n0 = coords.len();
    let mut out = [0u32; LEVELS];
    out[0] = vs.voxels;
    let mut slot_bufs: Vec<Vec<Slot>> = (0..LEVELS)
        .map(|_| vec![Slot::EMPTY; slots_for(vs.voxels)])
        .collect();
    let mut coord_bufs: Vec<Vec<VoxelCoord>> = (1..LEVELS)
        .map(|_| vec![VoxelCoord::default(); n0])
        .collect();
    let (s0, s_rest) = slot_bufs.split_at_mut(1);
    let mut fine = Level::new(&coords[..n0], 1, &mut s0[0]).map_err(|e| anyhow!("level 0: {e}"))?;
    for (((l, o), s), c) in out
        .iter_mut()
        .enumerate()
        .skip(1)
        .zip(s_rest.iter_mut())
        .zip(coord_bufs.iter_mut())
    {
        let coarse = fine
            .coarsen(s, c, u8::try_from(l)?)
            .map_err(|e| anyhow!("level {l}: {e}"))?;
        *o = coarse.len();
        fine = coarse;
    }
    Ok(out)
}

/// Measures `scans` (already read) under `config` at `voxel`.
///
/// # Errors
/// A preprocessing or voxelisation error of a scan.
pub fn measure(scans: &[Vec<Point>], config: &PreprocessConfig, voxel: f64) -> Result<Peak> {
    let mut peak = Peak::default();
    for points in scans {
        let (features, stats, _) = preprocess(points, config)?;
        let v = level_voxels(points, &features, voxel)?;
        peak.scans += 1;
        peak.points = peak.points.max(u32::try_from(points.len())?);
        peak.cells = peak.cells.max(stats.cells);
        for (p, x) in peak.voxels.iter_mut().zip(v) {
            *p = (*p).max(x);
        }
    }
    Ok(peak)
}

/// `ceil(x * (1 + headroom / 100))`, at least 1.
fn grow(x: u32, headroom: f64) -> u32 {
    let g = (f64::from(x) * (1.0 + headroom / 100.0)).ceil();
    // A float-to-int `as` saturates; the cap keeps it within the C ABI's range.
    (g as u32).clamp(1, 0xFFFF_FFFB)
}

/// The capacities for `peak` with `headroom` percent over it: no capacity above the finer
/// one (voxels above the points, a coarse level above the level below it).
pub fn recommend(peak: &Peak, headroom: f64) -> Recommended {
    let points = grow(peak.points, headroom);
    let mut voxels = [0u32; LEVELS];
    let mut finer = points;
    for (v, &seen) in voxels.iter_mut().zip(peak.voxels.iter()) {
        *v = grow(seen, headroom).min(finer);
        finer = *v;
    }
    let cells = grow(peak.cells, headroom).min(points);
    let net = NetworkCapacity::per_level(points, voxels);
    let workspace_bytes = arena_bytes(&ArenaLens::new(cells, &net, true)).unwrap_or(0);
    let wide = NetworkCapacity::per_level(points, [voxels[0], 0, 0, 0, 0]);
    let conservative_bytes = arena_bytes(&ArenaLens::new(cells, &wide, true)).unwrap_or(0);
    Recommended {
        cells,
        net,
        workspace_bytes,
        conservative_bytes,
    }
}

/// The report `trav capacity` prints; its last line is `workspace: N bytes`.
pub fn report(peak: &Peak, rec: &Recommended, voxel: f64, headroom: f64) -> String {
    let mut s = String::new();
    let v = &peak.voxels;
    let r = &rec.net.max_voxels;
    let _ = writeln!(s, "scans measured          {:>9}", peak.scans);
    let _ = writeln!(s, "voxel size              {voxel:>9} m");
    let _ = writeln!(s, "{:<24}{:>9} {:>12}", "", "most seen", "capacity");
    let _ = writeln!(
        s,
        "{:<24}{:>9} {:>12}",
        "points", peak.points, rec.net.max_points
    );
    let _ = writeln!(
        s,
        "{:<24}{:>9} {:>12}",
        "cells (3 cm)", peak.cells, rec.cells
    );
    for l in 0..LEVELS {
        let name = format!("voxels, stride {}", 1 << l);
        let _ = writeln!(s, "{name:<24}{:>9} {:>12}", v[l], r[l]);
    }
    let _ = writeln!(s, "headroom                {headroom:>9} %");
    let _ = writeln!(
        s,
        "trav_capacities         {{ .max_points = {}, .max_cells = {}, .max_voxels = {} }}",
        rec.net.max_points, rec.cells, r[0]
    );
    let _ = writeln!(
        s,
        "trav_level_capacities   {{ .max_voxels = {{ {}, {}, {}, {} }} }}",
        r[1], r[2], r[3], r[4]
    );
    let _ = writeln!(
        s,
        "(coarse levels at the default, NULL trav_level_capacities: {} bytes)",
        rec.conservative_bytes
    );
    let _ = writeln!(s, "workspace: {} bytes", rec.workspace_bytes);
    s
}

/// Runs `trav capacity`.
///
/// # Errors
/// Reading, preprocessing or voxelising a scan.
pub fn run(args: &Args) -> Result<()> {
    if !(args.headroom >= 0.0 && args.headroom.is_finite()) {
        return Err(anyhow!("--headroom must be a finite percentage >= 0"));
    }
    let config = args.pre.config();
    let scans = args
        .scans
        .iter()
        .map(|p| read_points(p))
        .collect::<Result<Vec<_>>>()?;
    let peak = measure(&scans, &config, args.voxel)?;
    let rec = recommend(&peak, args.headroom);
    print!("{}", report(&peak, &rec, args.voxel, args.headroom));
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn kitti() -> Vec<Point> {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
        read_points(&root.join("data/semantickitti/sequences/00/velodyne/000000.bin")).unwrap()
    }

    /// The last line is `trav_workspace_size_levels` of the printed capacities (the core
    /// sizing the C ABI returns: ffi's tests check that the two agree), the levels never
    /// exceed the finer one, and the headroom is applied.
    #[test]
    fn the_report_ends_with_the_workspace_of_its_capacities() {
        let scans = vec![kitti().into_iter().step_by(8).collect::<Vec<_>>()];
        let config = PreprocessConfig::default();
        let peak = measure(&scans, &config, 0.2).unwrap();
        assert_eq!(peak.points as usize, scans[0].len());
        assert!(
            peak.voxels.windows(2).all(|w| w[1] <= w[0] && w[1] > 0),
            "{peak:?}"
        );
        let rec = recommend(&peak, 25.0);
        for (r, v) in rec.net.max_voxels.iter().zip(peak.voxels) {
            assert_eq!(
                *r,
                ((f64::from(v) * 1.25).ceil() as u32).min(rec.net.max_points)
            );
        }
        let text = report(&peak, &rec, 0.2, 25.0);
        let last = text.lines().last().unwrap();
        let want = arena_bytes(&ArenaLens::new(rec.cells, &rec.net, true)).unwrap();
        assert_eq!(last, format!("workspace: {want} bytes"));
        assert!(rec.workspace_bytes < rec.conservative_bytes);
        let none = recommend(&peak, 0.0);
        assert_eq!(none.net.max_voxels, peak.voxels);
        assert!(none.workspace_bytes < rec.workspace_bytes);
    }
}
