//! Walking a dataset folder: every scan with its label file, in a deterministic order.
//!
//! Layouts found anywhere under the root (the root itself included):
//! - SemanticKITTI (and SemanticUSL): `sequences/<NN>/velodyne/*.bin` with
//!   `sequences/<NN>/labels/*.label`; the sequence is `<NN>`;
//! - RELLIS-3D: `<seq>/os1_cloud_node_kitti_bin/*.bin` with
//!   `<seq>/os1_cloud_node_semantickitti_label_id/*.label`; the sequence is `<seq>`;
//! - a plain folder of `.bin` (and `.ply`, `.pcd`) scans, each with an optional `.label` of
//!   the same stem beside it; the sequence is the folder's name.
//!
//! Entries are sorted by scan path. Hidden folders and `target*` build folders are skipped;
//! symbolic links to folders are not followed (no cycles).

use super::scan::{KITTI_SCAN_DIR, RELLIS_SCAN_DIR, expected_labels_path};
use anyhow::{Context, Result, bail};
use std::path::{Path, PathBuf};

/// Folders deeper than this below the root are not visited.
pub const MAX_DEPTH: usize = 8;

/// Which layout an entry was found in.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Layout {
    /// `sequences/<NN>/velodyne/X.bin` + `sequences/<NN>/labels/X.label`.
    SemanticKitti,
    /// `<seq>/os1_cloud_node_kitti_bin/X.bin` + `<seq>/os1_cloud_node_semantickitti_label_id/X.label`.
    Rellis,
    /// `X.bin` (or `.ply`, `.pcd`) + `X.label` side by side.
    Plain,
}

/// One scan of a dataset.
#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub struct ScanEntry {
    /// The scan file.
    pub scan: PathBuf,
    /// Its label file, when one exists.
    pub labels: Option<PathBuf>,
    /// Sequence name (`00`, `00000`, or the plain folder's name).
    pub sequence: String,
    /// Frame name: the scan's file stem (`000104`).
    pub frame: String,
    /// The layout it was found in.
    pub layout: Layout,
}

/// Which sequences to keep.
#[derive(Clone, Debug, Default)]
pub struct SequenceFilter {
    keep: Option<Vec<String>>,
}

impl SequenceFilter {
    /// Keeps every sequence.
    pub fn all() -> Self {
        Self { keep: None }
    }

    /// Keeps the listed sequences. Names match exactly, or as numbers when both are
    /// integers (`8` matches `08`, `0` matches `00000`).
    pub fn only<S: AsRef<str>>(names: &[S]) -> Self {
        Self {
            keep: Some(
                names
                    .iter()
                    .map(|s| s.as_ref().trim().to_string())
                    .collect(),
            ),
        }
    }

    /// Parses a comma-separated list (`"00,02,05"`); an empty string keeps everything.
    pub fn parse(list: &str) -> Self {
        let names: Vec<&str> = list
            .split(',')
            .map(str::trim)
            .filter(|s| !s.is_empty())
            .collect();
        if names.is_empty() {
            Self::all()
        } else {
            Self::only(&names)
        }
    }

    /// True when `sequence` passes the filter.
    pub fn accepts(&self, sequence: &str) -> bool {
        let Some(keep) = &self.keep else {
            return true;
        };
        keep.iter().any(|k| {
            k == sequence
                || matches!((k.parse::<u64>(), sequence.parse::<u64>()), (Ok(a), Ok(b)) if a == b)
        })
    }
}

/// Every scan under `root` (see the module docs), sorted by path.
///
/// # Errors
/// `root` missing or not a folder, or a folder that cannot be listed.
pub fn walk(root: &Path, filter: &SequenceFilter) -> Result<Vec<ScanEntry>> {
    if !root.is_dir() {
        bail!("dataset root {} is not a folder", root.display());
    }
    let mut out = Vec::new();
    visit(root, 0, filter, &mut out)?;
    out.sort();
    Ok(out)
}

fn name_of(p: &Path) -> Option<&str> {
    p.file_name().and_then(|n| n.to_str())
}

fn visit(
    dir: &Path,
    depth: usize,
    filter: &SequenceFilter,
    out: &mut Vec<ScanEntry>,
) -> Result<()> {
    let mut subdirs = Vec::new();
    let mut files = Vec::new();
    for e in std::fs::read_dir(dir).with_context(|| format!("listing {}", dir.display()))? {
        let e = e.with_context(|| format!("listing {}", dir.display()))?;
        let ty = e
            .file_type()
            .with_context(|| format!("reading {}", e.path().display()))?;
        if ty.is_dir() {
            subdirs.push(e.path());
        } else if ty.is_file() || (ty.is_symlink() && e.path().is_file()) {
            files.push(e.path());
        }
    }
    let (layout, sequence) = classify_dir(dir);
    let scan_exts: &[&str] = match layout {
        Layout::Plain => &["bin", "ply", "pcd"],
        _ => &["bin"],
    };
    if filter.accepts(&sequence) {
        for f in files {
            let ext = f
                .extension()
                .and_then(|e| e.to_str())
                .map(str::to_ascii_lowercase);
            if !ext.as_deref().is_some_and(|e| scan_exts.contains(&e)) {
                continue;
            }
            let Some(frame) = f.file_stem().and_then(|s| s.to_str()).map(str::to_string) else {
                continue;
            };
            let labels = expected_labels_path(&f).filter(|p| p.is_file());
            out.push(ScanEntry {
                scan: f,
                labels,
                sequence: sequence.clone(),
                frame,
                layout,
            });
        }
    }
    if depth >= MAX_DEPTH {
        return Ok(());
    }
    for d in subdirs {
        let skip = name_of(&d).is_none_or(|n| n.starts_with('.') || n.starts_with("target"));
        if !skip {
            visit(&d, depth + 1, filter, out)?;
        }
    }
    Ok(())
}

/// The layout a folder's scans belong to and their sequence name.
fn classify_dir(dir: &Path) -> (Layout, String) {
    let parent = dir.parent();
    let parent_name = parent.and_then(name_of).unwrap_or_default().to_string();
    match name_of(dir) {
        // `velodyne` is SemanticKITTI's name whether or not the parent's parent is `sequences`.
        Some(KITTI_SCAN_DIR) => return (Layout::SemanticKitti, parent_name),
        Some(RELLIS_SCAN_DIR) => return (Layout::Rellis, parent_name),
        _ => {}
    }
    let own = dir
        .canonicalize()
        .ok()
        .and_then(|c| name_of(&c).map(str::to_string))
        .or_else(|| name_of(dir).map(str::to_string))
        .unwrap_or_default();
    (Layout::Plain, own)
}
