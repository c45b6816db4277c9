//! # trav-weights-gen: checkpoints in, validated weights out
//!
//! Reads MinkowskiEngine checkpoints (`torch.save(model.state_dict())` `.pth` files) and
//! safetensors without Python, validates them against a [`trav_spec::config::MinkUNetConfig`],
//! and writes the data the core and the float reference consume.
//!
//! - [`load()`]: either format, by content; [`load_detailed`] adds dtypes and notes.
//! - [`pth`]: the `.pth` zip reader on top of the strict [`pickle`] VM.
//! - [`safetensors`]: reader and (F32 / F16) writer.
//! - [`validate()`](validate::validate) and [`detect_architecture`].
//! - [`synthetic`]: deterministic weights for tests and benchmarks.
//! - [`metadata`]: the architecture recorded in a safetensors `__metadata__`.
//! - [`dtype`]: stored element types and their conversion to `f32`.
#![allow(clippy::unwrap_used, clippy::expect_used)]

pub mod calibrate;
pub mod checkpoint;
pub mod dtype;
pub mod load;
pub mod metadata;
pub mod pickle;
pub mod pth;
pub mod quantize;
pub mod safetensors;
pub mod synthetic;
pub mod validate;

pub use checkpoint::{Checkpoint, Tensor};
pub use dtype::DType;
pub use load::{Format, Loaded, load, load_detailed};
pub use validate::{ValidationError, detect_architecture, expected_keys, validate};
