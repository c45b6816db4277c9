//! Optimised sparse and pointwise int8 convolutions (portable, safe Rust).
//!
//! Output-stationary: for a tile of output voxels and a block of [`CONV_NR`] output
//! channels the `i32` accumulators stay in registers while the kernel walks the offsets
//! `j`, gathers the input row of each present neighbour (NONE rows cost one compare) and
//! runs a contiguous broadcast-multiply-add over the packed weight panel `[C_in][NR]` of
//! that offset, which LLVM vectorises (`vpmovsxbd`/`vpmulld`/`vpaddd`, or `vpmaddwd` forms).
//! The input offset stays in the loop (it is added to the broadcast scalar, which is free), so
//! missing neighbours need no correction term.
//!
//! Must not: allocate, use float, index unchecked or panic; all shapes are validated once at
//! entry by [`super::validate_conv`].

use super::{ConvDims, ConvParams, NONE, PerChannelQuant, need, validate_conv};
use crate::Error;
use crate::quant::requant_clamp;

/// Output channels per packed weight panel (one 512-bit register of `i32` accumulators).
pub const CONV_NR: usize = 16;

/// Output voxels per tile: the weights of one channel block are reused over the tile.
const TILE_O: usize = 64;

/// Length of the packed weight buffer for a `K x C_in x C_out` convolution:
/// `ceil(C_out / CONV_NR) * CONV_NR * K * C_in` (saturating).
pub const fn packed_conv_len(k: usize, c_in: usize, c_out: usize) -> usize {
    c_out
        .div_ceil(CONV_NR)
        .saturating_mul(CONV_NR)
        .saturating_mul(k)
        .saturating_mul(c_in)
}

/// Packs MinkowskiEngine weights `[K][C_in][C_out]` (`[C_in][C_out]` for K = 1) into the
/// layout of the optimised kernels: `[C_out / NR][K][C_in][NR]`, output channels padded with
/// zeros to a multiple of [`CONV_NR`]. Every element of `packed[..packed_conv_len(..)]` is
/// written.
///
/// # Errors
/// `InvalidConfig` if a dimension is 0, `BufferTooSmall` if `weights` is shorter than
/// `K * C_in * C_out` or `packed` than [`packed_conv_len`].
pub fn pack_conv_weights(
    k: usize,
    c_in: usize,
    c_out: usize,
    weights: &[i8],
    packed: &mut [i8],
) -> Result<(), Error> {
    if k == 0 || c_in == 0 || c_out == 0 {
        return Err(Error::InvalidConfig {
            what: "conv dims: k, c_in and c_out must be >= 1",
        });
    }
    need(
        "weights",
        weights.len(),
        k.checked_mul(c_in).and_then(|x| x.checked_mul(c_out)),
    )?;
    let len = packed_conv_len(k, c_in, c_out);
    need("packed weights", packed.len(), Some(len))?;
    for (idx, panel) in packed
        .chunks_exact_mut(CONV_NR)
        .take(len / CONV_NR)
        .enumerate()
    {
        let ci = idx % c_in;
        let j = (idx / c_in) % k;
        let cb = idx / (c_in * k);
        let src = (j * c_in + ci) * c_out;
        for (c, dst) in panel.iter_mut().enumerate() {
            let co = cb * CONV_NR + c;
            *dst = if co < c_out {
                weights.get(src + co).copied().unwrap_or(0)
            } else {
                0
            };
        }
    }
    Ok(())
}

/// `acc[c] += Σ_ci (row[ci] + off) * w[ci][c]`: the inner loop.
#[inline(always)]
fn mac_row(acc: &mut [i32; CONV_NR], row: &[i8], off: i16, w: &[i8]) {
    for (&x, wr) in row.iter().zip(w.chunks_exact(CONV_NR)) {
        // |x + off| <= 384: an i16, so LLVM can multiply with 16-bit lanes (pmaddwd forms).
        let a = i32::from(i16::from(x).wrapping_add(off));
        for (s, &wv) in acc.iter_mut().zip(wr) {
            *s = s.wrapping_add(a.wrapping_mul(i32::from(i16::from(wv))));
        }
    }
}

/// Tile driver shared by all convolutions: `rows(o, j)` gives the input row of output `o`
/// through offset `j` (or `None`), `epi(o, cb, acc)` stores one block of accumulators.
#[inline(always)]
fn run_tiles<'a, R, E>(d: &ConvDims, packed: &[i8], off: i32, rows: R, mut epi: E)
where
    R: Fn(usize, usize) -> Option<&'a [i8]>,
    E: FnMut(usize, usize, &[i32; CONV_NR]),
{
    // validate_conv keeps `off` in INPUT_OFFSET_RANGE, which fits i16.
    let off = i16::try_from(off).unwrap_or(0);
    let per_j = d.c_in * CONV_NR;
    let per_cb = d.k * per_j;
    let n_cb = d.c_out.div_ceil(CONV_NR);
    let mut o0 = 0;
    while o0 < d.n_out {
        let o1 = d.n_out.min(o0 + TILE_O);
        for (cb, wcb) in packed.chunks_exact(per_cb).take(n_cb).enumerate() {
            for o in o0..o1 {
                let mut acc = [0i32; CONV_NR];
                for (j, wj) in wcb.chunks_exact(per_j).enumerate() {
                    if let Some(row) = rows(o, j) {
                        mac_row(&mut acc, row, off, wj);
                    }
                }
                epi(o, cb, &acc);
            }
        }
        o0 = o1;
    }
}

/// Requantising epilogue for one block of `CONV_NR` channels of output row `o`.
#[inline(always)]
fn store_s8(
    p: &ConvParams,
    q: &PerChannelQuant<'_>,
    c_out: usize,
    bias: &[i32],
    output: &mut [i8],
    o: usize,
    cb: usize,
    acc: &[i32; CONV_NR],
) {
    let co0 = cb * CONV_NR;
    let co1 = c_out.min(co0 + CONV_NR);
    let (Some(out), Some(b), Some(rq)) = (
        output.get_mut(o * c_out + co0..o * c_out + co1),
        bias.get(co0..co1),
        q.requant.get(co0..co1),
    ) else {
        return;
    };
    for (((y, &a), &b), &r) in out.iter_mut().zip(acc).zip(b).zip(rq) {
        *y = requant_clamp(a.wrapping_add(b), r, p.output_offset, p.act_min, p.act_max);
    }
}

/// Sparse convolution, `i8` in and out, per-channel requantisation:
///
/// `out[o][co] = clamp(requant_co(bias[co] + Σ_j Σ_ci (in[nbr[o][j]][ci] + input_offset) *
/// w[j][ci][co]) + output_offset, act_min, act_max)`; NONE neighbours contribute nothing.
/// One kernel for sub-manifold (K = 125/27/1), stride-2 down (K = 8) and transposed stride-2
/// up convolutions (their maps have one present offset per output).
///
/// `packed` comes from [`pack_conv_weights`]. Bit-exact with
/// [`super::reference::sparse_conv_s8_ref`].
///
/// # Errors
/// `InvalidConfig` for zero dimensions, `input_offset` outside
/// [`super::INPUT_OFFSET_RANGE`], `act_min > act_max`, a requant shift out of range, a
/// neighbour index `>= n_in`, or a reduction `K * C_in` long enough to overflow `i32`;
/// `BufferTooSmall` for any short slice.
///
/// # Examples
/// ```
/// use trav_core::kernels::*;
/// use trav_core::quant::Requant;
/// // two voxels, k = 2: voxel 0 sees itself and voxel 1, voxel 1 only itself.
/// let d = ConvDims { n_in: 2, n_out: 2, k: 2, c_in: 1, c_out: 1 };
/// let w = [1i8, 2]; // [K][C_in][C_out]
/// let mut packed = [0i8; packed_conv_len(2, 1, 1)];
/// pack_conv_weights(2, 1, 1, &w, &mut packed)?;
/// let q = PerChannelQuant { requant: &[Requant::IDENTITY] };
/// let mut out = [0i8; 2];
/// sparse_conv_s8(&ConvParams::PLAIN, &q, &d, &packed, &[0], &[0, 1, 1, NONE], &[10, 20], &mut out)?;
/// assert_eq!(out, [50, 20]);
/// # Ok::<(), trav_core::Error>(())
/// ```
#[allow(clippy::too_many_arguments)]
pub fn sparse_conv_s8(
    p: &ConvParams,
    q: &PerChannelQuant<'_>,
    d: &ConvDims,
    packed: &[i8],
    bias: &[i32],
    nbr: &[u32],
    input: &[i8],
    output: &mut [i8],
) -> Result<(), Error> {
    validate_conv(p, Some(q), d, bias, Some(nbr), input.len(), output.len())?;
    need(
        "packed weights",
        packed.len(),
        Some(packed_conv_len(d.k, d.c_in, d.c_out)),
    )?;
    let (k, c_in, c_out) = (d.k, d.c_in, d.c_out);
    let rows = |o: usize, j: usize| {
        let idx = *nbr.get(o * k + j)?;
        if idx == NONE {
            return None;
        }
        let s = idx as usize * c_in;
        input.get(s..s + c_in)
    };
    run_tiles(d, packed, p.input_offset, rows, |o, cb, acc| {
        store_s8(p, q, c_out, bias, output, o, cb, acc);
    });
    Ok(())
}

fn check_1x1(d: &ConvDims) -> Result<(), Error> {
    if d.k != 1 || d.n_in != d.n_out {
        return Err(Error::InvalidConfig {
            what: "conv1x1: k must be 1 and n_in == n_out",
        });
    }
    Ok(())
}

/// Dense pointwise convolution (`K = 1`, output row `o` reads input row `o`), `i8` in and
/// out: the block downsample branches. `packed` from [`pack_conv_weights`] with `K = 1`.
/// Bit-exact with [`super::reference::conv1x1_s8_ref`].
///
/// # Errors
/// As [`sparse_conv_s8`], plus `InvalidConfig` unless `d.k == 1` and `d.n_in == d.n_out`.
pub fn conv1x1_s8(
    p: &ConvParams,
    q: &PerChannelQuant<'_>,
    d: &ConvDims,
    packed: &[i8],
    bias: &[i32],
    input: &[i8],
    output: &mut [i8],
) -> Result<(), Error> {
    check_1x1(d)?;
    validate_conv(p, Some(q), d, bias, None, input.len(), output.len())?;
    need(
        "packed weights",
        packed.len(),
        Some(packed_conv_len(1, d.c_in, d.c_out)),
    )?;
    let (c_in, c_out) = (d.c_in, d.c_out);
    let rows = |o: usize, _j: usize| input.get(o * c_in..o * c_in + c_in);
    run_tiles(d, packed, p.input_offset, rows, |o, cb, acc| {
        store_s8(p, q, c_out, bias, output, o, cb, acc);
    });
    Ok(())
}

/// Pointwise convolution to raw `i32` accumulators, `bias[co] + Σ_ci (in + input_offset) *
/// w`, no requantisation: the `final` head when logits are kept at full precision.
/// Bit-exact with [`super::reference::conv1x1_s8_s32_ref`].
///
/// # Errors
/// As [`conv1x1_s8`] (without the requant and clamp checks).
pub fn conv1x1_s8_s32(
    input_offset: i32,
    d: &ConvDims,
    packed: &[i8],
    bias: &[i32],
    input: &[i8],
    output: &mut [i32],
) -> Result<(), Error> {
    check_1x1(d)?;
    let p = ConvParams {
        input_offset,
        ..ConvParams::PLAIN
    };
    validate_conv(&p, None, d, bias, None, input.len(), output.len())?;
    need(
        "packed weights",
        packed.len(),
        Some(packed_conv_len(1, d.c_in, d.c_out)),
    )?;
    let (c_in, c_out) = (d.c_in, d.c_out);
    let rows = |o: usize, _j: usize| input.get(o * c_in..o * c_in + c_in);
    run_tiles(d, packed, input_offset, rows, |o, cb, acc| {
        let co0 = cb * CONV_NR;
        let co1 = c_out.min(co0 + CONV_NR);
        if let (Some(out), Some(b)) = (
            output.get_mut(o * c_out + co0..o * c_out + co1),
            bias.get(co0..co1),
        ) {
            for ((y, &a), &b) in out.iter_mut().zip(acc).zip(b) {
                *y = a.wrapping_add(b);
            }
        }
    });
    Ok(())
}
