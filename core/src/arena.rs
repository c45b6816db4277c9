//! The byte layout of a one-arena engine (the C ABI's workspace): which buffers, in which
//! order, how many elements each, and the bytes they add up to.
//!
//! The list of buffers is written once, in
//! [`engine_arena_list!`](crate::engine_arena_list); [`arena_bytes`] (what
//! `trav_workspace_size` returns, and what `trav capacity` prints) and the C boundary's
//! carving of the arena into typed slices (`trav-ffi`, which needs the `unsafe` casts this
//! crate forbids) both expand that one list, so they cannot disagree. Each buffer starts
//! at its type's alignment after an [`ENGINE_HEADER_BYTES`] header; the base is aligned to
//! [`ARENA_ALIGN`], at least every buffer's alignment, so the offsets depend on the
//! capacities only.
//!
//! This module sizes; it allocates nothing, carves nothing and runs nothing.

use crate::preprocess::PreprocessCapacity;
use crate::preprocess::config::MAX_NEIGHBOURS;
use crate::voxel::VoxelBuffers;
use crate::weights::CONFIG;
use crate::workspace::{Lengths, NetworkCapacity, lengths_sharing};

/// Alignment of the arena's base, bytes (`TRAV_WORKSPACE_ALIGN`).
pub const ARENA_ALIGN: usize = 16;

/// Words of the engine header at the start of the arena.
pub const ENGINE_HEADER_WORDS: usize = 22;

/// Bytes of the engine header (a multiple of [`ARENA_ALIGN`]).
pub const ENGINE_HEADER_BYTES: usize = ENGINE_HEADER_WORDS * 8;

const _: () = assert!(ENGINE_HEADER_BYTES.is_multiple_of(ARENA_ALIGN));
const _: () = assert!(ARENA_ALIGN.is_power_of_two());

/// Buffer lengths, in elements, of an engine's arena.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ArenaLens {
    /// Points.
    pub points: usize,
    /// 3 cm cells.
    pub cells: usize,
    /// `u32` words of the preprocessing's own region
    /// ([`PreprocessCapacity::words`]); 0 for an engine with a network, whose preprocessing
    /// lives in the network's index arena until the kernel maps are built
    /// ([`crate::engine::Engine::run_sharing`]).
    pub pre_words: usize,
    /// Neighbour scratch (enough for every valid `max_nn`).
    pub neighbours: usize,
    /// Level-0 voxels.
    pub voxels: usize,
    /// Voxel hash slots (a power of two, at least twice the voxels).
    pub voxel_slots: usize,
    /// The network's workspace ([`lengths_sharing`] of the compiled-in model at the network
    /// capacities); all zero for a features-only engine.
    pub net: Lengths,
    /// Per-point results of a network run (`max_points`, or 0 for features only).
    pub run: usize,
}

impl ArenaLens {
    /// Lengths for `max_cells` cells and the network capacities `net` (its `max_points` and
    /// level-0 voxels size the preprocessing and the voxelisation too); `network: false`
    /// leaves the network's buffers out (a features-only engine).
    pub const fn new(max_cells: u32, net: &NetworkCapacity, network: bool) -> Self {
        let cells = max_cells as usize;
        let [v0, ..] = net.max_voxels;
        let pre = PreprocessCapacity::new(net.max_points as usize, cells);
        Self {
            points: net.max_points as usize,
            cells,
            pre_words: if network { 0 } else { pre.words() },
            neighbours: MAX_NEIGHBOURS as usize,
            voxels: v0 as usize,
            voxel_slots: VoxelBuffers::slots_len(v0),
            net: if network {
                lengths_sharing(&CONFIG, net, max_cells)
            } else {
                Lengths::EMPTY
            },
            run: if network { net.max_points as usize } else { 0 },
        }
    }
}

/// Calls macro `$m` with the engine arena's buffer list: `name: kind[type] = lens.field`,
/// in arena order (`kind` is `pod` for `bytemuck` types, `plain` for the crate's `repr(C)`
/// structs). Used by [`arena_bytes`] and by `trav-ffi`'s carving; not for other code.
#[doc(hidden)]
#[macro_export]
macro_rules! engine_arena_list {
    ($m:ident) => {
        $m! {
            /// Preprocessing of a features-only engine (cells, hash table, trace), carved by
            /// `PreprocessBuffers::carve`; empty with a network (then in `net_index`).
            pre_words: pod[u32] = pre_words,
            /// Preprocessing: neighbour scratch.
            neighbours: plain[$crate::preprocess::Neighbour] = neighbours,
            /// Per-point features, copied to the caller only on success.
            features: pod[[f32; 2]] = points,
            /// The scan as `Point`s for the voxelisation (which takes `&[Point]`).
            points: plain[$crate::Point] = points,
            /// Voxelisation: hash slots.
            voxel_slots: plain[$crate::voxel::Slot] = voxel_slots,
            /// Voxelisation: coordinates.
            voxel_coords: plain[$crate::voxel::VoxelCoord] = voxels,
            /// Voxelisation: averaged features.
            voxel_features: pod[[f32; 2]] = voxels,
            /// Voxelisation: points per voxel.
            voxel_counts: pod[u32] = voxels,
            /// Voxelisation: voxel of every point.
            point_to_voxel: pod[u32] = points,
            /// Network: hash slots of the five levels.
            net_slots: plain[$crate::voxel::Slot] = net.slots,
            /// Network: coordinates of the five levels.
            net_coords: plain[$crate::voxel::VoxelCoord] = net.coords,
            /// Network: kernel maps, voxel counts, point -> voxel, stem map / scratch.
            net_index: pod[u32] = net.index,
            /// Network: int8 activations (input, skips, logits).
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
    };
}

const fn round_up(x: usize, a: usize) -> Option<usize> {
    // `a` is a power of two.
    match x.checked_add(a - 1) {
        Some(y) => Some(y & !(a - 1)),
        None => None,
    }
}

macro_rules! sizes {
    ($( $(#[$doc:meta])* $name:ident : $kind:ident [$ty:ty] = $($len:ident).+ ),* $(,)?) => {
        /// Bytes of the whole arena (header included) for `lens`, rounded up to
        /// [`ARENA_ALIGN`]; `None` on overflow or above `isize::MAX`.
        pub const fn arena_bytes(lens: &ArenaLens) -> Option<usize> {
            let mut off = ENGINE_HEADER_BYTES;
            $(
                off = match round_up(off, core::mem::align_of::<$ty>()) {
                    Some(o) => o,
                    None => return None,
                };
                off = match core::mem::size_of::<$ty>().checked_mul(lens.$($len).+) {
                    Some(b) => match off.checked_add(b) {
                        Some(o) => o,
                        None => return None,
                    },
                    None => return None,
                };
            )*
            match round_up(off, ARENA_ALIGN) {
                Some(total) if total <= isize::MAX as usize => Some(total),
                _ => None,
            }
        }
    };
}

engine_arena_list!(sizes);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_grow_with_every_level_and_features_only_is_smaller() {
        let base = NetworkCapacity::per_level(1000, [800, 400, 200, 100, 50]);
        let b = arena_bytes(&ArenaLens::new(900, &base, true)).unwrap_or(0);
        assert!(b > 0 && b.is_multiple_of(ARENA_ALIGN));
        for l in 0..5 {
            let mut c = base;
            c.max_voxels[l] += 10;
            let bl = arena_bytes(&ArenaLens::new(900, &c, true)).unwrap_or(0);
            assert!(bl > b, "level {l}: {bl} <= {b}");
        }
        let fo = arena_bytes(&ArenaLens::new(900, &base, false)).unwrap_or(0);
        assert!(fo > 0 && fo < b);
        let huge = NetworkCapacity::new(u32::MAX, u32::MAX);
        assert!(arena_bytes(&ArenaLens::new(u32::MAX, &huge, true)).is_some());
    }
}
