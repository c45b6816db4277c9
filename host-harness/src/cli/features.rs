//! `trav features` (being written).

/// Arguments of `trav features`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Scan file.
    pub scan: std::path::PathBuf,
}

/// Runs `trav features`.
///
/// # Errors
/// Not implemented yet.
pub fn run(_args: &Args) -> anyhow::Result<()> {
    anyhow::bail!("`trav features` is not implemented yet")
}
