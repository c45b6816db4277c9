//! The planner's view: a 2D occupancy grid in the `nav_msgs/OccupancyGrid` convention, made
//! from the per-point traversability of one run.
//!
//! Cell `(i, j)` (column `i` along +x, row `j` along +y, stored row-major at `j * width + i`)
//! covers `[origin_x + i r, origin_x + (i + 1) r) x [origin_y + j r, origin_y + (j + 1) r)` in
//! the sensor frame. Its value is the occupancy probability in percent, `0..=100`, of the
//! least traversable point in it: `round(100 * (255 - p_min) / 255)` from the u8
//! probabilities the engine returns, so one obstacle point makes the cell occupied (the
//! conservative choice for a planner); `-1` ([`UNKNOWN`]) where no point fell. Points above
//! `max_z` (overhanging canopy, a ceiling) and dropped points are left out, and counted.
//!
//! Must not: allocate, use the heap, or silently lose a point: every input point is counted
//! as used, dropped by the engine, above `max_z`, or outside the grid.

use crate::Error;
use crate::engine::LABEL_DROPPED;
use crate::point::PointSource;

/// Cell value of a cell no used point fell into (`nav_msgs/OccupancyGrid`'s unknown).
pub const UNKNOWN: i8 = -1;

/// Largest grid side, in cells (a 4096 x 4096 grid is 16 MiB of `i8`).
pub const MAX_SIDE: u32 = 4096;

/// Geometry of the grid.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(trav_defmt, derive(defmt::Format))]
pub struct GridConfig {
    /// Cell edge, metres (finite, > 0).
    pub resolution: f32,
    /// Cells along x, `1..=MAX_SIDE`.
    pub width: u32,
    /// Cells along y, `1..=MAX_SIDE`.
    pub height: u32,
    /// x of the grid's lower-left corner, metres (finite).
    pub origin_x: f32,
    /// y of the grid's lower-left corner, metres (finite).
    pub origin_y: f32,
    /// Points with `z > max_z` are left out (`f32::INFINITY` keeps all; not NaN).
    pub max_z: f32,
}

impl GridConfig {
    /// A `side` x `side` grid of `resolution` centred on the sensor, every height kept.
    pub fn centred(resolution: f32, side: u32) -> Self {
        let half = resolution * side as f32 / 2.0;
        Self {
            resolution,
            width: side,
            height: side,
            origin_x: -half,
            origin_y: -half,
            max_z: f32::INFINITY,
        }
    }

    /// Cells of the grid (`width * height`).
    pub const fn cells(&self) -> usize {
        self.width as usize * self.height as usize
    }

    /// Checks the ranges documented on the fields.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] naming the bad field.
    pub fn validate(&self) -> Result<(), Error> {
        let side = 1..=MAX_SIDE;
        if !(self.resolution.is_finite() && self.resolution > 0.0) {
            return Err(Error::InvalidConfig {
                what: "grid resolution: finite, > 0",
            });
        }
        if !side.contains(&self.width) || !side.contains(&self.height) {
            return Err(Error::InvalidConfig {
                what: "grid width and height: 1..=4096 cells",
            });
        }
        if !(self.origin_x.is_finite() && self.origin_y.is_finite()) || self.max_z.is_nan() {
            return Err(Error::InvalidConfig {
                what: "grid origin: finite; max_z: not NaN",
            });
        }
        Ok(())
    }
}

/// What went into a grid.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[cfg_attr(trav_defmt, derive(defmt::Format))]
pub struct GridStats {
    /// Points that set a cell.
    pub used: u32,
    /// Points the engine dropped (label [`LABEL_DROPPED`]).
    pub dropped: u32,
    /// Points above `max_z`.
    pub above: u32,
    /// Points outside the grid's area.
    pub outside: u32,
    /// Cells with a value other than [`UNKNOWN`].
    pub known_cells: u32,
}

/// Fills `out` (`config.cells()` cells, row-major) from the run's per-point `probs` and
/// `labels` (as `crate::engine::Engine::run` wrote them) over `points`.
///
/// # Errors
/// [`Error::InvalidConfig`] for a bad `config`; [`Error::ShapeMismatch`] when `probs` or
/// `labels` do not have one entry per point; [`Error::BufferTooSmall`] for a short `out`.
/// `out` is written only on success.
pub fn occupancy<S: PointSource + ?Sized>(
    points: &S,
    probs: &[u8],
    labels: &[u8],
    config: &GridConfig,
    out: &mut [i8],
) -> Result<GridStats, Error> {
    config.validate()?;
    let n = points.len();
    if probs.len() != n || labels.len() != n {
        return Err(Error::ShapeMismatch);
    }
    let cells = config.cells();
    let Some(out) = out.get_mut(..cells) else {
        return Err(Error::BufferTooSmall {
            what: "occupancy grid",
            needed: u32::try_from(cells).unwrap_or(u32::MAX),
        });
    };
    // Accumulate in place: a cell holds `encode_occ(occ)` of its most occupied point so far
    // (0 while empty), then becomes the percentage or UNKNOWN.
    out.fill(0);
    let mut st = GridStats::default();
    let inv = 1.0 / f64::from(config.resolution);
    let (w, h) = (i64::from(config.width), i64::from(config.height));
    for i in 0..n {
        let (Some(p), Some(&prob), Some(&label)) = (points.get(i), probs.get(i), labels.get(i))
        else {
            return Err(Error::ShapeMismatch);
        };
        if label == LABEL_DROPPED {
            st.dropped = st.dropped.saturating_add(1);
            continue;
        }
        if p.z > config.max_z {
            st.above = st.above.saturating_add(1);
            continue;
        }
        let gx = libm::floor((f64::from(p.x) - f64::from(config.origin_x)) * inv);
        let gy = libm::floor((f64::from(p.y) - f64::from(config.origin_y)) * inv);
        // Non-finite coordinates never carry a label other than dropped; the range test
        // also rejects NaN.
        if !(gx >= 0.0 && gy >= 0.0 && gx < w as f64 && gy < h as f64) {
            st.outside = st.outside.saturating_add(1);
            continue;
        }
        let idx = (gy as i64 * w + gx as i64) as usize;
        if let Some(c) = out.get_mut(idx) {
            let occ = 255 - i16::from(prob); // 0 (free) ..= 255 (occupied)
            let prev = cell_occ(*c);
            if prev.is_none_or(|v| occ > v) {
                *c = encode_occ(occ);
            }
            st.used = st.used.saturating_add(1);
        }
    }
    for c in out.iter_mut() {
        *c = match cell_occ(*c) {
            None => UNKNOWN,
            Some(occ) => {
                st.known_cells = st.known_cells.saturating_add(1);
                // round(100 * occ / 255), occ in 0..=255
                ((i32::from(occ) * 100 + 127) / 255) as i8
            }
        };
    }
    Ok(st)
}

/// The accumulation state of a cell with occupancy `occ` (`0..=255`): its `u8` bits are
/// `min(occ, 254) + 1`, so 0 stays "empty". Folding 255 into 254 loses nothing: both report
/// 100 %.
fn encode_occ(occ: i16) -> i8 {
    let v = occ.clamp(0, 254) + 1;
    (v as u8) as i8
}

/// The occupancy a cell state holds, `None` while empty.
fn cell_occ(c: i8) -> Option<i16> {
    let u = c as u8;
    if u == 0 { None } else { Some(i16::from(u) - 1) }
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use crate::Point;
    use std::vec;
    use std::vec::Vec;

    fn cfg() -> GridConfig {
        GridConfig {
            resolution: 0.5,
            width: 4,
            height: 3,
            origin_x: -1.0,
            origin_y: 0.0,
            max_z: 1.0,
        }
    }

    #[test]
    fn cells_take_their_least_traversable_point() {
        let pts = [
            Point::new(-0.9, 0.1, -1.0), // cell (0, 0): floor
            Point::new(-0.6, 0.2, -1.0), // cell (0, 0): a wall point
            Point::new(0.7, 1.2, 0.0),   // cell (3, 2): floor
            Point::new(0.2, 0.7, 0.0),   // cell (2, 1): half
            Point::new(0.2, 0.7, 3.0),   // above max_z
            Point::new(5.0, 0.0, 0.0),   // outside
            Point::new(f32::NAN, 0.0, 0.0),
        ];
        let probs = [255u8, 0, 250, 128, 0, 0, 0];
        let labels = [1u8, 0, 1, 1, 0, 0, LABEL_DROPPED];
        let mut out = vec![42i8; 13];
        let st = occupancy(&pts[..], &probs, &labels, &cfg(), &mut out).unwrap();
        assert_eq!(
            st,
            GridStats {
                used: 4,
                dropped: 1,
                above: 1,
                outside: 1,
                known_cells: 3
            }
        );
        let at = |i: usize, j: usize| out[j * 4 + i];
        assert_eq!(at(0, 0), 100);
        assert_eq!(at(3, 2), 2); // round(100 * 5 / 255)
        assert_eq!(at(2, 1), 50); // round(100 * 127 / 255)
        assert_eq!(at(1, 0), UNKNOWN);
        assert_eq!(out.iter().filter(|&&c| c == UNKNOWN).count(), 9);
        assert_eq!(out[12], 42, "nothing written past the grid");
    }

    #[test]
    fn bad_inputs_are_errors_and_leave_the_grid_alone() {
        let pts = [Point::new(0.0, 0.0, 0.0)];
        let mut out = vec![7i8; 12];
        for bad in [
            GridConfig {
                resolution: 0.0,
                ..cfg()
            },
            GridConfig {
                resolution: f32::NAN,
                ..cfg()
            },
            GridConfig { width: 0, ..cfg() },
            GridConfig {
                height: MAX_SIDE + 1,
                ..cfg()
            },
            GridConfig {
                origin_x: f32::INFINITY,
                ..cfg()
            },
            GridConfig {
                max_z: f32::NAN,
                ..cfg()
            },
        ] {
            assert!(matches!(
                occupancy(&pts[..], &[0], &[0], &bad, &mut out),
                Err(Error::InvalidConfig { .. })
            ));
        }
        assert_eq!(
            occupancy(&pts[..], &[0, 1], &[0], &cfg(), &mut out),
            Err(Error::ShapeMismatch)
        );
        assert!(matches!(
            occupancy(&pts[..], &[0], &[0], &cfg(), &mut out[..11]),
            Err(Error::BufferTooSmall { .. })
        ));
        assert!(out.iter().all(|&c| c == 7));
    }

    proptest::proptest! {
        /// Every point is accounted for once, and every cell is UNKNOWN or a percentage.
        #[test]
        fn every_point_is_counted_once(
            raw in proptest::collection::vec(
                (-3.0f32..3.0, -3.0f32..3.0, -2.0f32..2.0, proptest::prelude::any::<u8>(), 0u8..4),
                0..200,
            ),
        ) {
            let pts: Vec<Point> = raw.iter().map(|r| Point::new(r.0, r.1, r.2)).collect();
            let probs: Vec<u8> = raw.iter().map(|r| r.3).collect();
            let labels: Vec<u8> = raw.iter().map(|r| if r.4 == 0 { LABEL_DROPPED } else { r.4 % 2 }).collect();
            let c = GridConfig::centred(0.25, 16);
            let mut out = vec![0i8; c.cells()];
            let st = occupancy(&pts[..], &probs, &labels, &c, &mut out).unwrap();
            proptest::prop_assert_eq!((st.used + st.dropped + st.above + st.outside) as usize, pts.len());
            proptest::prop_assert!(out.iter().all(|&v| v == UNKNOWN || (0..=100).contains(&v)));
            let known = out.iter().filter(|&&v| v != UNKNOWN).count();
            proptest::prop_assert_eq!(known, st.known_cells as usize);
            proptest::prop_assert!(known <= st.used as usize);
        }
    }
}
