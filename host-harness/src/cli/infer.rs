//! `trav infer` (being written).

/// Arguments of `trav infer`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Scan file.
    pub scan: std::path::PathBuf,
}

/// Runs `trav infer`.
///
/// # Errors
/// Not implemented yet.
pub fn run(_args: &Args) -> anyhow::Result<()> {
    anyhow::bail!("`trav infer` is not implemented yet")
}
