//! Status codes of the C ABI and their strings.
//!
//! Zero is success, errors are negative (CMSIS-NN, rustls-ffi). Values are never renumbered
//! and never reused: a retired code stays reserved in a comment here. Codes travel to C as
//! `int32_t` (`typedef int32_t trav_status`), and `trav_status_str` accepts any `int32_t`, so
//! a value this build does not know maps to a string instead of being transmuted.
#![forbid(unsafe_code)]

use core::ffi::CStr;

use trav_core::Error;

/// Result of every fallible `trav_` call. `TRAV_STATUS_OK` (0) is success; every error is
/// negative. Outputs are written only when a call returns `TRAV_STATUS_OK`.
#[repr(i32)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum trav_status {
    /// Success.
    Ok = 0,
    /// A required pointer argument (or `trav_points.data` with `count > 0`) is NULL.
    ErrNull = -1,
    /// An argument is out of range: a capacity of 0, a setting out of range, a point layout
    /// whose coordinates do not fit in `point_step`, a handle that is not an initialised
    /// engine, a voxel coordinate outside the packable range.
    ErrInvalidArgument = -2,
    /// The scan exceeds the engine's capacities (points, 3 cm cells or voxels).
    ErrCapacity = -3,
    /// `mem_len` is below `trav_workspace_size(capacities)`.
    ErrWorkspaceTooSmall = -4,
    /// `mem` is not aligned to `TRAV_WORKSPACE_ALIGN`.
    ErrWorkspaceMisaligned = -5,
    /// The scan holds no points (`trav_points.count == 0`).
    ErrEmptyScan = -6,
    /// No finite, returned point lies inside the crop radius.
    ErrNothingInCrop = -7,
    /// Every kept point has the same z: the normalised height feature is undefined.
    ErrFlatScan = -8,
    /// A NaN or infinite coordinate, with `non_finite_policy = TRAV_NON_FINITE_REJECT`.
    ErrNonFinite = -9,
    /// A bug in this library, not in the caller's arguments: an internal invariant failed
    /// (the core's `Error::Internal`) or an internal buffer was sized wrong; please report it.
    ErrInternal = -10,
    /// An output buffer is shorter than the scan needs (e.g. `features_len < 2 * count`).
    ErrBufferTooSmall = -11,
    /// `trav_engine_run`: the compiled-in network failed its validation (no usable model in
    /// this build).
    ErrModelUnavailable = -12,
    /// `trav_engine_run` on an engine initialised with `TRAV_CAPACITY_FEATURES_ONLY` (its
    /// workspace has no network buffers).
    ErrNoNetwork = -13,
    /// `trav_settings.isa` names an instruction set this CPU (or this build) cannot run.
    ErrUnsupportedIsa = -14,
}

/// Every code this build defines, in numeric order (0 first, then decreasing).
pub(crate) const ALL: [trav_status; 15] = [
    trav_status::Ok,
    trav_status::ErrNull,
    trav_status::ErrInvalidArgument,
    trav_status::ErrCapacity,
    trav_status::ErrWorkspaceTooSmall,
    trav_status::ErrWorkspaceMisaligned,
    trav_status::ErrEmptyScan,
    trav_status::ErrNothingInCrop,
    trav_status::ErrFlatScan,
    trav_status::ErrNonFinite,
    trav_status::ErrInternal,
    trav_status::ErrBufferTooSmall,
    trav_status::ErrModelUnavailable,
    trav_status::ErrNoNetwork,
    trav_status::ErrUnsupportedIsa,
];

/// Codes no test scenario can reach: the compiled-in model always validates.
#[cfg(test)]
pub(crate) const RESERVED: [trav_status; 1] = [trav_status::ErrModelUnavailable];

impl trav_status {
    /// The code for `v`, or `None` when this build does not define it.
    pub fn from_i32(v: i32) -> Option<Self> {
        ALL.iter().copied().find(|s| *s as i32 == v)
    }

    /// The static description of this code.
    pub const fn as_cstr(self) -> &'static CStr {
        match self {
            Self::Ok => c"ok",
            Self::ErrNull => c"a required pointer argument is NULL",
            Self::ErrInvalidArgument => c"an argument is out of range",
            Self::ErrCapacity => c"the scan exceeds the engine capacities",
            Self::ErrWorkspaceTooSmall => c"the workspace is smaller than trav_workspace_size()",
            Self::ErrWorkspaceMisaligned => c"the workspace is not aligned to TRAV_WORKSPACE_ALIGN",
            Self::ErrEmptyScan => c"the scan holds no points",
            Self::ErrNothingInCrop => c"no finite point lies inside the crop radius",
            Self::ErrFlatScan => c"all kept points have the same z",
            Self::ErrNonFinite => c"a point has a NaN or infinite coordinate (reject policy)",
            Self::ErrInternal => c"internal error (a bug in trav): please report it",
            Self::ErrBufferTooSmall => c"an output buffer is too small for the scan",
            Self::ErrModelUnavailable => c"the network is not compiled into this build",
            Self::ErrNoNetwork => c"the engine was initialised features-only (no network buffers)",
            Self::ErrUnsupportedIsa => {
                c"this CPU cannot run the instruction set trav_settings.isa names"
            }
        }
    }
}

/// The string `trav_status_str` returns for a value no code has.
pub(crate) const UNKNOWN: &CStr = c"unknown trav_status code";

/// The string for any `int32_t`.
pub fn describe(v: i32) -> &'static CStr {
    trav_status::from_i32(v).map_or(UNKNOWN, trav_status::as_cstr)
}

impl From<Error> for trav_status {
    fn from(e: Error) -> Self {
        match e {
            Error::EmptyScan => Self::ErrEmptyScan,
            Error::NothingInCrop => Self::ErrNothingInCrop,
            Error::FlatScan => Self::ErrFlatScan,
            Error::NonFiniteCoordinate { .. } => Self::ErrNonFinite,
            Error::TooManyPoints { .. }
            | Error::TooManyCells { .. }
            | Error::TooManyVoxels { .. }
            | Error::HashTableFull => Self::ErrCapacity,
            Error::CoordinateOutOfRange | Error::InvalidConfig { .. } => Self::ErrInvalidArgument,
            // The arena is carved by this crate: a short internal buffer is our bug.
            Error::BufferTooSmall { .. } | Error::ShapeMismatch | Error::Internal { .. } => {
                Self::ErrInternal
            }
            _ => Self::ErrInternal,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn codes_are_stable_and_distinct() {
        for (i, s) in ALL.iter().enumerate() {
            assert_eq!(*s as i32, -(i as i32), "{s:?} renumbered");
            assert_eq!(trav_status::from_i32(*s as i32), Some(*s));
        }
        assert_eq!(trav_status::from_i32(1), None);
        assert_eq!(trav_status::from_i32(-15), None);
        assert_eq!(trav_status::from_i32(i32::MIN), None);
    }

    #[test]
    fn strings_are_distinct_and_unknown_maps() {
        for (i, a) in ALL.iter().enumerate() {
            assert!(!a.as_cstr().is_empty());
            for b in &ALL[i + 1..] {
                assert_ne!(a.as_cstr(), b.as_cstr(), "{a:?} and {b:?} share a string");
            }
            assert_ne!(a.as_cstr(), UNKNOWN);
        }
        assert_eq!(describe(7), UNKNOWN);
        assert_eq!(describe(i32::MAX), UNKNOWN);
        assert_eq!(describe(0), c"ok");
    }

    #[test]
    fn core_errors_map() {
        assert_eq!(
            trav_status::from(Error::EmptyScan),
            trav_status::ErrEmptyScan
        );
        assert_eq!(trav_status::from(Error::FlatScan), trav_status::ErrFlatScan);
        assert_eq!(
            trav_status::from(Error::NonFiniteCoordinate { index: 3 }),
            trav_status::ErrNonFinite
        );
        assert_eq!(
            trav_status::from(Error::TooManyCells { max: 1 }),
            trav_status::ErrCapacity
        );
        assert_eq!(
            trav_status::from(Error::TooManyVoxels { level: 0, max: 1 }),
            trav_status::ErrCapacity
        );
        assert_eq!(
            trav_status::from(Error::BufferTooSmall {
                what: "x",
                needed: 1
            }),
            trav_status::ErrInternal
        );
        // An internal invariant is ours, never the caller's invalid argument.
        assert_eq!(
            trav_status::from(Error::Internal { what: "x" }),
            trav_status::ErrInternal
        );
        assert_eq!(
            trav_status::from(Error::InvalidConfig { what: "x" }),
            trav_status::ErrInvalidArgument
        );
    }
}
