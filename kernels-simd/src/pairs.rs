//! The two-input-channel convolution row (the stem's `(n_z, Z)` features), output-stationary
//! in 16-bit pairs.
//!
//! The general [`crate::mac_tile`] packs 4 input channels per group, so a 2-channel input
//! wastes half of every multiply and its per-call work (768 MACs for 6 rows and 32 channels)
//! is too small to pay the gather: the stem ran at about 4 % of the exact peak. Here one
//! output row keeps its 32 `i32` accumulators in registers while the present neighbours go
//! by: each contributes the pair `(x0 + off, x1 + off)` (16-bit, `|x + off| <= 384`),
//! broadcast and multiplied against the offset's weights interleaved per channel and widened
//! to 16 bits (`vpmovsxbw`, then `vpmaddwd`: `a0 w0[c] + a1 w1[c]` into lane `c`, exact in
//! `i32`). The present neighbours
//! of a row are listed branch-free first (presence is data-dependent), then summed without
//! branches.
//!
//! Paths: portable Rust (the definition, auto-vectorised), AVX2 for every x86 path (the
//! AVX-VNNI and AVX-512 VNNI tokens imply AVX2, see [`crate::isa`]) and NEON for every
//! aarch64 path. All are bit-identical: the sums are exact and wrap identically.
//!
//! Must not: allocate, panic, or read outside the slices given; shapes are checked by
//! [`PairConv::fits`] before any work.

use crate::Kernels;

/// Most output channels of a row (two 16-lane panels).
pub const PAIRS_COUT_MAX: usize = 32;

/// Most kernel offsets (5 x 5 x 5).
pub const PAIRS_K_MAX: usize = 125;

/// A neighbour index meaning "absent".
pub const ABSENT: u32 = u32::MAX;

/// One two-input-channel convolution: `n_out = nbr.len() / k` rows.
#[derive(Clone, Copy, Debug)]
pub struct PairConv<'a> {
    /// `nbr[o * k + j]`: the input voxel feeding output `o` through offset `j`, or [`ABSENT`].
    pub nbr: &'a [u32],
    /// Kernel offsets, `1..=PAIRS_K_MAX`.
    pub k: usize,
    /// Input voxels, 2 `i8` channels each.
    pub input: &'a [i8],
    /// Added to every input before the multiply (the input zero point's negative), in
    /// `-256..=256`.
    pub off: i16,
    /// `weights[j * 2 * c_out + 2 c + i]`: input channel `i`'s weight to output channel `c`
    /// through offset `j` (8 KB for the 125 x 32 stem: the drivers keep it on the stack).
    pub weights: &'a [i8],
    /// Output channels: 16 or 32.
    pub c_out: usize,
}

impl PairConv<'_> {
    /// Every bound the paths rely on.
    pub fn fits(&self) -> bool {
        (1..=PAIRS_K_MAX).contains(&self.k)
            && (self.c_out == 16 || self.c_out == 32)
            && (-256..=256).contains(&self.off)
            && self.nbr.len().is_multiple_of(self.k)
            && self
                .k
                .checked_mul(2 * self.c_out)
                .is_some_and(|n| n <= self.weights.len())
    }
}

/// The pair `(a1 << 16) | (a0 as u16)` of input voxel `idx`, `a = x + off`; `0` (which adds
/// nothing, as the definition skips it) for [`ABSENT`] or an index past the input (the
/// drivers validate them; a bad one must still not be read).
#[inline(always)]
pub(crate) fn pair_of(t: &PairConv<'_>, idx: u32) -> i32 {
    let at = (idx as usize).checked_mul(2).filter(|_| idx != ABSENT);
    match at.map(|a| (t.input.get(a), t.input.get(a.wrapping_add(1)))) {
        Some((Some(&x0), Some(&x1))) => {
            let a0 = i16::from(x0).wrapping_add(t.off);
            let a1 = i16::from(x1).wrapping_add(t.off);
            (i32::from(a1) << 16) | i32::from(u16::from_ne_bytes(a0.to_ne_bytes()))
        }
        _ => 0,
    }
}

/// Sets bit `j` of the mask for each entry of `row` that is not [`ABSENT`] (at most
/// [`PAIRS_K_MAX`] entries). Branch-free (presence is data-dependent: a branch per entry
/// would mispredict about half the time).
#[inline(always)]
pub(crate) fn present_mask(row: &[u32]) -> u128 {
    let mut mask = 0u128;
    for (j, &idx) in row.iter().enumerate().take(PAIRS_K_MAX) {
        mask |= u128::from(idx != ABSENT) << j;
    }
    mask
}

/// For every output row `o` of `t`: `acc[c] = Σ_j (x[nbr[o][j]][0] + off) w[j][0][c] +
/// (x[nbr[o][j]][1] + off) w[j][1][c]` over the present neighbours (wrapping `i32`), lanes
/// `c >= c_out` zero, then `epi(o, &acc)`. Returns `false`, running nothing, when
/// [`PairConv::fits`] fails.
#[inline]
pub fn conv_pairs<E>(k: Kernels, t: &PairConv<'_>, epi: E) -> bool
where
    E: FnMut(usize, &[i32; PAIRS_COUT_MAX]),
{
    if !t.fits() {
        return false;
    }
    match k.isa() {
        #[cfg(all(feature = "x86", target_arch = "x86_64"))]
        crate::Isa::Avx2 | crate::Isa::AvxVnni | crate::Isa::Avx512Vnni => {
            crate::x86::conv_pairs(t, epi);
        }
        #[cfg(all(feature = "aarch64", target_arch = "aarch64"))]
        crate::Isa::Neon | crate::Isa::NeonDot | crate::Isa::NeonI8mm => {
            crate::aarch64::conv_pairs(t, epi);
        }
        _ => conv_pairs_portable(t, epi),
    }
    true
}

/// The portable definition of [`conv_pairs`] (the oracle of the SIMD path's tests); shapes
/// must fit.
pub fn conv_pairs_portable<E>(t: &PairConv<'_>, mut epi: E)
where
    E: FnMut(usize, &[i32; PAIRS_COUT_MAX]),
{
    for (o, row) in t.nbr.chunks(t.k.max(1)).enumerate() {
        let mut mask = present_mask(row);
        let mut acc = [0i32; PAIRS_COUT_MAX];
        while mask != 0 {
            let j = mask.trailing_zeros() as usize;
            mask &= mask - 1;
            let pair = pair_of(t, row.get(j).copied().unwrap_or(ABSENT));
            let a0 = i32::from(pair as i16);
            let a1 = pair >> 16;
            let base = j * 2 * t.c_out;
            let w = t.weights.get(base..base + 2 * t.c_out).unwrap_or(&[]);
            for (s, wc) in acc.iter_mut().zip(w.chunks_exact(2)) {
                if let [w0, w1] = *wc {
                    *s = s.wrapping_add(a0 * i32::from(w0) + a1 * i32::from(w1));
                }
            }
        }
        epi(o, &acc);
    }
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use std::vec::Vec;

    use crate::test_rng::Rng;

    fn run(k: Kernels, t: &PairConv<'_>) -> Vec<[i32; PAIRS_COUT_MAX]> {
        let mut out = Vec::new();
        assert!(conv_pairs(k, t, |o, acc| {
            assert_eq!(o, out.len());
            out.push(*acc);
        }));
        out
    }

    /// Every path against the portable one and against the definition, random and extreme
    /// inputs, absent and out-of-range neighbours, both widths, several kernel sizes.
    #[test]
    fn every_path_matches_portable_and_the_definition() {
        let mut r = Rng(0x5eed_0f57_e4a1);
        for &(kv, c_out, extreme) in &[
            (125usize, 32usize, false),
            (125, 32, true),
            (27, 16, false),
            (1, 32, true),
            (8, 16, true),
        ] {
            let n_in = 50;
            let pick = |r: &mut Rng| -> i8 {
                if extreme {
                    [-128i8, 127, -127, 0][(r.next() % 4) as usize]
                } else {
                    r.next() as i8
                }
            };
            let input: Vec<i8> = (0..2 * n_in).map(|_| pick(&mut r)).collect();
            let weights: Vec<i8> = (0..kv * 2 * c_out).map(|_| pick(&mut r)).collect();
            let nbr: Vec<u32> = (0..7 * kv)
                .map(|_| match r.next() % 4 {
                    0 => ABSENT,
                    1 => n_in as u32 + 3, // out of range: skipped
                    _ => (r.next() % n_in as u64) as u32,
                })
                .collect();
            for off in [0i16, 128, -256, 256, 37] {
                let t = PairConv {
                    nbr: &nbr,
                    k: kv,
                    input: &input,
                    off,
                    weights: &weights,
                    c_out,
                };
                let mut want = Vec::new();
                conv_pairs_portable(&t, |_, a| want.push(*a));
                for (o, row) in nbr.chunks(kv).enumerate() {
                    let mut acc = [0i32; PAIRS_COUT_MAX];
                    for (j, &idx) in row.iter().enumerate() {
                        if (idx as usize) < n_in {
                            for (c, a) in acc.iter_mut().enumerate().take(c_out) {
                                for i in 0..2 {
                                    let x = i32::from(input[2 * idx as usize + i]) + i32::from(off);
                                    *a += x * i32::from(weights[j * 2 * c_out + 2 * c + i]);
                                }
                            }
                        }
                    }
                    assert_eq!(want[o], acc, "definition, k {kv} c_out {c_out} off {off}");
                }
                for k in crate::isa::tests::each_supported() {
                    assert_eq!(
                        run(k, &t),
                        want,
                        "{} k {kv} c_out {c_out} off {off}",
                        k.isa()
                    );
                }
            }
        }
    }

    #[test]
    fn shapes_off_run_nothing() {
        let (nbr, input, w) = ([0u32; 4], [0i8; 2], [0i8; 4 * 64]);
        let ok = PairConv {
            nbr: &nbr,
            k: 2,
            input: &input,
            off: 0,
            weights: &w,
            c_out: 32,
        };
        for k in crate::isa::tests::each_supported() {
            assert_eq!(run(k, &ok).len(), 2);
            for bad in [
                PairConv { k: 0, ..ok },
                PairConv { k: 3, ..ok },
                PairConv { k: 126, ..ok },
                PairConv { c_out: 24, ..ok },
                PairConv { off: 257, ..ok },
                PairConv {
                    weights: &w[..127],
                    ..ok
                },
            ] {
                assert!(!conv_pairs(k, &bad, |_, _| panic!("ran")), "{}", k.isa());
            }
        }
    }
}
