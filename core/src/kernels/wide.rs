//! The kernels of 16-bit activations (`trav_spec::quant::a16`): sparse and pointwise
//! convolutions, the logit head, residual add and channel concatenation of tensors whose
//! rows hold `C` high bytes, then `C` low bytes.
//!
//! A convolution runs the int8 tile driver ([`super::tiled::run_planes`]) on both planes with
//! the same weights (the high plane's offset `input_offset / 256`, the low plane's 128), so
//! every instruction set of [`Kernels`] serves; the two `i32` sums are exact (each is an
//! int8 convolution) and are combined in `i64`, `256 acc_hi + acc_lo + bias`, then
//! requantised exactly (`requant_clamp_wide`) and split into the output's two planes. The
//! stem reads the one-plane int8 input features and writes 16 bits. Additions and
//! concatenations rebuild each 16-bit code, rescale it with the int8 kernels' `i32`
//! requantisation and split it again.
//!
//! Every function validates its parameters and lengths at entry and returns an [`Error`];
//! the optimised kernels are bit-exact with [`super::reference`]'s `*_a16_ref` oracles on
//! every path. Must not: allocate, use float, index unchecked or panic.

use super::conv::{WeightCheck, check_1x1, kernels_for, run_tiles};
use super::pointwise::Limits;
use super::{
    AddParams, ConcatParams, ConvDims, ConvParams, INPUT_OFFSET_RANGE, Kernels, NONE,
    PerChannelQuant, need, validate_conv,
};
use crate::Error;
use crate::quant::Requant;
use crate::quant::a16::{ADD_LEFT_SHIFT, LO_OFFSET, clamp16, join16, requant_clamp_wide, split16};
use crate::quant::requantize;
use trav_spec::layout::{NR, packed_conv_len, packed_conv_len_w16};
use trav_spec::quant::w16;
use trav_spec::sigmoid::Decision;

/// Largest `|input_offset|` of a 16-bit tensor (`-zero_point`, a multiple of 256).
pub const A16_OFFSET_MAX: i32 = 65_536;

/// How many int8 planes a convolution's input has: the stem reads the int8 features
/// (`One`), every later layer 16-bit activations (`Two`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(trav_defmt, derive(defmt::Format))]
pub enum InputPlanes {
    /// One int8 plane; `input_offset` in [`INPUT_OFFSET_RANGE`].
    One,
    /// A 16-bit tensor; `input_offset` a multiple of 256 within `±A16_OFFSET_MAX`.
    Two,
}

impl InputPlanes {
    /// Bytes per input value.
    pub const fn bytes(self) -> usize {
        match self {
            Self::One => 1,
            Self::Two => 2,
        }
    }
}

/// How many int8 parts a 16-bit convolution's weights have: int8 weights (`One`), or 16-bit
/// weight codes (`Two`: `trav_spec::quant::w16`, packed by
/// `trav_spec::layout::pack_conv_weights_w16`, the bias in the high part's scale).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(trav_defmt, derive(defmt::Format))]
pub enum WeightParts {
    /// int8 weights.
    One,
    /// 16-bit weights as two int8 parts.
    Two,
}

impl WeightParts {
    /// The parts of a model whose `weight_bytes` is `bytes` (2: `Two`, else `One`).
    pub const fn of_bytes(bytes: u8) -> Self {
        if bytes == 2 { Self::Two } else { Self::One }
    }

    /// Length of the packed weights of a `k x c_in x c_out` convolution.
    pub const fn packed_len(self, k: usize, c_in: usize, c_out: usize) -> usize {
        match self {
            Self::One => packed_conv_len(k, c_in, c_out),
            Self::Two => packed_conv_len_w16(k, c_in, c_out),
        }
    }
}

/// The per-plane offsets of an input of `planes` with offset `input_offset`, checked.
fn plane_offset(planes: InputPlanes, input_offset: i32) -> Result<i32, Error> {
    match planes {
        InputPlanes::One if INPUT_OFFSET_RANGE.contains(&input_offset) => Ok(input_offset),
        InputPlanes::Two
            if input_offset % 256 == 0 && input_offset.unsigned_abs() <= A16_OFFSET_MAX as u32 =>
        {
            Ok(input_offset / 256)
        }
        InputPlanes::One => Err(Error::InvalidConfig {
            what: "input_offset outside -256..=256",
        }),
        InputPlanes::Two => Err(Error::InvalidConfig {
            what: "a16: input_offset must be a multiple of 256 within ±65536",
        }),
    }
}

/// The checks every 16-bit convolution shares: the int8 plane convolution's own (bounds of
/// the `i32` plane sums with the high plane's offset, which is at least the low plane's
/// 128 in magnitude when it matters, kernel map, requantisation), and the two-byte lengths.
#[allow(clippy::too_many_arguments)]
pub(crate) fn validate_a16(
    p: &ConvParams,
    q: &PerChannelQuant<'_>,
    d: &ConvDims,
    planes: InputPlanes,
    bias: &[i32],
    nbr: Option<&[u32]>,
    input_len: usize,
    output_len: usize,
) -> Result<i32, Error> {
    let off = plane_offset(planes, p.input_offset)?;
    // The low plane's values lie in -128..=127 with offset 128: |x + 128| <= 255, which the
    // bound `128 + |off|` covers once |off| >= 128; use the larger of the two.
    let bound_off = if planes == InputPlanes::Two {
        off.abs().max(LO_OFFSET)
    } else {
        off
    };
    let plane = ConvParams {
        input_offset: bound_off,
        ..*p
    };
    // The bias is added in i64, after the plane sums: it takes no part in their bound.
    validate_conv(
        &plane,
        Some(q),
        d,
        bias,
        nbr,
        input_len / planes.bytes(),
        output_len / 2,
    )?;
    Ok(off)
}

/// The shapes the 16-bit convolutions cover (those of the int8 tile driver): `C_out >= 2`,
/// `C_in <= 512` and a multiple of 4 above 64. The one-output head has
/// [`conv1x1_a16_logits`].
pub(crate) fn check_a16_shape(d: &ConvDims) -> Result<(), Error> {
    let aligned = d.c_in.is_multiple_of(4) || d.c_in <= super::tiled::MAX_PADDED_CIN;
    covered(d.c_out >= 2 && d.c_in <= trav_kernels_simd::MAX_CIN && aligned)
}

/// `Ok` when the tile driver covers (or covered) the shape, else the shape error.
fn covered(yes: bool) -> Result<(), Error> {
    if yes {
        Ok(())
    } else {
        Err(Error::InvalidConfig {
            what: "a16 conv: needs C_out >= 2, C_in <= 512 and a multiple of 4 above 64",
        })
    }
}

/// Requantises finished plane sums into the two output planes: the 16-bit epilogue.
struct A16Epilogue<'a> {
    requant: &'a [Requant],
    bias: &'a [i32],
    c_out: usize,
    offset: i32,
    lo: i32,
    hi: i32,
}

impl<'a> A16Epilogue<'a> {
    fn new(p: &ConvParams, q: &PerChannelQuant<'a>, bias: &'a [i32], c_out: usize) -> Self {
        let (lo, hi) = clamp16(p.act_min, p.act_max);
        Self {
            requant: q.requant,
            bias,
            c_out,
            offset: p.output_offset,
            lo,
            hi,
        }
    }

    /// Stores panel `cb` of output row `o`; `acc[w][p]` holds weight part `w`'s panel over
    /// input plane `p`.
    #[inline(always)]
    fn store<const P: usize, const W: usize>(
        &self,
        output: &mut [i8],
        o: usize,
        cb: usize,
        acc: &[[[i32; NR]; P]; W],
    ) {
        let co0 = cb * NR;
        let co1 = self.c_out.min(co0 + NR);
        let row = o * 2 * self.c_out;
        let Some(out) = output.get_mut(row..row + 2 * self.c_out) else {
            return;
        };
        // (checked splits throughout: the C ABI's no-panic link check)
        let Some((hi_plane, lo_plane)) = out.split_at_mut_checked(self.c_out) else {
            return;
        };
        let (Some(hs), Some(ls), Some(bs), Some(rs)) = (
            hi_plane.get_mut(co0..co1),
            lo_plane.get_mut(co0..co1),
            self.bias.get(co0..co1),
            self.requant.get(co0..co1),
        ) else {
            return;
        };
        for (lane, (((h, l), &b), &r)) in hs.iter_mut().zip(ls).zip(bs).zip(rs).enumerate() {
            let sum = combine_parts(acc, lane, b);
            let v = requant_clamp_wide(sum, r, self.offset, self.lo, self.hi);
            (*h, *l) = split16(v);
        }
    }
}

/// `256 acc[0] + acc[1]` for two planes, `acc[0]` for one, at `lane`.
#[inline(always)]
fn combine<const P: usize>(acc: &[[i32; NR]; P], lane: usize) -> i64 {
    let at = |p: usize| {
        acc.get(p)
            .and_then(|a| a.get(lane))
            .copied()
            .map_or(0, i64::from)
    };
    if P == 2 { 256 * at(0) + at(1) } else { at(0) }
}

/// The accumulator of `lane` with the bias `b`: `combine(acc[0]) + b` for int8 weights,
/// `255 (combine(acc[0]) + b) + combine(acc[1])` for 16-bit ones (`trav_spec::quant::w16`).
#[inline(always)]
fn combine_parts<const P: usize, const W: usize>(
    acc: &[[[i32; NR]; P]; W],
    lane: usize,
    b: i32,
) -> i64 {
    let part = |w: usize| acc.get(w).map_or(0, |a| combine(a, lane));
    let hi = part(0) + i64::from(b);
    if W == 2 {
        i64::from(w16::BASE) * hi + part(1)
    } else {
        hi
    }
}

/// Sparse convolution into a 16-bit tensor:
///
/// `out[o][co] = clamp(requant_wide(bias[co] + Σ_j Σ_ci (x[nbr[o][j]][ci] + input_offset) *
/// w[j][ci][co]) + output_offset, 256 act_min, 256 act_max + 255)`, with `x` the input's
/// int8 values (`InputPlanes::One`) or 16-bit codes (`Two`), the sum exact in `i64`, and the
/// result stored as two planes (`trav_spec::quant::a16`). Bit-exact with
/// [`super::reference::sparse_conv_a16_ref`] on every [`Kernels`].
///
/// # Errors
/// As [`super::sparse_conv_s8`], with the offset rules of [`InputPlanes`], and
/// `InvalidConfig` for shapes the tile driver does not cover (`C_out = 1`, `C_in > 512`; the
/// head has [`conv1x1_a16_logits`]).
#[allow(clippy::too_many_arguments)]
pub fn sparse_conv_a16(
    kern: Kernels,
    p: &ConvParams,
    q: &PerChannelQuant<'_>,
    d: &ConvDims,
    planes: InputPlanes,
    parts: WeightParts,
    packed: &[i8],
    bias: &[i32],
    nbr: &[u32],
    input: &[i8],
    output: &mut [i8],
) -> Result<(), Error> {
    let w = (packed, WeightCheck::Scan);
    sparse_conv_a16_checked(kern, p, q, d, planes, parts, w, bias, nbr, input, output)
}

/// [`sparse_conv_a16`] with the weight check chosen by the caller.
#[allow(clippy::too_many_arguments)]
pub(crate) fn sparse_conv_a16_checked(
    kern: Kernels,
    p: &ConvParams,
    q: &PerChannelQuant<'_>,
    d: &ConvDims,
    planes: InputPlanes,
    parts: WeightParts,
    (packed, check): (&[i8], WeightCheck),
    bias: &[i32],
    nbr: &[u32],
    input: &[i8],
    output: &mut [i8],
) -> Result<(), Error> {
    check_a16_shape(d)?;
    let off = validate_a16(p, q, d, planes, bias, Some(nbr), input.len(), output.len())?;
    need(
        "packed weights",
        packed.len(),
        Some(parts.packed_len(d.k, d.c_in, d.c_out)),
    )?;
    let kern = kernels_for(kern, check, packed, d.c_in);
    let k = d.k;
    let e = A16Epilogue::new(p, q, bias, d.c_out);
    let index = |o: usize, j: usize| {
        let idx = *nbr.get(o * k + j)?;
        (idx != NONE).then_some(idx as usize)
    };
    // The tile driver over `P` input planes and `W` weight parts, into the 16-bit epilogue.
    macro_rules! tiles {
        ($p:literal, $w:literal, $offs:expr) => {
            super::tiled::run_parts::<$p, $w, _, _>(
                kern,
                d,
                packed,
                $offs,
                input,
                index,
                |o, cb, a| e.store(output, o, cb, a),
            )
        };
    }
    let done = match (planes, parts) {
        (InputPlanes::One, WeightParts::One) => {
            super::stem::run_with(kern, d, packed, off, nbr, input, |o, cb, a| {
                e.store::<1, 1>(output, o, cb, &[[*a]]);
            }) || tiles!(1, 1, [off])
        }
        (InputPlanes::One, WeightParts::Two) => tiles!(1, 2, [off]),
        (InputPlanes::Two, WeightParts::One) => tiles!(2, 1, [off, LO_OFFSET]),
        (InputPlanes::Two, WeightParts::Two) => tiles!(2, 2, [off, LO_OFFSET]),
    };
    covered(done)
}

/// Pointwise convolution (`K = 1`, output row `o` reads input row `o`) between 16-bit
/// tensors: the block downsample branches. As [`sparse_conv_a16`] with the identity map.
///
/// # Errors
/// As [`sparse_conv_a16`], plus `InvalidConfig` unless `d.k == 1` and `d.n_in == d.n_out`.
#[allow(clippy::too_many_arguments)]
pub fn conv1x1_a16(
    kern: Kernels,
    p: &ConvParams,
    q: &PerChannelQuant<'_>,
    d: &ConvDims,
    parts: WeightParts,
    packed: &[i8],
    bias: &[i32],
    input: &[i8],
    output: &mut [i8],
) -> Result<(), Error> {
    let w = (packed, WeightCheck::Scan);
    conv1x1_a16_checked(kern, p, q, d, parts, w, bias, input, output)
}

/// [`conv1x1_a16`] with the weight check chosen by the caller.
#[allow(clippy::too_many_arguments)]
pub(crate) fn conv1x1_a16_checked(
    kern: Kernels,
    p: &ConvParams,
    q: &PerChannelQuant<'_>,
    d: &ConvDims,
    parts: WeightParts,
    (packed, check): (&[i8], WeightCheck),
    bias: &[i32],
    input: &[i8],
    output: &mut [i8],
) -> Result<(), Error> {
    check_1x1(d)?;
    check_a16_shape(d)?;
    let planes = InputPlanes::Two;
    let off = validate_a16(p, q, d, planes, bias, None, input.len(), output.len())?;
    need(
        "packed weights",
        packed.len(),
        Some(parts.packed_len(1, d.c_in, d.c_out)),
    )?;
    let kern = kernels_for(kern, check, packed, d.c_in);
    let e = A16Epilogue::new(p, q, bias, d.c_out);
    let offs = [off, LO_OFFSET];
    let same = |o: usize, _| Some(o);
    let done = match parts {
        WeightParts::One => {
            super::tiled::run_parts::<2, 1, _, _>(kern, d, packed, offs, input, same, |o, cb, a| {
                e.store(output, o, cb, a)
            })
        }
        WeightParts::Two => {
            super::tiled::run_parts::<2, 2, _, _>(kern, d, packed, offs, input, same, |o, cb, a| {
                e.store(output, o, cb, a)
            })
        }
    };
    covered(done)
}

/// The checks of the one-output head (shared with its oracle): `k == 1`, `c_out == 1`, the
/// identity map, the tile driver's `C_in` for 16-bit weights (which run on it), and
/// [`validate_a16`] with the logit's requantisation; returns the high plane's offset.
pub(crate) fn validate_a16_head(
    input_offset: i32,
    requant: Requant,
    d: &ConvDims,
    parts: WeightParts,
    bias: &[i32],
    input_len: usize,
    logits_len: usize,
) -> Result<i32, Error> {
    check_1x1(d)?;
    if d.c_out != 1 {
        return Err(Error::InvalidConfig {
            what: "a16 head: c_out must be 1",
        });
    }
    if parts == WeightParts::Two {
        check_a16_shape(&ConvDims { c_out: 2, ..*d })?;
    }
    let p = ConvParams {
        input_offset,
        ..ConvParams::PLAIN
    };
    let q = PerChannelQuant {
        requant: core::slice::from_ref(&requant),
    };
    validate_a16(
        &p,
        &q,
        d,
        InputPlanes::Two,
        bias,
        None,
        input_len,
        2 * logits_len,
    )
}

/// The one-output head on a 16-bit tensor, an int8 logit per row on the side of the
/// threshold its accumulator calls for (`trav_spec::sigmoid::Decision`):
/// `logits[o] = decision.apply(clamp(requant_wide(a) + logit_offset, -128, 127), a)` with
/// `a = bias[0] + Σ_ci (x[o][ci] + input_offset) w[ci]`.
/// With 16-bit weights (`parts` `Two`) `a = 255 (bias[0] + Σ x hi) + Σ x lo`
/// (`trav_spec::quant::w16`). `wide` (at least `n` entries) holds the high plane's sums
/// between the two passes of int8 weights. Bit-exact with
/// [`super::reference::conv1x1_a16_logits_ref`].
///
/// # Errors
/// `InvalidConfig` unless `d.k == 1`, `d.c_out == 1`, `d.n_in == d.n_out`, for an offset
/// outside the rules of [`InputPlanes::Two`] or an invalid requant; `BufferTooSmall` for
/// short slices.
#[allow(clippy::too_many_arguments)]
pub fn conv1x1_a16_logits(
    input_offset: i32,
    d: &ConvDims,
    packed: &[i8],
    bias: &[i32],
    requant: Requant,
    logit_offset: i32,
    decision: &Decision,
    parts: WeightParts,
    input: &[i8],
    wide: &mut [i32],
    logits: &mut [i8],
) -> Result<(), Error> {
    let off = validate_a16_head(
        input_offset,
        requant,
        d,
        parts,
        bias,
        input.len(),
        logits.len(),
    )?;
    need("wide", wide.len(), Some(d.n_out))?;
    need(
        "packed weights",
        packed.len(),
        Some(parts.packed_len(1, d.c_in, 1)),
    )?;
    let c_in = d.c_in;
    let b0 = bias.first().copied().unwrap_or(0);
    if parts == WeightParts::Two {
        // The two weight parts are two packed panels: the tile driver (its portable path:
        // the head is a small share of the work) gives both at once.
        let done = super::tiled::run_parts::<2, 2, _, _>(
            trav_kernels_simd::Kernels::PORTABLE,
            d,
            packed,
            [off, LO_OFFSET],
            input,
            |o, _| Some(o),
            |o, _, a| {
                if let Some(y) = logits.get_mut(o) {
                    let sum = combine_parts(a, 0, b0);
                    let code = requant_clamp_wide(sum, requant, logit_offset, -128, 127) as i8;
                    *y = decision.apply(code, sum);
                }
            },
        );
        return covered(done);
    }
    let b = i64::from(b0);
    let plane = |p: usize| {
        move |o: usize, _j: usize| {
            let s = (2 * o + p) * c_in;
            input.get(s..s + c_in)
        }
    };
    run_tiles(d, packed, off, plane(0), |o, _, acc| {
        if let Some(w) = wide.get_mut(o) {
            *w = acc[0];
        }
    });
    run_tiles(d, packed, LO_OFFSET, plane(1), |o, _, acc| {
        if let (Some(&h), Some(y)) = (wide.get(o), logits.get_mut(o)) {
            let sum = 256 * i64::from(h) + i64::from(acc[0]) + b;
            let code = requant_clamp_wide(sum, requant, logit_offset, -128, 127) as i8;
            *y = decision.apply(code, sum);
        }
    });
    Ok(())
}

/// The limits of 16-bit additions and concatenations: offsets within `±A16_OFFSET_MAX`,
/// left shift at most `a16::ADD_LEFT_SHIFT`.
const A16_LIMITS: Limits = Limits {
    offsets: -A16_OFFSET_MAX..=A16_OFFSET_MAX,
    offset_error: "a16: input offset outside ±65536",
    max_left_shift: ADD_LEFT_SHIFT,
    shift_error: "a16 add: left_shift > 13",
};

/// The checks of [`add_a16`] (lengths in bytes).
pub(crate) fn validate_add_a16(
    p: &AddParams,
    c: usize,
    a: usize,
    b: usize,
    out: usize,
) -> Result<(), Error> {
    if c == 0 {
        return Err(Error::InvalidConfig {
            what: "a16 add: no channels",
        });
    }
    if !a.is_multiple_of(2 * c) {
        return Err(Error::ShapeMismatch);
    }
    p.validate_in(&A16_LIMITS, a, b, out)
}

/// Residual addition of two 16-bit tensors of `c` channels per row (`2 c` bytes), with
/// [`AddParams`]' arithmetic on the 16-bit codes (offsets within `±65536`, `left_shift <=
/// a16::ADD_LEFT_SHIFT`) and the clamp `[256 act_min, 256 act_max + 255]`. Writes
/// `output[..a.len()]`. Bit-exact with [`super::reference::add_a16_ref`].
///
/// # Errors
/// `InvalidConfig` for offsets, shifts or clamps out of range or `c == 0`; `ShapeMismatch`
/// if the lengths differ or are not whole rows; `BufferTooSmall` for a short `output`.
pub fn add_a16(
    p: &AddParams,
    c: usize,
    a: &[i8],
    b: &[i8],
    output: &mut [i8],
) -> Result<(), Error> {
    validate_add_a16(p, c, a.len(), b.len(), output.len())?;
    let (lo, hi) = clamp16(p.act_min, p.act_max);
    let ls = u32::from(p.left_shift);
    let one = |x: i32, y: i32| {
        let u = (x + p.a_offset) << ls;
        let v = (y + p.b_offset) << ls;
        let s = requantize(u, p.a_requant).saturating_add(requantize(v, p.b_requant));
        // max / min, not `clamp`: its lo > hi panic would stay reachable for the C ABI's
        // link check (the parameters were validated, lo <= hi)
        requantize(s, p.out_requant)
            .saturating_add(p.output_offset)
            .max(lo)
            .min(hi)
    };
    let (mut out, mut a, mut b) = (output, a, b);
    while let (Some((ro, out_rest)), Some((ra, a_rest)), Some((rb, b_rest))) = (
        out.split_at_mut_checked(2 * c),
        a.split_at_checked(2 * c),
        b.split_at_checked(2 * c),
    ) {
        let (Some((oh, ol)), Some((ah, al)), Some((bh, bl))) = (
            ro.split_at_mut_checked(c),
            ra.split_at_checked(c),
            rb.split_at_checked(c),
        ) else {
            return Err(Error::ShapeMismatch);
        };
        for ((((yh, yl), (&xah, &xal)), &xbh), &xbl) in
            oh.iter_mut().zip(ol).zip(ah.iter().zip(al)).zip(bh).zip(bl)
        {
            (*yh, *yl) = split16(one(join16(xah, xal), join16(xbh, xbl)));
        }
        (out, a, b) = (out_rest, a_rest, b_rest);
    }
    Ok(())
}

/// The checks of [`concat_a16`] (lengths in bytes).
pub(crate) fn validate_concat_a16(
    p: &ConcatParams,
    n: usize,
    a: usize,
    ca: usize,
    b: usize,
    cb: usize,
    out: usize,
) -> Result<(), Error> {
    p.validate_in(&A16_LIMITS, 2, n, (a, ca), (b, cb), out)
}

/// Concatenates the 16-bit tensors `a` (`[n][ca]`) and `b` (`[n][cb]`) along channels into
/// `output` (`[n][ca + cb]`), each code rescaled with [`ConcatParams`]' arithmetic (offsets
/// within `±65536`) and saturated to 16 bits. Bit-exact with
/// [`super::reference::concat_a16_ref`].
///
/// # Errors
/// As [`super::concat_channels_s8`], with the 16-bit offset range.
pub fn concat_a16(
    p: &ConcatParams,
    n: usize,
    a: &[i8],
    ca: usize,
    b: &[i8],
    cb: usize,
    output: &mut [i8],
) -> Result<(), Error> {
    validate_concat_a16(p, n, a.len(), ca, b.len(), cb, output.len())?;
    let width = ca + cb;
    let rescale = |x: i32, off: i32, q: Requant| {
        requantize(x + off, q)
            .saturating_add(p.output_offset)
            .clamp(-32768, 32767)
    };
    let (mut out, mut a, mut b) = (output, a, b);
    for _ in 0..n {
        let (Some((ro, out_rest)), Some((ra, a_rest)), Some((rb, b_rest))) = (
            out.split_at_mut_checked(2 * width),
            a.split_at_checked(2 * ca),
            b.split_at_checked(2 * cb),
        ) else {
            return Err(Error::ShapeMismatch);
        };
        let Some((oh, ol)) = ro.split_at_mut_checked(width) else {
            return Err(Error::ShapeMismatch);
        };
        let (Some((oah, obh)), Some((oal, obl))) =
            (oh.split_at_mut_checked(ca), ol.split_at_mut_checked(ca))
        else {
            return Err(Error::ShapeMismatch);
        };
        for (src, (dh, dl), off, q, c) in [
            (ra, (oah, oal), p.a_offset, p.a_requant, ca),
            (rb, (obh, obl), p.b_offset, p.b_requant, cb),
        ] {
            let Some((sh, sl)) = src.split_at_checked(c) else {
                return Err(Error::ShapeMismatch);
            };
            for (((yh, yl), &xh), &xl) in dh.iter_mut().zip(dl.iter_mut()).zip(sh).zip(sl) {
                (*yh, *yl) = split16(rescale(join16(xh, xl), off, q));
            }
        }
        (out, a, b) = (out_rest, a_rest, b_rest);
    }
    Ok(())
}
