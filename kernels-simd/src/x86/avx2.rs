//! AVX2: the exact `i8 x i8` dot product without VNNI. Per 4 input channels and 8 output
//! channels, `vpsignb` moves the sign of the input onto the weight, `vpmaddubsw` multiplies
//! `|x|` (as `u8`, so `|-128| = 128` is exact) by `sign(x) w` and adds pairs into 16 bits
//! (at most `2 * 128 * 127 = 32512`: no saturation while the weights lie in `[-127, 127]`),
//! and `vpmaddwd` against ones widens the pairs to the `i32` lane. The input bias is 0.
//!
//! Blocking: 3 rows x 16 channels (6 ymm accumulators) per pass over the reduction, two
//! passes per panel (the `MR = 6` rows), so 16 registers hold the accumulators, both weight
//! vectors, the broadcasts and the ones.
//!
//! Must not: run on a CPU without avx2 (see `super`).

use super::load_row_chunk;
use crate::{GROUP, MAX_CIN, MR, NR, Tile};
use core::arch::x86_64::{
    __m256i, _mm256_abs_epi8, _mm256_add_epi32, _mm256_loadu_si256, _mm256_madd_epi16,
    _mm256_maddubs_epi16, _mm256_set1_epi16, _mm256_set1_epi32, _mm256_setzero_si256,
    _mm256_sign_epi8, _mm256_storeu_si256,
};
use core::mem::MaybeUninit;

/// Rows per pass.
const HALF: usize = MR / 2;

/// # Safety
/// `crate::tile_fits(acc.len(), at, t)` holds and the CPU has avx2.
#[target_feature(enable = "avx2")]
pub(super) unsafe fn mac_tile(acc: &mut [i32], at: &[usize; MR], t: &Tile<'_>) {
    const ROW_VECS: usize = MAX_CIN / 32;
    const ROW_WORDS: usize = ROW_VECS * 8;
    // |x| of every row, as u8, in 32-byte vectors.
    let mut buf = MaybeUninit::<[__m256i; MR * ROW_VECS]>::uninit();
    let bufp = buf.as_mut_ptr().cast::<__m256i>();
    let chunks = t.c_in.div_ceil(32);
    for (r, row) in t.rows.iter().enumerate() {
        for c in 0..chunks {
            // SAFETY: rows hold >= c_in bytes, c_in % 4 == 0 (tile_fits) and 32 c < c_in;
            // vector r * ROW_VECS + c < MR * ROW_VECS because c_in <= MAX_CIN.
            unsafe {
                let x = load_row_chunk(row, c, t.c_in);
                bufp.add(r * ROW_VECS + c).write(_mm256_abs_epi8(x));
            }
        }
    }
    let abs_words = bufp.cast::<i32>().cast_const();
    let ones = _mm256_set1_epi16(1);
    let groups = t.c_in / 4;
    let base = acc.as_mut_ptr();
    let (rows_lo, rows_hi) = t.rows.split_at(HALF);
    let (at_lo, at_hi) = at.split_at(HALF);
    for p in 0..t.nb {
        // SAFETY: p < nb, so p * panel_stride <= weights.len() (tile_fits).
        let wp = unsafe { t.weights.as_ptr().add(p * t.panel_stride) };
        for (h, (rows, ats)) in [(rows_lo, at_lo), (rows_hi, at_hi)].into_iter().enumerate() {
            let mut v = [[_mm256_setzero_si256(); 2]; HALF];
            for g in 0..groups {
                // SAFETY: g < c_in / 4: the 64 bytes at p * panel_stride + g * GROUP end at
                // most at (nb - 1) * panel_stride + (c_in / 4) * GROUP <= weights.len().
                let (w0, w1) = unsafe {
                    (
                        _mm256_loadu_si256(wp.add(g * GROUP).cast()),
                        _mm256_loadu_si256(wp.add(g * GROUP + 32).cast()),
                    )
                };
                for (i, (vi, row)) in v.iter_mut().zip(rows).enumerate() {
                    let r = HALF * h + i;
                    // SAFETY: 4 g + 4 <= c_in <= row.len() (unaligned 4-byte read), and
                    // word g of abs row r was written above (4 g + 4 <= c_in).
                    let (xs, xa) = unsafe {
                        (
                            row.as_ptr().add(4 * g).cast::<i32>().read_unaligned(),
                            abs_words.add(r * ROW_WORDS + g).read(),
                        )
                    };
                    let (xs, xa) = (_mm256_set1_epi32(xs), _mm256_set1_epi32(xa));
                    let p0 = _mm256_maddubs_epi16(xa, _mm256_sign_epi8(w0, xs));
                    let p1 = _mm256_maddubs_epi16(xa, _mm256_sign_epi8(w1, xs));
                    vi[0] = _mm256_add_epi32(vi[0], _mm256_madd_epi16(p0, ones));
                    vi[1] = _mm256_add_epi32(vi[1], _mm256_madd_epi16(p1, ones));
                }
            }
            for (vi, &a) in v.iter().zip(ats) {
                for (q, &x) in vi.iter().enumerate() {
                    // SAFETY: corr holds >= nb * NR i32 and a + nb * NR <= acc.len()
                    // (tile_fits): both 32-byte accesses at p * NR + 8 q (< nb * NR) are in
                    // bounds; `acc` is exclusively borrowed; rows are added one after
                    // another, so a repeated `a` adds each in turn.
                    unsafe {
                        let c = _mm256_loadu_si256(t.corr.as_ptr().add(p * NR + 8 * q).cast());
                        let dst = base.add(a + p * NR + 8 * q);
                        let old = _mm256_loadu_si256(dst.cast_const().cast());
                        _mm256_storeu_si256(
                            dst.cast(),
                            _mm256_add_epi32(old, _mm256_add_epi32(x, c)),
                        );
                    }
                }
            }
        }
    }
}
