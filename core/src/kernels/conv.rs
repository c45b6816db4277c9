//! Optimised sparse and pointwise int8 convolutions (safe Rust).
//!
//! Two drivers compute the same exact integer sums:
//! - `kernels::tiled`, on every instruction set ([`Kernels`]): for each 64-output tile and
//!   block of up to 64 output channels, the present (output, input) pairs of each offset go
//!   six at a time through the register-blocked `trav_kernels_simd::mac_tile` (portable,
//!   AVX2, AVX-VNNI or AVX-512 VNNI), and a 16-lane requantisation stores the results;
//! - for the shapes the tiled driver leaves out (one output channel, more than 512 input
//!   channels), the portable output-stationary loop below: for a tile of output voxels and a block of
//!   [`NR`] output channels the `i32` accumulators stay in registers while the kernel
//!   walks the offsets `j`, gathers the input row of each present neighbour (NONE rows cost
//!   one compare) and runs a contiguous multiply-add over the packed weight block of that
//!   offset, with the input offset added to the broadcast value (auto-vectorised).
//!
//! The packed weight layout ([`pack_conv_weights`](super::pack_conv_weights),
//! [`packed_block_len`]) is `trav_spec::layout`'s; this module only reads it.
//!
//! Must not: allocate, use float, index unchecked or panic; all shapes are validated once at
//! entry by `validate_conv`.

use super::{ConvDims, ConvParams, Kernels, NONE, PerChannelQuant, len_u32, need, validate_conv};
use crate::Error;
use crate::quant::requant_clamp;
use trav_spec::layout::{
    GROUP, NR, PackError, WSUM, packed_block_len, packed_conv_len, packed_weights_symmetric,
};

/// Output voxels per tile: the weights of one channel block are reused over the tile.
const TILE_O: usize = 64;

/// The core's error for a [`pack_conv_weights`](super::pack_conv_weights) failure:
/// `InvalidConfig` for a zero dimension or a 16-bit weight code beyond its format,
/// `BufferTooSmall` for short `weights` (`K * C_in * C_out`) or `packed`
/// ([`packed_conv_len`]).
impl From<PackError> for Error {
    fn from(e: PackError) -> Self {
        match e {
            PackError::ZeroDimension => Error::InvalidConfig {
                what: "conv dims: k, c_in and c_out must be >= 1",
            },
            PackError::ShortWeights { needed } => Error::BufferTooSmall {
                what: "weights",
                needed: needed.map_or(u32::MAX, len_u32),
            },
            PackError::ShortPacked { needed } => Error::BufferTooSmall {
                what: "packed weights",
                needed: len_u32(needed),
            },
            PackError::WeightOutOfRange { .. } => Error::InvalidConfig {
                what: "16-bit weight code beyond the format's range (w16::MAX)",
            },
        }
    }
}

/// `acc[c] += Σ_ci (row[ci] + off) * w[ci][c]` over one block's groups: the portable inner
/// loop.
#[inline(always)]
fn mac_row(acc: &mut [i32; NR], row: &[i8], off: i16, groups: &[i8]) {
    for (x, g) in row.chunks(4).zip(groups.chunks_exact(GROUP)) {
        // Padding channels have zero weights, so their input value is irrelevant.
        let mut a = [0i32; 4];
        for (d, &s) in a.iter_mut().zip(x) {
            // |x + off| <= 384: an i16, so LLVM can multiply with 16-bit lanes.
            *d = i32::from(i16::from(s).wrapping_add(off));
        }
        for (s, w4) in acc.iter_mut().zip(g.chunks_exact(4)) {
            for (&at, &wt) in a.iter().zip(w4) {
                *s = s.wrapping_add(at.wrapping_mul(i32::from(i16::from(wt))));
            }
        }
    }
}

/// Whether a convolution checks its packed weights for a -128 before running a path that
/// needs weights in `[-127, 127]`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum WeightCheck {
    /// Scan the weights (the public kernels: any caller, any weights).
    Scan,
    /// `kern` was already chosen for these weights: the engine checks its whole model once
    /// (`Engine::with_kernels`: a -128 anywhere and every layer runs the portable path), so
    /// the scan of every layer's weights on every call (about 38 MB per run, 1.5-3 % of a
    /// pass at 0.5 m) is left out.
    Resolved,
}

/// `kern`, or the portable path when `kern` needs symmetric weights and `packed` holds a
/// -128 (the scan runs only for such a path, and only with [`WeightCheck::Scan`]).
pub(crate) fn kernels_for(
    kern: Kernels,
    check: WeightCheck,
    packed: &[i8],
    c_in: usize,
) -> Kernels {
    if check == WeightCheck::Resolved {
        return kern;
    }
    kern.for_weights(
        !kern.isa().needs_symmetric_weights() || packed_weights_symmetric(packed, c_in),
    )
}

/// Tile driver shared by all convolutions: `rows(o, j)` gives the input row of output `o`
/// through offset `j` (or `None`), `epi(o, cb, acc)` stores one block of accumulators.
#[inline(always)]
pub(crate) fn run_tiles<'a, R, E>(d: &ConvDims, packed: &[i8], off: i32, rows: R, mut epi: E)
where
    R: Fn(usize, usize) -> Option<&'a [i8]>,
    E: FnMut(usize, usize, &[i32; NR]),
{
    // validate_conv keeps `off` in INPUT_OFFSET_RANGE, which fits i16.
    let off16 = i16::try_from(off).unwrap_or(0);
    let blen = packed_block_len(d.c_in);
    let glen = blen - WSUM;
    // Validated callers have k, c_in >= 1; testing it again here, where `chunks_exact`
    // needs it, lets the optimiser drop that call's zero-size panic (the C ABI's no-panic
    // link check found it reachable otherwise).
    let Some(per_cb) = d.k.checked_mul(blen).filter(|&p| p != 0) else {
        return;
    };
    let n_cb = d.c_out.div_ceil(NR);
    let mut o0 = 0;
    while o0 < d.n_out {
        let o1 = d.n_out.min(o0 + TILE_O);
        for (cb, wcb) in packed.chunks_exact(per_cb).take(n_cb).enumerate() {
            for o in o0..o1 {
                let mut acc = [0i32; NR];
                if d.c_out == 1 {
                    // One output channel (the `final` head): lane 0 only, 16x less work
                    // than a padded panel.
                    let mut a0 = 0i32;
                    for (j, block) in wcb.chunks_exact(blen).enumerate() {
                        if let Some(row) = rows(o, j) {
                            for (x, g) in row.chunks(4).zip(block.chunks_exact(GROUP)) {
                                for (&xt, &wt) in x.iter().zip(g) {
                                    let xt = i32::from(i16::from(xt).wrapping_add(off16));
                                    a0 = a0.wrapping_add(xt.wrapping_mul(i32::from(wt)));
                                }
                            }
                        }
                    }
                    if let Some(first) = acc.first_mut() {
                        *first = a0;
                    }
                } else {
                    for (j, block) in wcb.chunks_exact(blen).enumerate() {
                        if let Some(row) = rows(o, j) {
                            mac_row(&mut acc, row, off16, block.get(..glen).unwrap_or(&[]));
                        }
                    }
                }
                epi(o, cb, &acc);
            }
        }
        o0 = o1;
    }
}

/// Requantising epilogue for one block of `NR` channels of output row `o`.
#[inline(always)]
fn store_s8(
    p: &ConvParams,
    q: &PerChannelQuant<'_>,
    c_out: usize,
    bias: &[i32],
    output: &mut [i8],
    o: usize,
    cb: usize,
    acc: &[i32; NR],
) {
    let co0 = cb * NR;
    let co1 = c_out.min(co0 + NR);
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
/// `packed` comes from [`pack_conv_weights`](super::pack_conv_weights). Bit-exact with
/// [`super::reference::sparse_conv_s8_ref`] on every [`Kernels`] (a path that needs weights
/// in `[-127, 127]` falls back to the portable one when `packed` holds a -128).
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
/// let kern = Kernels::detect(); // the fastest path this CPU has
/// sparse_conv_s8(kern, &ConvParams::PLAIN, &q, &d, &packed, &[0], &[0, 1, 1, NONE], &[10, 20], &mut out)?;
/// assert_eq!(out, [50, 20]);
/// # Ok::<(), trav_core::Error>(())
/// ```
#[allow(clippy::too_many_arguments)]
pub fn sparse_conv_s8(
    kern: Kernels,
    p: &ConvParams,
    q: &PerChannelQuant<'_>,
    d: &ConvDims,
    packed: &[i8],
    bias: &[i32],
    nbr: &[u32],
    input: &[i8],
    output: &mut [i8],
) -> Result<(), Error> {
    let w = (packed, WeightCheck::Scan);
    sparse_conv_s8_checked(kern, p, q, d, w, bias, nbr, input, output)
}

/// [`sparse_conv_s8`] with the weight check chosen by the caller (the engine's layers pass
/// [`WeightCheck::Resolved`]).
#[allow(clippy::too_many_arguments)]
pub(crate) fn sparse_conv_s8_checked(
    kern: Kernels,
    p: &ConvParams,
    q: &PerChannelQuant<'_>,
    d: &ConvDims,
    (packed, check): (&[i8], WeightCheck),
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
    let kern = kernels_for(kern, check, packed, c_in);
    if super::stem::run(kern, p, q, d, packed, bias, nbr, input, output) {
        return Ok(());
    }
    let index = |o: usize, j: usize| {
        let idx = *nbr.get(o * k + j)?;
        (idx != NONE).then_some(idx as usize)
    };
    if let Some(e) = super::tiled::S8Epilogue::new(kern, p, q, bias, c_out) {
        let epi = |o, cb, acc: &[i32; NR]| e.store(output, o, cb, acc);
        if super::tiled::run(kern, d, packed, p.input_offset, input, index, epi) {
            return Ok(());
        }
    }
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

/// The pointwise shape: `k == 1`, output row `o` reads input row `o`.
pub(crate) fn check_1x1(d: &ConvDims) -> Result<(), Error> {
    if d.k != 1 || d.n_in != d.n_out {
        return Err(Error::InvalidConfig {
            what: "conv1x1: k must be 1 and n_in == n_out",
        });
    }
    Ok(())
}

/// Dense pointwise convolution (`K = 1`, output row `o` reads input row `o`), `i8` in and
/// out: the block downsample branches. `packed` from
/// [`pack_conv_weights`](super::pack_conv_weights) with `K = 1`.
/// Bit-exact with [`super::reference::conv1x1_s8_ref`].
///
/// # Errors
/// As [`sparse_conv_s8`], plus `InvalidConfig` unless `d.k == 1` and `d.n_in == d.n_out`.
pub fn conv1x1_s8(
    kern: Kernels,
    p: &ConvParams,
    q: &PerChannelQuant<'_>,
    d: &ConvDims,
    packed: &[i8],
    bias: &[i32],
    input: &[i8],
    output: &mut [i8],
) -> Result<(), Error> {
    let w = (packed, WeightCheck::Scan);
    conv1x1_s8_checked(kern, p, q, d, w, bias, input, output)
}

/// [`conv1x1_s8`] with the weight check chosen by the caller.
#[allow(clippy::too_many_arguments)]
pub(crate) fn conv1x1_s8_checked(
    kern: Kernels,
    p: &ConvParams,
    q: &PerChannelQuant<'_>,
    d: &ConvDims,
    (packed, check): (&[i8], WeightCheck),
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
    let kern = kernels_for(kern, check, packed, c_in);
    if let Some(e) = super::tiled::S8Epilogue::new(kern, p, q, bias, c_out) {
        let epi = |o, cb, acc: &[i32; NR]| e.store(output, o, cb, acc);
        if super::tiled::run(kern, d, packed, p.input_offset, input, |o, _| Some(o), epi) {
            return Ok(());
        }
    }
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
        let co0 = cb * NR;
        let co1 = c_out.min(co0 + NR);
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
