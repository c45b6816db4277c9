//! SIMD microkernels for trav's int8 sparse convolutions, one interface and several
//! implementations chosen at run time.
//!
//! The operation, [`mac_tile`]: [`MR`] gathered input rows times up to [`NB_MAX`] weight
//! panels of [`NR`] output channels (64 channels) for one kernel offset, accumulated into
//! rows of a caller buffer (the sparse convolution's output tile):
//! `acc[at[r] + p NR + c] += corr[p NR + c] + Σ_ci (rows[r][ci] + bias) * w_p[ci / 4][c][ci % 4]`
//! with the weights packed `[C_in / 4][NR][4]` (`trav_spec::layout`
//! writes that layout) and `bias` the path's [`Isa::input_bias`] (128 for the `u8` forms of
//! `vpdpbusd`, 0 otherwise), which the caller's `corr` compensates.
//!
//! The implementations ([`Isa`]), each bit-identical to the portable one (tested on every
//! path the CPU has, extremes included):
//! - `portable`: plain Rust for the auto-vectoriser (16-bit products, 32-bit sums);
//! - `avx2`: `vpsignb` + `vpmaddubsw` + `vpmaddwd`: `|x| * (sign(x) w)` never saturates the
//!   16-bit pair sums (`2 * 128 * 127 < 2^15`) when the weights lie in `[-127, 127]`
//!   ([`Isa::needs_symmetric_weights`]; trav's quantiser guarantees it, the drivers check);
//! - `avx-vnni`: 256-bit VEX `vpdpbusd` on inputs flipped to `u8`;
//! - `avx512-vnni`: 512-bit `vpdpbusd`, 6 rows x 64 channels held in 24 registers;
//! - `neon` (aarch64, every ARMv8-A core): exact `smull` + `sadalp` (16-bit products,
//!   32-bit pair sums);
//! - `neon-dot` (aarch64 FEAT_DotProd): `sdot` by element, 6 rows x 8 channels per pass;
//! - `neon-i8mm` (aarch64 FEAT_I8MM): `smmla` on row pairs x channel pairs, 8 inputs deep.
//!
//! [`Kernels`] names the chosen path and can only be made for one the CPU supports
//! (`cpuid` + `xgetbv` on x86-64, the ID registers or hwcaps on aarch64 Linux, module
//! [`isa`]); that is what makes the `unsafe` calls into `#[target_feature]` code sound.
//! Nothing depends on `-C target-cpu`: a binary built on one machine runs every path the
//! machine it lands on has.
//!
//! Must not: allocate, panic, or read/write outside the slices it is given. `unsafe` lives
//! only in the `x86` and `aarch64` modules and in `isa`'s CPU feature readers, each block
//! with a `// SAFETY:` comment.
#![no_std]
#![deny(unsafe_op_in_unsafe_fn)]
#![deny(clippy::indexing_slicing)]

#[cfg(all(feature = "aarch64", target_arch = "aarch64"))]
pub(crate) mod aarch64;
pub mod isa;
pub mod pairs;
pub mod peak;
mod portable;
pub mod requant;
#[cfg(all(feature = "x86", target_arch = "x86_64"))]
mod x86;

pub use isa::{Isa, Kernels};

/// Output channels per panel (one 512-bit vector of `i32`) and bytes of one packed weight
/// group (4 input channels x [`NR`] outputs): the weight layout of `trav_spec::layout`.
pub use trav_spec::layout::{GROUP, NR};

/// Rows (gathered input voxels) per [`mac_tile`] call.
pub const MR: usize = 6;

/// Most weight panels ([`NR`] output channels each) per [`mac_tile`] call.
pub const NB_MAX: usize = 4;

/// Most input channels per [`mac_tile`] call (the SIMD paths keep the rows, flipped or
/// made absolute, in a stack buffer of `MR * MAX_CIN` bytes).
pub const MAX_CIN: usize = 512;

/// One [`mac_tile`] problem: `MR` input rows, `nb` weight panels of one kernel offset.
#[derive(Clone, Copy, Debug)]
pub struct Tile<'a> {
    /// The gathered input rows (`i8`), each at least `c_in` long.
    pub rows: [&'a [i8]; MR],
    /// Input channels; a multiple of 4.
    pub c_in: usize,
    /// Packed weights: panel `p`'s groups start at `p * panel_stride`, `c_in / 4` groups of
    /// [`GROUP`] bytes (`[NR][4]`), the `trav_spec::layout` layout.
    pub weights: &'a [i8],
    /// Bytes between consecutive panels in `weights`.
    pub panel_stride: usize,
    /// Panels, `1..=NB_MAX`.
    pub nb: usize,
    /// Added to every row's accumulators: `nb * NR` values (the zero-point correction of
    /// this offset, for the path's [`Isa::input_bias`]).
    pub corr: &'a [i32],
}

/// `acc[at[r] + p * NR + c] += corr[p * NR + c] + Σ_{ci < c_in} (rows[r][ci] + b) *
/// w_p[ci / 4][c][ci % 4]` for every row `r < MR`, panel `p < nb`, lane `c < NR`, with
/// `b = k.isa().input_bias()`, wrapping `i32` sums. Rows may repeat an `at` (padding rows
/// aimed at a scratch row): each row is then added in turn. Returns `false` and touches
/// nothing when a shape is off (`c_in % 4 != 0`, `c_in > MAX_CIN`, `nb` outside
/// `1..=NB_MAX`, a row shorter than `c_in`, `weights` or `corr` too short, an
/// `at[r] + nb * NR` past `acc.len()`).
///
/// On the `avx2` path a weight of -128 gives a different sum: callers check
/// [`Isa::needs_symmetric_weights`] (the trav drivers fall back to [`Kernels::PORTABLE`]).
#[inline]
pub fn mac_tile(k: Kernels, acc: &mut [i32], at: &[usize; MR], t: &Tile<'_>) -> bool {
    if !tile_fits(acc.len(), at, t) {
        return false;
    }
    match k.isa() {
        #[cfg(all(feature = "x86", target_arch = "x86_64"))]
        isa @ (Isa::Avx2 | Isa::AvxVnni | Isa::Avx512Vnni) => {
            // `k` proves the CPU supports `isa` (Kernels is only made for supported paths)
            // and tile_fits holds.
            x86::mac_tile(isa, acc, at, t);
        }
        #[cfg(all(feature = "aarch64", target_arch = "aarch64"))]
        isa @ (Isa::Neon | Isa::NeonDot | Isa::NeonI8mm) => {
            // As above: `k` proves the CPU supports `isa`, and tile_fits holds.
            aarch64::mac_tile(isa, acc, at, t);
        }
        _ => portable::mac_tile(acc, at, t, k.isa().input_bias()),
    }
    true
}

/// The portable definition of [`mac_tile`] with an explicit input bias (the oracle of the
/// SIMD paths' tests).
pub fn mac_tile_portable(acc: &mut [i32], at: &[usize; MR], t: &Tile<'_>, bias: i32) -> bool {
    if !tile_fits(acc.len(), at, t) {
        return false;
    }
    portable::mac_tile(acc, at, t, bias);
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

/// The tests' xorshift generator (seeded, reproducible).
#[cfg(test)]
pub(crate) mod test_rng {
    pub(crate) struct Rng(pub(crate) u64);
    impl Rng {
        pub(crate) fn next(&mut self) -> u64 {
            self.0 ^= self.0 << 13;
            self.0 ^= self.0 >> 7;
            self.0 ^= self.0 << 17;
            self.0
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    extern crate std;
    use std::vec::Vec;

    use crate::test_rng::Rng;

    /// One random tile problem; `extreme` draws inputs and weights from the ends of their
    /// ranges only (the saturation cases of 16-bit paths).
    fn check_tile(k: Kernels, r: &mut Rng, c_in: usize, nb: usize, extreme: bool) {
        let symmetric = k.isa().needs_symmetric_weights();
        let byte = |r: &mut Rng, weight: bool| -> i8 {
            let v = if extreme {
                [-128i8, -127, 127, 126, 0, -1][(r.next() % 6) as usize]
            } else {
                r.next() as i8
            };
            if weight && symmetric { v.max(-127) } else { v }
        };
        let groups = c_in / 4;
        let stride = groups * GROUP + 64 * (r.next() % 3) as usize;
        let weights: Vec<i8> = (0..(nb - 1) * stride + groups * GROUP)
            .map(|_| byte(r, true))
            .collect();
        let input: Vec<i8> = (0..7 * c_in + 3).map(|_| byte(r, false)).collect();
        let picks: [usize; MR] = core::array::from_fn(|_| (r.next() % 7) as usize);
        let rows: [&[i8]; MR] = core::array::from_fn(|i| {
            // an exact-length row at the end of the buffer for row 0
            if i == 0 {
                &input[input.len() - c_in..]
            } else {
                &input[picks[i] * c_in..(picks[i] + 1) * c_in]
            }
        });
        let corr: Vec<i32> = (0..nb * NR).map(|_| r.next() as i32 >> 8).collect();
        let width = nb * NR;
        // rows 4 and 5 share a target (padding rows aimed at one scratch row)
        let at = [0, 3 * width, width, 2 * width, 5 * width, 5 * width];
        let init: Vec<i32> = (0..6 * width).map(|_| r.next() as i32 >> 6).collect();
        let t = Tile {
            rows,
            c_in,
            weights: &weights,
            panel_stride: stride,
            nb,
            corr: &corr,
        };
        let bias = k.isa().input_bias();
        let (mut a, mut b) = (init.clone(), init.clone());
        assert!(mac_tile(k, &mut a, &at, &t));
        assert!(mac_tile_portable(&mut b, &at, &t, bias));
        assert_eq!(a, b, "{} c_in {c_in} nb {nb} extreme {extreme}", k.isa());
        // lane (row 1, panel nb - 1, channel 5) from the definition
        let (rr, p, c) = (1, nb - 1, 5);
        let mut want = init[at[rr] + p * NR + c].wrapping_add(corr[p * NR + c]);
        for (ci, &x) in rows[rr].iter().enumerate().take(c_in) {
            let w = weights[p * stride + (ci / 4) * GROUP + c * 4 + ci % 4];
            want = want.wrapping_add((i32::from(x) + bias) * i32::from(w));
        }
        assert_eq!(a[at[rr] + p * NR + c], want, "{}", k.isa());
    }

    #[test]
    fn every_path_matches_portable_and_the_definition() {
        for k in isa::tests::each_supported() {
            let mut r = Rng(0x0bad_cafe_dead_beef);
            for &c_in in &[4usize, 8, 28, 32, 36, 60, 64, 96, 128, 132, 384, 508, 512] {
                for nb in 1..=NB_MAX {
                    check_tile(k, &mut r, c_in, nb, false);
                    check_tile(k, &mut r, c_in, nb, true);
                }
            }
        }
    }

    #[test]
    fn extreme_sums_are_exact_on_every_path() {
        // All inputs -128 against all weights -127 (or 127): the largest 16-bit pair sums
        // (2 * 128 * 127) and the largest i32 totals the drivers allow.
        for k in isa::tests::each_supported() {
            for (x, w) in [
                (-128i8, -127i8),
                (-128, 127),
                (127, 127),
                (127, -127),
                (-128, 0),
            ] {
                let c_in = MAX_CIN;
                let weights = std::vec![w; c_in / 4 * GROUP];
                let row = std::vec![x; c_in];
                let t = Tile {
                    rows: [&row; MR],
                    c_in,
                    weights: &weights,
                    panel_stride: 0,
                    nb: 1,
                    corr: &[0; NR],
                };
                let mut acc = std::vec![0i32; MR * NR];
                let at: [usize; MR] = core::array::from_fn(|r| r * NR);
                assert!(mac_tile(k, &mut acc, &at, &t));
                let want = c_in as i32 * (i32::from(x) + k.isa().input_bias()) * i32::from(w);
                assert!(acc.iter().all(|&a| a == want), "{} x {x} w {w}", k.isa());
            }
        }
    }

    #[test]
    fn shapes_off_touch_nothing() {
        for k in isa::tests::each_supported() {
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
            assert!(mac_tile(k, &mut acc, &[0; MR], &t));
            assert!(!mac_tile(k, &mut acc, &[1; MR], &t), "row past acc");
            let c6 = Tile { c_in: 6, ..t };
            assert!(!mac_tile(k, &mut acc, &[0; MR], &c6), "c_in % 4");
            let nb2 = Tile { nb: 2, ..t };
            assert!(!mac_tile(k, &mut acc, &[0; MR], &nb2), "acc short for nb 2");
            let c12 = Tile { c_in: 12, ..t };
            assert!(!mac_tile(k, &mut acc, &[0; MR], &c12), "rows < c_in");
            let short = [0i32; 3];
            let corr3 = Tile { corr: &short, ..t };
            assert!(!mac_tile(k, &mut acc, &[0; MR], &corr3), "corr short");
            let nb0 = Tile { nb: 0, ..t };
            assert!(!mac_tile(k, &mut acc, &[0; MR], &nb0), "nb 0");
            assert_eq!(acc, [7; NR]);
        }
    }
}
