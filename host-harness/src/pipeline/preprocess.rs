//! The core's preprocessing on the host: its buffers lent from `Vec`s ([`HostPreprocess`]),
//! one call over a scan ([`preprocess`]), and reading a scan file ([`read_points`]).
//!
//! Must not: parse options (`crate::cli::features::PreprocessArgs` does) or print.

use anyhow::{Context, Result};
use std::path::Path;
use trav_core::Point;
use trav_core::preprocess::{
    Neighbour, PreprocessBuffers, PreprocessCapacity, PreprocessConfig, PreprocessStats,
};

/// The core's preprocessing buffers, owned by `Vec`s (the host's counterpart of
/// [`trav_core::preprocess::StaticPreprocess`]).
#[derive(Debug, Clone)]
pub struct HostPreprocess {
    trace: Vec<u32>,
    cell_pos: Vec<[f64; 3]>,
    cell_count: Vec<u32>,
    cell_nz: Vec<f32>,
    table_keys: Vec<u64>,
    table_vals: Vec<u32>,
    bucket_of_cell: Vec<u32>,
    bucket_start: Vec<u32>,
    sorted_cell: Vec<u32>,
    sorted_pos: Vec<[f64; 3]>,
    neighbours: Vec<Neighbour>,
}

impl HostPreprocess {
    /// Buffers of the given capacity.
    pub fn new(cap: PreprocessCapacity) -> Self {
        let c = cap.cell_len();
        Self {
            trace: vec![0; cap.trace_len()],
            cell_pos: vec![[0.0; 3]; c],
            cell_count: vec![0; c],
            cell_nz: vec![0.0; c],
            table_keys: vec![0; cap.table_len()],
            table_vals: vec![0; cap.table_len()],
            bucket_of_cell: vec![0; c],
            bucket_start: vec![0; c],
            sorted_cell: vec![0; c],
            sorted_pos: vec![[0.0; 3]; c],
            neighbours: vec![Neighbour::ZERO; cap.neighbours_len()],
        }
    }

    /// Buffers for `n` points that can never run out of cells.
    pub fn for_points(n: usize) -> Self {
        Self::new(PreprocessCapacity::for_points(n))
    }

    /// Lends the buffers to the core.
    pub fn buffers(&mut self) -> PreprocessBuffers<'_> {
        PreprocessBuffers {
            trace: &mut self.trace,
            cell_pos: &mut self.cell_pos,
            cell_count: &mut self.cell_count,
            cell_nz: &mut self.cell_nz,
            table_keys: &mut self.table_keys,
            table_vals: &mut self.table_vals,
            bucket_of_cell: &mut self.bucket_of_cell,
            bucket_start: &mut self.bucket_start,
            sorted_cell: &mut self.sorted_cell,
            sorted_pos: &mut self.sorted_pos,
            neighbours: &mut self.neighbours,
        }
    }

    /// Per-point trace of the last run.
    pub fn trace(&self) -> &[u32] {
        &self.trace
    }

    /// Per-cell `n_z` of the last run.
    pub fn cell_nz(&self) -> &[f32] {
        &self.cell_nz
    }
}

/// Reads a scan (`.bin`, `.ply`, `.pcd`) with the `trav_host::io` readers.
///
/// # Errors
/// I/O and format errors.
pub fn read_points(path: &Path) -> Result<Vec<Point>> {
    let scan = crate::io::read_scan(path).with_context(|| format!("reading {}", path.display()))?;
    Ok(scan.points)
}

/// Runs the core preprocessing on `points`, returning the features and the counts.
///
/// # Errors
/// The core's error, with context.
pub fn preprocess(
    points: &[Point],
    config: &PreprocessConfig,
) -> Result<(Vec<[f32; 2]>, PreprocessStats, HostPreprocess)> {
    let mut host = HostPreprocess::for_points(points.len());
    let mut out = vec![[0.0f32; 2]; points.len()];
    let stats = trav_core::preprocess::preprocess(points, config, &mut host.buffers(), &mut out)
        .map_err(|e| anyhow::anyhow!("preprocessing failed: {e}"))?;
    Ok((out, stats, host))
}

/// Points the preprocessing dropped, by reason (no prediction for them: label 255).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Dropped {
    /// A NaN or infinite coordinate.
    pub non_finite: u32,
    /// Ouster's `(0, 0, 0)` "no return" slots.
    pub no_return: u32,
    /// At or beyond the crop radius.
    pub outside_crop: u32,
}

impl Dropped {
    /// The counts of a preprocessing run.
    pub fn of(s: &PreprocessStats) -> Self {
        Self {
            non_finite: s.dropped_non_finite,
            no_return: s.dropped_no_return,
            outside_crop: s.dropped_outside_crop,
        }
    }
}
