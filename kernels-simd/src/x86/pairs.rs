//! AVX2 [`crate::pairs::conv_pairs`]: per present neighbour one `vpbroadcastd` of its
//! 16-bit pair, then per 8 output channels one widening weight load (`vpmovsxbw`), one
//! `vpmaddwd` and one `vpaddd`
//! into 4 (32 channels) or 2 (16) ymm accumulators. Runs on every x86 path's token (each
//! implies AVX2, see [`crate::isa`]).
//!
//! Must not: run on a CPU without avx2, or on shapes `PairConv::fits` rejects.

use crate::pairs::{ABSENT, PAIRS_COUT_MAX, PairConv, pair_of, present_mask};
use core::arch::x86_64::{
    __m128i, __m256i, _mm_loadu_si128, _mm256_add_epi32, _mm256_castsi256_ps, _mm256_cmpeq_epi32,
    _mm256_cvtepi8_epi16, _mm256_loadu_si256, _mm256_madd_epi16, _mm256_movemask_ps,
    _mm256_set1_epi32, _mm256_setzero_si256, _mm256_storeu_si256,
};

/// Bit `j` set for each entry of `row` (at most 128) that is not [`ABSENT`]: 8 entries per
/// `vpcmpeqd` + `vmovmskps`, the tail as [`present_mask`].
#[target_feature(enable = "avx2")]
#[inline]
fn mask_avx2(row: &[u32]) -> u128 {
    let absent = _mm256_set1_epi32(-1);
    let mut mask = 0u128;
    let mut chunks = row.chunks_exact(8);
    for (c, chunk) in chunks.by_ref().take(16).enumerate() {
        // SAFETY: `chunk` is 8 u32 = 32 readable bytes; unaligned load.
        let v = unsafe { _mm256_loadu_si256(chunk.as_ptr().cast::<__m256i>()) };
        let gone = _mm256_movemask_ps(_mm256_castsi256_ps(_mm256_cmpeq_epi32(v, absent)));
        mask |= u128::from(!(gone as u8)) << (8 * c);
    }
    let done = row.len() - chunks.remainder().len();
    if done < 128 {
        mask |= present_mask(chunks.remainder()) << done;
    }
    mask
}

/// # Safety
/// The CPU has avx2 and `t.fits()` holds.
#[target_feature(enable = "avx2")]
pub(super) unsafe fn conv_pairs<E, const V: usize>(t: &PairConv<'_>, mut epi: E)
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
        let mut mask = mask_avx2(row);
        let mut v = [_mm256_setzero_si256(); V];
        while mask != 0 {
            let j = mask.trailing_zeros() as usize;
            mask &= mask - 1;
            let b = _mm256_set1_epi32(pair_of(t, row.get(j).copied().unwrap_or(ABSENT)));
            // SAFETY: j < row.len() = k (the mask has bits only for entries of the row) and
            // k * 2 * c_out <= weights.len() (fits), so the V * 16 = 2 * c_out bytes at
            // j * stride are in bounds; unaligned loads.
            let w = unsafe { t.weights.as_ptr().add(j * stride) };
            for (q, acc) in v.iter_mut().enumerate() {
                // SAFETY: as above, 16 bytes at 16 q < 2 * c_out.
                let wq = unsafe { _mm_loadu_si128(w.add(16 * q).cast::<__m128i>()) };
                let wq = _mm256_cvtepi8_epi16(wq);
                *acc = _mm256_add_epi32(*acc, _mm256_madd_epi16(b, wq));
            }
        }
        let mut acc = [0i32; PAIRS_COUT_MAX];
        for (q, x) in v.iter().enumerate() {
            // SAFETY: 8 i32 at 8 q <= 8 (V - 1) < PAIRS_COUT_MAX (V <= 4).
            unsafe { _mm256_storeu_si256(acc.as_mut_ptr().add(8 * q).cast::<__m256i>(), *x) };
        }
        epi(o, &acc);
    }
}
