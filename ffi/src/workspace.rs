//! The caller's byte arena and its carving into the core's typed buffers.
//!
//! Layout: a 128-byte header of sixteen `u64` words (`word` names them), then each buffer in the
//! order of `arena_layout!`, each starting at its type's alignment. The base is aligned to
//! `TRAV_WORKSPACE_ALIGN` (16), which is at least every buffer's alignment, so the offsets
//! depend on the capacities only: [`bytes`] (what `trav_workspace_size` returns) and
//! [`carve`] walk the same list and cannot disagree.
//!
//! Carving is safe code: `bytemuck::try_cast_slice_mut` for plain-old-data buffers, and
//! `crate::abi::cast_plain` (the one `unsafe` cast, in `abi.rs`) for the core's `repr(C)`
//! structs that do not implement `bytemuck::Pod` (`Slot`, `VoxelCoord`, `Neighbour`,
//! `Point`).
#![forbid(unsafe_code)]

use core::mem::{align_of, size_of};

use trav_core::Point;
use trav_core::preprocess::config::MAX_NEIGHBOURS;
use trav_core::preprocess::{Neighbour, PreprocessBuffers};
use trav_core::voxel::{Slot, VoxelBuffers, VoxelCoord};
use trav_core::weights::CONFIG;
use trav_core::workspace::{Capacity, Lengths, lengths};

use crate::abi::{Plain, cast_plain};
use crate::status::trav_status;
use crate::types::{TRAV_WORKSPACE_ALIGN, trav_capacities};

/// Words of the engine header.
pub(crate) const HEADER_WORDS: usize = 16;
/// Bytes of the engine header (a multiple of `TRAV_WORKSPACE_ALIGN`).
pub(crate) const HEADER_BYTES: usize = HEADER_WORDS * 8;

const _: () = assert!(HEADER_BYTES.is_multiple_of(TRAV_WORKSPACE_ALIGN));
const _: () = assert!(TRAV_WORKSPACE_ALIGN.is_power_of_two());

/// Buffer lengths, in elements, implied by a set of capacities.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Lens {
    /// Points.
    pub points: usize,
    /// 3 cm cells.
    pub cells: usize,
    /// Hash-table slots of the preprocessing (two per cell).
    pub table: usize,
    /// Neighbour scratch (enough for every valid `max_nn`).
    pub neighbours: usize,
    /// Level-0 voxels.
    pub voxels: usize,
    /// Voxel hash slots (a power of two, at least twice the voxels).
    pub voxel_slots: usize,
    /// The network's workspace (`trav_core::workspace::lengths` of the compiled-in model at
    /// `max_points` points and `max_voxels` voxels at every level); all zero for a
    /// features-only engine.
    pub net: Lengths,
    /// Per-point results of `trav_engine_run` (`max_points`, or 0 for features only).
    pub run: usize,
}

impl Lens {
    /// Lengths for `caps` (validated by the caller).
    pub const fn new(caps: &trav_capacities) -> Self {
        let cells = caps.max_cells as usize;
        Self {
            points: caps.max_points as usize,
            cells,
            table: cells.saturating_mul(2),
            neighbours: MAX_NEIGHBOURS as usize,
            voxels: caps.max_voxels as usize,
            voxel_slots: VoxelBuffers::slots_len(caps.max_voxels),
            net: if caps.has_network() {
                lengths(&CONFIG, &Capacity::new(caps.max_points, caps.max_voxels))
            } else {
                Lengths::EMPTY
            },
            run: if caps.has_network() {
                caps.max_points as usize
            } else {
                0
            },
        }
    }
}

const fn round_up(x: usize, a: usize) -> Option<usize> {
    // `a` is a power of two.
    match x.checked_add(a - 1) {
        Some(y) => Some(y & !(a - 1)),
        None => None,
    }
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

/// Defines the buffer list once: the [`Buffers`] struct, [`bytes`] and [`carve`].
macro_rules! arena_layout {
    ($( $(#[$doc:meta])* $name:ident : $kind:ident [$ty:ty] = $($len:ident).+ ),* $(,)?) => {
        /// The typed buffers carved from the arena (after the header).
        pub struct Buffers<'a> {
            $( $(#[$doc])* pub $name: &'a mut [$ty], )*
        }

        /// Bytes of the whole arena (header included) for `lens`, rounded up to
        /// `TRAV_WORKSPACE_ALIGN`; `None` on overflow.
        pub const fn bytes_for(lens: &Lens) -> Option<usize> {
            let mut off = HEADER_BYTES;
            $(
                off = match round_up(off, align_of::<$ty>()) {
                    Some(o) => o,
                    None => return None,
                };
                off = match size_of::<$ty>().checked_mul(lens.$($len).+) {
                    Some(b) => match off.checked_add(b) {
                        Some(o) => o,
                        None => return None,
                    },
                    None => return None,
                };
            )*
            match round_up(off, TRAV_WORKSPACE_ALIGN) {
                Some(total) if total <= isize::MAX as usize => Some(total),
                _ => None,
            }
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
            Ok(Buffers { $( $name: c.$kind::<$ty>(lens.$($len).+)?, )* })
        }
    };
}

arena_layout! {
    /// Preprocessing: per-point trace.
    trace: pod[u32] = points,
    /// Preprocessing: per-cell mean position.
    cell_pos: pod[[f64; 3]] = cells,
    /// Preprocessing: per-cell member count.
    cell_count: pod[u32] = cells,
    /// Preprocessing: per-cell `n_z`.
    cell_nz: pod[f32] = cells,
    /// Preprocessing: hash keys.
    table_keys: pod[u64] = table,
    /// Preprocessing: hash values.
    table_vals: pod[u32] = table,
    /// Preprocessing: bucket of each cell.
    bucket_of_cell: pod[u32] = cells,
    /// Preprocessing: bucket starts.
    bucket_start: pod[u32] = cells,
    /// Preprocessing: cells sorted by bucket.
    sorted_cell: pod[u32] = cells,
    /// Preprocessing: positions sorted by bucket.
    sorted_pos: pod[[f64; 3]] = cells,
    /// Preprocessing: neighbour scratch.
    neighbours: plain[Neighbour] = neighbours,
    /// Per-point features, copied to the caller only on success.
    features: pod[[f32; 2]] = points,
    /// The scan as `Point`s for the voxelisation (which takes `&[Point]`).
    points: plain[Point] = points,
    /// Voxelisation: hash slots.
    voxel_slots: plain[Slot] = voxel_slots,
    /// Voxelisation: coordinates.
    voxel_coords: plain[VoxelCoord] = voxels,
    /// Voxelisation: averaged features.
    voxel_features: pod[[f32; 2]] = voxels,
    /// Voxelisation: points per voxel.
    voxel_counts: pod[u32] = voxels,
    /// Voxelisation: voxel of every point.
    point_to_voxel: pod[u32] = points,
    /// Network: hash slots of the five levels.
    net_slots: plain[Slot] = net.slots,
    /// Network: coordinates of the five levels.
    net_coords: plain[VoxelCoord] = net.coords,
    /// Network: kernel maps, voxel counts, point -> voxel.
    net_index: pod[u32] = net.index,
    /// Network: int8 activations.
    net_act: pod[i8] = net.act,
    /// Network: int32 logits.
    net_wide: pod[i32] = net.wide,
    /// Network: point and voxel features.
    net_feats: pod[[f32; 2]] = net.feats,
    /// Network: u8 voxel probabilities.
    net_probs: pod[u8] = net.probs,
    /// Per-point u8 probabilities, copied to the caller only on success.
    run_probs: pod[u8] = run,
    /// Per-point labels, copied to the caller only on success.
    run_labels: pod[u8] = run,
}

impl<'a> Buffers<'a> {
    /// The preprocessing's share, and the rest.
    pub fn split(self) -> (PreprocessBuffers<'a>, Rest<'a>) {
        (
            PreprocessBuffers {
                trace: self.trace,
                cell_pos: self.cell_pos,
                cell_count: self.cell_count,
                cell_nz: self.cell_nz,
                table_keys: self.table_keys,
                table_vals: self.table_vals,
                bucket_of_cell: self.bucket_of_cell,
                bucket_start: self.bucket_start,
                sorted_cell: self.sorted_cell,
                sorted_pos: self.sorted_pos,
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
    caps.validate().ok()?;
    bytes_for(&Lens::new(caps))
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
        assert!(bytes(&caps(100, 101, 100)).unwrap() > base);
        assert!(bytes(&caps(100, 100, 200)).unwrap() > base);
        // At least the core's own estimates.
        let core = trav_core::preprocess::Capacity::new(100, 100).bytes()
            + VoxelBuffers::bytes(100, 100)
            + 100 * (8 + 12)
            + trav_core::workspace::workspace_bytes(&CONFIG, &Capacity::new(100, 100))
            + 2 * 100;
        assert!(base >= core, "{base} < {core}");
        assert!(
            base <= core + HEADER_BYTES + 30 * 16,
            "{base} padded too much over {core}"
        );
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
        assert_eq!(b.trace.len(), 10);
        assert_eq!(b.cell_pos.len(), 7);
        assert_eq!(b.table_keys.len(), 14);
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
