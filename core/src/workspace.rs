//! Memory of one integer forward pass: capacities, the buffer lengths they imply (`const
//! fn`s), a [`Workspace`] over caller-provided slices and an owning [`StaticWorkspace`].
//!
//! Layout: six typed arenas (hash slots, coordinates, `u32` index tables, `i8` activations
//! (int8, or the two byte planes of 16-bit activations: `MinkUNetConfig::activation_bytes`),
//! `i32` logits, `f32` feature pairs) plus the `u8` voxel probabilities. They are typed
//! rather than one byte arena because the crate forbids `unsafe`, and `Slot` / `VoxelCoord`
//! cannot be reinterpreted from bytes safely; [`workspace_bytes`] still gives the total a C
//! caller reserves. Everything is checked against the capacities; nothing here allocates,
//! and an overflow is an [`Error`], never a truncation.
//!
//! Memory plan (planned here by `const fn`s, as TensorFlow Lite Micro plans its arena
//! ahead of time): every level is sized for its own voxel capacity
//! ([`NetworkCapacity::max_voxels`]), and buffers whose lifetimes do not overlap share bytes.
//! The stem's 5x5x5 kernel map is read by the stem convolution only, and the four
//! activation scratch buffers are first written after it, so both live in one region at the
//! end of the index arena ([`shared_words`]), seen as `u32` for the map and as `i8` (a safe
//! `bytemuck` view) for the scratch. The skip tensors, the other kernel maps and the levels
//! live for the whole pass and have their own space.

use crate::Error;
use crate::model::MinkUNetConfig;
use crate::sparse::LEVELS;
use crate::voxel::map::slots_for;
use crate::voxel::{Slot, VoxelCoord};

/// Capacities of a network workspace: points of a scan and voxels at each tensor stride.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(trav_defmt, derive(defmt::Format))]
pub struct NetworkCapacity {
    /// Most input points of a scan.
    pub max_points: u32,
    /// Most voxels per level (stride 1, 2, 4, 8, 16).
    pub max_voxels: [u32; LEVELS],
}

impl NetworkCapacity {
    /// `max_points` points and `max_voxels` voxels at every level (always enough for the
    /// coarser levels, which never hold more voxels than level 0).
    pub const fn new(max_points: u32, max_voxels: u32) -> Self {
        Self {
            max_points,
            max_voxels: [max_voxels; LEVELS],
        }
    }

    /// `max_points` points and `max_voxels[l]` voxels at level `l`, where a 0 means "the
    /// conservative default": `max_points` for level 0 (one voxel per point) and the finer
    /// level's capacity for a coarser level (a coarse voxel holds at least one fine voxel,
    /// so a level never has more voxels than the one below it).
    pub const fn per_level(max_points: u32, max_voxels: [u32; LEVELS]) -> Self {
        const fn or(v: u32, finer: u32) -> u32 {
            if v == 0 { finer } else { v }
        }
        let [a, b, c, d, e] = max_voxels;
        let a = or(a, max_points);
        let b = or(b, a);
        let c = or(c, b);
        let d = or(d, c);
        let e = or(e, d);
        Self {
            max_points,
            max_voxels: [a, b, c, d, e],
        }
    }

    const fn v(&self, l: usize) -> usize {
        let [a, b, c, d, e] = self.max_voxels;
        (match l {
            0 => a,
            1 => b,
            2 => c,
            3 => d,
            _ => e,
        }) as usize
    }
}

const fn max(a: usize, b: usize) -> usize {
    if a > b { a } else { b }
}

const fn planes(c: &MinkUNetConfig, i: usize) -> usize {
    let [a, b, d, e, f, g, h, k] = c.planes;
    (match i {
        0 => a,
        1 => b,
        2 => d,
        3 => e,
        4 => f,
        5 => g,
        6 => h,
        _ => k,
    }) as usize
}

/// Widest activation (channels) at level `l` outside the skip buffers: encoder stage `l`,
/// the down-sampled input, the decoder stage at that level with its concatenation.
pub const fn level_channels(c: &MinkUNetConfig, l: usize) -> usize {
    let init = c.init_dim as usize;
    let mut m = if l == 0 { 2 } else { 0 };
    if l >= 1 {
        m = max(m, planes(c, l - 1));
        m = max(m, if l == 1 { init } else { planes(c, l - 2) });
    }
    if l <= 3 {
        // decoder stage 8 - l: up output planes[7 - l], skip of level l.
        let skip = if l == 0 { init } else { planes(c, l - 1) };
        m = max(m, planes(c, 7 - l) + skip);
    }
    m
}

/// Channels of the skip tensor kept at level `l` (0..4): the stem, stages 1-3.
pub const fn skip_channels(c: &MinkUNetConfig, l: usize) -> usize {
    if l == 0 {
        c.init_dim as usize
    } else {
        planes(c, l - 1)
    }
}

/// Lengths of the arenas of a [`Workspace`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Lengths {
    /// Hash slots.
    pub slots: usize,
    /// Voxel coordinates.
    pub coords: usize,
    /// `u32` index tables.
    pub index: usize,
    /// `i8` activations.
    pub act: usize,
    /// `i32` logits.
    pub wide: usize,
    /// `[f32; 2]` features.
    pub feats: usize,
    /// `u8` voxel probabilities.
    pub probs: usize,
}

impl Lengths {
    /// No buffers at all (a caller that never runs the network).
    pub const EMPTY: Self = Self {
        slots: 0,
        coords: 0,
        index: 0,
        act: 0,
        wide: 0,
        feats: 0,
        probs: 0,
    };
}

/// Bytes per stored activation: `c.activation_bytes`, 1 (int8) or 2 (16-bit).
const fn act_bytes(c: &MinkUNetConfig) -> usize {
    if c.activation_bytes == 2 { 2 } else { 1 }
}

/// Size of one scratch activation buffer in bytes: `max_l max_voxels[l] *
/// level_channels(l)` times the bytes per activation.
pub const fn scratch_len(c: &MinkUNetConfig, cap: &NetworkCapacity) -> usize {
    let mut m = 0;
    let mut l = 0;
    while l < LEVELS {
        m = max(m, cap.v(l).saturating_mul(level_channels(c, l)));
        l += 1;
    }
    m.saturating_mul(act_bytes(c))
}

/// Words of the region shared by the stem's kernel map (`125` entries per level-0 voxel) and
/// the four activation scratch buffers ([`scratch_len`] bytes each), see the module docs.
pub const fn shared_words(c: &MinkUNetConfig, cap: &NetworkCapacity) -> usize {
    max(
        cap.v(0).saturating_mul(STEM_K),
        scratch_len(c, cap).saturating_mul(SCRATCH).div_ceil(4),
    )
}

/// Kernel volume of the stem (5x5x5).
const STEM_K: usize = 125;

/// Activation scratch buffers of a forward pass.
pub(crate) const SCRATCH: usize = 4;

/// Words of the kernel maps that live for the whole pass: 3x3x3 at every level, 2x2x2 down
/// and up between consecutive levels.
pub const fn other_map_words(cap: &NetworkCapacity) -> usize {
    let mut maps = 0usize;
    let mut l = 0;
    while l < LEVELS {
        maps = maps.saturating_add(cap.v(l).saturating_mul(27));
        if l + 1 < LEVELS {
            // down (l -> l+1) and up (l+1 -> l) maps.
            maps = maps.saturating_add(cap.v(l + 1).saturating_mul(8));
            maps = maps.saturating_add(cap.v(l).saturating_mul(8));
        }
        l += 1;
    }
    maps
}

/// Arena lengths for `config` at `cap`.
pub const fn lengths(c: &MinkUNetConfig, cap: &NetworkCapacity) -> Lengths {
    let mut slots = 0usize;
    let mut coords = 0usize;
    let mut skips = 0usize;
    let mut l = 0;
    while l < LEVELS {
        slots = slots.saturating_add(slots_for(cap.v(l) as u32));
        coords = coords.saturating_add(cap.v(l));
        if l + 1 < LEVELS {
            skips = skips.saturating_add(
                cap.v(l)
                    .saturating_mul(skip_channels(c, l))
                    .saturating_mul(act_bytes(c)),
            );
        }
        l += 1;
    }
    let p = cap.max_points as usize;
    let n0 = cap.v(0);
    Lengths {
        slots,
        coords,
        // voxel counts + point -> voxel + lasting maps + (stem map | scratch)
        index: n0
            .saturating_add(p)
            .saturating_add(other_map_words(cap))
            .saturating_add(shared_words(c, cap)),
        // int8 input features + skips (int8 or 16-bit) + i8 logits
        act: (2 * n0).saturating_add(skips).saturating_add(n0),
        wide: n0.saturating_mul(c.out_channels as usize),
        feats: p.saturating_add(n0),
        probs: n0,
    }
}

/// [`lengths`] for [`crate::engine::Engine::run_sharing`]: the index arena also holds,
/// after the voxel counts and the point -> voxel table, the preprocessing of `max_points`
/// points and `max_cells` cells ([`crate::preprocess::PreprocessCapacity::words`]) in the
/// words the kernel maps take later, so it is the larger of the two.
pub const fn lengths_sharing(c: &MinkUNetConfig, cap: &NetworkCapacity, max_cells: u32) -> Lengths {
    let l = lengths(c, cap);
    let pre =
        crate::preprocess::PreprocessCapacity::new(cap.max_points as usize, max_cells as usize)
            .words();
    let during_preprocessing = cap
        .v(0)
        .saturating_add(cap.max_points as usize)
        .saturating_add(pre);
    Lengths {
        index: max(l.index, during_preprocessing),
        ..l
    }
}

/// Bytes of a workspace for `config` at `cap` (what a C caller reserves).
pub const fn workspace_bytes(c: &MinkUNetConfig, cap: &NetworkCapacity) -> usize {
    let l = lengths(c, cap);
    l.slots
        .saturating_mul(core::mem::size_of::<Slot>())
        .saturating_add(l.coords.saturating_mul(core::mem::size_of::<VoxelCoord>()))
        .saturating_add(l.index.saturating_mul(4))
        .saturating_add(l.act)
        .saturating_add(l.wide.saturating_mul(4))
        .saturating_add(l.feats.saturating_mul(8))
        .saturating_add(l.probs)
}

/// Buffers of one forward pass, lent by the caller; lengths from [`lengths`].
#[derive(Debug)]
pub struct Workspace<'a> {
    pub(crate) cap: NetworkCapacity,
    pub(crate) slots: &'a mut [Slot],
    pub(crate) coords: &'a mut [VoxelCoord],
    pub(crate) index: &'a mut [u32],
    pub(crate) act: &'a mut [i8],
    pub(crate) wide: &'a mut [i32],
    pub(crate) feats: &'a mut [[f32; 2]],
    pub(crate) probs: &'a mut [u8],
}

fn check(what: &'static str, have: usize, need: usize) -> Result<(), Error> {
    if have >= need {
        Ok(())
    } else {
        Err(Error::BufferTooSmall {
            what,
            needed: u32::try_from(need).unwrap_or(u32::MAX),
        })
    }
}

impl<'a> Workspace<'a> {
    /// A workspace for `config` at `cap` over the given slices.
    ///
    /// # Errors
    /// [`Error::BufferTooSmall`] naming the first slice shorter than [`lengths`] says.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        config: &MinkUNetConfig,
        cap: NetworkCapacity,
        slots: &'a mut [Slot],
        coords: &'a mut [VoxelCoord],
        index: &'a mut [u32],
        act: &'a mut [i8],
        wide: &'a mut [i32],
        feats: &'a mut [[f32; 2]],
        probs: &'a mut [u8],
    ) -> Result<Self, Error> {
        let l = lengths(config, &cap);
        check("workspace slots", slots.len(), l.slots)?;
        check("workspace coords", coords.len(), l.coords)?;
        check("workspace index", index.len(), l.index)?;
        check("workspace act", act.len(), l.act)?;
        check("workspace wide", wide.len(), l.wide)?;
        check("workspace feats", feats.len(), l.feats)?;
        check("workspace probs", probs.len(), l.probs)?;
        Ok(Self {
            cap,
            slots,
            coords,
            index,
            act,
            wide,
            feats,
            probs,
        })
    }

    /// The capacities.
    pub fn capacity(&self) -> NetworkCapacity {
        self.cap
    }
}

/// An owning workspace for firmware (`static`, zero-initialised, `.bss`-friendly apart from
/// the slots). The const parameters are the [`lengths`] of the wanted capacity, e.g.
/// `StaticWorkspace<{ lengths(&CFG, &CAP).slots }, ...>`; [`StaticWorkspace::workspace`]
/// checks them against the capacity.
#[derive(Debug)]
pub struct StaticWorkspace<
    const SLOTS: usize,
    const COORDS: usize,
    const INDEX: usize,
    const ACT: usize,
    const WIDE: usize,
    const FEATS: usize,
    const PROBS: usize,
> {
    slots: [Slot; SLOTS],
    coords: [VoxelCoord; COORDS],
    index: [u32; INDEX],
    act: [i8; ACT],
    wide: [i32; WIDE],
    feats: [[f32; 2]; FEATS],
    probs: [u8; PROBS],
}

impl<
    const SLOTS: usize,
    const COORDS: usize,
    const INDEX: usize,
    const ACT: usize,
    const WIDE: usize,
    const FEATS: usize,
    const PROBS: usize,
> StaticWorkspace<SLOTS, COORDS, INDEX, ACT, WIDE, FEATS, PROBS>
{
    /// Zeroed buffers (const, for a `static`).
    pub const fn new() -> Self {
        Self {
            slots: [Slot::EMPTY; SLOTS],
            coords: [VoxelCoord::new(0, 0, 0); COORDS],
            index: [0; INDEX],
            act: [0; ACT],
            wide: [0; WIDE],
            feats: [[0.0; 2]; FEATS],
            probs: [0; PROBS],
        }
    }

    /// Lends the buffers as a [`Workspace`] for `config` at `cap`.
    ///
    /// # Errors
    /// [`Error::BufferTooSmall`] when a const length is below what `cap` needs.
    pub fn workspace(
        &mut self,
        config: &MinkUNetConfig,
        cap: NetworkCapacity,
    ) -> Result<Workspace<'_>, Error> {
        Workspace::new(
            config,
            cap,
            &mut self.slots,
            &mut self.coords,
            &mut self.index,
            &mut self.act,
            &mut self.wide,
            &mut self.feats,
            &mut self.probs,
        )
    }
}

impl<
    const SLOTS: usize,
    const COORDS: usize,
    const INDEX: usize,
    const ACT: usize,
    const WIDE: usize,
    const FEATS: usize,
    const PROBS: usize,
> Default for StaticWorkspace<SLOTS, COORDS, INDEX, ACT, WIDE, FEATS, PROBS>
{
    fn default() -> Self {
        Self::new()
    }
}
