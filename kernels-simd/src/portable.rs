//! The portable [`crate::mac_tile`]: plain Rust the auto-vectoriser turns into 16-bit
//! multiplies and 32-bit adds (`pmaddwd`-shaped on x86-64 baseline), and the definition the
//! SIMD paths are tested against.
//!
//! Must not: index unchecked or panic; shapes are checked by `crate::tile_fits`.

use crate::{GROUP, MR, NR, Tile};

/// Shapes checked by `crate::tile_fits`. `bias` is added to every input before the multiply.
pub(crate) fn mac_tile(acc: &mut [i32], at: &[usize; MR], t: &Tile<'_>, bias: i32) {
    let width = t.nb * NR;
    for (row, &a) in t.rows.iter().zip(at) {
        let Some(dst) = acc.get_mut(a..a + width) else {
            return;
        };
        let row = row.get(..t.c_in).unwrap_or(&[]);
        for (p, (lanes, corr)) in dst
            .chunks_exact_mut(NR)
            .zip(t.corr.chunks_exact(NR))
            .enumerate()
        {
            let panel = t.weights.get(p * t.panel_stride..).unwrap_or(&[]);
            let sum = if bias == 0 {
                panel_dot(row, panel)
            } else {
                panel_dot_biased(row, panel, bias)
            };
            for ((l, s), c) in lanes.iter_mut().zip(sum).zip(corr) {
                *l = l.wrapping_add(s).wrapping_add(*c);
            }
        }
    }
}

/// `Σ_ci x[ci] * w[ci / 4][c][ci % 4]` per lane: every product of two `i8` fits `i16`, and
/// pairs of them are summed in `i32` (the shape of `pmaddwd`).
#[inline(always)]
fn panel_dot(row: &[i8], panel: &[i8]) -> [i32; NR] {
    let mut sum = [0i32; NR];
    for (x, w) in row.chunks_exact(4).zip(panel.chunks_exact(GROUP)) {
        let [x0, x1, x2, x3] = [0, 1, 2, 3].map(|i| i16::from(x.get(i).copied().unwrap_or(0)));
        for (s, w4) in sum.iter_mut().zip(w.chunks_exact(4)) {
            if let [w0, w1, w2, w3] = *w4 {
                let lo = i32::from(x0 * i16::from(w0)) + i32::from(x1 * i16::from(w1));
                let hi = i32::from(x2 * i16::from(w2)) + i32::from(x3 * i16::from(w3));
                *s = s.wrapping_add(lo + hi);
            }
        }
    }
    sum
}

/// `Σ_ci (x[ci] + bias) * w[ci / 4][c][ci % 4]` per lane, wrapping `i32`.
fn panel_dot_biased(row: &[i8], panel: &[i8], bias: i32) -> [i32; NR] {
    let mut sum = [0i32; NR];
    for (x, w) in row.chunks_exact(4).zip(panel.chunks_exact(GROUP)) {
        for (s, w4) in sum.iter_mut().zip(w.chunks_exact(4)) {
            for (&xt, &wt) in x.iter().zip(w4) {
                *s = s.wrapping_add((i32::from(xt) + bias).wrapping_mul(i32::from(wt)));
            }
        }
    }
    sum
}
