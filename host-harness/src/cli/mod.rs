//! The `trav` command line: one module per subcommand, each with its `Args` and `run`.
//!
//! This module only dispatches; it holds no pipeline logic.

use clap::{Parser, Subcommand};
use std::process::ExitCode;

pub mod calibrate;
pub mod capacity;
pub mod compare;
pub mod eval;
pub mod features;
pub mod infer;
pub mod voxelize;

/// Traversability of LiDAR scans.
#[derive(Parser, Debug)]
#[command(name = "trav", version, about)]
pub struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Per-point features (n_z, Z) of a scan as an N x 2 float32 .npy (NaN rows for dropped points).
    Features(features::Args),
    /// Counts of points kept and dropped, 3 cm cells and voxels at a voxel size.
    Voxelize(voxelize::Args),
    /// Per-point traversability probabilities and labels of a scan.
    Infer(infer::Args),
    /// The capacities (points, cells, voxels per level) and workspace bytes an engine needs for a set of scans.
    Capacity(capacity::Args),
    /// Activation ranges of a model over calibration scans (`<model>.calib.json`).
    Calibrate(calibrate::Args),
    /// int8 and float results of scans side by side.
    Compare(compare::Args),
    /// The paper's evaluation over a labelled dataset: metrics, PR curves, rotation and distance studies, plots.
    Eval(eval::Args),
}

/// Parses the command line and runs the subcommand; errors are printed, not panicked.
pub fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Features(a) => features::run(&a),
        Command::Voxelize(a) => voxelize::run(&a),
        Command::Infer(a) => infer::run(&a),
        Command::Capacity(a) => capacity::run(&a),
        Command::Calibrate(a) => calibrate::run(&a),
        Command::Compare(a) => compare::run(&a),
        Command::Eval(a) => eval::run(&a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("trav: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
