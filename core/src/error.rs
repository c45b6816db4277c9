//! The one error type of the core.
//!
//! Every fallible entry point returns [`Error`]. Capacity errors name the limit that was hit,
//! so the caller can size its buffers. This module holds no logic.

use core::fmt;

/// Everything that can go wrong in the core. Skips that are not fatal (a NaN point, a point
/// beyond the crop, a degenerate neighbourhood) are not errors: they are counted in the run
/// statistics instead.
#[non_exhaustive]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(trav_defmt, derive(defmt::Format))]
pub enum Error {
    /// The scan holds no points at all.
    EmptyScan,
    /// No finite, returned point lies inside the crop radius.
    NothingInCrop,
    /// Every kept point has the same z: the normalised height feature is undefined.
    FlatScan,
    /// A non-finite coordinate was found and the configuration asks to reject such scans.
    NonFiniteCoordinate {
        /// Index of the first offending point in the input.
        index: u32,
    },
    /// More input points than the buffers hold.
    TooManyPoints {
        /// Capacity in points.
        max: u32,
    },
    /// More 3 cm cells than the buffers hold.
    TooManyCells {
        /// Capacity in cells.
        max: u32,
    },
    /// More voxels at one tensor-stride level than the buffers hold.
    TooManyVoxels {
        /// Level (0 = stride 1, 1 = stride 2, ...).
        level: u8,
        /// Capacity in voxels at that level.
        max: u32,
    },
    /// A hash table reached its load-factor cap.
    HashTableFull,
    /// A coordinate does not fit the packed integer range of the voxel key.
    CoordinateOutOfRange,
    /// A configuration value is out of its valid range.
    InvalidConfig {
        /// Which setting.
        what: &'static str,
    },
    /// A caller-provided buffer is shorter than required.
    BufferTooSmall {
        /// Which buffer.
        what: &'static str,
        /// Elements needed.
        needed: u32,
    },
    /// Tensor shapes disagree (unreachable through the public API; kept as a guard).
    ShapeMismatch,
    /// An invariant of the engine itself failed (a bug in trav, not in the caller's input or
    /// configuration): e.g. the network walk and the layer list disagree, or an executor
    /// task was not run.
    Internal {
        /// Which invariant.
        what: &'static str,
    },
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::EmptyScan => f.write_str("the scan holds no points"),
            Self::NothingInCrop => f.write_str("no finite point lies inside the crop radius"),
            Self::FlatScan => f.write_str("all kept points have the same z; Z is undefined"),
            Self::NonFiniteCoordinate { index } => {
                write!(f, "point {index} has a NaN or infinite coordinate")
            }
            Self::TooManyPoints { max } => write!(f, "more than {max} points (capacity)"),
            Self::TooManyCells { max } => write!(f, "more than {max} 3 cm cells (capacity)"),
            Self::TooManyVoxels { level, max } => {
                write!(f, "more than {max} voxels at level {level} (capacity)")
            }
            Self::HashTableFull => f.write_str("hash table reached its load-factor cap"),
            Self::CoordinateOutOfRange => {
                f.write_str("a voxel coordinate is outside the packable range")
            }
            Self::InvalidConfig { what } => write!(f, "invalid configuration: {what}"),
            Self::BufferTooSmall { what, needed } => {
                write!(f, "buffer `{what}` too small: {needed} elements needed")
            }
            Self::ShapeMismatch => f.write_str("tensor shapes disagree"),
            Self::Internal { what } => write!(f, "internal error (a bug in trav): {what}"),
        }
    }
}

impl core::error::Error for Error {}
