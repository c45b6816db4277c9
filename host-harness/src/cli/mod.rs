//! The `trav` command line: one module per subcommand.

use clap::{Parser, Subcommand};
use std::process::ExitCode;

/// Traversability of LiDAR scans.
#[derive(Parser, Debug)]
#[command(name = "trav", version, about)]
pub struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {}

/// Parses the command line and runs the subcommand; errors are printed, not panicked.
pub fn main() -> ExitCode {
    let cli = Cli::parse();
    match cli.command {}
}
