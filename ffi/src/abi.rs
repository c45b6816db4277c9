//! The `extern "C"` functions: the only module with `unsafe`.
//!
//! Each function NULL-checks its pointers, turns them into references or slices (the only
//! unsafe operations: `read_unaligned` / `write_unaligned` of small structs,
//! `slice::from_raw_parts(_mut)` and one typed cast of arena bytes, `cast_plain`), calls the
//! safe logic in [`crate::engine`], and writes outputs only when that returns `Ok`.
//!
//! Common safety contract of the pointer arguments (what C must guarantee): a non-NULL
//! pointer points to memory valid for the documented length, input memory is not written
//! by anyone during the call, output memory is not read or written by anyone else during the
//! call, and no input or output overlaps the engine's workspace.
#![allow(unsafe_code)]

use core::ffi::{c_char, c_void};

use crate::engine;
use crate::grid::{trav_grid_settings, trav_grid_stats};
use crate::status::{self, trav_status};
use crate::types::{
    TRAV_WORKSPACE_ALIGN, trav_capacities, trav_engine, trav_level_capacities, trav_model_info,
    trav_overflow, trav_points, trav_run_stats, trav_settings,
};
use crate::workspace::{self, HEADER_BYTES};

/// Types every initialised bit pattern of which is a valid value: integers and floats only,
/// no references, no enums, no `bool`.
///
/// # Safety
/// Implement it only for such types.
pub(crate) unsafe trait Plain: Copy {}

// SAFETY: `repr(C)` struct of three `u32`.
unsafe impl Plain for trav_core::voxel::Slot {}
// SAFETY: `repr(C)` struct of three `i32`.
unsafe impl Plain for trav_core::voxel::VoxelCoord {}
// SAFETY: `repr(C)` struct of three `f32`.
unsafe impl Plain for trav_core::Point {}
// SAFETY: a struct of one `f64` and two `u32` (Rust layout: fields at distinct offsets, any
// padding byte is ignored), so any initialised bytes of its size form a valid value.
unsafe impl Plain for trav_core::preprocess::Neighbour {}

const _: () = assert!(core::mem::size_of::<trav_core::preprocess::Neighbour>() == 16);
const _: () = assert!(core::mem::align_of::<trav_core::preprocess::Neighbour>() <= 16);
const _: () = assert!(core::mem::size_of::<trav_core::voxel::Slot>() == 12);

/// `bytes` as a slice of `T`, or `None` when it is misaligned for `T` or not a whole number of
/// `T`s.
pub(crate) fn cast_plain<T: Plain>(bytes: &mut [u8]) -> Option<&mut [T]> {
    let size = core::mem::size_of::<T>();
    if size == 0
        || !bytes.len().is_multiple_of(size)
        || bytes.as_ptr().align_offset(align_of::<T>()) != 0
    {
        return None;
    }
    let n = bytes.len() / size;
    // SAFETY: the pointer is aligned for `T` (checked), `n * size_of::<T>()` bytes from it lie
    // inside `bytes`, which is initialised (`u8`s) and exclusively borrowed for the returned
    // lifetime; `T: Plain` makes every initialised bit pattern a valid `T`.
    Some(unsafe { core::slice::from_raw_parts_mut(bytes.as_mut_ptr().cast::<T>(), n) })
}

/// Reads `*p` (any alignment), or `ERR_NULL`.
///
/// # Safety
/// A non-NULL `p` points to a readable, initialised `T`.
unsafe fn read_in<T: Copy>(p: *const T) -> Result<T, trav_status> {
    if p.is_null() {
        return Err(trav_status::ErrNull);
    }
    // SAFETY: non-NULL and readable per this function's contract; unaligned reads are fine.
    Ok(unsafe { p.read_unaligned() })
}

/// The point layout and the bytes of its records.
///
/// # Safety
/// A non-NULL `points` points to a readable `trav_points` whose `data` holds
/// `count * point_step` readable bytes, not written while the slice lives.
///
/// # Errors
/// `ERR_NULL` (`points` NULL), then `trav_points::byte_len`'s.
unsafe fn scan_in<'a>(points: *const trav_points) -> Result<(trav_points, &'a [u8]), trav_status> {
    // SAFETY: forwarded contract of this function.
    let layout = unsafe { read_in(points) }?;
    let byte_len = layout.byte_len()?;
    // SAFETY: `data` is non-NULL (checked by `byte_len`) and holds `count * point_step =
    // byte_len <= isize::MAX` readable bytes (contract), not written during the call.
    let bytes = unsafe { core::slice::from_raw_parts(layout.data.cast::<u8>(), byte_len) };
    Ok((layout, bytes))
}

/// The status of a call's result, writing its statistics to a non-NULL `stats_out` on
/// success only.
///
/// # Safety
/// A non-NULL `stats_out` points to a writable `T`.
unsafe fn finish<T>(result: Result<T, trav_status>, stats_out: *mut T) -> trav_status {
    match result {
        Ok(stats) => {
            if !stats_out.is_null() {
                // SAFETY: non-NULL and writable (contract); unaligned writes are fine.
                unsafe { stats_out.write_unaligned(stats) };
            }
            trav_status::Ok
        }
        Err(e) => e,
    }
}

/// Whether the byte ranges `[a, a + a_len)` and `[b, b + b_len)` share a byte (addresses
/// only: nothing is read).
fn overlaps<A, B>(a: *const A, a_len: usize, b: *const B, b_len: usize) -> bool {
    let (a, b) = (a as usize, b as usize);
    a_len != 0 && b_len != 0 && a < b.saturating_add(b_len) && b < a.saturating_add(a_len)
}

/// Whether any two of the given `(address, bytes)` ranges overlap (NULL ranges skipped).
fn any_overlap(ranges: &[(usize, usize)]) -> bool {
    ranges.iter().enumerate().any(|(i, &(a, al))| {
        a != 0
            && ranges
                .iter()
                .skip(i + 1)
                .any(|&(b, bl)| b != 0 && overlaps(a as *const u8, al, b as *const u8, bl))
    })
}

/// The whole arena of an initialised engine, after checking its header.
///
/// # Safety
/// A non-NULL `engine` came from `trav_engine_init`, and its workspace is still valid and not
/// otherwise borrowed.
unsafe fn arena<'a>(engine: *mut trav_engine) -> Result<&'a mut [u8], trav_status> {
    if engine.is_null() {
        return Err(trav_status::ErrNull);
    }
    let base = engine.cast::<u8>();
    if base.align_offset(TRAV_WORKSPACE_ALIGN) != 0 {
        return Err(trav_status::ErrInvalidArgument);
    }
    let len = {
        // SAFETY: an engine's workspace starts with its `HEADER_BYTES`-byte header
        // (initialised by `trav_engine_init`); this shared borrow ends with the block.
        let head = unsafe { core::slice::from_raw_parts(base.cast_const(), HEADER_BYTES) };
        engine::arena_len(head)?
    };
    if len < HEADER_BYTES || isize::try_from(len).is_err() {
        return Err(trav_status::ErrInvalidArgument);
    }
    // SAFETY: `trav_engine_init` checked that the workspace holds `len` bytes (recorded in the
    // header), zeroed them, and the caller keeps them valid and unaliased during the call.
    Ok(unsafe { core::slice::from_raw_parts_mut(base, len) })
}

/// The string describing a status code. Any `int32_t` is accepted: a value no code has gets
/// "unknown trav_status code". The string is static; never free it.
#[unsafe(no_mangle)]
pub extern "C" fn trav_status_str(status: i32) -> *const c_char {
    status::describe(status).as_ptr()
}

/// The ABI version of the library, `(major << 16) | minor`; compare it with the header's
/// `TRAV_ABI_VERSION` at start-up (same major, library minor >= header minor).
#[unsafe(no_mangle)]
pub extern "C" fn trav_abi_version() -> u32 {
    crate::ABI_VERSION
}

/// The default settings: the authors' final code (45 m crop, 3 cm cells, hybrid normals over
/// 0.15 m / 40 neighbours, NaN points skipped, the model's voxel size, the model's own threshold).
#[unsafe(no_mangle)]
pub extern "C" fn trav_settings_default() -> trav_settings {
    trav_settings::DEFAULT
}

/// Bytes of workspace `trav_engine_init` needs for `capacities` (a multiple of
/// `TRAV_WORKSPACE_ALIGN`), every coarse level sized like level 0: the same as
/// `trav_workspace_size_levels(capacities, NULL)`. Returns 0 when `capacities` is NULL, when a
/// capacity is 0 or above `TRAV_MAX_CAPACITY` (`UINT32_MAX - 4`), or when the size does not
/// fit in `size_t` (`PTRDIFF_MAX`).
///
/// # Safety
/// A non-NULL `capacities` points to a readable `trav_capacities`.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn trav_workspace_size(capacities: *const trav_capacities) -> usize {
    // SAFETY: forwarded contract of this function; NULL levels are the default.
    unsafe { trav_workspace_size_levels(capacities, core::ptr::null()) }
}

/// Bytes of workspace `trav_engine_init_levels` needs for `capacities` and the coarse levels'
/// voxel capacities `levels` (NULL: every coarse level sized like the finer one). Returns 0
/// as `trav_workspace_size` does, and when a `levels` capacity is above `TRAV_MAX_CAPACITY`
/// or its `reserved` is not zero. (ABI 2.2.)
///
/// # Safety
/// A non-NULL `capacities` points to a readable `trav_capacities`, a non-NULL `levels` to a
/// readable `trav_level_capacities`.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn trav_workspace_size_levels(
    capacities: *const trav_capacities,
    levels: *const trav_level_capacities,
) -> usize {
    // SAFETY: forwarded contract of this function.
    let (caps, levels) = match unsafe { (read_in(capacities), read_levels(levels)) } {
        (Ok(c), Ok(l)) => (c, l),
        _ => return 0,
    };
    workspace::bytes_levels(&caps, &levels).unwrap_or(0)
}

/// `*levels`, or the default for NULL.
///
/// # Safety
/// A non-NULL `levels` points to a readable `trav_level_capacities`.
unsafe fn read_levels(
    levels: *const trav_level_capacities,
) -> Result<trav_level_capacities, trav_status> {
    if levels.is_null() {
        return Ok(trav_level_capacities::DERIVED);
    }
    // SAFETY: forwarded contract of this function.
    unsafe { read_in(levels) }
}

/// Initialises an engine in the caller's workspace `mem` of `mem_len` bytes and writes its
/// handle (equal to `mem`) to `*engine_out`; every coarse level is sized like level 0 (the
/// same as `trav_engine_init_levels` with NULL `levels`).
///
/// `mem` must be aligned to `TRAV_WORKSPACE_ALIGN` and at least
/// `trav_workspace_size(capacities)` bytes long; that many bytes are zeroed and then owned by
/// the engine until the caller reuses the memory (there is nothing to free). `capacities` and
/// `settings` are copied.
///
/// Errors, in the order checked (nothing is written on error, not even `mem`):
/// `ERR_NULL` (any pointer NULL), `ERR_WORKSPACE_MISALIGNED`, `ERR_INVALID_ARGUMENT` (a
/// capacity or setting out of range), `ERR_WORKSPACE_TOO_SMALL`.
///
/// The engine holds no pointer into its workspace: a byte copy of it at another (aligned)
/// address is the same engine. A second `trav_engine_init` over memory that overlaps an
/// engine's header ends that engine: its handle then gets `ERR_INVALID_ARGUMENT` (unless the
/// second engine starts at the same address, when the two handles are the same).
///
/// # Safety
/// Non-NULL pointers point to valid memory: `mem` to `mem_len` writable bytes, `capacities`
/// and `settings` to readable structs, `engine_out` to a writable pointer.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn trav_engine_init(
    mem: *mut c_void,
    mem_len: usize,
    capacities: *const trav_capacities,
    settings: *const trav_settings,
    engine_out: *mut *mut trav_engine,
) -> trav_status {
    // SAFETY: forwarded contract of this function; NULL levels are the default.
    unsafe {
        trav_engine_init_levels(
            mem,
            mem_len,
            capacities,
            core::ptr::null(),
            settings,
            engine_out,
        )
    }
}

/// `trav_engine_init` with the coarse levels' voxel capacities `levels` (NULL: every coarse
/// level sized like the finer one); `mem_len` must be at least
/// `trav_workspace_size_levels(capacities, levels)`. A scan with more voxels at a level than
/// `levels` allows fails `trav_engine_run` with `ERR_CAPACITY` (and
/// `trav_engine_last_overflow` names the level). (ABI 2.2.)
///
/// Errors as `trav_engine_init`'s; `ERR_INVALID_ARGUMENT` also for a `levels` capacity above
/// `TRAV_MAX_CAPACITY` or a non-zero `reserved`.
///
/// # Safety
/// As `trav_engine_init`; a non-NULL `levels` points to a readable `trav_level_capacities`.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn trav_engine_init_levels(
    mem: *mut c_void,
    mem_len: usize,
    capacities: *const trav_capacities,
    levels: *const trav_level_capacities,
    settings: *const trav_settings,
    engine_out: *mut *mut trav_engine,
) -> trav_status {
    if mem.is_null() || engine_out.is_null() {
        return trav_status::ErrNull;
    }
    // SAFETY: forwarded contract of this function.
    let (caps, levels, settings) =
        match unsafe { (read_in(capacities), read_levels(levels), read_in(settings)) } {
            (Ok(c), Ok(l), Ok(s)) => (c, l, s),
            _ => return trav_status::ErrNull,
        };
    if mem.align_offset(TRAV_WORKSPACE_ALIGN) != 0 {
        return trav_status::ErrWorkspaceMisaligned;
    }
    if caps.validate().is_err() || levels.validate().is_err() || settings.to_config().is_err() {
        return trav_status::ErrInvalidArgument;
    }
    if let Err(e) = settings.kernels() {
        return e;
    }
    let Some(needed) = workspace::bytes_levels(&caps, &levels) else {
        return trav_status::ErrInvalidArgument;
    };
    if mem_len < needed {
        return trav_status::ErrWorkspaceTooSmall;
    }
    let base = mem.cast::<u8>();
    // SAFETY: `mem` is valid for `mem_len >= needed` writable bytes (contract); zeroing them
    // makes every byte initialised before a slice is formed over them.
    unsafe { core::ptr::write_bytes(base, 0, needed) };
    // SAFETY: as above; the bytes are initialised and not otherwise borrowed during this call.
    let arena = unsafe { core::slice::from_raw_parts_mut(base, needed) };
    if let Err(e) = engine::write_header(arena, &caps, &levels, &settings, needed) {
        return e;
    }
    // SAFETY: `engine_out` is non-NULL and writable (contract); unaligned writes are fine.
    unsafe { engine_out.write_unaligned(mem.cast::<trav_engine>()) };
    trav_status::Ok
}

/// Runs the preprocessing (crop, 3 cm down-sample, normals, features) and the level-0
/// voxelisation on one scan.
///
/// On success writes `2 * points->count` floats to `features_out`, the features `(n_z, Z)` of
/// every input point in input order (NaN in both for a dropped point), and, when `stats_out`
/// is not NULL, the statistics. `features_len` counts floats. On error nothing is written.
///
/// Errors, in the order checked: `ERR_NULL` (`engine`, `points` or `features_out` NULL),
/// `ERR_INVALID_ARGUMENT` (`engine` is not an initialised engine, `features_out` is not
/// `float`-aligned), `ERR_EMPTY_SCAN`, `ERR_NULL` (`points->data` NULL),
/// `ERR_INVALID_ARGUMENT` (the point layout; `features_out` or `stats_out` overlapping the
/// points, the workspace or each other), `ERR_CAPACITY` (more than `max_points`),
/// `ERR_BUFFER_TOO_SMALL`, then what the scan yields: `ERR_NON_FINITE` (reject policy),
/// `ERR_NOTHING_IN_CROP`, `ERR_FLAT_SCAN`, `ERR_CAPACITY` (cells, voxels),
/// `ERR_INVALID_ARGUMENT` (a coordinate beyond the voxel key range).
///
/// # Safety
/// `engine` came from `trav_engine_init` and its workspace is valid; `points` points to a
/// readable `trav_points` whose `data` holds `count * point_step` readable bytes;
/// `features_out` points to `features_len` writable floats; a non-NULL `stats_out` points to a
/// writable `trav_run_stats`; none of them overlaps another or the workspace.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn trav_engine_features(
    engine: *mut trav_engine,
    points: *const trav_points,
    features_out: *mut f32,
    features_len: usize,
    stats_out: *mut trav_run_stats,
) -> trav_status {
    if engine.is_null() || points.is_null() || features_out.is_null() {
        return trav_status::ErrNull;
    }
    // SAFETY: forwarded contract of this function.
    let arena = match unsafe { arena(engine) } {
        Ok(a) => a,
        Err(e) => return e,
    };
    engine::note_overflow(arena, trav_overflow::NONE);
    if !features_out.is_aligned() || features_len > isize::MAX as usize / 4 {
        return trav_status::ErrInvalidArgument;
    }
    // SAFETY: forwarded contract of this function.
    let (layout, bytes) = match unsafe { scan_in(points) } {
        Ok(x) => x,
        Err(e) => return e,
    };
    let ranges = [
        (arena.as_ptr() as usize, arena.len()),
        (bytes.as_ptr() as usize, bytes.len()),
        (features_out as usize, features_len.saturating_mul(4)),
        (stats_out as usize, core::mem::size_of::<trav_run_stats>()),
    ];
    if any_overlap(&ranges) {
        return trav_status::ErrInvalidArgument;
    }
    // SAFETY: `features_out` is non-NULL, `float`-aligned (checked), holds `features_len`
    // writable floats (contract, and `features_len * 4 <= isize::MAX`), unaliased (checked
    // against the workspace, the points and `stats_out`).
    let out = unsafe { core::slice::from_raw_parts_mut(features_out, features_len) };
    // SAFETY: forwarded contract of this function (a non-NULL `stats_out` is writable).
    unsafe { finish(engine::features(arena, bytes, &layout, out), stats_out) }
}

/// Runs preprocessing, voxelisation and the compiled-in int8 network on one scan.
///
/// On success writes, for every input point in input order, its u8 probability (0 for a
/// dropped point) to `prob_out` and its label (1 traversable, 0 not, 255 dropped) to
/// `label_out`, `points->count` bytes each; either pointer may be NULL (that output is not
/// wanted), but not both. A point is traversable when its u8 probability is at least the
/// threshold (`trav_settings.threshold_override` as `round(255 * p)`, else the model's).
/// When `stats_out` is not NULL it receives the statistics, all five voxel levels,
/// `points_traversable` and `threshold` included. On error nothing is written.
///
/// Errors, in the order checked: `ERR_NULL` (`engine` or `points` NULL, or both outputs
/// NULL), `ERR_INVALID_ARGUMENT` (`engine` is not an initialised engine, a length above
/// `PTRDIFF_MAX`), `ERR_EMPTY_SCAN`, `ERR_NULL` (`points->data` NULL), `ERR_INVALID_ARGUMENT`
/// (the point layout; an output or `stats_out` overlapping the points, the workspace or
/// another output; `trav_settings.voxel_size` other than the model's), `ERR_CAPACITY`
/// (more than `max_points`), `ERR_BUFFER_TOO_SMALL` (a non-NULL output shorter than
/// `points->count`), `ERR_MODEL_UNAVAILABLE` (the compiled-in model fails validation), then
/// what the scan yields: `ERR_NON_FINITE` (reject policy), `ERR_NOTHING_IN_CROP`,
/// `ERR_FLAT_SCAN`, `ERR_CAPACITY` (cells, voxels at any level), `ERR_INVALID_ARGUMENT` (a
/// coordinate beyond the voxel key range).
///
/// # Safety
/// `engine` came from `trav_engine_init` and its workspace is valid; `points` points to a
/// readable `trav_points` whose `data` holds `count * point_step` readable bytes; a non-NULL
/// `prob_out` / `label_out` points to `prob_len` / `label_len` writable bytes; a non-NULL
/// `stats_out` points to a writable `trav_run_stats`; none of them overlaps another or the
/// workspace.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn trav_engine_run(
    engine: *mut trav_engine,
    points: *const trav_points,
    prob_out: *mut u8,
    prob_len: usize,
    label_out: *mut u8,
    label_len: usize,
    stats_out: *mut trav_run_stats,
) -> trav_status {
    // SAFETY: forwarded contract of this function.
    unsafe {
        engine_run_in(
            engine,
            points,
            Some((prob_out, prob_len, label_out, label_len)),
            stats_out,
            None,
        )
    }
}

/// `trav_engine_run` with `model` in place of the compiled-in network: the same pointer,
/// layout, overlap and capacity checks, carving and statistics. Host builds only (the
/// `host` feature, never in the C libraries): the `*_geometry` fuzz targets run the C
/// boundary on a tiny MinkUNet with it (milliseconds a run). The arena (sized by
/// `trav_workspace_size` for the compiled-in model) must also hold `model`'s network,
/// else `ERR_BUFFER_TOO_SMALL`; `voxel_size` must still be the compiled-in model's.
///
/// # Safety
/// As `trav_engine_run`.
#[cfg(feature = "host")]
#[allow(clippy::too_many_arguments)]
pub unsafe fn engine_run_with_model(
    engine: *mut trav_engine,
    points: *const trav_points,
    prob_out: *mut u8,
    prob_len: usize,
    label_out: *mut u8,
    label_len: usize,
    stats_out: *mut trav_run_stats,
    model: &trav_core::model::QuantizedModel<'_>,
) -> trav_status {
    // SAFETY: forwarded contract of this function.
    unsafe {
        engine_run_in(
            engine,
            points,
            Some((prob_out, prob_len, label_out, label_len)),
            stats_out,
            Some(model),
        )
    }
}

/// Runs everything `trav_engine_run` does before the network on one scan: preprocessing,
/// voxelisation, all five voxel levels and every kernel map, with the same capacity checks
/// (ABI 2.5). When `stats_out` is not NULL it receives the statistics `trav_engine_run`
/// would report, all five voxel levels included, with `points_traversable`, `threshold` and
/// `isa` 0 (no network ran). `TRAV_STATUS_OK` means the scan fits the engine's capacities:
/// `trav_engine_run` on it fails only for its outputs. A dry run for sizing capacities from
/// recorded scans, and a fast check of a scan, at a small share of a run's time. On error
/// nothing is written; a capacity error is named by `trav_engine_last_overflow`.
///
/// Errors, in the order checked: `ERR_NULL` (`engine` or `points` NULL),
/// `ERR_INVALID_ARGUMENT` (`engine` is not an initialised engine), `ERR_EMPTY_SCAN`,
/// `ERR_NULL` (`points->data` NULL), `ERR_INVALID_ARGUMENT` (the point layout; `stats_out`
/// overlapping the points or the workspace; `trav_settings.voxel_size` other than the
/// model's), `ERR_CAPACITY` (more than `max_points`), `ERR_MODEL_UNAVAILABLE`, then what
/// the scan yields, as `trav_engine_run`.
///
/// # Safety
/// `engine` came from `trav_engine_init` and its workspace is valid; `points` points to a
/// readable `trav_points` whose `data` holds `count * point_step` readable bytes; a non-NULL
/// `stats_out` points to a writable `trav_run_stats`; none of them overlaps another or the
/// workspace.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn trav_engine_geometry(
    engine: *mut trav_engine,
    points: *const trav_points,
    stats_out: *mut trav_run_stats,
) -> trav_status {
    // SAFETY: forwarded contract of this function.
    unsafe { engine_run_in(engine, points, None, stats_out, None) }
}

/// `trav_engine_geometry` with `model` in place of the compiled-in network, as
/// [`engine_run_with_model`] is `trav_engine_run`'s (host builds only).
///
/// # Safety
/// As `trav_engine_geometry`.
#[cfg(feature = "host")]
pub unsafe fn engine_geometry_with_model(
    engine: *mut trav_engine,
    points: *const trav_points,
    stats_out: *mut trav_run_stats,
    model: &trav_core::model::QuantizedModel<'_>,
) -> trav_status {
    // SAFETY: forwarded contract of this function.
    unsafe { engine_run_in(engine, points, None, stats_out, Some(model)) }
}

/// A run's output pointers and lengths: probabilities, then labels.
type Outputs = (*mut u8, usize, *mut u8, usize);

/// The body of `trav_engine_run` (`outputs` given) and `trav_engine_geometry` (`None`) over
/// `model` (`None`: the compiled-in one).
///
/// # Safety
/// As `trav_engine_run`.
unsafe fn engine_run_in(
    engine: *mut trav_engine,
    points: *const trav_points,
    outputs: Option<Outputs>,
    stats_out: *mut trav_run_stats,
    model: Option<&trav_core::model::QuantizedModel<'_>>,
) -> trav_status {
    let no_output = outputs.is_some_and(|(p, _, l, _)| p.is_null() && l.is_null());
    if engine.is_null() || points.is_null() || no_output {
        return trav_status::ErrNull;
    }
    // SAFETY: forwarded contract of this function.
    let arena = match unsafe { arena(engine) } {
        Ok(a) => a,
        Err(e) => return e,
    };
    engine::note_overflow(arena, trav_overflow::NONE);
    let (prob_out, prob_len, label_out, label_len) =
        outputs.unwrap_or((core::ptr::null_mut(), 0, core::ptr::null_mut(), 0));
    if prob_len > isize::MAX as usize || label_len > isize::MAX as usize {
        return trav_status::ErrInvalidArgument;
    }
    // SAFETY: forwarded contract of this function.
    let (layout, bytes) = match unsafe { scan_in(points) } {
        Ok(x) => x,
        Err(e) => return e,
    };
    let ranges = [
        (arena.as_ptr() as usize, arena.len()),
        (bytes.as_ptr() as usize, bytes.len()),
        (prob_out as usize, prob_len),
        (label_out as usize, label_len),
        (stats_out as usize, core::mem::size_of::<trav_run_stats>()),
    ];
    if any_overlap(&ranges) {
        return trav_status::ErrInvalidArgument;
    }
    let want = if outputs.is_none() {
        engine::Want::Geometry
    } else {
        engine::Want::Outputs {
            probs: if prob_out.is_null() {
                None
            } else {
                // SAFETY: non-NULL, `prob_len <= isize::MAX` writable bytes (contract),
                // unaliased.
                Some(unsafe { core::slice::from_raw_parts_mut(prob_out, prob_len) })
            },
            labels: if label_out.is_null() {
                None
            } else {
                // SAFETY: non-NULL, `label_len <= isize::MAX` writable bytes (contract),
                // unaliased.
                Some(unsafe { core::slice::from_raw_parts_mut(label_out, label_len) })
            },
        }
    };
    // SAFETY: forwarded contract of this function (a non-NULL `stats_out` is writable).
    unsafe { finish(engine::run(arena, bytes, &layout, want, model), stats_out) }
}

/// What the engine's last `trav_engine_run`, `trav_engine_geometry` or `trav_engine_features` overflowed: after a
/// call that returned `TRAV_STATUS_ERR_CAPACITY`, `out->what` names the capacity
/// (`TRAV_OVERFLOW_POINTS`, `_CELLS`, `_VOXELS` with `out->level`, `_HASH_TABLE`) and
/// `out->capacity` its value; after any other result on this engine (success or another
/// error), `TRAV_OVERFLOW_NONE`. These header words are the only part of an engine's
/// workspace a failed call writes. (ABI 2.2.)
///
/// Errors: `ERR_NULL` (`engine` or `out` NULL), `ERR_INVALID_ARGUMENT` (`engine` is not an
/// initialised engine); nothing is written on error.
///
/// # Safety
/// `engine` came from `trav_engine_init` and its workspace is valid; a non-NULL `out` points
/// to a writable `trav_overflow`.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn trav_engine_last_overflow(
    engine: *mut trav_engine,
    out: *mut trav_overflow,
) -> trav_status {
    if engine.is_null() || out.is_null() {
        return trav_status::ErrNull;
    }
    // SAFETY: forwarded contract of this function.
    let arena = match unsafe { arena(engine) } {
        Ok(a) => a,
        Err(e) => return e,
    };
    // SAFETY: forwarded contract of this function (`out` is non-NULL and writable).
    unsafe { finish(engine::last_overflow(arena), out) }
}

/// Describes the compiled-in model: name, architecture, voxel size, threshold and a hash of
/// its weights (`trav_model_info`). The strings are static. Errors: `ERR_NULL` (`out` NULL;
/// nothing is written).
///
/// # Safety
/// A non-NULL `out` points to a writable `trav_model_info`.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn trav_model_info_get(out: *mut trav_model_info) -> trav_status {
    if out.is_null() {
        return trav_status::ErrNull;
    }
    let info = engine::model_info();
    // SAFETY: non-NULL and writable (contract); unaligned writes are fine.
    unsafe { out.write_unaligned(info) };
    trav_status::Ok
}

/// The unwinder's personality routine, referenced by the unwind tables of the precompiled
/// `core` (built with `panic = "unwind"`). Without it a C link fails with "undefined
/// reference to `rust_eh_personality'" (the shared library always, the static one without
/// `--gc-sections`). It is never called: the libraries are built with `panic = "abort"` and
/// the panic handler never unwinds, so no frame of this library is ever unwound. Not part of
/// the C API (excluded from `trav.h`).
#[cfg(not(any(test, feature = "host")))]
#[unsafe(no_mangle)]
pub extern "C" fn rust_eh_personality() {}

#[cfg(not(any(test, feature = "host", feature = "panic-link-check")))]
#[panic_handler]
fn panic(_: &core::panic::PanicInfo<'_>) -> ! {
    trap()
}

/// Stops the program on a panic, which the link check proves unreachable.
#[cfg(not(any(test, feature = "host", feature = "panic-link-check")))]
fn trap() -> ! {
    #[cfg(any(target_arch = "x86", target_arch = "x86_64"))]
    // SAFETY: `ud2` raises an invalid-opcode exception; it touches no memory.
    unsafe {
        core::arch::asm!("ud2", options(noreturn, nomem, nostack))
    }
    #[cfg(any(target_arch = "arm", target_arch = "aarch64"))]
    // SAFETY: `udf #0` raises an undefined-instruction exception; it touches no memory.
    unsafe {
        core::arch::asm!("udf #0", options(noreturn, nomem, nostack))
    }
    #[cfg(any(target_arch = "riscv32", target_arch = "riscv64"))]
    // SAFETY: `unimp` raises an illegal-instruction exception; it touches no memory.
    unsafe {
        core::arch::asm!("unimp", options(noreturn, nomem, nostack))
    }
    #[cfg(not(any(
        target_arch = "x86",
        target_arch = "x86_64",
        target_arch = "arm",
        target_arch = "aarch64",
        target_arch = "riscv32",
        target_arch = "riscv64"
    )))]
    loop {
        core::hint::spin_loop();
    }
}

#[cfg(all(not(any(test, feature = "host")), feature = "panic-link-check"))]
#[panic_handler]
fn panic(_: &core::panic::PanicInfo<'_>) -> ! {
    unsafe extern "C" {
        /// Deliberately defined nowhere: a release link with `--gc-sections` that still
        /// references it has a reachable panic.
        fn trav_panic_is_reachable() -> !;
    }
    // SAFETY: never actually runs: the C link fails while this call is reachable.
    unsafe { trav_panic_is_reachable() }
}

/// The default occupancy grid: 0.2 m cells, 460 x 460 centred on the sensor, every height.
#[unsafe(no_mangle)]
pub extern "C" fn trav_grid_settings_default() -> trav_grid_settings {
    trav_grid_settings::DEFAULT
}

/// A planner's occupancy grid (`nav_msgs/OccupancyGrid` values) from one run's outputs: for
/// each cell, `round(100 * (255 - p) / 255)` with `p` the lowest u8 probability of the cell's
/// used points (one obstacle point makes the cell occupied), `-1` where no point fell.
/// `points` is the scan given to `trav_engine_run`, `probs` and `labels` its outputs
/// (`points->count` bytes each); `grid_out` receives `width * height` cells, row-major, rows
/// along +y. When `stats_out` is not NULL it receives the counts. On error nothing is written.
///
/// Errors, in the order checked: `ERR_NULL` (`points`, `probs`, `labels`, `settings` or
/// `grid_out` NULL), `ERR_INVALID_ARGUMENT` (`grid_len` above `PTRDIFF_MAX`),
/// `ERR_EMPTY_SCAN`, `ERR_NULL` (`points->data` NULL), `ERR_INVALID_ARGUMENT` (the point
/// layout, a setting out of range, non-zero `reserved`), `ERR_BUFFER_TOO_SMALL` (`grid_len <
/// width * height`).
///
/// # Safety
/// `points` points to a readable `trav_points` whose `data` holds `count * point_step`
/// readable bytes; `probs` and `labels` point to `points->count` readable bytes each;
/// `settings` to a readable `trav_grid_settings`; `grid_out` to `grid_len` writable bytes; a
/// non-NULL `stats_out` to a writable `trav_grid_stats`; the outputs overlap no input.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn trav_occupancy_grid(
    points: *const trav_points,
    probs: *const u8,
    labels: *const u8,
    settings: *const trav_grid_settings,
    grid_out: *mut i8,
    grid_len: usize,
    stats_out: *mut trav_grid_stats,
) -> trav_status {
    if points.is_null() || probs.is_null() || labels.is_null() || grid_out.is_null() {
        return trav_status::ErrNull;
    }
    // SAFETY: forwarded contract of this function.
    let settings = match unsafe { read_in(settings) } {
        Ok(s) => s,
        Err(e) => return e,
    };
    if grid_len > isize::MAX as usize {
        return trav_status::ErrInvalidArgument;
    }
    // SAFETY: forwarded contract of this function.
    let (layout, bytes) = match unsafe { scan_in(points) } {
        Ok(x) => x,
        Err(e) => return e,
    };
    // SAFETY: non-NULL, `count` readable bytes each (contract; `count <= byte_len <=
    // isize::MAX` since `point_step >= 1`), not written during the call.
    let (probs, labels) = unsafe {
        (
            core::slice::from_raw_parts(probs, layout.count),
            core::slice::from_raw_parts(labels, layout.count),
        )
    };
    // SAFETY: non-NULL, `grid_len <= isize::MAX` writable bytes (contract), unaliased.
    let out = unsafe { core::slice::from_raw_parts_mut(grid_out, grid_len) };
    // SAFETY: forwarded contract of this function (a non-NULL `stats_out` is writable).
    unsafe {
        finish(
            crate::grid::occupancy(bytes, &layout, probs, labels, &settings, out),
            stats_out,
        )
    }
}
