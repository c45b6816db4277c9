//! Point validation and the range crop.
//!
//! Every input point is classified once, in this order: a NaN or infinite coordinate (skipped
//! or rejected by [`NonFinitePolicy`]); an Ouster "no return" slot (x = y = z = 0 exactly,
//! either sign of zero); outside the crop. The crop is the authors' pattern
//! (`distances = np.linalg.norm(points, axis=1)`, drop `distances >= R`), reproduced bit for
//! bit: the norm is `sqrt((x*x + y*y) + z*z)` in `f64` (numpy's row reduction order), a point
//! is kept when it is strictly below the radius. The kept points' bounding box, in `f64`, is
//! the anchor of the 3 cm grid and the range of the height feature.

use super::config::NonFinitePolicy;
use super::status::{TRACE_NO_RETURN, TRACE_NON_FINITE, TRACE_OUTSIDE_CROP, TRACE_PENDING};
use crate::Error;
use crate::point::PointSource;

/// What the crop kept and dropped, and the kept points' bounds.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(trav_defmt, derive(defmt::Format))]
pub struct CropSummary {
    /// Points in the scan.
    pub input: u32,
    /// Points kept.
    pub kept: u32,
    /// Points dropped for a NaN or infinite coordinate.
    pub non_finite: u32,
    /// "No return" slots dropped.
    pub no_return: u32,
    /// Points dropped at or beyond the crop radius.
    pub outside_crop: u32,
    /// Per-axis minimum of the kept points (`f64` of their `f32` coordinates).
    pub min: [f64; 3],
    /// Per-axis maximum of the kept points.
    pub max: [f64; 3],
}

/// The norm the crop compares, as numpy computes `np.linalg.norm(p.astype(float64), axis=1)`.
#[inline]
pub fn range_norm(x: f64, y: f64, z: f64) -> f64 {
    libm::sqrt((x * x + y * y) + z * z)
}

/// Classifies every point of `points` into `trace` (first `points.len()` entries):
/// [`TRACE_PENDING`] for kept points, a drop reason otherwise.
///
/// The caller checks `trace.len() >= points.len()` and `points.len() <= u32::MAX - 4`.
///
/// # Errors
/// [`Error::EmptyScan`], [`Error::NonFiniteCoordinate`] (under [`NonFinitePolicy::Reject`]),
/// [`Error::NothingInCrop`], [`Error::FlatScan`] (every kept z equal).
pub fn crop<S: PointSource + ?Sized>(
    points: &S,
    radius: f64,
    policy: NonFinitePolicy,
    trace: &mut [u32],
) -> Result<CropSummary, Error> {
    let n = points.len();
    if n == 0 {
        return Err(Error::EmptyScan);
    }
    let mut s = CropSummary {
        input: u32::try_from(n).map_err(|_| Error::TooManyPoints { max: u32::MAX - 4 })?,
        kept: 0,
        non_finite: 0,
        no_return: 0,
        outside_crop: 0,
        min: [f64::INFINITY; 3],
        max: [f64::NEG_INFINITY; 3],
    };
    for (i, t) in trace.iter_mut().take(n).enumerate() {
        let p = match points.get(i) {
            Some(p) if p.is_finite() => p,
            _ => {
                if policy == NonFinitePolicy::Reject {
                    // i < n <= u32::MAX (checked above).
                    return Err(Error::NonFiniteCoordinate { index: i as u32 });
                }
                *t = TRACE_NON_FINITE;
                s.non_finite += 1;
                continue;
            }
        };
        if p.is_no_return() {
            *t = TRACE_NO_RETURN;
            s.no_return += 1;
            continue;
        }
        let c = [f64::from(p.x), f64::from(p.y), f64::from(p.z)];
        // Finite coordinates give a finite (or +inf) norm, never NaN: `>=` is `!(<)`.
        if range_norm(c[0], c[1], c[2]) >= radius {
            *t = TRACE_OUTSIDE_CROP;
            s.outside_crop += 1;
            continue;
        }
        *t = TRACE_PENDING;
        s.kept += 1;
        for ((lo, hi), v) in s.min.iter_mut().zip(s.max.iter_mut()).zip(c) {
            *lo = lo.min(v);
            *hi = hi.max(v);
        }
    }
    if s.kept == 0 {
        return Err(Error::NothingInCrop);
    }
    if s.max[2] == s.min[2] {
        return Err(Error::FlatScan);
    }
    Ok(s)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Point;

    #[test]
    fn classifies_in_order_and_bounds_kept_points() {
        let pts = [
            Point::new(1.0, -2.0, 0.5),
            Point::new(0.0, 0.0, 0.0),
            Point::new(-0.0, 0.0, -0.0),
            Point::new(f32::NAN, 0.0, 0.0),
            Point::new(0.0, 0.0, f32::INFINITY),
            Point::new(50.0, 0.0, 0.0),
            Point::new(-3.0, 4.0, -1.0),
        ];
        let mut trace = [0u32; 7];
        let s = crop(&pts[..], 45.0, NonFinitePolicy::Skip, &mut trace).unwrap();
        assert_eq!(
            (s.input, s.kept, s.non_finite, s.no_return, s.outside_crop),
            (7, 2, 2, 2, 1)
        );
        assert_eq!(
            trace,
            [
                TRACE_PENDING,
                TRACE_NO_RETURN,
                TRACE_NO_RETURN,
                TRACE_NON_FINITE,
                TRACE_NON_FINITE,
                TRACE_OUTSIDE_CROP,
                TRACE_PENDING
            ]
        );
        assert_eq!(s.min, [-3.0, -2.0, -1.0]);
        assert_eq!(s.max, [1.0, 4.0, 0.5]);
        assert_eq!(
            crop(&pts[..], 45.0, NonFinitePolicy::Reject, &mut trace),
            Err(Error::NonFiniteCoordinate { index: 3 })
        );
    }

    #[test]
    fn boundary_is_exclusive() {
        // 3-4-12 triangle: norm exactly 13.
        let pts = [Point::new(3.0, 4.0, 12.0), Point::new(0.1, 0.0, 0.2)];
        let mut trace = [0u32; 2];
        let s = crop(&pts[..], 13.0, NonFinitePolicy::Skip, &mut trace).unwrap_err();
        assert_eq!(s, Error::FlatScan); // only one point left: z range is 0
        let s = crop(&pts[..], 13.000001, NonFinitePolicy::Skip, &mut trace).unwrap();
        assert_eq!(s.kept, 2);
    }

    #[test]
    fn errors() {
        let mut trace = [0u32; 2];
        let empty: [Point; 0] = [];
        assert_eq!(
            crop(&empty[..], 45.0, NonFinitePolicy::Skip, &mut trace),
            Err(Error::EmptyScan)
        );
        let far = [Point::new(100.0, 0.0, 0.0), Point::new(0.0, 0.0, 0.0)];
        assert_eq!(
            crop(&far[..], 45.0, NonFinitePolicy::Skip, &mut trace),
            Err(Error::NothingInCrop)
        );
        let flat = [Point::new(1.0, 0.0, 2.0), Point::new(0.0, 1.0, 2.0)];
        assert_eq!(
            crop(&flat[..], 45.0, NonFinitePolicy::Skip, &mut trace),
            Err(Error::FlatScan)
        );
    }
}
