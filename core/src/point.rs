//! The input point type shared by every stage and by the C ABI.
//!
//! This module only defines the layout; it does not validate points (that is
//! [`crate::preprocess::crop`]'s job).

/// One LiDAR return in the sensor frame, metres. `repr(C)` so firmware buffers can be viewed
/// as `&[Point]` when their stride is 12 bytes.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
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
