//! `trav voxelize` (being written).

/// Arguments of `trav voxelize`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Scan file.
    pub scan: std::path::PathBuf,
}

/// Runs `trav voxelize`.
///
/// # Errors
/// Not implemented yet.
pub fn run(_args: &Args) -> anyhow::Result<()> {
    anyhow::bail!("`trav voxelize` is not implemented yet")
}
