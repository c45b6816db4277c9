//! The input point type shared by every stage and by the C ABI, and [`PointSource`], the
//! random-access view through which the preprocessing reads a scan in place (a `[Point]`
//! slice, or [`StridedPoints`] over a firmware / ROS `PointCloud2` / KITTI byte buffer).
//!
//! This module only defines layouts and reads coordinates; it does not validate points (that
//! is [`crate::preprocess::crop`]'s job).

/// One LiDAR return in the sensor frame, metres. `repr(C)` so firmware buffers can be viewed
/// as `&[Point]` when their stride is 12 bytes.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[cfg_attr(trav_defmt, derive(defmt::Format))]
#[repr(C)]
pub struct Point {
    /// Forward, metres.
    pub x: f32,
    /// Left, metres.
    pub y: f32,
    /// Up, metres.
    pub z: f32,
}

impl Point {
    /// A point from its coordinates.
    pub const fn new(x: f32, y: f32, z: f32) -> Self {
        Self { x, y, z }
    }

    /// True when all three coordinates are finite (not NaN, not infinite).
    pub fn is_finite(&self) -> bool {
        self.x.is_finite() && self.y.is_finite() && self.z.is_finite()
    }

    /// True for the "no return" slot of organised scans (Ouster writes x = y = z = 0).
    pub fn is_no_return(&self) -> bool {
        self.x == 0.0 && self.y == 0.0 && self.z == 0.0
    }
}

/// Random access to the points of a scan, whatever their memory layout.
///
/// The preprocessing reads points only through this trait, so a firmware buffer in a sensor
/// driver's own layout (a ROS `PointCloud2`, a KITTI `N x 4` record array) is used in place,
/// without copying it into `[Point]`.
///
/// Contract: `get(i)` returns `Some` for every `i < len()`. A source that breaks it gets its
/// missing points treated as non-finite (skipped and counted, or rejected, by the configured
/// policy), never a panic.
pub trait PointSource {
    /// Number of points.
    fn len(&self) -> usize;

    /// True when the source holds no point.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Point `i`, or `None` when `i >= len()`.
    fn get(&self, i: usize) -> Option<Point>;
}

impl PointSource for [Point] {
    fn len(&self) -> usize {
        <[Point]>::len(self)
    }

    fn get(&self, i: usize) -> Option<Point> {
        <[Point]>::get(self, i).copied()
    }
}

impl<S: PointSource + ?Sized> PointSource for &S {
    fn len(&self) -> usize {
        (**self).len()
    }

    fn get(&self, i: usize) -> Option<Point> {
        (**self).get(i)
    }
}

/// A read-only view of points stored as records of `point_step` bytes with little-endian `f32`
/// x, y and z at given byte offsets: the ROS `sensor_msgs/PointCloud2` layout (`point_step`,
/// `fields[].offset`) of dense clouds. KITTI's 16-byte `(x, y, z, intensity)` records are
/// [`StridedPoints::kitti`].
///
/// Reads go through `f32::from_le_bytes`, so the buffer needs no alignment and no `unsafe` is
/// involved.
#[derive(Clone, Copy, Debug)]
pub struct StridedPoints<'a> {
    bytes: &'a [u8],
    point_step: usize,
    x_offset: usize,
    y_offset: usize,
    z_offset: usize,
    len: usize,
}

impl<'a> StridedPoints<'a> {
    /// A view of `bytes` as `bytes.len() / point_step` records.
    ///
    /// # Errors
    /// [`crate::Error::InvalidConfig`] when `point_step` is 0, when a coordinate (4 bytes at its
    /// offset) does not fit inside one record, or when `bytes.len()` is not a whole number of
    /// records.
    pub fn new(
        bytes: &'a [u8],
        point_step: usize,
        x_offset: usize,
        y_offset: usize,
        z_offset: usize,
    ) -> Result<Self, crate::Error> {
        if point_step == 0 {
            return Err(crate::Error::InvalidConfig {
                what: "point_step must be > 0",
            });
        }
        for off in [x_offset, y_offset, z_offset] {
            match off.checked_add(4) {
                Some(end) if end <= point_step => {}
                _ => {
                    return Err(crate::Error::InvalidConfig {
                        what: "a coordinate offset + 4 exceeds point_step",
                    });
                }
            }
        }
        if !bytes.len().is_multiple_of(point_step) {
            return Err(crate::Error::InvalidConfig {
                what: "point buffer length is not a multiple of point_step",
            });
        }
        Ok(Self {
            bytes,
            point_step,
            x_offset,
            y_offset,
            z_offset,
            len: bytes.len() / point_step,
        })
    }

    /// KITTI / SemanticKITTI / RELLIS-3D `.bin` records: `N x 4` little-endian `f32`
    /// `(x, y, z, intensity)`, 16 bytes each.
    ///
    /// # Errors
    /// [`crate::Error::InvalidConfig`] when `bytes.len()` is not a multiple of 16.
    pub fn kitti(bytes: &'a [u8]) -> Result<Self, crate::Error> {
        Self::new(bytes, 16, 0, 4, 8)
    }

    fn read_f32(&self, at: usize) -> Option<f32> {
        let end = at.checked_add(4)?;
        let b: [u8; 4] = self.bytes.get(at..end)?.try_into().ok()?;
        Some(f32::from_le_bytes(b))
    }
}

impl PointSource for StridedPoints<'_> {
    fn len(&self) -> usize {
        self.len
    }

    fn get(&self, i: usize) -> Option<Point> {
        if i >= self.len {
            return None;
        }
        let base = i.checked_mul(self.point_step)?;
        Some(Point {
            x: self.read_f32(base.checked_add(self.x_offset)?)?,
            y: self.read_f32(base.checked_add(self.y_offset)?)?,
            z: self.read_f32(base.checked_add(self.z_offset)?)?,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn strided_reads_kitti_records() {
        let mut bytes = [0u8; 32];
        for (k, v) in [1.0f32, -2.0, 3.5, 9.0, -0.25, 0.5, 7.0, 1.0]
            .iter()
            .enumerate()
        {
            bytes[k * 4..k * 4 + 4].copy_from_slice(&v.to_le_bytes());
        }
        let s = StridedPoints::kitti(&bytes).unwrap();
        assert_eq!(s.len(), 2);
        assert_eq!(s.get(0), Some(Point::new(1.0, -2.0, 3.5)));
        assert_eq!(s.get(1), Some(Point::new(-0.25, 0.5, 7.0)));
        assert_eq!(s.get(2), None);
    }

    #[test]
    fn strided_rejects_bad_layouts() {
        let bytes = [0u8; 30];
        assert!(StridedPoints::new(&bytes, 0, 0, 4, 8).is_err());
        assert!(StridedPoints::new(&bytes, 10, 0, 4, 8).is_err()); // z at 8..12 > 10
        assert!(StridedPoints::kitti(&bytes).is_err()); // 30 % 16 != 0
        assert!(StridedPoints::new(&bytes, 15, 0, 4, 8).is_ok());
        assert!(StridedPoints::new(&bytes, 12, usize::MAX, 4, 8).is_err());
    }

    #[test]
    fn slices_are_sources() {
        let pts = [Point::new(1.0, 2.0, 3.0)];
        let s: &[Point] = &pts;
        assert_eq!(PointSource::len(&s), 1);
        assert_eq!(PointSource::get(&s, 0), Some(pts[0]));
        assert_eq!(PointSource::get(&s, 1), None);
    }
}
