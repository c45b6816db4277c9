//! The int8 matrix multiply (`smmla`, Armv8.6-A FEAT_I8MM: Cortex-A710 / X2, Neoverse N2 /
//! V1): one instruction multiplies a 2 x 8 block of inputs (two rows, 8 input channels) by
//! an 8 x 2 block of weights (8 input channels, two output channels) into a 2 x 2 `i32`
//! tile, 32 exact products, twice an `sdot`'s.
//!
//! Operands: the rows are interleaved in pairs once per call (`[r0: 8 inputs | r1: 8
//! inputs]` per 8 input channels, zeros past `c_in`); two consecutive weight groups `g`,
//! `g + 1` (`[NR][4]` each) become the 8-channel columns with `zip1` / `zip2` of their
//! 32-bit lanes (`[c k0-3 | c k4-7 | c+1 k0-3 | c+1 k4-7]`). Blocking: the 3 row pairs x 8
//! channels (12 tile accumulators, started from the zero-point correction) per pass, two
//! passes per panel; per pass and 8 input channels 3 row loads, 4 weight loads, 4 zips and
//! 12 `smmla` (all 16 channels at once would need 24 accumulators + 3 rows + 4 weights and
//! spill).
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
    // The row pairs, interleaved per 8 input channels (a 4-channel tail zero-padded):
    // buf[block][pair].
    let zero = vdupq_n_s8(0);
    let mut buf = [[zero; PAIRS]; BLOCKS];
    for (b, slot) in buf.iter_mut().enumerate().take(blocks) {
        for (a, rows) in slot.iter_mut().zip(t.rows.chunks_exact(2)) {
            if let [r0, r1] = rows {
                *a = if 2 * b + 1 < groups {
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
    for p in 0..t.nb {
        for half in 0..2 {
            let lane0 = p * NR + 8 * half;
            // SAFETY: p < nb and 32 half + 32 <= GROUP: p * panel_stride + 32 half is at most
            // the start of the last group's bytes (tile_fits), see the loads below.
            let wp = unsafe { t.weights.as_ptr().add(p * t.panel_stride + 32 * half) };
            // Tile v[q][pair][h] holds [r0 c, r0 c+1, r1 c, r1 c+1] for c = lane0 + 4 q + 2 h;
            // it starts as the correction of its two channels, twice.
            let mut v: [[[int32x4_t; 2]; PAIRS]; 2] = core::array::from_fn(|q| {
                let tile = |h: usize| {
                    // SAFETY: corr holds >= nb * NR i32 (tile_fits); lane0 + 4 q + 2 h + 2 <=
                    // nb * NR: 8 readable bytes.
                    let c = unsafe {
                        t.corr
                            .as_ptr()
                            .add(lane0 + 4 * q + 2 * h)
                            .cast::<i64>()
                            .read_unaligned()
                    };
                    vreinterpretq_s32_s64(vdupq_n_s64(c))
                };
                [[tile(0), tile(1)]; PAIRS]
            });
            for (b, a) in buf.iter().enumerate().take(blocks) {
                let has_hi = 2 * b + 1 < groups;
                for (q, vq) in v.iter_mut().enumerate() {
                    // SAFETY: group 2 b < groups, and group 2 b + 1 when `has_hi`: the 16
                    // bytes at p * panel_stride + g * GROUP + 32 half + 16 q end at most at
                    // (nb - 1) * panel_stride + (c_in / 4) * GROUP <= weights.len()
                    // (tile_fits).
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
                    for (tiles, &ap) in vq.iter_mut().zip(a) {
                        tiles[0] = smmla(tiles[0], ap, lo);
                        tiles[1] = smmla(tiles[1], ap, hi);
                    }
                }
            }
            for (q, vq) in v.iter().enumerate() {
                for (&[tl, th], ats) in vq.iter().zip(at.chunks_exact(2)) {
                    if let [a0, a1] = *ats {
                        let (l, h) = (vreinterpretq_s64_s32(tl), vreinterpretq_s64_s32(th));
                        let row0 = vreinterpretq_s32_s64(vzip1q_s64(l, h));
                        let row1 = vreinterpretq_s32_s64(vzip2q_s64(l, h));
                        // SAFETY: a + nb * NR <= acc.len() (tile_fits) for both rows and
                        // lane0 + 4 q + 4 <= nb * NR; `acc` is exclusively borrowed; row 0 is
                        // stored before row 1 is loaded, so a repeated target adds both.
                        unsafe {
                            add_into(base.add(a0 + lane0 + 4 * q), row0);
                            add_into(base.add(a1 + lane0 + 4 * q), row1);
                        }
                    }
                }
            }
        }
    }
}
