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
//!
//! The register-blocked microkernel, [`mac_tile`]: [`MR`] gathered input rows times up to
//! [`NB_MAX`] panels (64 output channels) for one kernel offset, `MR x NB` accumulators held
//! in registers across the whole reduction, accumulated into rows of a caller buffer (the
//! sparse convolution's output tile). Each weight vector loaded feeds `MR` `vpdpbusd`s, each
//! broadcast input word `NB` of them.
//!
//! Must not: allocate, panic, or read/write outside the slices it is given. `unsafe` lives
//! only in the `x86` module, each block with a `// SAFETY:` comment.
#![no_std]
#![deny(unsafe_op_in_unsafe_fn)]
#![deny(clippy::indexing_slicing)]

pub mod requant;

/// Output channels per panel (one 512-bit vector of `i32`).
pub const NR: usize = 16;

/// Bytes of one packed weight group (4 input channels x [`NR`] outputs).
pub const GROUP: usize = 4 * NR;

/// Whether the AVX-512 VNNI path is compiled in.
pub const VNNI: bool = cfg!(all(
    target_arch = "x86_64",
    target_feature = "avx512f",
    target_feature = "avx512bw",
    target_feature = "avx512vnni"
));

/// Rows (gathered input voxels) per [`mac_tile`] call.
pub const MR: usize = 6;

/// Most weight panels ([`NR`] output channels each) per [`mac_tile`] call.
pub const NB_MAX: usize = 4;

/// Most input channels per [`mac_tile`] call (its stack buffer of flipped rows is
/// `MR * MAX_CIN` bytes).
pub const MAX_CIN: usize = 512;

/// One [`mac_tile`] problem: `MR` input rows, `nb` weight panels of one kernel offset.
#[derive(Clone, Copy, Debug)]
pub struct Tile<'a> {
    /// The gathered input rows (`i8`), each at least `c_in` long.
    pub rows: [&'a [i8]; MR],
    /// Input channels; a multiple of 4.
    pub c_in: usize,
    /// Packed weights: panel `p`'s groups start at `p * panel_stride`, `c_in / 4` groups of
    /// [`GROUP`] bytes (`[NR][4]`), the `trav_core::kernels::pack_conv_weights` layout.
    pub weights: &'a [i8],
    /// Bytes between consecutive panels in `weights`.
    pub panel_stride: usize,
    /// Panels, `1..=NB_MAX`.
    pub nb: usize,
    /// Added to every row's accumulators: `nb * NR` values (the zero-point correction of
    /// this offset).
    pub corr: &'a [i32],
}

/// `acc[at[r] + p * NR + c] += corr[p * NR + c] + Σ_{ci < c_in} (rows[r][ci] + 128) *
/// w_p[ci / 4][c][ci % 4]` for every row `r < MR`, panel `p < nb`, lane `c < NR`: inputs as
/// `u8` (`x ^ 0x80`), weights `i8`, wrapping `i32` sums. Rows may repeat an `at` (padding
/// rows aimed at a scratch row): each row is then added in turn. Returns `false` and touches
/// nothing when a shape is off (`c_in % 4 != 0`, `nb` outside `1..=NB_MAX`, a row shorter
/// than `c_in`, `weights` or `corr` too short, an `at[r] + nb * NR` past `acc.len()`).
pub fn mac_tile(acc: &mut [i32], at: &[usize; MR], t: &Tile<'_>) -> bool {
    if !tile_fits(acc.len(), at, t) {
        return false;
    }
    #[cfg(all(
        target_arch = "x86_64",
        target_feature = "avx512f",
        target_feature = "avx512bw",
        target_feature = "avx512vnni"
    ))]
    {
        x86::mac_tile(acc, at, t);
    }
    #[cfg(not(all(
        target_arch = "x86_64",
        target_feature = "avx512f",
        target_feature = "avx512bw",
        target_feature = "avx512vnni"
    )))]
    {
        portable::mac_tile(acc, at, t);
    }
    true
}

/// The portable definition of [`mac_tile`] (the oracle of the x86 path's test).
pub fn mac_tile_portable(acc: &mut [i32], at: &[usize; MR], t: &Tile<'_>) -> bool {
    if !tile_fits(acc.len(), at, t) {
        return false;
    }
    portable::mac_tile(acc, at, t);
    true
}

/// Every bound [`mac_tile`]'s loads and stores rely on.
fn tile_fits(acc_len: usize, at: &[usize; MR], t: &Tile<'_>) -> bool {
    if !t.c_in.is_multiple_of(4) || t.c_in > MAX_CIN || t.nb == 0 || t.nb > NB_MAX {
        return false;
    }
    let width = t.nb * NR;
    let groups_len = (t.c_in / 4).saturating_mul(GROUP);
    let w_need = (t.nb - 1)
        .checked_mul(t.panel_stride)
        .and_then(|x| x.checked_add(groups_len));
    let w_ok = matches!(w_need, Some(n) if n <= t.weights.len());
    w_ok && t.corr.len() >= width
        && t.rows.iter().all(|r| r.len() >= t.c_in)
        && at
            .iter()
            .all(|&a| matches!(a.checked_add(width), Some(e) if e <= acc_len))
}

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
        target_feature = "avx512bw",
        target_feature = "avx512vnni"
    ))]
    {
        x86::dot_u8s8(acc, row, panel);
    }
    #[cfg(not(all(
        target_arch = "x86_64",
        target_feature = "avx512f",
        target_feature = "avx512bw",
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
    use super::{GROUP, MR, NR, Tile, quad};

    /// Shapes checked by `super::tile_fits`.
    pub(crate) fn mac_tile(acc: &mut [i32], at: &[usize; MR], t: &Tile<'_>) {
        let width = t.nb * NR;
        for (row, &a) in t.rows.iter().zip(at) {
            let Some(dst) = acc.get_mut(a..a + width) else {
                return;
            };
            for (p, (lanes, corr)) in dst
                .chunks_exact_mut(NR)
                .zip(t.corr.chunks_exact(NR))
                .enumerate()
            {
                let panel = t.weights.get(p * t.panel_stride..).unwrap_or(&[]);
                let mut sum = [0i32; NR];
                for (x, w) in row
                    .get(..t.c_in)
                    .unwrap_or(&[])
                    .chunks_exact(4)
                    .zip(panel.chunks_exact(GROUP))
                {
                    let u = quad(x).map(i32::from);
                    for (s, w4) in sum.iter_mut().zip(w.chunks_exact(4)) {
                        for (&ut, &wt) in u.iter().zip(w4) {
                            *s = s.wrapping_add(ut * i32::from(wt));
                        }
                    }
                }
                for ((l, s), c) in lanes.iter_mut().zip(sum).zip(corr) {
                    *l = l.wrapping_add(s).wrapping_add(*c);
                }
            }
        }
    }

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
    target_feature = "avx512bw",
    target_feature = "avx512vnni"
))]
#[allow(unsafe_code)]
mod x86 {
    use super::{GROUP, MAX_CIN, MR, NR, Tile, quad};
    use core::arch::x86_64::{
        __m512i, _mm512_add_epi32, _mm512_dpbusd_epi32, _mm512_loadu_si512,
        _mm512_maskz_loadu_epi8, _mm512_set1_epi8, _mm512_set1_epi32, _mm512_setzero_si512,
        _mm512_storeu_si512, _mm512_xor_si512,
    };
    use core::mem::MaybeUninit;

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
    unsafe fn mac_tile_nb<const NB: usize>(acc: &mut [i32], at: &[usize; MR], t: &Tile<'_>) {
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

    #[inline(always)]
    pub(crate) fn mac_tile(acc: &mut [i32], at: &[usize; MR], t: &Tile<'_>) {
        // SAFETY: the module is compiled only with avx512f and avx512vnni enabled for the
        // whole build; `super::mac_tile` checked `tile_fits` and `t.nb` selects the matching
        // instance.
        unsafe {
            match t.nb {
                1 => mac_tile_nb::<1>(acc, at, t),
                2 => mac_tile_nb::<2>(acc, at, t),
                3 => mac_tile_nb::<3>(acc, at, t),
                _ => mac_tile_nb::<4>(acc, at, t),
            }
        }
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

    #[test]
    fn mac_tile_matches_portable_and_the_definition() {
        extern crate std;
        use std::vec;
        use std::vec::Vec;
        let mut seed = 0x0bad_cafe_dead_beefu64;
        let mut next = move || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            seed
        };
        for &c_in in &[4usize, 8, 32, 36, 60, 64, 96, 128, 132, 384, 512] {
            for nb in 1..=NB_MAX {
                let groups = c_in / 4;
                let stride = groups * GROUP + 64 * (next() % 3) as usize;
                let weights: Vec<i8> = (0..(nb - 1) * stride + groups * GROUP)
                    .map(|_| next() as i8)
                    .collect();
                let input: Vec<i8> = (0..7 * c_in + 3).map(|_| next() as i8).collect();
                let rows: [&[i8]; MR] = core::array::from_fn(|r| {
                    let k = (next() % 7) as usize;
                    // an exact-length row at the end of the buffer for r = 0
                    if r == 0 {
                        &input[input.len() - c_in..]
                    } else {
                        &input[k * c_in..(k + 1) * c_in]
                    }
                });
                let corr: Vec<i32> = (0..nb * NR).map(|_| next() as i32 >> 8).collect();
                let width = nb * NR;
                // rows 4 and 5 share a target (padding rows aimed at one scratch row)
                let at = [0, 3 * width, width, 2 * width, 5 * width, 5 * width];
                let init: Vec<i32> = (0..6 * width).map(|_| next() as i32 >> 6).collect();
                let t = Tile {
                    rows,
                    c_in,
                    weights: &weights,
                    panel_stride: stride,
                    nb,
                    corr: &corr,
                };
                let (mut a, mut b) = (init.clone(), init.clone());
                assert!(mac_tile(&mut a, &at, &t));
                assert!(mac_tile_portable(&mut b, &at, &t));
                assert_eq!(a, b, "c_in {c_in} nb {nb}");
                // lane (row 1, panel nb - 1, channel 5) from the definition
                let (r, p, c) = (1, nb - 1, 5);
                let mut want = init[at[r] + p * NR + c].wrapping_add(corr[p * NR + c]);
                for (ci, &x) in rows[r].iter().enumerate().take(c_in) {
                    let w = weights[p * stride + (ci / 4) * GROUP + c * 4 + ci % 4];
                    want = want.wrapping_add((i32::from(x) + 128) * i32::from(w));
                }
                assert_eq!(a[at[r] + p * NR + c], want);
                let _ = vec![0u8; 0];
            }
        }
        // shapes off: nothing touched
        let w = [0i8; 4 * GROUP];
        let row = [0i8; 8];
        let t = Tile {
            rows: [&row; MR],
            c_in: 8,
            weights: &w,
            panel_stride: 0,
            nb: 1,
            corr: &[0; NR],
        };
        let mut acc = [7i32; NR];
        assert!(mac_tile(&mut acc, &[0; MR], &t));
        assert!(!mac_tile(&mut acc, &[1; MR], &t), "row past acc");
        assert!(
            !mac_tile(&mut acc, &[0; MR], &Tile { c_in: 6, ..t }),
            "c_in % 4"
        );
        assert!(
            !mac_tile(&mut acc, &[0; MR], &Tile { nb: 2, ..t }),
            "acc too short for nb 2"
        );
        assert!(
            !mac_tile(&mut acc, &[0; MR], &Tile { c_in: 12, ..t }),
            "rows shorter than c_in"
        );
        assert!(
            !mac_tile(&mut acc, &[0; MR], &Tile { corr: &[0; 3], ..t }),
            "corr short"
        );
        assert_eq!(acc, [7; NR]);
    }
}
