//! The network: MinkowskiEngine's MinkUNet family as plain data plus hand-written topology.
//!
//! [`config`] describes an architecture (layers per stage, channel widths) and enumerates its
//! convolutions in MinkowskiEngine's state-dict order and names. It holds no weights and does
//! no arithmetic; the forward passes live with their number formats (float reference in the
//! host harness, integer path here).

/// The architectures (defined once in `trav-spec`).
pub use trav_spec::config;
pub mod minkunet;
pub mod quantized;

pub use config::{ConvKind, ConvLayer, LayerId, MinkUNetConfig};
pub use quantized::{QConv, QuantizedModel};
