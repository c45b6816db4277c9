//! AVX-512 VNNI: 512-bit `vpdpbusd`, [`MR`] rows x up to 4 panels (24 zmm accumulators).
//!
//! Must not: run on a CPU without avx512f, avx512bw and avx512vnni (see `super`).

use crate::{GROUP, MAX_CIN, MR, NR, Tile};
use core::arch::x86_64::{
    __m512i, _mm512_add_epi32, _mm512_dpbusd_epi32, _mm512_loadu_si512, _mm512_maskz_loadu_epi8,
    _mm512_set1_epi8, _mm512_set1_epi32, _mm512_setzero_si512, _mm512_storeu_si512,
    _mm512_xor_si512,
};
use core::mem::MaybeUninit;

/// `mac_tile` for a compile-time panel count: `MR * NB` accumulators in registers.
///
/// The rows are first flipped to `u8` (`x ^ 0x80`, one masked 64-byte load and one xor per
/// 64 inputs) into a stack buffer, so the inner loop is `NB` weight loads, `MR`
/// broadcast loads and `MR * NB` `vpdpbusd` per 4 input channels, no other vector
/// operation. (Flipping each broadcast instead also costs a vector-port uop per word, and
/// `xor(set1(x), set1(0x80..))` in the loop sends LLVM 21's optimiser into an endless
/// loop: rustc 1.95 never finishes compiling it.)
///
/// # Safety
/// `super::tile_fits(acc.len(), at, t)` holds and `t.nb == NB`; the CPU has avx512f,
/// avx512bw and avx512vnni.
#[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
pub(super) unsafe fn mac_tile_nb<const NB: usize>(acc: &mut [i32], at: &[usize; MR], t: &Tile<'_>) {
    const ROW_VECS: usize = MAX_CIN / 64;
    let mut buf = MaybeUninit::<[__m512i; MR * ROW_VECS]>::uninit();
    let bufp = buf.as_mut_ptr().cast::<__m512i>();
    let flip = _mm512_set1_epi8(-128);
    let chunks = t.c_in.div_ceil(64);
    for (r, row) in t.rows.iter().enumerate() {
        for c in 0..chunks {
            let left = t.c_in - 64 * c;
            let mask = if left >= 64 {
                u64::MAX
            } else {
                (1u64 << left) - 1
            };
            // SAFETY: the mask covers bytes 64 c .. min(64 c + 64, c_in) of a row holding
            // at least c_in bytes (tile_fits); masked-off bytes are not accessed. The
            // store goes to vector r * ROW_VECS + c < MR * ROW_VECS (c < chunks <=
            // ROW_VECS because c_in <= MAX_CIN, tile_fits) of the buffer.
            unsafe {
                let x = _mm512_maskz_loadu_epi8(mask, row.as_ptr().add(64 * c));
                bufp.add(r * ROW_VECS + c).write(_mm512_xor_si512(x, flip));
            }
        }
    }
    let words = bufp.cast::<i32>().cast_const();
    let w0 = t.weights.as_ptr();
    let mut v = [[_mm512_setzero_si512(); NB]; MR];
    for g in 0..t.c_in / 4 {
        let mut w = [_mm512_setzero_si512(); NB];
        for (p, wp) in w.iter_mut().enumerate() {
            // SAFETY: p < nb and g < c_in / 4, so the 64 bytes at
            // p * panel_stride + g * GROUP end at most at
            // (nb - 1) * panel_stride + (c_in / 4) * GROUP <= weights.len() (tile_fits).
            *wp = unsafe { _mm512_loadu_si512(w0.add(p * t.panel_stride + g * GROUP).cast()) };
        }
        for (r, vr) in v.iter_mut().enumerate() {
            // SAFETY: word g of row r lies in the row's first ceil(c_in / 64) vectors,
            // all written above (4 g + 4 <= c_in).
            let b = _mm512_set1_epi32(unsafe { words.add(r * ROW_VECS * 16 + g).read() });
            for (a, &wp) in vr.iter_mut().zip(&w) {
                *a = _mm512_dpbusd_epi32(*a, b, wp);
            }
        }
    }
    let base = acc.as_mut_ptr();
    for (vr, &a) in v.iter().zip(at) {
        for (p, &x) in vr.iter().enumerate() {
            // SAFETY: corr holds at least nb * NR i32 and a + nb * NR <= acc.len()
            // (tile_fits), so both 64-byte accesses are in bounds; `acc` is exclusively
            // borrowed; rows run one after another, so a repeated `a` adds each in turn.
            unsafe {
                let c = _mm512_loadu_si512(t.corr.as_ptr().add(p * NR).cast());
                let dst = base.add(a + p * NR);
                let old = _mm512_loadu_si512(dst.cast());
                _mm512_storeu_si512(dst.cast(), _mm512_add_epi32(old, _mm512_add_epi32(x, c)));
            }
        }
    }
}
