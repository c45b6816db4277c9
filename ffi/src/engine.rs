//! The engine's logic in safe Rust: initialising the arena header, one features run and one
//! network run.
//!
//! `abi.rs` turns the C pointers into the slices these functions take; everything here is
//! checked, safe code. Outputs are written only at the very end of a successful run.
#![forbid(unsafe_code)]

use core::ffi::{CStr, c_char};

use trav_core::Point;
use trav_core::engine::Engine;
use trav_core::model::QuantizedModel;
use trav_core::point::PointSource;
use trav_core::preprocess::{PreprocessBuffers, PreprocessCapacity, PreprocessStats, preprocess};
use trav_core::voxel::voxelize;
use trav_core::workspace::Workspace;

use crate::status::trav_status;
use crate::types::{
    TRAV_LEVELS, trav_capacities, trav_level_capacities, trav_model_info, trav_overflow,
    trav_points, trav_run_stats, trav_settings,
};
use crate::workspace::{self, HEADER_BYTES, HEADER_WORDS, Lens, MAGIC, word};

/// Why a run failed: a status of this crate's own checks, or a core error (which may be a
/// capacity overflow to record).
pub enum Failure {
    /// A status.
    Status(trav_status),
    /// A core error.
    Core(trav_core::Error),
}

impl From<trav_status> for Failure {
    fn from(s: trav_status) -> Self {
        Self::Status(s)
    }
}

impl From<trav_core::Error> for Failure {
    fn from(e: trav_core::Error) -> Self {
        Self::Core(e)
    }
}

/// The status of a run's result, after recording in `arena`'s header what it overflowed
/// (`trav_overflow::NONE` unless it failed with a capacity error).
fn settle<T>(arena: &mut [u8], r: Result<T, Failure>) -> Result<T, trav_status> {
    let (result, overflow) = match r {
        Ok(v) => (Ok(v), trav_overflow::NONE),
        Err(Failure::Core(e)) => (
            Err(trav_status::from(e)),
            trav_overflow::of(&e).unwrap_or(trav_overflow::NONE),
        ),
        Err(Failure::Status(s)) => (Err(s), trav_overflow::NONE),
    };
    note_overflow(arena, overflow);
    result
}

/// Records `overflow` in the header of the engine in `arena` (the only header words a call
/// writes); a header that fails its checks is left alone (the call fails on it anyway).
pub fn note_overflow(arena: &mut [u8], overflow: trav_overflow) {
    if arena_len(arena).is_ok()
        && let Some(head) = arena.get_mut(..HEADER_BYTES)
        && let Ok(w) = bytemuck::try_cast_slice_mut::<u8, u64>(head)
    {
        for (&i, v) in word::OVERFLOW.iter().zip(overflow.to_words()) {
            if let Some(d) = w.get_mut(i) {
                *d = v;
            }
        }
    }
}

/// What the last run of the engine in `arena` overflowed.
///
/// # Errors
/// `ERR_INVALID_ARGUMENT` when `arena` is not an initialised engine.
pub fn last_overflow(arena: &[u8]) -> Result<trav_overflow, trav_status> {
    arena_len(arena)?;
    let w = header(arena)?;
    let [a, b] = word::OVERFLOW;
    match (w.get(a), w.get(b)) {
        (Some(&x), Some(&y)) => Ok(trav_overflow::from_words([x, y])),
        _ => Err(trav_status::ErrInvalidArgument),
    }
}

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
    levels: &trav_level_capacities,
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
    words[word::FLAGS] = u64::from(caps.flags);
    words[word::CROP_RADIUS] = settings.crop_radius.to_bits();
    words[word::CELL_SIZE] = settings.cell_size.to_bits();
    words[word::NORMAL_RADIUS] = settings.normal_radius.to_bits();
    words[word::VOXEL_SIZE] = settings.voxel_size.to_bits();
    words[word::MAX_NN] = u64::from(settings.max_nn);
    words[word::NORMAL_SEARCH] = u64::from(settings.normal_search);
    words[word::NON_FINITE] = u64::from(settings.non_finite_policy);
    words[word::THRESHOLD] = u64::from(settings.threshold_override.to_bits());
    words[word::ISA] = u64::from(settings.isa);
    for (&i, &v) in word::COARSE_VOXELS.iter().zip(levels.max_voxels.iter()) {
        if let Some(d) = words.get_mut(i) {
            *d = u64::from(v);
        }
    }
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

/// What an engine was initialised with, read back from its header.
pub struct Header {
    /// The capacities.
    pub caps: trav_capacities,
    /// The coarse levels' voxel capacities.
    pub levels: trav_level_capacities,
    /// The settings.
    pub settings: trav_settings,
}

impl Header {
    /// The buffer lengths of this engine's arena.
    pub const fn lens(&self) -> Lens {
        Lens::with_levels(&self.caps, &self.levels)
    }
}

/// Capacities and settings back from the header (re-validated: a corrupted header is an
/// invalid argument, not undefined behaviour).
pub fn read_header(arena: &[u8]) -> Result<Header, trav_status> {
    let len = arena_len(arena)?;
    let w = header(arena)?;
    let caps = trav_capacities {
        max_points: u32_word(w, word::MAX_POINTS)?,
        max_cells: u32_word(w, word::MAX_CELLS)?,
        max_voxels: u32_word(w, word::MAX_VOXELS)?,
        flags: u32_word(w, word::FLAGS)?,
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
        isa: u32_word(w, word::ISA)?,
        reserved: [0; 3],
    };
    let mut levels = trav_level_capacities::DERIVED;
    for (&i, v) in word::COARSE_VOXELS.iter().zip(levels.max_voxels.iter_mut()) {
        *v = u32_word(w, i)?;
    }
    if workspace::bytes_levels(&caps, &levels) != Some(len) || arena.len() < len {
        return Err(trav_status::ErrInvalidArgument);
    }
    Ok(Header {
        caps,
        levels,
        settings,
    })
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
    let r = features_in(arena, bytes, layout, out);
    settle(arena, r)
}

fn features_in(
    arena: &mut [u8],
    bytes: &[u8],
    layout: &trav_points,
    out: &mut [f32],
) -> Result<trav_run_stats, Failure> {
    let h = read_header(arena)?;
    let (caps, settings) = (h.caps, h.settings);
    let config = settings.to_config()?;
    let n = layout.count;
    if n > caps.max_points as usize {
        return Err(trav_core::Error::TooManyPoints {
            max: caps.max_points,
        }
        .into());
    }
    let needed = n.checked_mul(2).ok_or(trav_status::ErrBufferTooSmall)?;
    if out.len() < needed {
        return Err(trav_status::ErrBufferTooSmall.into());
    }
    let source = layout.source(bytes)?;
    let body = arena
        .get_mut(HEADER_BYTES..)
        .ok_or(trav_status::ErrInternal)?;
    let (pre, rest) = workspace::carve(body, &h.lens())?.split();
    let feats = rest.features.get_mut(..n).ok_or(trav_status::ErrInternal)?;
    // A features-only engine has its own preprocessing words; one with a network lends
    // its index arena (no network runs in this call).
    let words = if pre.words.is_empty() {
        &mut *rest.net.index
    } else {
        pre.words
    };
    let pc = PreprocessCapacity::new(caps.max_points as usize, caps.max_cells as usize);
    let mut bufs = PreprocessBuffers::carve(words, &pc, pre.neighbours)?;
    let ps = preprocess(&source, &config, &mut bufs, feats)?;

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
        return Err(trav_status::ErrInternal.into());
    }

    let mut voxels = [0u32; TRAV_LEVELS];
    voxels[0] = vs.voxels;
    let stats = run_stats(&ps, voxels);
    let dst = out.get_mut(..needed).ok_or(trav_status::ErrInternal)?;
    dst.copy_from_slice(bytemuck::cast_slice(feats));
    Ok(stats)
}

/// The voxel edge (metres) the compiled-in model was trained with; `trav_engine_run` requires
/// `trav_settings.voxel_size` to equal it.
pub const MODEL_VOXEL_SIZE: f64 = crate::types::DEFAULT_VOXEL_SIZE;

/// The compiled-in model at the threshold a run applies: the override when it is in `[0, 1]`
/// (both its u8 and accumulator forms, `QuantizedModel::with_threshold`), the model's own
/// otherwise.
pub fn model_for(settings: &trav_settings) -> QuantizedModel<'static> {
    with_override(trav_core::weights::MODEL, settings)
}

/// `model` at the threshold a run applies (see [`model_for`]).
fn with_override<'m>(model: QuantizedModel<'m>, settings: &trav_settings) -> QuantizedModel<'m> {
    let t = settings.threshold_override;
    if t >= 0.0 {
        model.with_threshold(f64::from(t))
    } else {
        model
    }
}

/// The statistics of a call that ran no network: the preprocessing counts and `voxels`, the
/// network's fields 0.
fn run_stats(ps: &PreprocessStats, voxels: [u32; TRAV_LEVELS]) -> trav_run_stats {
    trav_run_stats {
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
        isa: 0,
        reserved: [0; 3],
    }
}

/// What a call of [`run`] computes.
pub enum Want<'o> {
    /// The whole run: the u8 probabilities and labels (each when given).
    Outputs {
        /// `count` u8 probabilities.
        probs: Option<&'o mut [u8]>,
        /// `count` labels.
        labels: Option<&'o mut [u8]>,
    },
    /// Everything before the network (`trav_engine_geometry`): the statistics only.
    Geometry,
}

/// One run over the engine in `arena`, the points in `bytes` (laid out as `layout` says,
/// `layout.byte_len()` checked by the caller). With [`Want::Outputs`]: preprocessing,
/// voxelisation and the int8 network, writing `count` u8 probabilities and `count` labels
/// (each when given), only on success. With [`Want::Geometry`]: the same up to the network
/// (levels and kernel maps built, the same capacity checks), statistics only, with
/// `points_traversable`, `threshold` and `isa` 0. The network is `model` (`None`: the
/// compiled-in one, what the C ABI runs; `Some` only from the host-only
/// `abi::engine_run_with_model` / `abi::engine_geometry_with_model`, which the fuzz targets
/// use to run the same code on a tiny model, milliseconds a run). The arena is sized for the
/// compiled-in model: a model needing more than it gets `ERR_BUFFER_TOO_SMALL`.
///
/// Order of checks: the engine header, a features-only engine (`ERR_NO_NETWORK`),
/// `voxel_size` against the model's
/// (`ERR_INVALID_ARGUMENT`), the point capacity (`ERR_CAPACITY`), the output lengths
/// (`ERR_BUFFER_TOO_SMALL`), the model (`ERR_MODEL_UNAVAILABLE`), then the core's own errors.
pub fn run(
    arena: &mut [u8],
    bytes: &[u8],
    layout: &trav_points,
    want: Want<'_>,
    model: Option<&QuantizedModel<'_>>,
) -> Result<trav_run_stats, trav_status> {
    let r = run_in(arena, bytes, layout, want, model);
    settle(arena, r)
}

fn run_in(
    arena: &mut [u8],
    bytes: &[u8],
    layout: &trav_points,
    want: Want<'_>,
    model: Option<&QuantizedModel<'_>>,
) -> Result<trav_run_stats, Failure> {
    let h = read_header(arena)?;
    let (caps, settings) = (h.caps, h.settings);
    let config = settings.to_config()?;
    if !caps.has_network() {
        return Err(trav_status::ErrNoNetwork.into());
    }
    if settings.voxel_size != MODEL_VOXEL_SIZE {
        return Err(trav_status::ErrInvalidArgument.into());
    }
    let n = layout.count;
    if n > caps.max_points as usize {
        return Err(trav_core::Error::TooManyPoints {
            max: caps.max_points,
        }
        .into());
    }
    let short = |o: &Option<&mut [u8]>| o.as_ref().is_some_and(|b| b.len() < n);
    if let Want::Outputs { probs, labels } = &want
        && (short(probs) || short(labels))
    {
        return Err(trav_status::ErrBufferTooSmall.into());
    }
    let model = match model {
        Some(m) => with_override(*m, &settings),
        None => model_for(&settings),
    };
    let thr = model.threshold_u8;
    let kern = settings.kernels()?;
    let net_engine = Engine::new(&model)
        .map_err(|_| trav_status::ErrModelUnavailable)?
        .with_kernels(kern);
    let source = layout.source(bytes)?;
    let body = arena
        .get_mut(HEADER_BYTES..)
        .ok_or(trav_status::ErrInternal)?;
    let (pre, rest) = workspace::carve(body, &h.lens())?.split();
    let pts = rest.points.get_mut(..n).ok_or(trav_status::ErrInternal)?;
    for (i, p) in pts.iter_mut().enumerate() {
        // A missing point cannot happen (i < len); NaN makes it a dropped point.
        *p = source
            .get(i)
            .unwrap_or(Point::new(f32::NAN, f32::NAN, f32::NAN));
    }
    let net = rest.net;
    let cap = h.levels.network(&caps);
    let mut ws = Workspace::new(
        &model.config,
        cap,
        &mut *net.slots,
        &mut *net.coords,
        &mut *net.index,
        &mut *net.act,
        &mut *net.wide,
        &mut *net.feats,
        &mut *net.probs,
    )?;
    let (probs_out, labels_out) = match want {
        Want::Geometry => {
            let (gs, _) = net_engine.geometry_sharing(
                pts,
                &config,
                caps.max_cells as usize,
                pre.neighbours,
                settings.voxel_size,
                &mut ws,
            )?;
            if gs.levels[0] != gs.voxels.voxels || gs.voxels.voxelised != gs.preprocess.kept {
                return Err(trav_status::ErrInternal.into());
            }
            return Ok(run_stats(&gs.preprocess, gs.levels));
        }
        Want::Outputs { probs, labels } => (probs, labels),
    };
    let probs = net.run_probs.get_mut(..n).ok_or(trav_status::ErrInternal)?;
    let labels = net
        .run_labels
        .get_mut(..n)
        .ok_or(trav_status::ErrInternal)?;
    let rs = net_engine.run_sharing(
        pts,
        &config,
        caps.max_cells as usize,
        pre.neighbours,
        settings.voxel_size,
        &mut ws,
        probs,
        labels,
    )?;
    let voxels = rs.levels;
    let ps = rs.preprocess;
    if voxels[0] != rs.voxels.voxels || rs.voxels.voxelised != ps.kept {
        return Err(trav_status::ErrInternal.into());
    }
    let stats = trav_run_stats {
        points_traversable: rs.traversable,
        threshold: f32::from(thr) / 255.0,
        isa: crate::types::isa_code(rs.isa),
        ..run_stats(&ps, voxels)
    };
    if let Some(dst) = probs_out {
        dst.get_mut(..n)
            .ok_or(trav_status::ErrInternal)?
            .copy_from_slice(probs);
    }
    if let Some(dst) = labels_out {
        dst.get_mut(..n)
            .ok_or(trav_status::ErrInternal)?
            .copy_from_slice(labels);
    }
    Ok(stats)
}

/// `bytes` with its NUL: the file stem of `path` (after the last `/` or `\`, before the last
/// `.`), zero-padded to `N` (which must exceed the stem's length).
const fn stem_c<const N: usize>(path: &str) -> [u8; N] {
    let b = path.as_bytes();
    let mut start = 0;
    let mut end = b.len();
    let mut i = 0;
    while i < b.len() {
        if b[i] == b'/' || b[i] == b'\\' {
            start = i + 1;
            end = b.len();
        } else if b[i] == b'.' && i > start {
            end = i;
        }
        i += 1;
    }
    let mut out = [0u8; N];
    let mut j = 0;
    while start + j < end && j + 1 < N {
        // An interior NUL would only shorten the C string.
        out[j] = b[start + j];
        j += 1;
    }
    out
}

const MODEL_PATH: &str = trav_core::weights::MODEL_PATH;
/// The model's name as a NUL-terminated string (see `trav_model_info.name`).
static MODEL_NAME: [u8; MODEL_PATH.len() + 1] = stem_c(MODEL_PATH);

/// MinkowskiEngine family names as C strings (`MinkUNetConfig::FAMILY`).
const FAMILY_C: [&CStr; 11] = [
    c"MinkUNet14",
    c"MinkUNet14A",
    c"MinkUNet14B",
    c"MinkUNet14C",
    c"MinkUNet18",
    c"MinkUNet18A",
    c"MinkUNet18B",
    c"MinkUNet34",
    c"MinkUNet34A",
    c"MinkUNet34B",
    c"MinkUNet34C",
];

/// The architecture name of the compiled-in model.
pub fn architecture() -> &'static CStr {
    let cfg = trav_core::weights::CONFIG;
    // MinkUNet34 and MinkUNet34C share their shapes; the paper's name wins.
    if cfg == trav_core::model::MinkUNetConfig::MINKUNET34C {
        return c"MinkUNet34C";
    }
    cfg.family_name()
        .and_then(|n| FAMILY_C.iter().find(|c| c.to_bytes() == n.as_bytes()))
        .copied()
        .unwrap_or(c"MinkUNet (custom)")
}

/// FNV-1a 64 of the packed weights of every convolution, in order.
pub fn weights_fnv1a64() -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for conv in trav_core::weights::MODEL.convs {
        for &b in conv.packed {
            h ^= u64::from(b);
            h = h.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
    h
}

/// What `trav_model_info_get` reports.
pub fn model_info() -> trav_model_info {
    let m = &trav_core::weights::MODEL;
    trav_model_info {
        name: MODEL_NAME.as_ptr().cast::<c_char>(),
        architecture: architecture().as_ptr(),
        voxel_size: MODEL_VOXEL_SIZE,
        threshold: trav_core::weights::THRESHOLD,
        threshold_u8: u32::from(m.threshold_u8),
        convolutions: u32::try_from(m.convs.len()).unwrap_or(u32::MAX),
        weight_bytes: trav_core::weights::WEIGHT_BYTES as u64,
        weights_fnv1a64: weights_fnv1a64(),
        isa: crate::types::isa_code(trav_core::kernels::Kernels::detect().isa()),
        activation_bits: 8 * u32::from(m.config.activation_bytes),
        weight_bits: 8 * u32::from(m.config.weight_bytes),
        reserved: [0; 1],
    }
}
