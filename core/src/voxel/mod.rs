//! Voxelisation at scale `v` with feature averaging, as MinkowskiEngine quantises.
//!
//! Every kept point gets the integer coordinate `floor(p / v)` (computed in `f64`, as the
//! authors divide in float64 numpy before MinkowskiEngine floors), points sharing a voxel are
//! merged, and their features are averaged in `f32` (MinkowskiEngine's `TensorField` with
//! `UNWEIGHTED_AVERAGE`). Voxels are numbered in first-occurrence order of the input points
//! and every point keeps the index of its voxel. This module does not allocate, does not
//! compute features and does not build stride levels (that is [`crate::sparse`]).

pub mod map;

pub use map::{COORD_MAX, COORD_MIN, Slot, VoxelMap};

use crate::{Error, Point};

/// Index stored in `point_to_voxel` for a point that was not voxelised.
pub const NO_VOXEL: u32 = u32::MAX;

/// An integer voxel coordinate (at tensor stride 1: `floor(p / v)`; at stride `s`, a
/// multiple of `s`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[cfg_attr(trav_defmt, derive(defmt::Format))]
#[repr(C)]
pub struct VoxelCoord {
    /// x index.
    pub x: i32,
    /// y index.
    pub y: i32,
    /// z index.
    pub z: i32,
}

impl VoxelCoord {
    /// A coordinate from its components.
    pub const fn new(x: i32, y: i32, z: i32) -> Self {
        Self { x, y, z }
    }
}

/// Buffers [`voxelize`] writes into. Size them with [`VoxelBuffers::slots_len`] and friends.
#[derive(Debug)]
pub struct VoxelBuffers<'a> {
    /// Hash slots, length a power of two `>= 2 * max_voxels` ([`map::slots_for`]).
    pub slots: &'a mut [Slot],
    /// Voxel coordinates, `max_voxels` long; the first `voxels` entries are written.
    pub coords: &'a mut [VoxelCoord],
    /// Averaged features per voxel, `max_voxels` long.
    pub features: &'a mut [[f32; 2]],
    /// Scratch: points per voxel, `max_voxels` long (left holding the counts).
    pub counts: &'a mut [u32],
    /// Voxel index of every input point ([`NO_VOXEL`] for dropped points), one per point.
    pub point_to_voxel: &'a mut [u32],
}

impl VoxelBuffers<'_> {
    /// Hash slots for `max_voxels` voxels.
    pub const fn slots_len(max_voxels: u32) -> usize {
        map::slots_for(max_voxels)
    }

    /// Bytes of all buffers for the given capacities (for arena sizing on the C side).
    pub const fn bytes(max_points: u32, max_voxels: u32) -> usize {
        let v = max_voxels as usize;
        Self::slots_len(max_voxels) * core::mem::size_of::<Slot>()
            + v * (core::mem::size_of::<VoxelCoord>() + 8 + 4)
            + max_points as usize * 4
    }
}

/// What [`voxelize`] did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[cfg_attr(trav_defmt, derive(defmt::Format))]
pub struct VoxelStats {
    /// Input points.
    pub points: u32,
    /// Points merged into voxels.
    pub voxelised: u32,
    /// Points skipped because a feature was NaN or infinite (dropped by preprocessing).
    pub skipped_features: u32,
    /// Points skipped because a coordinate was NaN or infinite while their features were
    /// finite.
    pub skipped_coordinates: u32,
    /// Voxels created.
    pub voxels: u32,
}

/// The stride-1 voxel coordinate of `p` at voxel size `v`: `floor(p / v)` per axis in `f64`.
///
/// # Errors
/// [`Error::CoordinateOutOfRange`] when a quotient is not finite or is outside
/// `COORD_MIN..=COORD_MAX`.
pub fn quantize(p: &Point, v: f64) -> Result<VoxelCoord, Error> {
    let q = |a: f32| -> Result<i32, Error> {
        let f = libm::floor(f64::from(a) / v);
        if f.is_finite() && f >= f64::from(COORD_MIN) && f <= f64::from(COORD_MAX) {
            // In range and integral, so the cast is exact.
            Ok(f as i32)
        } else {
            Err(Error::CoordinateOutOfRange)
        }
    };
    Ok(VoxelCoord {
        x: q(p.x)?,
        y: q(p.y)?,
        z: q(p.z)?,
    })
}

/// Voxelises `points` with per-point `features` at voxel size `voxel_size` (metres).
///
/// A point is voxelised when both its features are finite (preprocessing marks dropped points
/// with NaN features) and its coordinates are finite; other points are counted in the stats
/// and get [`NO_VOXEL`]. Features are summed in `f32` in point order, then divided by the
/// count.
///
/// # Errors
/// - [`Error::InvalidConfig`] when `voxel_size` is not finite and positive, or `slots` is not
///   a power of two;
/// - [`Error::ShapeMismatch`] when `features.len() != points.len()`;
/// - [`Error::TooManyPoints`] when there are more than `u32::MAX - 1` points;
/// - [`Error::BufferTooSmall`] when `point_to_voxel` is shorter than `points`, or `features`
///   / `counts` shorter than `coords`;
/// - [`Error::TooManyVoxels`] (`level: 0`) when there are more voxels than `coords` holds;
/// - [`Error::HashTableFull`] when `slots` is under twice the voxel count;
/// - [`Error::CoordinateOutOfRange`] when `p / v` leaves the packable range.
pub fn voxelize(
    points: &[Point],
    features: &[[f32; 2]],
    voxel_size: f64,
    buf: VoxelBuffers<'_>,
) -> Result<VoxelStats, Error> {
    if !(voxel_size.is_finite() && voxel_size > 0.0) {
        return Err(Error::InvalidConfig {
            what: "voxel size must be finite and positive",
        });
    }
    if features.len() != points.len() {
        return Err(Error::ShapeMismatch);
    }
    let n = u32::try_from(points.len())
        .ok()
        .filter(|&n| n < u32::MAX)
        .ok_or(Error::TooManyPoints { max: u32::MAX - 1 })?;
    if buf.point_to_voxel.len() < points.len() {
        return Err(Error::BufferTooSmall {
            what: "point_to_voxel",
            needed: n,
        });
    }
    let max_voxels = u32::try_from(buf.coords.len()).unwrap_or(u32::MAX);
    if buf.features.len() < buf.coords.len() {
        return Err(Error::BufferTooSmall {
            what: "voxel features",
            needed: max_voxels,
        });
    }
    if buf.counts.len() < buf.coords.len() {
        return Err(Error::BufferTooSmall {
            what: "voxel counts",
            needed: max_voxels,
        });
    }
    let mut map = VoxelMap::new(buf.slots)?;
    let mut stats = VoxelStats {
        points: n,
        ..VoxelStats::default()
    };
    for ((p, f), out) in points
        .iter()
        .zip(features)
        .zip(buf.point_to_voxel.iter_mut())
    {
        *out = NO_VOXEL;
        if !(f[0].is_finite() && f[1].is_finite()) {
            stats.skipped_features += 1;
            continue;
        }
        if !p.is_finite() {
            stats.skipped_coordinates += 1;
            continue;
        }
        let c = quantize(p, voxel_size)?;
        let next = stats.voxels;
        let (idx, inserted) = if next < max_voxels {
            map.get_or_insert(c, next)?
        } else {
            // Full: only existing voxels may still be hit.
            (
                map.get(c).ok_or(Error::TooManyVoxels {
                    level: 0,
                    max: max_voxels,
                })?,
                false,
            )
        };
        let i = idx as usize;
        if inserted {
            stats.voxels += 1;
            if let (Some(dc), Some(df), Some(dn)) = (
                buf.coords.get_mut(i),
                buf.features.get_mut(i),
                buf.counts.get_mut(i),
            ) {
                *dc = c;
                *df = *f;
                *dn = 1;
            }
        } else if let (Some(df), Some(dn)) = (buf.features.get_mut(i), buf.counts.get_mut(i)) {
            df[0] += f[0];
            df[1] += f[1];
            *dn += 1;
        }
        *out = idx;
        stats.voxelised += 1;
    }
    let nv = stats.voxels as usize;
    for (f, &c) in buf.features.iter_mut().zip(buf.counts.iter()).take(nv) {
        // c >= 1 for every created voxel; the conversion is exact below 2^24 points.
        let d = c as f32;
        f[0] /= d;
        f[1] /= d;
    }
    Ok(stats)
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use std::vec;
    use std::vec::Vec;

    struct Owned {
        slots: Vec<Slot>,
        coords: Vec<VoxelCoord>,
        features: Vec<[f32; 2]>,
        counts: Vec<u32>,
        p2v: Vec<u32>,
    }

    impl Owned {
        fn new(max_points: usize, max_voxels: u32) -> Self {
            Self {
                slots: vec![Slot::EMPTY; VoxelBuffers::slots_len(max_voxels)],
                coords: vec![VoxelCoord::default(); max_voxels as usize],
                features: vec![[0.0; 2]; max_voxels as usize],
                counts: vec![0; max_voxels as usize],
                p2v: vec![0; max_points],
            }
        }
        fn bufs(&mut self) -> VoxelBuffers<'_> {
            VoxelBuffers {
                slots: &mut self.slots,
                coords: &mut self.coords,
                features: &mut self.features,
                counts: &mut self.counts,
                point_to_voxel: &mut self.p2v,
            }
        }
    }

    #[test]
    fn floors_toward_minus_infinity_and_averages() {
        let pts = [
            Point::new(0.05, 0.05, 0.05),
            Point::new(-0.05, 0.05, 0.05),
            Point::new(0.09, 0.09, 0.0),
            Point::new(-0.2, 0.0, 0.0), // exactly -2 * 0.1 in f64? -0.2f32 / 0.1 = -2.0000000298
            Point::new(-0.01, 0.0, 0.0),
            Point::new(f32::NAN, 0.0, 0.0),
        ];
        let feats = [
            [1.0, 0.0],
            [0.5, 0.5],
            [0.25, 1.0],
            [0.0, 0.0],
            [f32::NAN, 0.0],
            [0.1, 0.1],
        ];
        let mut o = Owned::new(6, 8);
        let s = voxelize(&pts, &feats, 0.1, o.bufs()).unwrap();
        assert_eq!(s.points, 6);
        assert_eq!(s.voxelised, 4);
        assert_eq!(s.skipped_features, 1);
        assert_eq!(s.skipped_coordinates, 1);
        assert_eq!(s.voxels, 3);
        assert_eq!(o.coords[0], VoxelCoord::new(0, 0, 0));
        assert_eq!(o.coords[1], VoxelCoord::new(-1, 0, 0));
        assert_eq!(o.p2v, [0, 1, 0, 2, NO_VOXEL, NO_VOXEL]);
        // -0.2f32 is slightly more negative than -0.2, so it floors to -3.
        assert_eq!(o.coords[2], VoxelCoord::new(-3, 0, 0));
        assert_eq!(o.features[0], [(1.0f32 + 0.25) / 2.0, 0.5]);
        assert_eq!(o.counts[..3], [2, 1, 1]);
    }

    #[test]
    fn capacity_and_input_errors() {
        let pts = [
            Point::new(0.0, 0.0, 0.0),
            Point::new(1.0, 0.0, 0.0),
            Point::new(0.01, 0.0, 0.0),
        ];
        let feats = [[0.0; 2]; 3];
        let mut o = Owned::new(3, 1);
        assert_eq!(
            voxelize(&pts, &feats, 0.1, o.bufs()),
            Err(Error::TooManyVoxels { level: 0, max: 1 })
        );
        let mut o = Owned::new(3, 2);
        assert!(voxelize(&pts, &feats, 0.0, o.bufs()).is_err());
        assert!(voxelize(&pts, &feats, f64::NAN, o.bufs()).is_err());
        assert_eq!(
            voxelize(&pts, &feats[..2], 0.1, o.bufs()),
            Err(Error::ShapeMismatch)
        );
        let mut o = Owned::new(2, 2);
        assert!(matches!(
            voxelize(&pts, &feats, 0.1, o.bufs()),
            Err(Error::BufferTooSmall {
                what: "point_to_voxel",
                ..
            })
        ));
        let mut o = Owned::new(1, 4);
        let far = [Point::new(1.0e6, 0.0, 0.0)];
        assert_eq!(
            voxelize(&far, &feats[..1], 0.05, o.bufs()),
            Err(Error::CoordinateOutOfRange)
        );
        // Two voxels with capacity two: fine, the third point reuses voxel 0.
        let mut o = Owned::new(3, 2);
        let s = voxelize(&pts, &feats, 0.1, o.bufs()).unwrap();
        assert_eq!((s.voxels, s.voxelised), (2, 3));
    }

    #[test]
    fn deterministic_bits() {
        let pts: Vec<Point> = (0..500)
            .map(|i| {
                let t = i as f32 * 0.37;
                Point::new(
                    libm::sinf(t) * 7.0,
                    libm::cosf(t * 1.3) * -5.0,
                    t * 0.01 - 1.0,
                )
            })
            .collect();
        let feats: Vec<[f32; 2]> = (0..500)
            .map(|i| [i as f32 / 500.0, 1.0 / (1.0 + i as f32)])
            .collect();
        let mut a = Owned::new(500, 512);
        let mut b = Owned::new(500, 512);
        voxelize(&pts, &feats, 0.35, a.bufs()).unwrap();
        voxelize(&pts, &feats, 0.35, b.bufs()).unwrap();
        assert_eq!(a.coords, b.coords);
        assert_eq!(a.p2v, b.p2v);
        let bits = |o: &Owned| {
            o.features
                .iter()
                .map(|f| (f[0].to_bits(), f[1].to_bits()))
                .collect::<Vec<_>>()
        };
        assert_eq!(bits(&a), bits(&b));
    }
}
