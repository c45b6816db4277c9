//! Scan and label input/output in the formats of datasets and users' tools.
//!
//! Readers return owned point and label vectors; they validate sizes and headers and never
//! panic on malformed files. Nothing here computes features.
//!
//! - [`scan`]: the [`Scan`] type, [`read_scan`] (dispatch on `.bin` / `.ply` / `.pcd`, labels
//!   found automatically in the SemanticKITTI and RELLIS-3D layouts), `.label` files;
//! - [`ply`], [`pcd`]: readers (and writers) for users' own clouds;
//! - [`labels`]: dataset label ids -> traversable / not / ignored, from `data/labels/*.toml`;
//! - [`dataset`]: every scan of a dataset folder, with its labels;
//! - [`npy`]: NumPy arrays for fixtures and outputs;
//! - [`bag`], [`ros2`]: ROS 2 bags (MCAP) and the CDR messages in them (`PointCloud2`,
//!   `OccupancyGrid`).

pub mod bag;
pub mod dataset;
pub mod labels;
pub mod npy;
pub mod occupancy;
pub mod pcd;
pub mod ply;
pub mod ros2;
mod scalar;
pub mod scan;

pub use dataset::{Layout, ScanEntry, SequenceFilter, walk};
pub use labels::{Class, LabelMap, LabelStats, dataset_for_path};
pub use ply::{PlyColumn, write_ply};
pub use scan::{Scan, read_labels, read_scan};
