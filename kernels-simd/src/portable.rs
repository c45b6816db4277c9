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

/// `Σ_ci x[ci] * w[ci / 4][c][ci % 4]` per lane, in the shape of `pmaddwd`: the 64 weights
/// of a group are multiplied element by element with the group's 4 inputs repeated 16
/// times (every product of two `i8` fits `i16`), adjacent products summed into 32 `i32`
/// pair accumulators, and each lane's two pairs added at the end.
#[inline(always)]
fn panel_dot(row: &[i8], panel: &[i8]) -> [i32; NR] {
    let mut pairs = [0i32; 2 * NR];
    for (x, w) in row.chunks_exact(4).zip(panel.chunks_exact(GROUP)) {
        let [x0, x1, x2, x3] = [0, 1, 2, 3].map(|i| i16::from(x.get(i).copied().unwrap_or(0)));
        // Two lanes (8 weights, 4 pairs) per step: pairs (x0 x1), (x2 x3), (x0 x1), (x2 x3).
        for (acc, w8) in pairs.chunks_exact_mut(4).zip(w.chunks_exact(8)) {
            if let ([a0, a1, a2, a3], [w0, w1, w2, w3, w4, w5, w6, w7]) = (acc, w8) {
                let m = |x: i16, w: &i8| i32::from(x * i16::from(*w));
                *a0 = a0.wrapping_add(m(x0, w0) + m(x1, w1));
                *a1 = a1.wrapping_add(m(x2, w2) + m(x3, w3));
                *a2 = a2.wrapping_add(m(x0, w4) + m(x1, w5));
                *a3 = a3.wrapping_add(m(x2, w6) + m(x3, w7));
            }
        }
    }
    let mut sum = [0i32; NR];
    for (s, p) in sum.iter_mut().zip(pairs.chunks_exact(2)) {
        if let [a, b] = p {
            *s = a.wrapping_add(*b);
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
