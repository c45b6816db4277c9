//! The x86-64 paths of [`crate::mac_tile`]: AVX2, AVX-VNNI and AVX-512 VNNI, each a
//! `#[target_feature]` function monomorphised per panel count.
//!
//! Must not: be reached for a path the CPU lacks. [`mac_tile`] is only called by
//! `crate::mac_tile` with the [`Isa`] of a [`crate::Kernels`], which exists only for
//! supported paths, and after `crate::tile_fits` has checked every bound the loads and
//! stores rely on.
#![allow(unsafe_code)]

mod avx2;
mod avx512;
mod avxvnni;
mod pairs;

use crate::pairs::{PAIRS_COUT_MAX, PairConv};
use crate::{Isa, MR, Tile};

/// The AVX2 [`crate::pairs::conv_pairs`]. The caller (`crate::pairs::conv_pairs`) runs it
/// only for an x86 path's [`crate::Kernels`] (each proves avx2, see `crate::isa`) and after
/// `PairConv::fits`.
#[inline]
pub(crate) fn conv_pairs<E>(t: &PairConv<'_>, epi: E)
where
    E: FnMut(usize, &[i32; PAIRS_COUT_MAX]),
{
    // SAFETY: the caller's Kernels proves avx2 and fits() holds (its contract above); V
    // matches c_out (16 or 32 channels: 2 or 4 vectors of 8).
    unsafe {
        if t.c_out == 16 {
            pairs::conv_pairs::<E, 2>(t, epi);
        } else {
            pairs::conv_pairs::<E, 4>(t, epi);
        }
    }
}

/// Runs `isa`'s kernel. The caller guarantees `crate::tile_fits(acc.len(), at, t)` and
/// that `isa` came from a [`crate::Kernels`] (the CPU supports it); `Portable` does nothing.
#[inline]
pub(crate) fn mac_tile(isa: Isa, acc: &mut [i32], at: &[usize; MR], t: &Tile<'_>) {
    // SAFETY: each arm runs the path the CPU supports (the caller's Kernels proves it) on a
    // tile whose bounds tile_fits checked; `t.nb` (1..=NB_MAX, also checked) selects the
    // instance whose panel count matches.
    unsafe {
        match (isa, t.nb) {
            (Isa::Avx512Vnni, 1) => avx512::mac_tile_nb::<1>(acc, at, t),
            (Isa::Avx512Vnni, 2) => avx512::mac_tile_nb::<2>(acc, at, t),
            (Isa::Avx512Vnni, 3) => avx512::mac_tile_nb::<3>(acc, at, t),
            (Isa::Avx512Vnni, _) => avx512::mac_tile_nb::<4>(acc, at, t),
            (Isa::AvxVnni, _) => avxvnni::mac_tile(acc, at, t),
            (Isa::Avx2, _) => avx2::mac_tile(acc, at, t),
            (Isa::Portable | Isa::Neon | Isa::NeonDot | Isa::NeonI8mm, _) => {}
        }
    }
}

/// Bytes `32 c .. min(32 c + 32, c_in)` of `row` as one vector, zero past `c_in` (a masked
/// dword load: `c_in` is a multiple of 4, and masked-off bytes are never accessed).
///
/// # Safety
/// `row` holds at least `c_in` bytes, `c_in % 4 == 0` and `32 c < c_in`; the CPU has avx2.
#[target_feature(enable = "avx2")]
#[inline]
unsafe fn load_row_chunk(row: &[i8], c: usize, c_in: usize) -> core::arch::x86_64::__m256i {
    use core::arch::x86_64::{
        _mm256_cmpgt_epi32, _mm256_loadu_si256, _mm256_maskload_epi32, _mm256_set1_epi32,
        _mm256_setr_epi32,
    };
    let words = (c_in - 32 * c) / 4;
    // SAFETY: 32 c < c_in <= row.len(), so the pointer is inside the row.
    let p = unsafe { row.as_ptr().add(32 * c) };
    if words >= 8 {
        // SAFETY: 32 c + 32 <= c_in <= row.len(): 32 readable bytes; unaligned load.
        unsafe { _mm256_loadu_si256(p.cast()) }
    } else {
        let lane = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
        let mask = _mm256_cmpgt_epi32(_mm256_set1_epi32(words as i32), lane);
        // SAFETY: the mask enables dwords 0..words, i.e. bytes 32 c .. c_in of the row;
        // masked-off dwords are not accessed (no fault), and vpmaskmovd has no alignment
        // requirement.
        unsafe { _mm256_maskload_epi32(p.cast(), mask) }
    }
}
