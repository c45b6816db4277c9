//! Naive reference kernels: the oracle for the optimised kernels and for the host harness.
//!
//! Written as the definitions read (plain nested loops over MinkowskiEngine's weight layout
//! `[K][C_in][C_out]`), with no packing, tiling or reordering, so that they are easy to check
//! by eye. They are slow on purpose and must stay simple; they must not allocate, use float
//! or panic (they validate exactly like the optimised kernels).

use super::conv::check_1x1;
use super::wide::{
    InputPlanes, check_a16_shape, validate_a16, validate_a16_head, validate_add_a16,
    validate_concat_a16,
};
use super::{
    AddParams, ConcatParams, ConvDims, ConvParams, NONE, PerChannelQuant, need, validate_conv,
};
use crate::Error;
use crate::quant::a16::{clamp16, join16, requant_clamp_wide, split16};
use crate::quant::{Requant, clamp_i8, requantize, sat_i8};
use trav_spec::sigmoid::Decision;

fn at<T: Copy + Default>(s: &[T], i: usize) -> T {
    s.get(i).copied().unwrap_or_default()
}

/// `Σ_j Σ_ci (in[nbr[o][j]][ci] + off) * w[j][ci][co]` over present neighbours, plus bias.
/// `nbr = None` means the identity map (k = 1, output `o` reads input `o`).
fn acc_ref(
    p: &ConvParams,
    d: &ConvDims,
    weights: &[i8],
    bias: &[i32],
    nbr: Option<&[u32]>,
    input: &[i8],
    o: usize,
    co: usize,
) -> i32 {
    let mut acc = at(bias, co);
    for j in 0..d.k {
        let src = match nbr {
            Some(nbr) => at(nbr, o * d.k + j),
            None => o as u32,
        };
        if src == NONE {
            continue;
        }
        let src = src as usize;
        for ci in 0..d.c_in {
            let x = i32::from(at(input, src * d.c_in + ci)) + p.input_offset;
            let w = i32::from(at(weights, (j * d.c_in + ci) * d.c_out + co));
            acc = acc.wrapping_add(x.wrapping_mul(w));
        }
    }
    acc
}

/// Reference sparse convolution (see [`super::sparse_conv_s8`]); `weights` in
/// MinkowskiEngine's layout `[K][C_in][C_out]`.
///
/// # Errors
/// The same as [`super::sparse_conv_s8`], plus `BufferTooSmall` for `weights` shorter than
/// `K * C_in * C_out`.
#[allow(clippy::too_many_arguments)]
pub fn sparse_conv_s8_ref(
    p: &ConvParams,
    q: &PerChannelQuant<'_>,
    d: &ConvDims,
    weights: &[i8],
    bias: &[i32],
    nbr: &[u32],
    input: &[i8],
    output: &mut [i8],
) -> Result<(), Error> {
    validate_conv(p, Some(q), d, bias, Some(nbr), input.len(), output.len())?;
    need(
        "weights",
        weights.len(),
        d.k.checked_mul(d.c_in).and_then(|x| x.checked_mul(d.c_out)),
    )?;
    for o in 0..d.n_out {
        for co in 0..d.c_out {
            let acc = acc_ref(p, d, weights, bias, Some(nbr), input, o, co);
            let r = requantize(acc, at(q.requant, co)).saturating_add(p.output_offset);
            if let Some(y) = output.get_mut(o * d.c_out + co) {
                *y = clamp_i8(r, p.act_min, p.act_max);
            }
        }
    }
    Ok(())
}

/// Reference dense pointwise convolution (see [`super::conv1x1_s8`]); `weights` as
/// `[C_in][C_out]`, `d.k` must be 1 and `d.n_in == d.n_out`.
///
/// # Errors
/// As [`super::conv1x1_s8`].
pub fn conv1x1_s8_ref(
    p: &ConvParams,
    q: &PerChannelQuant<'_>,
    d: &ConvDims,
    weights: &[i8],
    bias: &[i32],
    input: &[i8],
    output: &mut [i8],
) -> Result<(), Error> {
    if d.k != 1 || d.n_in != d.n_out {
        return Err(Error::InvalidConfig {
            what: "conv1x1: k must be 1 and n_in == n_out",
        });
    }
    validate_conv(p, Some(q), d, bias, None, input.len(), output.len())?;
    need("weights", weights.len(), d.c_in.checked_mul(d.c_out))?;
    for o in 0..d.n_out {
        for co in 0..d.c_out {
            let acc = acc_ref(p, d, weights, bias, None, input, o, co);
            let r = requantize(acc, at(q.requant, co)).saturating_add(p.output_offset);
            if let Some(y) = output.get_mut(o * d.c_out + co) {
                *y = clamp_i8(r, p.act_min, p.act_max);
            }
        }
    }
    Ok(())
}

/// Reference pointwise convolution to raw `i32` accumulators (bias included, no requant),
/// see [`super::conv1x1_s8_s32`].
///
/// # Errors
/// As [`super::conv1x1_s8_s32`].
pub fn conv1x1_s8_s32_ref(
    input_offset: i32,
    d: &ConvDims,
    weights: &[i8],
    bias: &[i32],
    input: &[i8],
    output: &mut [i32],
) -> Result<(), Error> {
    if d.k != 1 || d.n_in != d.n_out {
        return Err(Error::InvalidConfig {
            what: "conv1x1: k must be 1 and n_in == n_out",
        });
    }
    let p = ConvParams {
        input_offset,
        ..ConvParams::PLAIN
    };
    validate_conv(&p, None, d, bias, None, input.len(), output.len())?;
    need("weights", weights.len(), d.c_in.checked_mul(d.c_out))?;
    for o in 0..d.n_out {
        for co in 0..d.c_out {
            if let Some(y) = output.get_mut(o * d.c_out + co) {
                *y = acc_ref(&p, d, weights, bias, None, input, o, co);
            }
        }
    }
    Ok(())
}

/// Reference residual add, see [`super::add_s8`].
///
/// # Errors
/// As [`super::add_s8`].
pub fn add_s8_ref(p: &AddParams, a: &[i8], b: &[i8], output: &mut [i8]) -> Result<(), Error> {
    p.validate(a.len(), b.len(), output.len())?;
    let n = output.len().min(a.len()).min(b.len());
    for i in 0..n {
        let x = (i32::from(at(a, i)) + p.a_offset) << p.left_shift;
        let y = (i32::from(at(b, i)) + p.b_offset) << p.left_shift;
        let s = requantize(x, p.a_requant).saturating_add(requantize(y, p.b_requant));
        let r = requantize(s, p.out_requant).saturating_add(p.output_offset);
        if let Some(o) = output.get_mut(i) {
            *o = clamp_i8(r, p.act_min, p.act_max);
        }
    }
    Ok(())
}

/// Reference channel concatenation, see [`super::concat_channels_s8`].
///
/// # Errors
/// As [`super::concat_channels_s8`].
pub fn concat_channels_s8_ref(
    p: &ConcatParams,
    n: usize,
    a: &[i8],
    ca: usize,
    b: &[i8],
    cb: usize,
    output: &mut [i8],
) -> Result<(), Error> {
    p.validate(n, a.len(), ca, b.len(), cb, output.len())?;
    let c = ca + cb;
    for v in 0..n {
        for ch in 0..c {
            let r = if ch < ca {
                requantize(i32::from(at(a, v * ca + ch)) + p.a_offset, p.a_requant)
            } else {
                requantize(i32::from(at(b, v * cb + ch - ca)) + p.b_offset, p.b_requant)
            };
            if let Some(o) = output.get_mut(v * c + ch) {
                *o = sat_i8(r.saturating_add(p.output_offset));
            }
        }
    }
    Ok(())
}

/// Reference table lookup, see [`super::sigmoid_lut_u8`].
///
/// # Errors
/// As [`super::sigmoid_lut_u8`].
pub fn sigmoid_lut_u8_ref(lut: &[u8; 256], logits: &[i8], probs: &mut [u8]) -> Result<(), Error> {
    need("probs", probs.len(), Some(logits.len()))?;
    for i in 0..logits.len() {
        let idx = (i32::from(at(logits, i)) + 128) as usize;
        if let Some(p) = probs.get_mut(i) {
            *p = at(lut, idx);
        }
    }
    Ok(())
}

/// The 16-bit code of value `i` of a tensor of `c` channels per row stored as `planes`
/// (one int8 plane, or the two planes of `trav_spec::quant::a16`).
fn code_a16(input: &[i8], planes: InputPlanes, c: usize, i: usize) -> i64 {
    let (row, ch) = (i / c.max(1), i % c.max(1));
    match planes {
        InputPlanes::One => i64::from(at(input, i)),
        InputPlanes::Two => i64::from(join16(
            at(input, 2 * row * c + ch),
            at(input, (2 * row + 1) * c + ch),
        )),
    }
}

/// Stores the 16-bit code `v` as value `i` of a two-plane tensor of `c` channels.
fn put_a16(output: &mut [i8], c: usize, i: usize, v: i32) {
    let (row, ch) = (i / c.max(1), i % c.max(1));
    let (h, l) = split16(v);
    if let Some(y) = output.get_mut(2 * row * c + ch) {
        *y = h;
    }
    if let Some(y) = output.get_mut((2 * row + 1) * c + ch) {
        *y = l;
    }
}

/// The weights of a 16-bit oracle, `[K][C_in][C_out]`: int8 values, or 16-bit codes
/// (`trav_spec::quant::w16`, whose bias is in units of 255 codes).
#[derive(Clone, Copy, Debug)]
pub enum RefWeights<'a> {
    /// int8 weights.
    I8(&'a [i8]),
    /// 16-bit weight codes.
    W16(&'a [i16]),
}

impl RefWeights<'_> {
    fn at(&self, i: usize) -> i64 {
        match self {
            Self::I8(w) => i64::from(at(w, i)),
            Self::W16(w) => i64::from(at(w, i)),
        }
    }

    fn len(&self) -> usize {
        match self {
            Self::I8(w) => w.len(),
            Self::W16(w) => w.len(),
        }
    }

    /// Weight codes per unit of bias.
    fn bias_unit(&self) -> i64 {
        match self {
            Self::I8(_) => 1,
            Self::W16(_) => i64::from(crate::quant::w16::BASE),
        }
    }
}

/// `bias + Σ_j Σ_ci (x + input_offset) w` in `i64` over present neighbours (16-bit codes;
/// 16-bit weights: `255 bias + Σ ...`).
#[allow(clippy::too_many_arguments)]
fn acc_a16_ref(
    p: &ConvParams,
    d: &ConvDims,
    planes: InputPlanes,
    weights: RefWeights<'_>,
    bias: &[i32],
    nbr: Option<&[u32]>,
    input: &[i8],
    o: usize,
    co: usize,
) -> i64 {
    let mut acc = i64::from(at(bias, co)) * weights.bias_unit();
    for j in 0..d.k {
        let src = match nbr {
            Some(nbr) => at(nbr, o * d.k + j),
            None => o as u32,
        };
        if src == NONE {
            continue;
        }
        for ci in 0..d.c_in {
            let x = code_a16(input, planes, d.c_in, src as usize * d.c_in + ci);
            let w = weights.at((j * d.c_in + ci) * d.c_out + co);
            acc += (x + i64::from(p.input_offset)) * w;
        }
    }
    acc
}

/// Reference 16-bit sparse convolution (see [`super::sparse_conv_a16`]); `weights` as
/// `[K][C_in][C_out]`, int8 or 16-bit. `nbr = None`: the pointwise form
/// ([`super::conv1x1_a16`]).
///
/// # Errors
/// As [`super::sparse_conv_a16`] (its validation), plus `BufferTooSmall` for short weights.
#[allow(clippy::too_many_arguments)]
pub fn sparse_conv_a16_ref(
    p: &ConvParams,
    q: &PerChannelQuant<'_>,
    d: &ConvDims,
    planes: InputPlanes,
    weights: RefWeights<'_>,
    bias: &[i32],
    nbr: Option<&[u32]>,
    input: &[i8],
    output: &mut [i8],
) -> Result<(), Error> {
    if nbr.is_none() {
        check_1x1(d)?;
    }
    check_a16_shape(d)?;
    validate_a16(p, q, d, planes, bias, nbr, input.len(), output.len())?;
    need(
        "weights",
        weights.len(),
        d.k.checked_mul(d.c_in).and_then(|x| x.checked_mul(d.c_out)),
    )?;
    let (lo, hi) = clamp16(p.act_min, p.act_max);
    for o in 0..d.n_out {
        for co in 0..d.c_out {
            let acc = acc_a16_ref(p, d, planes, weights, bias, nbr, input, o, co);
            let v = requant_clamp_wide(acc, at(q.requant, co), p.output_offset, lo, hi);
            put_a16(output, d.c_out, o * d.c_out + co, v);
        }
    }
    Ok(())
}

/// Reference 16-bit head, see [`super::conv1x1_a16_logits`]; `weights` as `[C_in]`, int8 or
/// 16-bit.
///
/// # Errors
/// As [`super::conv1x1_a16_logits`].
#[allow(clippy::too_many_arguments)]
pub fn conv1x1_a16_logits_ref(
    input_offset: i32,
    d: &ConvDims,
    weights: RefWeights<'_>,
    bias: &[i32],
    requant: Requant,
    logit_offset: i32,
    decision: &Decision,
    input: &[i8],
    logits: &mut [i8],
) -> Result<(), Error> {
    let parts = match weights {
        RefWeights::I8(_) => super::WeightParts::One,
        RefWeights::W16(_) => super::WeightParts::Two,
    };
    validate_a16_head(
        input_offset,
        requant,
        d,
        parts,
        bias,
        input.len(),
        logits.len(),
    )?;
    let p = ConvParams {
        input_offset,
        ..ConvParams::PLAIN
    };
    let planes = InputPlanes::Two;
    need("weights", weights.len(), Some(d.c_in))?;
    for o in 0..d.n_out {
        let acc = acc_a16_ref(&p, d, planes, weights, bias, None, input, o, 0);
        if let Some(y) = logits.get_mut(o) {
            *y = decision.apply(
                requant_clamp_wide(acc, requant, logit_offset, -128, 127) as i8,
                acc,
            );
        }
    }
    Ok(())
}

/// Reference 16-bit residual add, see [`super::add_a16`].
///
/// # Errors
/// As [`super::add_a16`].
pub fn add_a16_ref(
    p: &AddParams,
    c: usize,
    a: &[i8],
    b: &[i8],
    output: &mut [i8],
) -> Result<(), Error> {
    validate_add_a16(p, c, a.len(), b.len(), output.len())?;
    let (lo, hi) = clamp16(p.act_min, p.act_max);
    for i in 0..a.len() / 2 {
        let x = code_a16(a, InputPlanes::Two, c, i) as i32;
        let y = code_a16(b, InputPlanes::Two, c, i) as i32;
        let u = requantize((x + p.a_offset) << p.left_shift, p.a_requant);
        let v = requantize((y + p.b_offset) << p.left_shift, p.b_requant);
        let r = requantize(u.saturating_add(v), p.out_requant).saturating_add(p.output_offset);
        put_a16(output, c, i, r.clamp(lo, hi));
    }
    Ok(())
}

/// Reference 16-bit concatenation, see [`super::concat_a16`].
///
/// # Errors
/// As [`super::concat_a16`].
pub fn concat_a16_ref(
    p: &ConcatParams,
    n: usize,
    a: &[i8],
    ca: usize,
    b: &[i8],
    cb: usize,
    output: &mut [i8],
) -> Result<(), Error> {
    validate_concat_a16(p, n, a.len(), ca, b.len(), cb, output.len())?;
    let c = ca + cb;
    for v in 0..n {
        for ch in 0..c {
            let r = if ch < ca {
                let x = code_a16(a, InputPlanes::Two, ca, v * ca + ch) as i32;
                requantize(x + p.a_offset, p.a_requant)
            } else {
                let x = code_a16(b, InputPlanes::Two, cb, v * cb + ch - ca) as i32;
                requantize(x + p.b_offset, p.b_requant)
            };
            put_a16(output, c, v * c + ch, r.saturating_add(p.output_offset));
        }
    }
    Ok(())
}
