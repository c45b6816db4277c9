//! Moved to [`crate::pipeline::network`] (the run path the front ends share); re-exported
//! here for existing callers. New code uses `crate::pipeline`.

pub use crate::pipeline::network::*;
