//! AVX-VNNI: 256-bit VEX `vpdpbusd` (`u8 x i8`, four products into each `i32` lane) on
//! inputs flipped to `u8` (`x ^ 0x80`, input bias 128). Blocking: all [`MR`] rows x 16
//! channels (12 ymm accumulators) per pass over the reduction, one pass per panel.
//!
//! Must not: run on a CPU without avx2 and avxvnni (see `super`).

use super::load_row_chunk;
use crate::{GROUP, MAX_CIN, MR, NR, Tile};
use core::arch::x86_64::{
    __m256i, _mm256_add_epi32, _mm256_dpbusd_avx_epi32, _mm256_loadu_si256, _mm256_set1_epi8,
    _mm256_set1_epi32, _mm256_setzero_si256, _mm256_storeu_si256, _mm256_xor_si256,
};
use core::mem::MaybeUninit;

/// # Safety
/// `crate::tile_fits(acc.len(), at, t)` holds and the CPU has avx2 and avxvnni.
#[target_feature(enable = "avx2,avxvnni")]
pub(super) unsafe fn mac_tile(acc: &mut [i32], at: &[usize; MR], t: &Tile<'_>) {
    const ROW_VECS: usize = MAX_CIN / 32;
    const ROW_WORDS: usize = ROW_VECS * 8;
    // The rows flipped to u8 once (see `super::avx512` for why not per broadcast).
    let mut buf = MaybeUninit::<[__m256i; MR * ROW_VECS]>::uninit();
    let bufp = buf.as_mut_ptr().cast::<__m256i>();
    let flip = _mm256_set1_epi8(-128);
    let chunks = t.c_in.div_ceil(32);
    for (r, row) in t.rows.iter().enumerate() {
        for c in 0..chunks {
            // SAFETY: as in `super::avx2::mac_tile`.
            unsafe {
                let x = load_row_chunk(row, c, t.c_in);
                bufp.add(r * ROW_VECS + c).write(_mm256_xor_si256(x, flip));
            }
        }
    }
    let words = bufp.cast::<i32>().cast_const();
    let groups = t.c_in / 4;
    let base = acc.as_mut_ptr();
    for p in 0..t.nb {
        // SAFETY: p < nb, so p * panel_stride <= weights.len() (tile_fits).
        let wp = unsafe { t.weights.as_ptr().add(p * t.panel_stride) };
        let mut v = [[_mm256_setzero_si256(); 2]; MR];
        for g in 0..groups {
            // SAFETY: as in `super::avx2::mac_tile`.
            let (w0, w1) = unsafe {
                (
                    _mm256_loadu_si256(wp.add(g * GROUP).cast()),
                    _mm256_loadu_si256(wp.add(g * GROUP + 32).cast()),
                )
            };
            for (r, vr) in v.iter_mut().enumerate() {
                // SAFETY: word g of flipped row r was written above (4 g + 4 <= c_in).
                let b = _mm256_set1_epi32(unsafe { words.add(r * ROW_WORDS + g).read() });
                vr[0] = _mm256_dpbusd_avx_epi32(vr[0], b, w0);
                vr[1] = _mm256_dpbusd_avx_epi32(vr[1], b, w1);
            }
        }
        for (vr, &a) in v.iter().zip(at) {
            for (q, &x) in vr.iter().enumerate() {
                // SAFETY: as in `super::avx2::mac_tile`.
                unsafe {
                    let c = _mm256_loadu_si256(t.corr.as_ptr().add(p * NR + 8 * q).cast());
                    let dst = base.add(a + p * NR + 8 * q);
                    let old = _mm256_loadu_si256(dst.cast_const().cast());
                    _mm256_storeu_si256(dst.cast(), _mm256_add_epi32(old, _mm256_add_epi32(x, c)));
                }
            }
        }
    }
}
