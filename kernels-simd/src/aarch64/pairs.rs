//! NEON [`crate::pairs::conv_pairs`] (every aarch64 path): per present neighbour its 16-bit
//! pair `(a0, a1)`, then per 16 output channels one de-interleaving weight load (`ld2`:
//! the 16 `w0` and the 16 `w1` bytes), four widenings to `i16` (`sxtl` / `sxtl2`) and eight
//! `smlal` / `smlal2` by the scalar `a0` or `a1` into the `i32` lanes: exact, as the
//! portable definition (`|a| <= 384`, `|a w| <= 49152`).
//!
//! Must not: run on shapes `PairConv::fits` rejects.

use crate::pairs::{ABSENT, PAIRS_COUT_MAX, PairConv, pair_of, present_mask};
use core::arch::aarch64::{
    int32x4_t, vdupq_n_s32, vget_low_s8, vget_low_s16, vld2q_s8, vmlal_high_n_s16, vmlal_n_s16,
    vmovl_high_s8, vmovl_s8, vst1q_s32,
};

/// # Safety
/// `t.fits()` holds and `H * 16 == t.c_out` (NEON is part of every aarch64 target).
#[target_feature(enable = "neon")]
pub(super) unsafe fn conv_pairs<E, const H: usize>(t: &PairConv<'_>, mut epi: E)
where
    E: FnMut(usize, &[i32; PAIRS_COUT_MAX]),
{
    let stride = 2 * t.c_out;
    // fits() has k >= 1; testing it here, where `chunks_exact` needs it, lets the optimiser
    // drop that call's zero-size panic (the C ABI's no-panic link check).
    if t.k == 0 {
        return;
    }
    for (o, row) in t.nbr.chunks_exact(t.k).enumerate() {
        let mut mask = present_mask(row);
        let mut v = [[vdupq_n_s32(0); 4]; H];
        while mask != 0 {
            let j = mask.trailing_zeros() as usize;
            mask &= mask - 1;
            let pair = pair_of(t, row.get(j).copied().unwrap_or(ABSENT));
            let (a0, a1) = (pair as i16, (pair >> 16) as i16);
            // SAFETY: j < row.len() = k (the mask has bits only for entries of the row) and
            // k * 2 * c_out <= weights.len() (fits): the 2 * c_out = 32 H bytes at j * stride
            // are in bounds.
            let w = unsafe { t.weights.as_ptr().add(j * stride) };
            for (h, vh) in v.iter_mut().enumerate() {
                // SAFETY: as above, 32 bytes at 32 h < 2 * c_out.
                let wd = unsafe { vld2q_s8(w.add(32 * h)) };
                let (w0l, w0h) = (vmovl_s8(vget_low_s8(wd.0)), vmovl_high_s8(wd.0));
                let (w1l, w1h) = (vmovl_s8(vget_low_s8(wd.1)), vmovl_high_s8(wd.1));
                let [c0, c1, c2, c3] = vh;
                *c0 = vmlal_n_s16(
                    vmlal_n_s16(*c0, vget_low_s16(w0l), a0),
                    vget_low_s16(w1l),
                    a1,
                );
                *c1 = vmlal_high_n_s16(vmlal_high_n_s16(*c1, w0l, a0), w1l, a1);
                *c2 = vmlal_n_s16(
                    vmlal_n_s16(*c2, vget_low_s16(w0h), a0),
                    vget_low_s16(w1h),
                    a1,
                );
                *c3 = vmlal_high_n_s16(vmlal_high_n_s16(*c3, w0h, a0), w1h, a1);
            }
        }
        let mut acc = [0i32; PAIRS_COUT_MAX];
        for (chunk, vh) in acc.chunks_exact_mut(16).zip(&v) {
            for (lanes, &x) in chunk.chunks_exact_mut(4).zip(vh) {
                let x: int32x4_t = x;
                // SAFETY: `lanes` is 4 writable i32.
                unsafe { vst1q_s32(lanes.as_mut_ptr(), x) };
            }
        }
        epi(o, &acc);
    }
}
