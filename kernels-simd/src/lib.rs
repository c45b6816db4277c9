//! SIMD microkernels for trav's int8 convolutions.
//!
//! One operation, [`dot_u8s8`]: `acc[c] += Σ_ci (row[ci] + 128) * w[ci][c]` for one output
//! row and one panel of [`NR`] output channels, weights packed `[ceil(C_in / 4)][NR][4]`
//! (`trav_core::kernels::pack_conv_weights` writes that layout, zero-padded). With
//! `target_feature = "avx512vnni"` (and `avx512f`) enabled at compile time (e.g.
//! `-C target-cpu=native` on a VNNI CPU) it is one `vpdpbusd` per 4 input channels; without,
//! a portable scalar loop computes the same bits. There is no runtime feature detection
//! (no_std); [`VNNI`] says which path was compiled.
//!
//! Must not: allocate, panic, or read/write outside the slices it is given. `unsafe` lives
//! only in the `x86` module, each block with a `// SAFETY:` comment.
#![no_std]
#![deny(unsafe_op_in_unsafe_fn)]
#![deny(clippy::indexing_slicing)]

/// Output channels per panel (one 512-bit vector of `i32`).
pub const NR: usize = 16;

/// Bytes of one packed weight group (4 input channels x [`NR`] outputs).
pub const GROUP: usize = 4 * NR;

/// Whether the AVX-512 VNNI path is compiled in.
pub const VNNI: bool = cfg!(all(
    target_arch = "x86_64",
    target_feature = "avx512f",
    target_feature = "avx512vnni"
));

/// `acc[c] += Σ_{ci < row.len()} (row[ci] + 128) * panel[ci / 4][c][ci % 4]`, i.e. the
/// inputs taken as `u8` (`x ^ 0x80`), weights as `i8`, wrapping `i32` sums. Returns `false`
/// and leaves `acc` untouched when `panel` is shorter than `ceil(row.len() / 4) * GROUP`.
pub fn dot_u8s8(acc: &mut [i32; NR], row: &[i8], panel: &[i8]) -> bool {
    if panel.len() < row.len().div_ceil(4).saturating_mul(GROUP) {
        return false;
    }
    #[cfg(all(
        target_arch = "x86_64",
        target_feature = "avx512f",
        target_feature = "avx512vnni"
    ))]
    {
        x86::dot_u8s8(acc, row, panel);
    }
    #[cfg(not(all(
        target_arch = "x86_64",
        target_feature = "avx512f",
        target_feature = "avx512vnni"
    )))]
    {
        portable::dot_u8s8(acc, row, panel);
    }
    true
}

/// The portable definition (also the oracle of the x86 path's test).
pub fn dot_u8s8_portable(acc: &mut [i32; NR], row: &[i8], panel: &[i8]) -> bool {
    if panel.len() < row.len().div_ceil(4).saturating_mul(GROUP) {
        return false;
    }
    portable::dot_u8s8(acc, row, panel);
    true
}

/// Four inputs as `u8` (`x ^ 0x80`), zero past the end of a short tail.
#[inline(always)]
fn quad(x: &[i8]) -> [u8; 4] {
    let mut q = [0u8; 4];
    for (d, &s) in q.iter_mut().zip(x) {
        *d = (s as u8) ^ 0x80;
    }
    q
}

mod portable {
    use super::{GROUP, NR, quad};

    pub(crate) fn dot_u8s8(acc: &mut [i32; NR], row: &[i8], panel: &[i8]) {
        for (x, w) in row.chunks(4).zip(panel.chunks_exact(GROUP)) {
            let u = quad(x).map(i32::from);
            for (a, w4) in acc.iter_mut().zip(w.chunks_exact(4)) {
                for (&ut, &wt) in u.iter().zip(w4) {
                    *a = a.wrapping_add(ut * i32::from(wt));
                }
            }
        }
    }
}

#[cfg(all(
    target_arch = "x86_64",
    target_feature = "avx512f",
    target_feature = "avx512vnni"
))]
#[allow(unsafe_code)]
mod x86 {
    use super::{GROUP, NR, quad};
    use core::arch::x86_64::{
        __m512i, _mm512_add_epi32, _mm512_dpbusd_epi32, _mm512_loadu_si512, _mm512_set1_epi32,
        _mm512_setzero_si512, _mm512_storeu_si512,
    };

    /// One `vpdpbusd`: `v += u8(x) . w` over one group of 4 inputs packed in `u`
    /// (already flipped to `u8`).
    #[target_feature(enable = "avx512f,avx512vnni")]
    #[inline]
    fn step(v: __m512i, u: i32, w: &[i8]) -> __m512i {
        if w.len() < GROUP {
            return v;
        }
        let b = _mm512_set1_epi32(u);
        // SAFETY: `w` holds at least GROUP = 64 bytes (checked above); unaligned load.
        let wv = unsafe { _mm512_loadu_si512(w.as_ptr().cast()) };
        _mm512_dpbusd_epi32(v, b, wv)
    }

    /// Four inputs as one little-endian word, flipped to `u8` (`x ^ 0x80` per byte).
    #[inline(always)]
    fn word(x: &[i8]) -> i32 {
        match *x {
            [a, b, c, d] => i32::from_le_bytes([a as u8, b as u8, c as u8, d as u8]) ^ FLIP,
            _ => i32::from_le_bytes(quad(x)),
        }
    }

    const FLIP: i32 = 0x8080_8080_u32 as i32;

    /// Caller guarantees `panel.len() >= ceil(row.len() / 4) * GROUP` (checked in
    /// `super::dot_u8s8`); every load is also bounded by the chunk lengths.
    #[target_feature(enable = "avx512f,avx512vnni")]
    pub(crate) fn dot_u8s8_avx512(acc: &mut [i32; NR], row: &[i8], panel: &[i8]) {
        // SAFETY: `acc` is 16 i32 = 64 readable bytes; `loadu` has no alignment requirement.
        let mut v0: __m512i = unsafe { _mm512_loadu_si512(acc.as_ptr().cast()) };
        let mut v1 = _mm512_setzero_si512();
        let mut v2 = _mm512_setzero_si512();
        let mut v3 = _mm512_setzero_si512();
        // Four groups (16 inputs, 256 weight bytes) per iteration, four independent chains
        // to hide vpdpbusd's latency; then the remaining groups, then a short tail.
        let mut xs = row.chunks_exact(16);
        let mut ws = panel.chunks_exact(4 * GROUP);
        for (x, w) in xs.by_ref().zip(ws.by_ref()) {
            let (Some((x0, x1)), Some((w0, w1))) =
                (x.split_at_checked(8), w.split_at_checked(2 * GROUP))
            else {
                break;
            };
            let (Some((xa, xb)), Some((xc, xd))) = (x0.split_at_checked(4), x1.split_at_checked(4))
            else {
                break;
            };
            let (Some((wa, wb)), Some((wc, wd))) =
                (w0.split_at_checked(GROUP), w1.split_at_checked(GROUP))
            else {
                break;
            };
            v0 = step(v0, word(xa), wa);
            v1 = step(v1, word(xb), wb);
            v2 = step(v2, word(xc), wc);
            v3 = step(v3, word(xd), wd);
        }
        let done = row.len() - xs.remainder().len();
        let rest_w = panel.get(done / 4 * GROUP..).unwrap_or(&[]);
        for (x, w) in xs.remainder().chunks(4).zip(rest_w.chunks_exact(GROUP)) {
            v1 = step(v1, word(x), w);
        }
        let v = _mm512_add_epi32(_mm512_add_epi32(v0, v1), _mm512_add_epi32(v2, v3));
        // SAFETY: `acc` is 64 writable bytes, exclusively borrowed; unaligned store.
        unsafe { _mm512_storeu_si512(acc.as_mut_ptr().cast(), v) };
    }

    #[inline(always)]
    pub(crate) fn dot_u8s8(acc: &mut [i32; NR], row: &[i8], panel: &[i8]) {
        // SAFETY: this module is only compiled when avx512f and avx512vnni are enabled for
        // the whole build (`cfg(target_feature)` on the module), so the CPU the binary is
        // built for has them.
        unsafe { dot_u8s8_avx512(acc, row, panel) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn compiled_path_matches_portable() {
        let mut seed = 0x1234_5678_9abc_def0u64;
        let mut next = || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            seed
        };
        let mut panel = [0i8; 18 * GROUP];
        for len in 0..=70usize {
            for p in panel.iter_mut() {
                *p = next() as i8;
            }
            // zero the padding lanes past `len`, as the packer does
            for (g, grp) in panel.chunks_exact_mut(GROUP).enumerate() {
                for (i, w) in grp.iter_mut().enumerate() {
                    if g * 4 + i % 4 >= len {
                        *w = 0;
                    }
                }
            }
            let row: [i8; 72] = core::array::from_fn(|_| next() as i8);
            let row = &row[..len];
            let init: [i32; NR] = core::array::from_fn(|_| next() as i32 >> 4);
            let (mut a, mut b) = (init, init);
            assert!(dot_u8s8(&mut a, row, &panel));
            assert!(dot_u8s8_portable(&mut b, row, &panel));
            assert_eq!(a, b, "len {len}");
            // independent check of one lane
            let mut want = init[3];
            for (ci, &x) in row.iter().enumerate() {
                want += (i32::from(x) + 128) * i32::from(panel[(ci / 4) * GROUP + 3 * 4 + ci % 4]);
            }
            assert_eq!(a[3], want);
        }
        let mut a = [0; NR];
        assert!(!dot_u8s8(&mut a, &[1; 5], &panel[..GROUP]));
        assert_eq!(a, [0; NR]);
    }
}
