//! The per-point features `(n_z, Z)`.
//!
//! `n_z` is the z component of the point's 3 cm cell's normal; `Z = (z - z_min) / (z_max -
//! z_min)` over the kept points. Both are computed in `f64` and rounded to `f32` once, as the
//! authors' numpy code does (`float64` arithmetic, then `astype(np.float32)`). Dropped points
//! get NaN in both columns.

use super::status::is_kept;
use crate::Error;
use crate::point::PointSource;

/// Writes the features of the first `points.len()` points into `out`.
///
/// `trace` holds each point's cell (or drop reason), `cell_nz` each cell's `n_z`.
///
/// # Errors
/// [`Error::BufferTooSmall`] when `out` or `trace` is shorter than the scan;
/// [`Error::ShapeMismatch`] when a trace entry names a cell `cell_nz` does not hold (only
/// possible if the steps were run out of order).
pub fn write<S: PointSource + ?Sized>(
    points: &S,
    trace: &[u32],
    cell_nz: &[f32],
    z_min: f64,
    z_max: f64,
    out: &mut [[f32; 2]],
) -> Result<(), Error> {
    let n = points.len();
    let needed = u32::try_from(n).unwrap_or(u32::MAX);
    if out.len() < n {
        return Err(Error::BufferTooSmall {
            what: "features",
            needed,
        });
    }
    if trace.len() < n {
        return Err(Error::BufferTooSmall {
            what: "trace",
            needed,
        });
    }
    let range = z_max - z_min;
    for (i, (f, &t)) in out.iter_mut().zip(trace).take(n).enumerate() {
        if !is_kept(t) {
            *f = [f32::NAN; 2];
            continue;
        }
        let nz = *cell_nz.get(t as usize).ok_or(Error::ShapeMismatch)?;
        let p = points.get(i).ok_or(Error::ShapeMismatch)?;
        let z = (f64::from(p.z) - z_min) / range;
        *f = [nz, z as f32];
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Point;
    use crate::preprocess::status::TRACE_OUTSIDE_CROP;

    #[test]
    fn normalised_height_and_nan_rows() {
        let pts = [
            Point::new(0.0, 0.0, -2.0),
            Point::new(0.0, 0.0, 1.0),
            Point::new(1.0, 0.0, 0.0),
        ];
        let trace = [0, 1, TRACE_OUTSIDE_CROP];
        let mut out = [[0.0f32; 2]; 3];
        write(&pts[..], &trace, &[0.5, 1.0], -2.0, 1.0, &mut out).unwrap();
        assert_eq!(out[0], [0.5, 0.0]);
        assert_eq!(out[1], [1.0, 1.0]);
        assert!(out[2][0].is_nan() && out[2][1].is_nan());
        let mut short = [[0.0f32; 2]; 2];
        assert!(matches!(
            write(&pts[..], &trace, &[0.5, 1.0], -2.0, 1.0, &mut short),
            Err(Error::BufferTooSmall {
                what: "features",
                needed: 3
            })
        ));
    }
}
