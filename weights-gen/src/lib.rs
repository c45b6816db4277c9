//! # trav-weights-gen: checkpoints in, validated weights out
//!
//! Reads MinkowskiEngine checkpoints (`torch.save(model.state_dict())` `.pth` files) and
//! safetensors without Python, validates them against a [`trav_core::model::MinkUNetConfig`],
//! and writes the data the core and the float reference consume.
#![allow(clippy::unwrap_used, clippy::expect_used)]

pub mod checkpoint;

pub use checkpoint::{Checkpoint, Tensor};
