//! The dot product (`sdot`, Armv8.2-A FEAT_DotProd: Cortex-A55 / A76 / A78AE, Neoverse N1):
//! four `i8 x i8` products summed into each `i32` lane, exactly the `[NR][4]` group of
//! `trav_spec::layout`, so one `sdot` is 4 output channels x 4 input channels of one row.
//! The by-element form takes the row's 4 inputs from one 32-bit lane of a 16-byte row
//! vector: one load per row covers 4 groups.
//!
//! Blocking: all [`MR`] rows x 8 channels per pass (12 accumulators, started from the
//! zero-point correction), two passes per panel; per 4 groups 6 row loads, 8 weight loads
//! and 48 `sdot`. 12 + 6 + 2 vectors stay in the 32 NEON registers.
//!
//! Must not: run on a CPU without dotprod, or on shapes `crate::tile_fits` rejects (see
//! `super`).

use super::{add_into, row_word};
use crate::{GROUP, MR, NR, Tile};
use core::arch::aarch64::{
    int8x16_t, int32x4_t, vdupq_n_s32, vld1q_s8, vld1q_s32, vreinterpretq_s8_s32,
};

/// `acc[i] += Σ_j w[4 i + j] x[4 L + j]`: `sdot` by element (lane `L` of `x`).
#[target_feature(enable = "neon,dotprod")]
#[inline]
fn sdot_lane<const L: i32>(acc: int32x4_t, w: int8x16_t, x: int8x16_t) -> int32x4_t {
    let mut acc = acc;
    // SAFETY: one register-only instruction the enclosing target feature provides.
    unsafe {
        core::arch::asm!(
            "sdot {acc:v}.4s, {w:v}.16b, {x:v}.4b[{l}]",
            acc = inout(vreg) acc,
            w = in(vreg) w,
            x = in(vreg) x,
            l = const L,
            options(pure, nomem, nostack, preserves_flags),
        );
    }
    acc
}

/// One group (4 input channels) of every row into 8 channels' accumulators.
#[target_feature(enable = "neon,dotprod")]
#[inline]
fn step<const L: i32>(v: &mut [[int32x4_t; 2]; MR], x: &[int8x16_t; MR], w: [int8x16_t; 2]) {
    for (vr, &xr) in v.iter_mut().zip(x) {
        vr[0] = sdot_lane::<L>(vr[0], w[0], xr);
        vr[1] = sdot_lane::<L>(vr[1], w[1], xr);
    }
}

/// # Safety
/// `crate::tile_fits(acc.len(), at, t)` holds and the CPU has dotprod.
#[target_feature(enable = "neon,dotprod")]
pub(super) unsafe fn mac_tile(acc: &mut [i32], at: &[usize; MR], t: &Tile<'_>) {
    let groups = t.c_in / 4;
    let blocks = groups / 4;
    let base = acc.as_mut_ptr();
    for p in 0..t.nb {
        for half in 0..2 {
            let lane0 = p * NR + 8 * half;
            // SAFETY: corr holds >= nb * NR i32 (tile_fits); lane0 + 8 <= nb * NR.
            let c = unsafe {
                let cp = t.corr.as_ptr().add(lane0);
                [vld1q_s32(cp), vld1q_s32(cp.add(4))]
            };
            let mut v = [c; MR];
            // SAFETY: p < nb and 32 half + 32 <= GROUP: p * panel_stride + 32 half is at
            // most the start of the last group's bytes (tile_fits), see the loads below.
            let wp = unsafe { t.weights.as_ptr().add(p * t.panel_stride + 32 * half) };
            let wg = |g: usize| {
                // SAFETY: group g < c_in / 4 (every caller below), and the 32 bytes at
                // p * panel_stride + g * GROUP + 32 half end at most at (nb - 1) *
                // panel_stride + (c_in / 4) * GROUP <= weights.len() (tile_fits).
                unsafe {
                    let q = wp.add(g * GROUP);
                    [vld1q_s8(q), vld1q_s8(q.add(16))]
                }
            };
            for b in 0..blocks {
                // SAFETY: 16 b + 16 <= 4 groups <= c_in <= row.len() (tile_fits).
                let x = t
                    .rows
                    .map(|row| unsafe { vld1q_s8(row.as_ptr().add(16 * b)) });
                step::<0>(&mut v, &x, wg(4 * b));
                step::<1>(&mut v, &x, wg(4 * b + 1));
                step::<2>(&mut v, &x, wg(4 * b + 2));
                step::<3>(&mut v, &x, wg(4 * b + 3));
            }
            for g in 4 * blocks..groups {
                // SAFETY: 4 g + 4 <= c_in <= row.len() (tile_fits).
                let x = t
                    .rows
                    .map(|row| vreinterpretq_s8_s32(vdupq_n_s32(unsafe { row_word(row, g) })));
                step::<0>(&mut v, &x, wg(g));
            }
            for (vr, &a) in v.iter().zip(at) {
                for (q, &x) in vr.iter().enumerate() {
                    // SAFETY: a + nb * NR <= acc.len() (tile_fits) and lane0 + 4 q + 4 <=
                    // nb * NR; `acc` is exclusively borrowed; rows are added one after
                    // another, so a repeated `a` adds each in turn.
                    unsafe { add_into(base.add(a + lane0 + 4 * q), x) };
                }
            }
        }
    }
}
