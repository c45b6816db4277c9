//! `trav features`: the per-point features `(n_z, Z)` of a scan as an `N x 2` float32 `.npy`.
//!
//! Also home of [`PreprocessArgs`] (the preprocessing options shared by the subcommands) and
//! [`HostPreprocess`] (the core's preprocessing buffers, lent from `Vec`s).

use anyhow::{Context, Result};
use std::path::{Path, PathBuf};
use std::time::Instant;
use trav_core::Point;
use trav_core::preprocess::{
    Neighbour, NonFinitePolicy, NormalSearch, PreprocessBuffers, PreprocessCapacity,
    PreprocessConfig, PreprocessStats, config,
};

/// Preprocessing options (defaults: the authors' final code).
#[derive(clap::Args, Debug, Clone)]
pub struct PreprocessArgs {
    /// Range crop radius, metres (points at or beyond it are dropped).
    #[arg(long, default_value_t = config::DEFAULT_CROP_RADIUS)]
    pub crop: f64,
    /// Down-sampling cell edge, metres.
    #[arg(long, default_value_t = config::DEFAULT_CELL_SIZE)]
    pub cell: f64,
    /// Hybrid normal search radius, metres.
    #[arg(long, default_value_t = config::DEFAULT_NORMAL_RADIUS)]
    pub normal_radius: f64,
    /// Hybrid normal search neighbour cap.
    #[arg(long, default_value_t = config::DEFAULT_MAX_NN)]
    pub max_nn: u32,
    /// Use the k nearest neighbours instead of the hybrid search (the paper text: 6).
    #[arg(long, value_name = "K")]
    pub knn: Option<u32>,
    /// Fail on a NaN / infinite coordinate instead of skipping and counting it.
    #[arg(long)]
    pub reject_non_finite: bool,
}

impl PreprocessArgs {
    /// The core configuration these options describe.
    pub fn config(&self) -> PreprocessConfig {
        PreprocessConfig {
            crop_radius: self.crop,
            cell_size: self.cell,
            normals: match self.knn {
                Some(k) => NormalSearch::Knn { k },
                None => NormalSearch::Hybrid {
                    radius: self.normal_radius,
                    max_nn: self.max_nn,
                },
            },
            non_finite: if self.reject_non_finite {
                NonFinitePolicy::Reject
            } else {
                NonFinitePolicy::Skip
            },
        }
    }
}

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

/// Prints the counts of a preprocessing run.
pub fn print_stats(s: &PreprocessStats, config: &PreprocessConfig) {
    println!("points in               {:>9}", s.input);
    println!("kept                    {:>9}", s.kept);
    println!("dropped, non-finite     {:>9}", s.dropped_non_finite);
    println!("dropped, no return      {:>9}", s.dropped_no_return);
    println!(
        "dropped, outside {:>4} m {:>9}",
        config.crop_radius, s.dropped_outside_crop
    );
    println!("cells ({} m)          {:>9}", config.cell_size, s.cells);
    let what = match config.normals {
        NormalSearch::Hybrid { .. } => "< 3 neighbours",
        NormalSearch::Knn { .. } => "< 3 cells",
    };
    println!("degenerate cells ({what}) {:>9}", s.degenerate_cells);
    if s.non_finite_normals > 0 {
        println!("non-finite normals      {:>9}", s.non_finite_normals);
    }
    println!("z range                 {:.3} .. {:.3} m", s.z_min, s.z_max);
}

/// Arguments of `trav features`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Scan file (`.bin` KITTI / RELLIS-3D, `.ply`, `.pcd`).
    pub scan: PathBuf,
    /// Output `.npy`: N_input x 2 float32 `(n_z, Z)`, NaN rows for dropped points.
    #[arg(long)]
    pub out: PathBuf,
    /// Preprocessing options.
    #[command(flatten)]
    pub pre: PreprocessArgs,
}

/// Runs `trav features`.
///
/// # Errors
/// Reading the scan, preprocessing it or writing the output.
pub fn run(args: &Args) -> Result<()> {
    let config = args.pre.config();
    let points = read_points(&args.scan)?;
    let t = Instant::now();
    let (features, stats, _) = preprocess(&points, &config)?;
    let dt = t.elapsed();
    let flat: Vec<f32> = features.iter().flatten().copied().collect();
    crate::io::npy::write_f32(&args.out, &[features.len(), 2], &flat)
        .with_context(|| format!("writing {}", args.out.display()))?;
    println!("scan {}", args.scan.display());
    print_stats(&stats, &config);
    println!(
        "wrote {} ({} x 2 float32, {} NaN rows) in {:.1} ms of preprocessing",
        args.out.display(),
        features.len(),
        stats.dropped(),
        dt.as_secs_f64() * 1e3
    );
    Ok(())
}
