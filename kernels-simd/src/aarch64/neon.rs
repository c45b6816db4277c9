//! NEON without the dot product (Cortex-A53 / A72, every ARMv8-A core): per 4 input channels
//! and 4 output channels one `smull` (or `smull2`) of 8 weights by the 4 inputs repeated,
//! exact `i16` products, and one `sadalp` adding their pairs into `i32` lanes; the two pair
//! lanes of a channel are added once per row at the end (`addp`). Exact for every weight
//! (no 16-bit sum of two products is ever formed).
//!
//! Blocking: 2 rows x 16 channels (16 pair accumulators) per pass over the reduction, three
//! passes per panel (the `MR = 6` rows), 4 weight vectors and the two rows' broadcasts.
//!
//! Must not: run on shapes `crate::tile_fits` rejects (see `super`).

use super::{add_into, row_word};
use crate::{GROUP, MR, NR, Tile};
use core::arch::aarch64::{
    int32x4_t, vaddq_s32, vdupq_n_s32, vget_low_s8, vld1q_s8, vld1q_s32, vmull_high_s8, vmull_s8,
    vpadalq_s16, vpaddq_s32, vreinterpretq_s8_s32,
};

/// # Safety
/// `crate::tile_fits(acc.len(), at, t)` holds (NEON is part of every aarch64 target).
#[target_feature(enable = "neon")]
pub(super) unsafe fn mac_tile(acc: &mut [i32], at: &[usize; MR], t: &Tile<'_>) {
    let groups = t.c_in / 4;
    let base = acc.as_mut_ptr();
    for p in 0..t.nb {
        // SAFETY: p < nb, so p * panel_stride <= weights.len() (tile_fits).
        let wp = unsafe { t.weights.as_ptr().add(p * t.panel_stride) };
        for (rows, ats) in t.rows.chunks_exact(2).zip(at.chunks_exact(2)) {
            let mut v = [[vdupq_n_s32(0); 8]; 2];
            for g in 0..groups {
                // SAFETY: g < c_in / 4: the 64 bytes at p * panel_stride + g * GROUP end at
                // most at (nb - 1) * panel_stride + (c_in / 4) * GROUP <= weights.len().
                let w = unsafe {
                    let at_g = wp.add(g * GROUP);
                    [
                        vld1q_s8(at_g),
                        vld1q_s8(at_g.add(16)),
                        vld1q_s8(at_g.add(32)),
                        vld1q_s8(at_g.add(48)),
                    ]
                };
                for (vr, row) in v.iter_mut().zip(rows) {
                    // SAFETY: 4 g + 4 <= c_in <= row.len() (tile_fits).
                    let x = vreinterpretq_s8_s32(vdupq_n_s32(unsafe { row_word(row, g) }));
                    let xl = vget_low_s8(x);
                    for (pair, &wq) in vr.chunks_exact_mut(2).zip(&w) {
                        if let [lo, hi] = pair {
                            // lanes: (channel 4q + i, inputs 0-1 / 2-3) for i = 0, 1 ...
                            *lo = vpadalq_s16(*lo, vmull_s8(vget_low_s8(wq), xl));
                            // ... and for i = 2, 3
                            *hi = vpadalq_s16(*hi, vmull_high_s8(wq, x));
                        }
                    }
                }
            }
            for (vr, &a) in v.iter().zip(ats) {
                for (q, pair) in vr.chunks_exact(2).enumerate() {
                    if let [lo, hi] = pair {
                        // SAFETY: corr holds >= nb * NR i32 and a + nb * NR <= acc.len()
                        // (tile_fits): the 4 i32 at p * NR + 4 q (< nb * NR) are in bounds;
                        // `acc` is exclusively borrowed; rows are added one after another,
                        // so a repeated `a` adds each in turn.
                        unsafe {
                            let c = vld1q_s32(t.corr.as_ptr().add(p * NR + 4 * q));
                            let s: int32x4_t = vpaddq_s32(*lo, *hi);
                            add_into(base.add(a + p * NR + 4 * q), vaddq_s32(s, c));
                        }
                    }
                }
            }
        }
    }
}
