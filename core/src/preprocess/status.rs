//! The per-point trace: which 3 cm cell a point went to, or why it was dropped.
//!
//! One `u32` per input point, in input order. Values below [`MAX_CELLS_LIMIT`] are cell
//! indices; the top four values are the reasons a point has no cell.

/// The point has a NaN or infinite coordinate.
pub const TRACE_NON_FINITE: u32 = u32::MAX;
/// The point is an Ouster "no return" slot (x = y = z = 0 exactly).
pub const TRACE_NO_RETURN: u32 = u32::MAX - 1;
/// The point lies at or beyond the crop radius.
pub const TRACE_OUTSIDE_CROP: u32 = u32::MAX - 2;
/// The point is kept but not yet assigned to a cell (between the crop and the down-sample).
pub const TRACE_PENDING: u32 = u32::MAX - 3;
/// Cell indices are below this value; capacities are clamped to it.
pub const MAX_CELLS_LIMIT: u32 = u32::MAX - 3;

/// A decoded trace entry.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(trav_defmt, derive(defmt::Format))]
pub enum PointStatus {
    /// Kept, in this 3 cm cell.
    Cell(u32),
    /// Kept by the crop, cell not assigned yet.
    Pending,
    /// Dropped: NaN or infinite coordinate.
    NonFinite,
    /// Dropped: "no return" slot.
    NoReturn,
    /// Dropped: outside the crop radius.
    OutsideCrop,
}

impl PointStatus {
    /// Decodes one trace entry.
    pub const fn from_trace(t: u32) -> Self {
        match t {
            TRACE_NON_FINITE => Self::NonFinite,
            TRACE_NO_RETURN => Self::NoReturn,
            TRACE_OUTSIDE_CROP => Self::OutsideCrop,
            TRACE_PENDING => Self::Pending,
            c => Self::Cell(c),
        }
    }

    /// True for a point the crop kept.
    pub const fn is_kept(&self) -> bool {
        matches!(self, Self::Cell(_) | Self::Pending)
    }
}

/// True when trace value `t` belongs to a point the crop kept.
#[inline]
pub const fn is_kept(t: u32) -> bool {
    t <= TRACE_PENDING
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decode() {
        assert_eq!(PointStatus::from_trace(0), PointStatus::Cell(0));
        assert_eq!(
            PointStatus::from_trace(TRACE_NO_RETURN),
            PointStatus::NoReturn
        );
        assert_eq!(
            PointStatus::from_trace(TRACE_OUTSIDE_CROP),
            PointStatus::OutsideCrop
        );
        assert_eq!(
            PointStatus::from_trace(TRACE_NON_FINITE),
            PointStatus::NonFinite
        );
        assert!(is_kept(TRACE_PENDING) && is_kept(5) && !is_kept(TRACE_OUTSIDE_CROP));
        assert!(PointStatus::Pending.is_kept() && !PointStatus::NoReturn.is_kept());
    }
}
