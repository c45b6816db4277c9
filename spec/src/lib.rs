//! # trav-spec: the one definition of trav's int8 model format
//!
//! Everything the sides of trav must agree on bit for bit, written once: the quantiser
//! (`trav-weights-gen`, also run by `trav-core`'s build script), the integer engine
//! (`trav-core`) and its SIMD kernels (`trav-kernels-simd`) all depend on this crate instead
//! of keeping copies.
//!
//! - [`config`]: the MinkUNet architectures and their convolutions in state-dict order;
//! - [`quant`]: the fixed-point requantisation (rounding rules, saturation, scale encoding);
//! - [`sigmoid`]: the u8 probability table of the head, the u8 decision threshold and the
//!   exact decision on the head's accumulator;
//! - [`layout`]: the packed weight layout of the convolution kernels, and
//!   [`LAYOUT_NAME`] / [`LAYOUT_VERSION`], the name and version of the whole format.
//!
//! Must not: run a network, allocate, panic, read files, or depend on another trav crate.
//! The float helpers here (`quantize_multiplier`, the sigmoid table) run offline or at
//! start-up, never on the inference path.
#![no_std]
#![forbid(unsafe_code)]
#![deny(clippy::indexing_slicing)]

pub mod config;
pub mod layout;
pub mod quant;
pub mod sigmoid;

pub use layout::{LAYOUT_NAME, LAYOUT_VERSION};
