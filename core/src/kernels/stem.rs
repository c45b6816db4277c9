//! The stem's driver: a sparse convolution with 2 input channels and 16 or 32 output
//! channels (the `(n_z, Z)` features into the first layer), on the output-stationary pair
//! kernel [`trav_kernels_simd::pairs::conv_pairs`] instead of the 4-channel tiles of
//! `kernels::tiled` (which pad the 2 channels to 4 and run 768 MACs per microkernel call:
//! about 4 % of the exact peak on Zen 1).
//!
//! The packed weights (`trav_spec::layout`) are regrouped once per call into the kernel's
//! pair layout (8 KB on the stack; the tiled driver, with its 18 KB, is out of line, so the
//! two are never on the stack together). Exact for every `i8` weight, -128 included, so it runs on every path.
//!
//! Must not: allocate, panic, or run shapes it does not cover: [`run`] returns `false`, having
//! done nothing, and the caller goes on to the tiled driver.

use super::tiled::S8Epilogue;
use super::{ConvDims, ConvParams, PerChannelQuant};
use trav_kernels_simd::Kernels;
use trav_kernels_simd::pairs::{PAIRS_COUT_MAX, PAIRS_K_MAX, PairConv, conv_pairs};
use trav_spec::layout::{NR, packed_block_len};

/// Runs the validated convolution `d` (`nbr` entries `< n_in`, `input` holding `n_in` rows)
/// when `C_in = 2` and `C_out` is 16 or 32; `false` (nothing written) otherwise.
#[allow(clippy::too_many_arguments)]
pub(super) fn run(
    kern: Kernels,
    p: &ConvParams,
    q: &PerChannelQuant<'_>,
    d: &ConvDims,
    packed: &[i8],
    bias: &[i32],
    nbr: &[u32],
    input: &[i8],
    output: &mut [i8],
) -> bool {
    let Some(e) = S8Epilogue::new(kern, p, q, bias, d.c_out) else {
        return false;
    };
    run_with(kern, d, packed, p.input_offset, nbr, input, |o, cb, a| {
        e.store(output, o, cb, a);
    })
}

/// [`run`] with the caller's epilogue: `store(o, cb, acc)` receives panel `cb` of output
/// row `o`'s accumulators (the 16-bit epilogue of `kernels::wide` uses it too).
#[inline(never)]
pub(super) fn run_with<S>(
    kern: Kernels,
    d: &ConvDims,
    packed: &[i8],
    input_offset: i32,
    nbr: &[u32],
    input: &[i8],
    mut store: S,
) -> bool
where
    S: FnMut(usize, usize, &[i32; NR]),
{
    if d.c_in != 2 || !(d.c_out == 16 || d.c_out == 32) || d.k > PAIRS_K_MAX {
        return false;
    }
    let (Ok(off), Some(nbr)) = (
        i16::try_from(input_offset),
        nbr.get(..d.n_out.saturating_mul(d.k)),
    ) else {
        return false;
    };
    // w[j][2 co + ci] = w_j[ci][co], from block (co / NR) * K + j, lane co % NR, channel ci.
    let blen = packed_block_len(2);
    let stride = 2 * d.c_out;
    let mut w = [0i8; PAIRS_K_MAX * 2 * PAIRS_COUT_MAX];
    for j in 0..d.k {
        // (a range, not `chunks_exact_mut(stride)`: its zero-size panic would stay
        // reachable for the C ABI's no-panic link check)
        let Some(wj) = w.get_mut(j * stride..(j + 1) * stride) else {
            return false;
        };
        for (co, pair) in wj.chunks_exact_mut(2).enumerate() {
            let block = (co / NR * d.k + j) * blen + (co % NR) * 4;
            for (ci, dst) in pair.iter_mut().enumerate() {
                *dst = packed.get(block + ci).copied().unwrap_or(0);
            }
        }
    }
    let t = PairConv {
        nbr,
        k: d.k,
        input,
        off,
        weights: &w,
        c_out: d.c_out,
    };
    conv_pairs(kern, &t, |o, acc| {
        for (cb, lanes) in acc.chunks_exact(NR).take(d.c_out / NR).enumerate() {
            if let Ok(a) = <&[i32; NR]>::try_from(lanes) {
                store(o, cb, a);
            }
        }
    })
}
