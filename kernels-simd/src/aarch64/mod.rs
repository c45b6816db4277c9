//! The aarch64 paths of [`crate::mac_tile`]: NEON (every ARMv8-A core), dot product
//! (`sdot`, FEAT_DotProd) and int8 matrix multiply (`smmla`, FEAT_I8MM), each a
//! `#[target_feature]` function on the `[C_in / 4][NR][4]` weight groups of
//! `trav_spec::layout`. All three multiply signed by signed (input bias 0) and are exact for
//! every `i8` weight, -128 included. `sdot` and `smmla` are written as one-instruction
//! `asm!` blocks: Rust's intrinsics for them are not stable yet.
//!
//! Must not: be reached for a path the CPU lacks. [`mac_tile`] is only called by
//! `crate::mac_tile` with the [`Isa`] of a [`crate::Kernels`], which exists only for
//! supported paths, and after `crate::tile_fits` has checked every bound the loads and
//! stores rely on.
#![allow(unsafe_code)]

mod dot;
mod mmla;
mod neon;
mod pairs;
mod requant;

use crate::pairs::{PAIRS_COUT_MAX, PairConv};
use crate::{Isa, MR, Tile};
use core::arch::aarch64::{int8x16_t, int32x4_t, vaddq_s32, vld1q_s32, vst1q_s32};

/// Runs `isa`'s kernel. The caller guarantees `crate::tile_fits(acc.len(), at, t)` and
/// that `isa` came from a [`crate::Kernels`] (the CPU supports it); other paths do nothing.
#[inline]
pub(crate) fn mac_tile(isa: Isa, acc: &mut [i32], at: &[usize; MR], t: &Tile<'_>) {
    // SAFETY: each arm runs the path the CPU supports (the caller's Kernels proves it) on a
    // tile whose bounds tile_fits checked.
    unsafe {
        match isa {
            Isa::Neon => neon::mac_tile(acc, at, t),
            Isa::NeonDot => dot::mac_tile(acc, at, t),
            Isa::NeonI8mm => mmla::mac_tile(acc, at, t),
            Isa::Portable | Isa::Avx2 | Isa::AvxVnni | Isa::Avx512Vnni => {}
        }
    }
}

/// The NEON [`crate::pairs::conv_pairs`]. The caller (`crate::pairs::conv_pairs`) runs it
/// only for an aarch64 path's [`crate::Kernels`] and after `PairConv::fits`.
#[inline]
pub(crate) fn conv_pairs<E>(t: &PairConv<'_>, epi: E)
where
    E: FnMut(usize, &[i32; PAIRS_COUT_MAX]),
{
    // SAFETY: NEON is part of every aarch64 target and fits() holds (the contract above); H
    // matches c_out (16 or 32 channels: 1 or 2 blocks of 16).
    unsafe {
        if t.c_out == 16 {
            pairs::conv_pairs::<E, 1>(t, epi);
        } else {
            pairs::conv_pairs::<E, 2>(t, epi);
        }
    }
}

/// The NEON [`crate::requant::requant_clamp16`]; the caller runs it only for an aarch64
/// path's [`crate::Kernels`].
#[inline]
pub(crate) fn requant_clamp16(
    acc: &[i32; crate::NR],
    bias: &[i32; crate::NR],
    q: &crate::requant::Requant16,
    offset: i32,
    lo: i8,
    hi: i8,
) -> [i8; crate::NR] {
    // SAFETY: NEON is part of every aarch64 target (and the caller's Kernels is an aarch64
    // path, which implies it).
    unsafe { requant::requant_clamp16(acc, bias, q, offset, lo, hi) }
}

/// The NEON [`crate::requant::add16`]; the caller runs it only for an aarch64 path's
/// [`crate::Kernels`].
#[inline]
pub(crate) fn add16(
    a: &[i8; crate::NR],
    b: &[i8; crate::NR],
    p: &crate::requant::AddQuant,
) -> [i8; crate::NR] {
    // SAFETY: as in `requant_clamp16`.
    unsafe { requant::add16(a, b, p) }
}

/// `*dst += x` for the 4 `i32` at `dst` (wrapping).
///
/// # Safety
/// `dst` points at 4 readable and writable `i32` that nothing else borrows.
#[target_feature(enable = "neon")]
#[inline]
unsafe fn add_into(dst: *mut i32, x: int32x4_t) {
    // SAFETY: 4 i32 at dst (the caller's contract); NEON loads and stores have no
    // alignment requirement beyond the element's, which an `*mut i32` has.
    unsafe { vst1q_s32(dst, vaddq_s32(vld1q_s32(dst.cast_const()), x)) }
}

/// The 4 bytes of `row` at `4 g` as the `i32` of each lane.
///
/// # Safety
/// `4 g + 4 <= row.len()`.
#[target_feature(enable = "neon")]
#[inline]
unsafe fn row_word(row: &[i8], g: usize) -> i32 {
    // SAFETY: 4 g + 4 <= row.len() (the caller's contract); unaligned read.
    unsafe { row.as_ptr().add(4 * g).cast::<i32>().read_unaligned() }
}

/// `acc[i] += Σ_j a[4 i + j] b[4 i + j]`: `sdot` (the peak bench's mix; the kernel uses the
/// by-element form).
#[target_feature(enable = "neon,dotprod")]
#[inline]
pub(crate) fn sdot(acc: int32x4_t, a: int8x16_t, b: int8x16_t) -> int32x4_t {
    let mut acc = acc;
    // SAFETY: one register-only instruction the enclosing target feature provides.
    unsafe {
        core::arch::asm!(
            "sdot {acc:v}.4s, {a:v}.16b, {b:v}.16b",
            acc = inout(vreg) acc,
            a = in(vreg) a,
            b = in(vreg) b,
            options(pure, nomem, nostack, preserves_flags),
        );
    }
    acc
}

/// `acc += a (2 x 8) b^T (8 x 2)`: `smmla` (row-major 2 x 2 `i32` tile).
#[target_feature(enable = "neon,i8mm")]
#[inline]
pub(crate) fn smmla(acc: int32x4_t, a: int8x16_t, b: int8x16_t) -> int32x4_t {
    let mut acc = acc;
    // SAFETY: one register-only instruction the enclosing target feature provides.
    unsafe {
        core::arch::asm!(
            "smmla {acc:v}.4s, {a:v}.16b, {b:v}.16b",
            acc = inout(vreg) acc,
            a = in(vreg) a,
            b = in(vreg) b,
            options(pure, nomem, nostack, preserves_flags),
        );
    }
    acc
}
