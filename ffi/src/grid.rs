//! The occupancy grid through the C ABI: `trav_grid_settings` / `trav_grid_stats` and the
//! safe logic of `trav_occupancy_grid` (`trav_core::grid` over the caller's points and the
//! per-point outputs of `trav_engine_run`). Stateless: no engine, no workspace.
#![forbid(unsafe_code)]

use trav_core::grid::{GridConfig, occupancy as core_occupancy};

use crate::status::trav_status;
use crate::types::trav_points;

/// Geometry of an occupancy grid (`nav_msgs/OccupancyGrid`): `width` x `height` cells of
/// `resolution` metres, cell (0, 0) at (`origin_x`, `origin_y`), rows along +y, stored
/// row-major. Start from `trav_grid_settings_default()`.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct trav_grid_settings {
    /// Cell edge, metres (finite, > 0). Default 0.2.
    pub resolution: f32,
    /// Cells along x, 1..=4096. Default 460 (92 m: the 45 m crop and a margin).
    pub width: u32,
    /// Cells along y, 1..=4096. Default 460.
    pub height: u32,
    /// x of the grid's lower-left corner, metres, sensor frame. Default -46 (centred).
    pub origin_x: f32,
    /// y of the grid's lower-left corner, metres. Default -46.
    pub origin_y: f32,
    /// Points with z above this (metres, sensor frame) are left out: overhangs. Default
    /// `INFINITY` (keep all).
    pub max_z: f32,
    /// Must be zero.
    pub reserved: [u32; 4],
}

impl trav_grid_settings {
    /// 0.2 m cells, 460 x 460 centred on the sensor, every height kept.
    pub const DEFAULT: Self = Self {
        resolution: 0.2,
        width: 460,
        height: 460,
        origin_x: -46.0,
        origin_y: -46.0,
        max_z: f32::INFINITY,
        reserved: [0; 4],
    };

    fn to_config(self) -> Result<GridConfig, trav_status> {
        if self.reserved != [0; 4] {
            return Err(trav_status::ErrInvalidArgument);
        }
        let c = GridConfig {
            resolution: self.resolution,
            width: self.width,
            height: self.height,
            origin_x: self.origin_x,
            origin_y: self.origin_y,
            max_z: self.max_z,
        };
        c.validate().map_err(|_| trav_status::ErrInvalidArgument)?;
        Ok(c)
    }
}

/// What went into a grid. Every input point is in exactly one of the first four counts.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct trav_grid_stats {
    /// Points that set a cell.
    pub used: u32,
    /// Points `trav_engine_run` dropped (label 255).
    pub dropped: u32,
    /// Points above `max_z`.
    pub above: u32,
    /// Points outside the grid's area.
    pub outside: u32,
    /// Cells with a value (not -1).
    pub known_cells: u32,
    /// Zero.
    pub reserved: [u32; 3],
}

/// The grid of `count` points (`bytes` laid out as `layout` says, `layout.byte_len()`
/// checked by the caller) with their `probs` and `labels`, into `out`.
///
/// Order of checks: the settings (`ERR_INVALID_ARGUMENT`), the grid length
/// (`ERR_BUFFER_TOO_SMALL`), the point layout.
pub fn occupancy(
    bytes: &[u8],
    layout: &trav_points,
    probs: &[u8],
    labels: &[u8],
    settings: &trav_grid_settings,
    out: &mut [i8],
) -> Result<trav_grid_stats, trav_status> {
    let c = settings.to_config()?;
    if out.len() < c.cells() {
        return Err(trav_status::ErrBufferTooSmall);
    }
    let source = layout.source(bytes)?;
    let st = core_occupancy(&source, probs, labels, &c, out).map_err(trav_status::from)?;
    Ok(trav_grid_stats {
        used: st.used,
        dropped: st.dropped,
        above: st.above,
        outside: st.outside,
        known_cells: st.known_cells,
        reserved: [0; 3],
    })
}
