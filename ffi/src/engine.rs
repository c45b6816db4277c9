//! The engine's logic in safe Rust: initialising the arena header, and one features run.
//!
//! `abi.rs` turns the C pointers into the slices these functions take; everything here is
//! checked, safe code. Outputs are written only at the very end of a successful run.
#![forbid(unsafe_code)]

use trav_core::Point;
use trav_core::point::{PointSource, StridedPoints};
use trav_core::preprocess::preprocess;
use trav_core::voxel::voxelize;

use crate::status::trav_status;
use crate::types::{TRAV_LEVELS, trav_capacities, trav_points, trav_run_stats, trav_settings};
use crate::workspace::{self, HEADER_BYTES, HEADER_WORDS, Lens, MAGIC, word};

/// The header words of `arena` (its first [`HEADER_BYTES`]).
fn header(arena: &[u8]) -> Result<&[u64], trav_status> {
    let head = arena
        .get(..HEADER_BYTES)
        .ok_or(trav_status::ErrInvalidArgument)?;
    bytemuck::try_cast_slice(head).map_err(|_| trav_status::ErrInvalidArgument)
}

/// Writes the header of a fresh engine into `arena` (already checked: aligned, at least
/// `workspace::bytes(caps)` long, capacities and settings valid).
pub fn write_header(
    arena: &mut [u8],
    caps: &trav_capacities,
    settings: &trav_settings,
    len: usize,
) -> Result<(), trav_status> {
    let head = arena
        .get_mut(..HEADER_BYTES)
        .ok_or(trav_status::ErrInternal)?;
    let w: &mut [u64] = bytemuck::try_cast_slice_mut(head).map_err(|_| trav_status::ErrInternal)?;
    let mut words = [0u64; HEADER_WORDS];
    words[word::MAGIC] = MAGIC;
    words[word::ABI] = u64::from(crate::ABI_VERSION);
    words[word::LEN] = len as u64;
    words[word::MAX_POINTS] = u64::from(caps.max_points);
    words[word::MAX_CELLS] = u64::from(caps.max_cells);
    words[word::MAX_VOXELS] = u64::from(caps.max_voxels);
    words[word::CROP_RADIUS] = settings.crop_radius.to_bits();
    words[word::CELL_SIZE] = settings.cell_size.to_bits();
    words[word::NORMAL_RADIUS] = settings.normal_radius.to_bits();
    words[word::VOXEL_SIZE] = settings.voxel_size.to_bits();
    words[word::MAX_NN] = u64::from(settings.max_nn);
    words[word::NORMAL_SEARCH] = u64::from(settings.normal_search);
    words[word::NON_FINITE] = u64::from(settings.non_finite_policy);
    words[word::THRESHOLD] = u64::from(settings.threshold_override.to_bits());
    w.copy_from_slice(&words);
    Ok(())
}

/// The arena length recorded in an engine's header, after checking its magic and version.
///
/// # Errors
/// `ERR_INVALID_ARGUMENT` when `head` is not the header of an initialised engine.
pub fn arena_len(head: &[u8]) -> Result<usize, trav_status> {
    let w = header(head)?;
    if w.get(word::MAGIC) != Some(&MAGIC)
        || w.get(word::ABI) != Some(&u64::from(crate::ABI_VERSION))
    {
        return Err(trav_status::ErrInvalidArgument);
    }
    let len = w
        .get(word::LEN)
        .copied()
        .ok_or(trav_status::ErrInvalidArgument)?;
    usize::try_from(len).map_err(|_| trav_status::ErrInvalidArgument)
}

fn u32_word(w: &[u64], i: usize) -> Result<u32, trav_status> {
    let v = w.get(i).copied().ok_or(trav_status::ErrInvalidArgument)?;
    u32::try_from(v).map_err(|_| trav_status::ErrInvalidArgument)
}

fn f64_word(w: &[u64], i: usize) -> Result<f64, trav_status> {
    w.get(i)
        .copied()
        .map(f64::from_bits)
        .ok_or(trav_status::ErrInvalidArgument)
}

/// Capacities and settings back from the header (re-validated: a corrupted header is an
/// invalid argument, not undefined behaviour).
pub fn read_header(arena: &[u8]) -> Result<(trav_capacities, trav_settings), trav_status> {
    let len = arena_len(arena)?;
    let w = header(arena)?;
    let caps = trav_capacities {
        max_points: u32_word(w, word::MAX_POINTS)?,
        max_cells: u32_word(w, word::MAX_CELLS)?,
        max_voxels: u32_word(w, word::MAX_VOXELS)?,
    };
    let settings = trav_settings {
        crop_radius: f64_word(w, word::CROP_RADIUS)?,
        cell_size: f64_word(w, word::CELL_SIZE)?,
        normal_radius: f64_word(w, word::NORMAL_RADIUS)?,
        voxel_size: f64_word(w, word::VOXEL_SIZE)?,
        max_nn: u32_word(w, word::MAX_NN)?,
        normal_search: u32_word(w, word::NORMAL_SEARCH)?,
        non_finite_policy: u32_word(w, word::NON_FINITE)?,
        threshold_override: f32::from_bits(u32_word(w, word::THRESHOLD)?),
        reserved: [0; 4],
    };
    if workspace::bytes(&caps) != Some(len) || arena.len() < len {
        return Err(trav_status::ErrInvalidArgument);
    }
    Ok((caps, settings))
}

/// One preprocessing + voxelisation run over the engine in `arena` (the whole arena, header
/// first), the points in `bytes` (laid out as `layout` says, `layout.byte_len()` checked by
/// the caller), the features into `out` (`2 * count` floats, written only on success).
///
/// Order of checks: the engine header, the point capacity (`ERR_CAPACITY`), the output length
/// (`ERR_BUFFER_TOO_SMALL`), then the core's own errors.
pub fn features(
    arena: &mut [u8],
    bytes: &[u8],
    layout: &trav_points,
    out: &mut [f32],
) -> Result<trav_run_stats, trav_status> {
    let (caps, settings) = read_header(arena)?;
    let config = settings.to_config()?;
    let n = layout.count;
    if n > caps.max_points as usize {
        return Err(trav_status::ErrCapacity);
    }
    let needed = n.checked_mul(2).ok_or(trav_status::ErrBufferTooSmall)?;
    if out.len() < needed {
        return Err(trav_status::ErrBufferTooSmall);
    }
    let source = StridedPoints::new(
        bytes,
        layout.point_step,
        layout.x_offset,
        layout.y_offset,
        layout.z_offset,
    )
    .map_err(trav_status::from)?;
    if source.len() != n {
        return Err(trav_status::ErrInternal);
    }
    let body = arena
        .get_mut(HEADER_BYTES..)
        .ok_or(trav_status::ErrInternal)?;
    let (mut pre, rest) = workspace::carve(body, &Lens::new(&caps))?.split();
    let feats = rest.features.get_mut(..n).ok_or(trav_status::ErrInternal)?;
    let ps = preprocess(&source, &config, &mut pre, feats)?;

    let pts = rest.points.get_mut(..n).ok_or(trav_status::ErrInternal)?;
    for (i, p) in pts.iter_mut().enumerate() {
        // A missing point cannot happen (i < len); NaN keeps it out of the voxels.
        *p = source
            .get(i)
            .unwrap_or(Point::new(f32::NAN, f32::NAN, f32::NAN));
    }
    let p2v_len = rest.voxels.point_to_voxel.len();
    let vs = voxelize(pts, feats, settings.voxel_size, rest.voxels)?;
    if p2v_len < n || vs.voxelised != ps.kept {
        return Err(trav_status::ErrInternal);
    }

    let mut voxels = [0u32; TRAV_LEVELS];
    voxels[0] = vs.voxels;
    let stats = trav_run_stats {
        points_in: ps.input,
        points_used: ps.kept,
        dropped_non_finite: ps.dropped_non_finite,
        dropped_no_return: ps.dropped_no_return,
        dropped_outside_crop: ps.dropped_outside_crop,
        cells: ps.cells,
        degenerate_cells: ps.degenerate_cells.saturating_add(ps.non_finite_normals),
        voxels,
        points_traversable: 0,
        threshold: 0.0,
        reserved: [0; 4],
    };
    let dst = out.get_mut(..needed).ok_or(trav_status::ErrInternal)?;
    dst.copy_from_slice(bytemuck::cast_slice(feats));
    Ok(stats)
}
