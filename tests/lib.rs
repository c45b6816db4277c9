//! Shared helpers of the integration tests: paths of the bundled data and fixtures.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::PathBuf;

#[path = "fuzz.rs"]
pub mod fuzz;
#[path = "tiny.rs"]
pub mod tiny;

/// The repository root.
pub fn repo_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// A path under the bundled `data/` folder.
pub fn data(rel: &str) -> PathBuf {
    repo_root().join("data").join(rel)
}

/// A path under `tests/fixtures/`.
pub fn fixture(rel: &str) -> PathBuf {
    repo_root().join("tests").join("fixtures").join(rel)
}
