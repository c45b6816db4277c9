//! The caller's byte arena and its carving into the core's typed buffers.
//!
//! Layout: a 176-byte header of 22 `u64` words (`word` names them), then each buffer of
//! `trav_core::engine_arena_list!` in order, each starting at its type's alignment. The base
//! is aligned to `TRAV_WORKSPACE_ALIGN` (16), which is at least every buffer's alignment, so
//! the offsets depend on the capacities only: [`bytes`] (what `trav_workspace_size` returns,
//! `trav_core::arena::arena_bytes`) and [`carve`] walk the same list and cannot disagree.
//!
//! Carving is safe code: `bytemuck::try_cast_slice_mut` for plain-old-data buffers, and
//! `crate::abi::cast_plain` (the one `unsafe` cast, in `abi.rs`) for the core's `repr(C)`
//! structs that do not implement `bytemuck::Pod` (`Slot`, `VoxelCoord`, `Neighbour`,
//! `Point`).
#![forbid(unsafe_code)]

use core::mem::{align_of, size_of};

use trav_core::Point;
use trav_core::arena::{ArenaLens, ENGINE_HEADER_WORDS, arena_bytes};
use trav_core::preprocess::Neighbour;
use trav_core::voxel::{Slot, VoxelBuffers, VoxelCoord};

use crate::abi::{Plain, cast_plain};
use crate::status::trav_status;
use crate::types::{TRAV_WORKSPACE_ALIGN, trav_capacities, trav_level_capacities};

/// Words of the engine header.
pub(crate) const HEADER_WORDS: usize = ENGINE_HEADER_WORDS;
/// Bytes of the engine header (a multiple of `TRAV_WORKSPACE_ALIGN`).
pub(crate) const HEADER_BYTES: usize = HEADER_WORDS * 8;

const _: () = assert!(HEADER_BYTES.is_multiple_of(TRAV_WORKSPACE_ALIGN));
const _: () = assert!(TRAV_WORKSPACE_ALIGN == trav_core::arena::ARENA_ALIGN);

/// Buffer lengths, in elements, implied by a set of capacities (the core's
/// [`ArenaLens`], built from the C structs).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Lens(pub ArenaLens);

impl Lens {
    /// Lengths for `caps` with every coarse level sized like level 0 (validated by the
    /// caller).
    pub const fn new(caps: &trav_capacities) -> Self {
        Self::with_levels(caps, &trav_level_capacities::DERIVED)
    }

    /// Lengths for `caps` and the coarse levels' `levels` (validated by the caller).
    pub const fn with_levels(caps: &trav_capacities, levels: &trav_level_capacities) -> Self {
        Self(ArenaLens::new(
            caps.max_cells,
            &levels.network(caps),
            caps.has_network(),
        ))
    }
}

/// Bytes of the whole arena (header included) for `lens`: the core's [`arena_bytes`].
pub const fn bytes_for(lens: &Lens) -> Option<usize> {
    arena_bytes(&lens.0)
}

/// Hands out consecutive, aligned, typed pieces of a byte slice.
struct Carver<'a> {
    rest: &'a mut [u8],
}

impl<'a> Carver<'a> {
    fn split<T>(&mut self, n: usize) -> Result<&'a mut [u8], trav_status> {
        let rest = core::mem::take(&mut self.rest);
        let pad = rest.as_ptr().align_offset(align_of::<T>());
        let len = n
            .checked_mul(size_of::<T>())
            .ok_or(trav_status::ErrInternal)?;
        let end = pad.checked_add(len).ok_or(trav_status::ErrInternal)?;
        if end > rest.len() {
            return Err(trav_status::ErrInternal);
        }
        let (head, tail) = rest.split_at_mut(end);
        self.rest = tail;
        let (_, piece) = head.split_at_mut(pad);
        Ok(piece)
    }

    fn pod<T: bytemuck::Pod>(&mut self, n: usize) -> Result<&'a mut [T], trav_status> {
        let piece = self.split::<T>(n)?;
        bytemuck::try_cast_slice_mut(piece).map_err(|_| trav_status::ErrInternal)
    }

    fn plain<T: Plain>(&mut self, n: usize) -> Result<&'a mut [T], trav_status> {
        let piece = self.split::<T>(n)?;
        cast_plain(piece).ok_or(trav_status::ErrInternal)
    }
}

/// Defines, from the core's buffer list, the [`Buffers`] struct and [`carve`].
macro_rules! arena_layout {
    ($( $(#[$doc:meta])* $name:ident : $kind:ident [$ty:ty] = $($len:ident).+ ),* $(,)?) => {
        /// The typed buffers carved from the arena (after the header).
        pub struct Buffers<'a> {
            $( $(#[$doc])* pub $name: &'a mut [$ty], )*
        }

        /// Carves `body` (the arena after the header, starting `TRAV_WORKSPACE_ALIGN`-aligned)
        /// into the buffers for `lens`.
        ///
        /// # Errors
        /// `ERR_INTERNAL` when `body` is too short or misaligned (the arena was checked at
        /// init, so this is a bug).
        pub fn carve<'a>(body: &'a mut [u8], lens: &Lens) -> Result<Buffers<'a>, trav_status> {
            if body.as_ptr().align_offset(TRAV_WORKSPACE_ALIGN) != 0 {
                return Err(trav_status::ErrInternal);
            }
            let mut c = Carver { rest: body };
            let l = &lens.0;
            Ok(Buffers { $( $name: c.$kind::<$ty>(l.$($len).+)?, )* })
        }
    };
}

trav_core::engine_arena_list!(arena_layout);

impl<'a> Buffers<'a> {
    /// The preprocessing's share, and the rest.
    pub fn split(self) -> (PreRegion<'a>, Rest<'a>) {
        (
            PreRegion {
                words: self.pre_words,
                neighbours: self.neighbours,
            },
            Rest {
                features: self.features,
                points: self.points,
                voxels: VoxelBuffers {
                    slots: self.voxel_slots,
                    coords: self.voxel_coords,
                    features: self.voxel_features,
                    counts: self.voxel_counts,
                    point_to_voxel: self.point_to_voxel,
                },
                net: Net {
                    slots: self.net_slots,
                    coords: self.net_coords,
                    index: self.net_index,
                    act: self.net_act,
                    wide: self.net_wide,
                    feats: self.net_feats,
                    probs: self.net_probs,
                    run_probs: self.run_probs,
                    run_labels: self.run_labels,
                },
            },
        )
    }
}

/// The preprocessing's memory: its own words (a features-only engine) or none (an engine
/// with a network carves them from `Net::index`), and the neighbour scratch.
pub struct PreRegion<'a> {
    /// `u32` words for `PreprocessBuffers::carve`; empty with a network.
    pub words: &'a mut [u32],
    /// Neighbour scratch.
    pub neighbours: &'a mut [Neighbour],
}

/// The buffers outside the preprocessing.
pub struct Rest<'a> {
    /// Per-point features.
    pub features: &'a mut [[f32; 2]],
    /// The scan as `Point`s.
    pub points: &'a mut [Point],
    /// Voxelisation buffers.
    pub voxels: VoxelBuffers<'a>,
    /// The network's buffers.
    pub net: Net<'a>,
}

/// The buffers of `trav_engine_run` beyond the preprocessing: the core [`Workspace`]'s
/// slices (in its argument order) and the per-point results.
///
/// [`Workspace`]: trav_core::workspace::Workspace
pub struct Net<'a> {
    /// Hash slots.
    pub slots: &'a mut [Slot],
    /// Coordinates.
    pub coords: &'a mut [VoxelCoord],
    /// Index tables.
    pub index: &'a mut [u32],
    /// Activations.
    pub act: &'a mut [i8],
    /// Logits.
    pub wide: &'a mut [i32],
    /// Features.
    pub feats: &'a mut [[f32; 2]],
    /// Voxel probabilities.
    pub probs: &'a mut [u8],
    /// Per-point probabilities.
    pub run_probs: &'a mut [u8],
    /// Per-point labels.
    pub run_labels: &'a mut [u8],
}

/// Bytes of the arena for `caps`, or `None` when a capacity is out of range or the size
/// overflows `size_t` / exceeds `PTRDIFF_MAX`.
pub fn bytes(caps: &trav_capacities) -> Option<usize> {
    bytes_levels(caps, &trav_level_capacities::DERIVED)
}

/// Bytes of the arena for `caps` and the coarse levels' `levels`, or `None` as for
/// [`bytes`] (or when `levels` is out of range).
pub fn bytes_levels(caps: &trav_capacities, levels: &trav_level_capacities) -> Option<usize> {
    caps.validate().ok()?;
    levels.validate().ok()?;
    bytes_for(&Lens::with_levels(caps, levels))
}

/// Magic number in header word 0 ("TRAVENG1").
pub(crate) const MAGIC: u64 = u64::from_le_bytes(*b"TRAVENG1");

/// Named words of the header (a `[u64; 16]` at the start of the arena).
pub(crate) mod word {
    /// [`super::MAGIC`].
    pub(crate) const MAGIC: usize = 0;
    /// `crate::ABI_VERSION` of the library that initialised the engine.
    pub(crate) const ABI: usize = 1;
    /// Bytes of the arena in use (`trav_workspace_size` of the capacities).
    pub(crate) const LEN: usize = 2;
    /// `max_points`.
    pub(crate) const MAX_POINTS: usize = 3;
    /// `max_cells`.
    pub(crate) const MAX_CELLS: usize = 4;
    /// `max_voxels`.
    pub(crate) const MAX_VOXELS: usize = 5;
    /// `crop_radius` (`f64` bits).
    pub(crate) const CROP_RADIUS: usize = 6;
    /// `cell_size` (`f64` bits).
    pub(crate) const CELL_SIZE: usize = 7;
    /// `normal_radius` (`f64` bits).
    pub(crate) const NORMAL_RADIUS: usize = 8;
    /// `voxel_size` (`f64` bits).
    pub(crate) const VOXEL_SIZE: usize = 9;
    /// `max_nn`.
    pub(crate) const MAX_NN: usize = 10;
    /// `normal_search`.
    pub(crate) const NORMAL_SEARCH: usize = 11;
    /// `non_finite_policy`.
    pub(crate) const NON_FINITE: usize = 12;
    /// `threshold_override` (`f32` bits).
    pub(crate) const THRESHOLD: usize = 13;
    /// `trav_capacities.flags`.
    pub(crate) const FLAGS: usize = 14;
    /// `trav_settings.isa`.
    pub(crate) const ISA: usize = 15;
    /// `trav_level_capacities.max_voxels` (as given: 0 = the finer level's), strides 2..16.
    pub(crate) const COARSE_VOXELS: [usize; 4] = [16, 17, 18, 19];
    /// `trav_overflow` of the last run (`what | level << 32`, then `capacity`); the only
    /// words a run writes.
    pub(crate) const OVERFLOW: [usize; 2] = [20, 21];
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use std::vec;

    fn caps(p: u32, c: u32, v: u32) -> trav_capacities {
        trav_capacities {
            max_points: p,
            max_cells: c,
            max_voxels: v,
            flags: 0,
        }
    }

    #[test]
    fn size_grows_with_every_capacity_and_is_aligned() {
        let base = bytes(&caps(100, 100, 100)).unwrap();
        assert_eq!(base % TRAV_WORKSPACE_ALIGN, 0);
        assert!(bytes(&caps(101, 100, 100)).unwrap() > base);
        // One more cell may fit the words the kernel maps take later (the preprocessing
        // shares them); a features-only engine has its own and grows.
        assert!(bytes(&caps(100, 101, 100)).unwrap() >= base);
        let fo = |c: u32| {
            bytes(&trav_capacities {
                flags: crate::types::TRAV_CAPACITY_FEATURES_ONLY,
                ..caps(100, c, 100)
            })
            .unwrap()
        };
        assert!(fo(101) > fo(100));
        assert!(bytes(&caps(100, 100, 200)).unwrap() > base);
        // At least the core's own estimates, with the preprocessing (but its neighbour
        // scratch) inside the network's index arena: the larger of the two, not their sum.
        let pre = trav_core::preprocess::PreprocessCapacity::new(100, 100);
        let net_cap = trav_core::workspace::NetworkCapacity::new(100, 100);
        let cfg = &trav_core::weights::CONFIG;
        let own = trav_core::workspace::lengths(cfg, &net_cap).index;
        let shared = trav_core::workspace::lengths_sharing(cfg, &net_cap, 100).index;
        assert_eq!(shared, own.max(100 + 100 + pre.words()));
        let core = 256 * size_of::<trav_core::preprocess::Neighbour>()
            + VoxelBuffers::bytes(100, 100)
            + 100 * (8 + 12)
            + trav_core::workspace::workspace_bytes(cfg, &net_cap)
            + 4 * (shared - own)
            + 2 * 100;
        assert!(base >= core, "{base} < {core}");
        assert!(
            base <= core + HEADER_BYTES + 30 * 16,
            "{base} padded too much over {core}"
        );
        assert!(base < core + pre.bytes(), "the preprocessing is not shared");
    }

    #[test]
    fn invalid_or_overflowing_capacities_have_no_size() {
        assert_eq!(bytes(&caps(0, 1, 1)), None);
        assert_eq!(bytes(&caps(1, 1, 0)), None);
        // 2^32 - 5 points, cells and voxels: about 400 GB, fits a 64-bit size_t.
        let big = crate::types::TRAV_MAX_CAPACITY;
        assert!(bytes(&caps(big, big, big)).is_some());
        assert_eq!(bytes(&caps(big + 1, 1, 1)), None);
    }

    #[test]
    fn carve_fits_exactly_and_fails_on_short_or_misaligned_memory() {
        let c = caps(10, 7, 5);
        let lens = Lens::new(&c);
        let total = bytes(&c).unwrap();
        let mut mem = vec![0u128; total / 16 + 1];
        let body = &mut bytemuck::cast_slice_mut::<u128, u8>(&mut mem)[HEADER_BYTES..total];
        let b = carve(body, &lens).unwrap();
        // A network engine's preprocessing lives in net_index; its own region is empty.
        assert!(b.pre_words.is_empty());
        assert!(
            b.net_index.len()
                >= 5 + 10 + trav_core::preprocess::PreprocessCapacity::new(10, 7).words()
        );
        assert_eq!(b.neighbours.len(), 256);
        assert_eq!(b.voxel_slots.len(), 16);
        assert_eq!(b.point_to_voxel.len(), 10);
        let bytes_mut = bytemuck::cast_slice_mut::<u128, u8>(&mut mem);
        let short = &mut bytes_mut[HEADER_BYTES..total - 16];
        assert_eq!(carve(short, &lens).err(), Some(trav_status::ErrInternal));
        let odd = &mut bytes_mut[HEADER_BYTES + 4..];
        assert_eq!(carve(odd, &lens).err(), Some(trav_status::ErrInternal));
    }
}
