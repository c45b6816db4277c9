//! The int8 matrix multiply (`smmla`, Armv8.6-A FEAT_I8MM: Cortex-A710 / X2, Neoverse N2 /
//! V1): one instruction multiplies a 2 x 8 block of inputs (two rows, 8 input channels) by
//! an 8 x 2 block of weights (8 input channels, two output channels) into a 2 x 2 `i32`
//! tile, 32 exact products, twice an `sdot`'s.
//!
//! Operands: the rows are interleaved in pairs once per call (`[r0: 8 inputs | r1: 8
//! inputs]` per 8 input channels, zeros past `c_in`); two consecutive weight groups `g`,
//! `g + 1` (`[NR][4]` each) become the 8-channel columns with `zip1` / `zip2` of their
//! 32-bit lanes (`[c k0-3 | c k4-7 | c+1 k0-3 | c+1 k4-7]`). Blocking: the 3 row pairs x 16
//! channels (24 tile accumulators, started from the zero-point correction) per pass, one
//! pass per panel; per 8 input channels 3 row loads, 8 weight loads, 8 zips and 24 `smmla`.
//! At the end each tile pair is split back into rows with 64-bit `zip1` / `zip2`.
//!
//! Must not: run on a CPU without i8mm, or on shapes `crate::tile_fits` rejects (see
//! `super`).

use super::{add_into, row_word, smmla};
use crate::{GROUP, MAX_CIN, MR, NR, Tile};
use core::arch::aarch64::{
    int32x4_t, vcombine_s8, vcreate_s8, vdupq_n_s8, vdupq_n_s64, vld1_s8, vld1q_s8,
    vreinterpretq_s8_s32, vreinterpretq_s32_s8, vreinterpretq_s32_s64, vreinterpretq_s64_s32,
    vzip1q_s32, vzip1q_s64, vzip2q_s32, vzip2q_s64,
};

/// Row pairs.
const PAIRS: usize = MR / 2;
/// 8-channel blocks of a row.
const BLOCKS: usize = MAX_CIN / 8;

/// # Safety
/// `crate::tile_fits(acc.len(), at, t)` holds and the CPU has i8mm.
#[target_feature(enable = "neon,i8mm")]
pub(super) unsafe fn mac_tile(acc: &mut [i32], at: &[usize; MR], t: &Tile<'_>) {
    let groups = t.c_in / 4;
    let blocks = groups.div_ceil(2);
    // The row pairs, interleaved per 8 input channels (a 4-channel tail zero-padded).
    let mut buf = [[vdupq_n_s8(0); BLOCKS]; PAIRS];
    for (bp, rows) in buf.iter_mut().zip(t.rows.chunks_exact(2)) {
        if let [r0, r1] = rows {
            for (b, slot) in bp.iter_mut().enumerate().take(blocks) {
                *slot = if 2 * b + 1 < groups {
                    // SAFETY: 8 b + 8 <= c_in <= row.len() (tile_fits): 8 readable bytes.
                    unsafe {
                        vcombine_s8(
                            vld1_s8(r0.as_ptr().add(8 * b)),
                            vld1_s8(r1.as_ptr().add(8 * b)),
                        )
                    }
                } else {
                    // SAFETY: group 2 b < groups: 4 (2 b) + 4 <= c_in <= row.len().
                    let (x0, x1) = unsafe { (row_word(r0, 2 * b), row_word(r1, 2 * b)) };
                    let lo = vcreate_s8(u64::from(x0.cast_unsigned()));
                    let hi = vcreate_s8(u64::from(x1.cast_unsigned()));
                    vcombine_s8(lo, hi)
                };
            }
        }
    }
    let base = acc.as_mut_ptr();
    let zero = vdupq_n_s8(0);
    for p in 0..t.nb {
        // SAFETY: p < nb, so p * panel_stride <= weights.len() (tile_fits).
        let wp = unsafe { t.weights.as_ptr().add(p * t.panel_stride) };
        // Tile (pair, 2 q + h) holds [r0 c, r0 c+1, r1 c, r1 c+1] for c = 4 q + 2 h; it
        // starts as the correction of its two channels, twice.
        let init: [int32x4_t; 8] = core::array::from_fn(|j| {
            // SAFETY: corr holds >= nb * NR i32 (tile_fits); p * NR + 2 j + 2 <= nb * NR.
            let c = unsafe {
                t.corr
                    .as_ptr()
                    .add(p * NR + 2 * j)
                    .cast::<i64>()
                    .read_unaligned()
            };
            vreinterpretq_s32_s64(vdupq_n_s64(c))
        });
        let mut v = [init; PAIRS];
        for b in 0..blocks {
            let has_hi = 2 * b + 1 < groups;
            let a = buf.map(|bp| bp.get(b).copied().unwrap_or(zero));
            for q in 0..4 {
                // SAFETY: group 2 b < groups, and group 2 b + 1 when `has_hi`: the 16 bytes
                // at p * panel_stride + g * GROUP + 16 q end at most at (nb - 1) *
                // panel_stride + (c_in / 4) * GROUP <= weights.len() (tile_fits).
                let (wa, wb) = unsafe {
                    let g0 = wp.add(2 * b * GROUP + 16 * q);
                    let wb = if has_hi {
                        vld1q_s8(g0.add(GROUP))
                    } else {
                        zero
                    };
                    (vreinterpretq_s32_s8(vld1q_s8(g0)), vreinterpretq_s32_s8(wb))
                };
                let lo = vreinterpretq_s8_s32(vzip1q_s32(wa, wb));
                let hi = vreinterpretq_s8_s32(vzip2q_s32(wa, wb));
                for (vp, &ap) in v.iter_mut().zip(&a) {
                    if let Some([tl, th]) = vp.get_mut(2 * q..2 * q + 2) {
                        *tl = smmla(*tl, ap, lo);
                        *th = smmla(*th, ap, hi);
                    }
                }
            }
        }
        for (vp, ats) in v.iter().zip(at.chunks_exact(2)) {
            if let [a0, a1] = *ats {
                for (q, tiles) in vp.chunks_exact(2).enumerate() {
                    if let [tl, th] = *tiles {
                        let (l, h) = (vreinterpretq_s64_s32(tl), vreinterpretq_s64_s32(th));
                        let row0 = vreinterpretq_s32_s64(vzip1q_s64(l, h));
                        let row1 = vreinterpretq_s32_s64(vzip2q_s64(l, h));
                        // SAFETY: a + nb * NR <= acc.len() (tile_fits) for both rows and
                        // p * NR + 4 q + 4 <= nb * NR; `acc` is exclusively borrowed; row 0
                        // is stored before row 1 is loaded, so a repeated target adds both.
                        unsafe {
                            add_into(base.add(a0 + p * NR + 4 * q), row0);
                            add_into(base.add(a1 + p * NR + 4 * q), row1);
                        }
                    }
                }
            }
        }
    }
}
