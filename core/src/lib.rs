//! # trav-core: the traversability engine that runs on the robot
//!
//! One LiDAR scan in, one traversability decision per point out. This crate is the part that is
//! flashed onto the robot's compute module, so it is `#![no_std]`, does not link `alloc`, and
//! never panics on any input.
//!
//! ## Data flow
//!
//! ```text
//! points (x, y, z)                                   [crate::point]
//!   -> drop non-finite / no-return points, 45 m crop [crate::preprocess::crop]
//!   -> 3 cm down-sample with a point -> cell trace   [crate::preprocess::downsample]
//!   -> PCA normals over a spatial hash, +z oriented  [crate::preprocess::normals]
//!   -> per-point features (n_z, Z)                   [crate::preprocess::features]
//!   -> voxels at scale v, averaged features          [crate::voxel]
//!   -> sparse tensor, kernel maps per stride         [crate::sparse]
//!   -> MinkUNet (14/18/34, A/B/C widths)             [crate::model]
//!   -> per-voxel probability sliced back to points, thresholded
//!   -> occupancy grid for the planner (optional)     [crate::grid]
//! ```
//!
//! ## Memory model
//!
//! Nothing is allocated. Every stage works on buffers lent by the caller (slices), sized by
//! `const fn`s from compile-time capacities, so firmware can place them in `static` memory and
//! the host can put them on the heap. Capacity overflows are errors, never silent truncation.
//!
//! ## Error model
//!
//! Bad input yields an [`Error`] or a counted, reported skip (see
//! [`preprocess::PreprocessStats`]): NaN or infinite coordinates, an empty scan, nothing in the
//! crop, a flat scan, degenerate neighbourhoods, more points, cells or voxels than capacity.
//! Indexing in this crate is checked (`clippy::indexing_slicing` is denied) and arithmetic on
//! input-derived integers is checked or saturating.
//!
//! ## Determinism
//!
//! The same input gives the same output bits on every run: hashing is a fixed integer
//! function, iteration orders are defined by input order, and the thread count does not
//! enter: a host may hand the engine an [`exec::Executor`] that runs each layer's output rows
//! in parallel chunks, and every row is computed the same way whichever chunk holds it.
//!
//! MSRV: the workspace `rust-version` (the root `Cargo.toml`).
#![no_std]
#![forbid(unsafe_code)]
#![deny(clippy::indexing_slicing)]

pub mod arena;
pub mod engine;
pub mod error;
pub mod exec;
pub mod grid;
pub mod kernels;
pub mod model;
pub mod point;
pub mod preprocess;
pub mod sparse;
pub mod voxel;
pub mod weights;
pub mod workspace;

/// The requantisation arithmetic (defined once in `trav-spec`).
pub use trav_spec::quant;

pub use error::Error;
pub use point::Point;
