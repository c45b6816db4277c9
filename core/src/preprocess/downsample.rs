//! The 3 cm down-sample with its point -> cell trace.
//!
//! Open3D's `voxel_down_sample_and_trace(cell, min_bound, max_bound)` exactly: the grid is
//! anchored at the kept points' minimum bound, a point's cell is
//! `floor((p - min_bound) / cell)` per axis computed in `f64` (a division, as Open3D does it,
//! not a multiplication by the inverse), and a cell's point is the `f64` mean of its members,
//! summed in input order from zero and divided by the count. Open3D then iterates its
//! `unordered_map`; here cells are numbered by first occurrence in the input, which only
//! renumbers the cells (per-point outputs are the same) and is deterministic.

use super::crop::CropSummary;
use super::status::{MAX_CELLS_LIMIT, is_kept};
use super::table::{AXIS_LIMIT, KeyTable, pack};
use crate::Error;
use crate::point::PointSource;

/// `floor(x)` as an integer: exact for every `|x| < 2^63` (NaN gives 0, larger magnitudes
/// saturate; callers range-check the result). Same value as `libm::floor(x) as i64`, faster.
#[inline]
pub fn floor_i64(x: f64) -> i64 {
    // `as` truncates towards zero and saturates (never UB, never a panic); below zero a
    // truncated non-integer is one too high.
    let t = x as i64;
    t.saturating_sub(i64::from((t as f64) > x))
}

/// Cell coordinates of `p` on the grid anchored at `origin` with edge `edge`.
#[inline]
pub fn cell_coords(p: [f64; 3], origin: [f64; 3], edge: f64) -> [i64; 3] {
    [
        floor_i64((p[0] - origin[0]) / edge),
        floor_i64((p[1] - origin[1]) / edge),
        floor_i64((p[2] - origin[2]) / edge),
    ]
}

/// Assigns every kept point (per `trace`) to its cell, rewriting its trace entry to the cell
/// index, and writes each cell's mean position into `cell_pos` and member count into
/// `cell_count`. Returns the number of cells. Dropped points keep their trace entries.
///
/// Re-running it on the same trace gives the same result (kept entries are recognised whether
/// they hold [`super::status::TRACE_PENDING`] or a cell index).
///
/// # Errors
/// [`Error::TooManyCells`] when there are more cells than `max_cells`;
/// [`Error::CoordinateOutOfRange`] when the kept points span `2^21` cells or more along an
/// axis; [`Error::HashTableFull`] (unreachable with a table of two slots per cell).
#[allow(clippy::too_many_arguments)]
pub fn downsample<S: PointSource + ?Sized>(
    points: &S,
    crop: &CropSummary,
    cell: f64,
    max_cells: usize,
    trace: &mut [u32],
    table: &mut KeyTable<'_>,
    cell_pos: &mut [[f64; 3]],
    cell_count: &mut [u32],
) -> Result<u32, Error> {
    let max_cells = max_cells
        .min(cell_pos.len())
        .min(cell_count.len())
        .min(MAX_CELLS_LIMIT as usize);
    // p <= max implies (p - min) / cell <= (max - min) / cell (rounding is monotone), so this
    // one check bounds every point's coordinates.
    let span = cell_coords(crop.max, crop.min, cell);
    if span.iter().any(|&c| !(0..AXIS_LIMIT).contains(&c)) {
        return Err(Error::CoordinateOutOfRange);
    }
    let mut n_cells: u32 = 0;
    for (i, t) in trace.iter_mut().take(points.len()).enumerate() {
        if !is_kept(*t) {
            continue;
        }
        let Some(p) = points.get(i) else {
            return Err(Error::ShapeMismatch);
        };
        let c = [f64::from(p.x), f64::from(p.y), f64::from(p.z)];
        let key = pack(cell_coords(c, crop.min, cell)).ok_or(Error::CoordinateOutOfRange)?;
        let (id, new) = table.get_or_insert_with_cap(key, n_cells, max_cells)?;
        let (Some(sum), Some(count)) = (
            cell_pos.get_mut(id as usize),
            cell_count.get_mut(id as usize),
        ) else {
            return Err(Error::TooManyCells {
                max: max_cells as u32,
            });
        };
        if new {
            *sum = [0.0; 3];
            *count = 0;
            n_cells += 1;
        }
        sum[0] += c[0];
        sum[1] += c[1];
        sum[2] += c[2];
        *count += 1;
        *t = id;
    }
    for (sum, &count) in cell_pos
        .iter_mut()
        .zip(cell_count.iter())
        .take(n_cells as usize)
    {
        let n = f64::from(count);
        *sum = [sum[0] / n, sum[1] / n, sum[2] / n];
    }
    Ok(n_cells)
}

impl KeyTable<'_> {
    /// [`KeyTable::get_or_insert`] that refuses to insert a key beyond `cap` distinct keys.
    #[inline]
    pub(crate) fn get_or_insert_with_cap(
        &mut self,
        key: u64,
        next: u32,
        cap: usize,
    ) -> Result<(u32, bool), Error> {
        if (next as usize) < cap {
            return self.get_or_insert(key, next);
        }
        // At capacity: an existing key is fine, a new one is an overflow.
        self.get(key)
            .map(|v| (v, false))
            .ok_or(Error::TooManyCells { max: cap as u32 })
    }
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use crate::Point;
    use crate::preprocess::config::NonFinitePolicy;
    use crate::preprocess::crop::crop;
    use crate::preprocess::status::TRACE_NO_RETURN;
    use std::vec;
    use std::vec::Vec;

    type Run = (u32, Vec<u32>, Vec<[f64; 3]>, Vec<u32>);

    fn run(pts: &[Point], max_cells: usize) -> Result<Run, Error> {
        let mut trace = vec![0u32; pts.len()];
        let s = crop(pts, 45.0, NonFinitePolicy::Skip, &mut trace)?;
        let mut keys = vec![0u64; 2 * max_cells];
        let mut vals = vec![0u32; 2 * max_cells];
        let mut pos = vec![[0.0; 3]; max_cells];
        let mut cnt = vec![0u32; max_cells];
        let mut t = KeyTable::new(&mut keys, &mut vals, 2 * max_cells);
        let n = downsample(
            pts, &s, 0.03, max_cells, &mut trace, &mut t, &mut pos, &mut cnt,
        )?;
        Ok((n, trace, pos, cnt))
    }

    #[test]
    fn anchored_at_min_bound_with_exact_means() {
        // Negative coordinates; min bound (-1.0, -2.0, -0.5).
        let pts = [
            Point::new(-1.0, -2.0, -0.5),
            Point::new(-0.99, -1.99, -0.49), // same cell as the first
            Point::new(0.0, 0.0, 0.0),       // no return
            Point::new(-0.5, -2.0, -0.5),    // another cell
        ];
        let (n, trace, pos, cnt) = run(&pts, 8).unwrap();
        assert_eq!(n, 2);
        assert_eq!(trace, [0, 0, TRACE_NO_RETURN, 1]);
        assert_eq!(cnt[..2], [2, 1]);
        let m = |a: f32, b: f32| (f64::from(a) + f64::from(b)) / 2.0;
        assert_eq!(pos[0], [m(-1.0, -0.99), m(-2.0, -1.99), m(-0.5, -0.49)]);
        assert_eq!(pos[1], [-0.5, -2.0, -0.5]);
    }

    #[test]
    fn floor_i64_is_floor() {
        for x in [
            0.0,
            -0.0,
            0.5,
            -0.5,
            1.0,
            -1.0,
            2.999_999,
            -2.000_001,
            1e15 + 0.5,
            -1e15 - 0.5,
            4.5e15,
            -4.5e15,
            9.007_199_254_740_993e15,
            f64::MIN_POSITIVE,
            -f64::MIN_POSITIVE,
        ] {
            assert_eq!(floor_i64(x), libm::floor(x) as i64, "{x}");
        }
        assert_eq!(floor_i64(f64::NAN), 0);
        assert_eq!(floor_i64(1e300), i64::MAX);
        assert_eq!(floor_i64(-1e300), i64::MIN);
    }

    #[test]
    fn cells_along_x() {
        let a = 0.0f32;
        let b = 0.25f32; // (0.25 - 0) / 0.03 = 8.33 -> cell 8
        let c = 0.5f32; // 16.67 -> cell 16
        let pts = [
            Point::new(a, 0.0, 1.0),
            Point::new(b, 0.0, 1.0),
            Point::new(c, 0.0, 2.0),
        ];
        let (n, trace, _, _) = run(&pts, 8).unwrap();
        assert_eq!(n, 3);
        assert_eq!(trace, [0, 1, 2]);
        assert_eq!(cell_coords([0.06, 0.0, 0.0], [0.0; 3], 0.03)[0], 2);
        assert_eq!(cell_coords([-0.03, 0.0, 0.0], [0.0; 3], 0.03)[0], -1);
    }

    #[test]
    fn too_many_cells_is_an_error_not_a_truncation() {
        let pts = [
            Point::new(0.0, 0.0, 1.0),
            Point::new(1.0, 0.0, 1.0),
            Point::new(2.0, 0.0, 2.0),
        ];
        assert_eq!(run(&pts, 2).unwrap_err(), Error::TooManyCells { max: 2 });
        assert!(run(&pts, 3).is_ok());
    }
}
