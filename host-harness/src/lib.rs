//! # trav-host: the desktop side of `trav`
//!
//! Reads scans in the formats robots and datasets use, runs the `trav-core` engine on them,
//! and holds the float reference network the integer core is validated against. This crate
//! may allocate and use `std`; nothing here is flashed onto a robot.
#![allow(clippy::unwrap_used, clippy::expect_used)]

pub mod batch;
pub mod cli;
pub mod eval;
pub mod int8;
pub mod io;
pub mod model_card;
pub mod pipeline;
pub mod reference;
pub mod threads;

/// Deterministic synthetic weights (the spec of `tools/reference/SYNTHETIC_WEIGHTS.md`).
pub use trav_weights_gen::synthetic;
