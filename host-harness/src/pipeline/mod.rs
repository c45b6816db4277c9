//! # The run path every front end shares
//!
//! One scan in, per-point probabilities and labels out, exactly as `trav infer` writes them:
//! model resolution ([`model`]: which weights, card, calibration, voxel size and threshold a
//! run uses), the host's buffers for the core ([`preprocess`], [`int8`]), and the loaded
//! network of either engine ([`network`]). The `trav` commands (`crate::cli`), the Python
//! package (`python/`) and the ROS 2 node (`ros/`, through the Python package) call this
//! module, so a new front end never reaches into `crate::cli`.
//!
//! Must not: parse command lines, print, or write files (that is the front ends').

pub mod cloud;
pub mod int8;
pub mod model;
pub mod network;
pub mod preprocess;

pub use int8::{HostWorkspace, Int8Result, run_int8, run_int8_with};
pub use model::{Resolved, resolve_model};
pub use network::{Network, Prediction};
pub use preprocess::{HostPreprocess, read_points};

use anyhow::{Result, anyhow};

/// Label written for a traversable point.
pub const LABEL_TRAVERSABLE: u8 = 1;
/// Label written for a non-traversable point.
pub const LABEL_NOT_TRAVERSABLE: u8 = 0;
/// Label written for a point dropped by preprocessing (no prediction).
pub const LABEL_DROPPED: u8 = 255;

// The core's own value; the constants above are what every front end writes.
const _: () = assert!(LABEL_DROPPED == trav_core::engine::LABEL_DROPPED);

/// The kernels an instruction-set name selects (`auto`: the fastest this CPU has; else
/// `portable`, `avx2`, `avx-vnni`, `avx512-vnni`, `neon`, `neon-dot`, `neon-i8mm`).
///
/// # Errors
/// An unknown name, or a path this CPU does not support (the message lists those it does).
pub fn kernels(name: &str) -> Result<trav_core::kernels::Kernels> {
    use trav_core::kernels::{Isa, Kernels};
    if name == "auto" {
        return Ok(Kernels::detect());
    }
    let have: Vec<&str> = Kernels::each()
        .iter()
        .filter_map(|(i, k)| k.map(|_| i.name()))
        .collect();
    let isa = Isa::from_name(name).ok_or_else(|| {
        let all: Vec<&str> = Isa::ALL.iter().map(|i| i.name()).collect();
        anyhow!(
            "unknown --isa `{name}`: use auto, {} (this CPU: {})",
            all.join(", "),
            have.join(", ")
        )
    })?;
    Kernels::new(isa).ok_or_else(|| {
        anyhow!(
            "--isa {name}: this CPU does not support it (it runs: {})",
            have.join(", ")
        )
    })
}
