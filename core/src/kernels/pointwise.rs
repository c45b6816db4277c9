//! Element-wise int8 kernels: residual add, channel concatenation with requantisation, the
//! sigmoid lookup table and the integer threshold.
//!
//! All of them are memory-bound streams; the "optimised" forms are the same arithmetic as
//! [`super::reference`] written over zipped iterators (no per-element bounds checks), which
//! LLVM vectorises where it can. A residual add has fixed parameters and two `i8` inputs,
//! so for large tensors its 65,536 possible results are tabulated first ([`add_table_s8`],
//! by [`add_s8`] itself) and looked up ([`add_s8_table`]): the same bits, about 9x cheaper per
//! element than its three requantisations on AVX2. The table and the u8 threshold are built offline by
//! `trav_spec::sigmoid`. Must not: allocate, panic, or use float.

use super::{INPUT_OFFSET_RANGE, Kernels, need};
use crate::Error;
use crate::quant::{Requant, clamp_i8, requantize, sat_i8};

/// Largest [`AddParams::left_shift`] (defined once in `trav-spec`).
pub use crate::quant::MAX_ADD_LEFT_SHIFT;

/// Parameters of a residual addition (CMSIS `arm_elementwise_add_s8`):
///
/// `out = clamp(requant_out(requant_a((a + a_offset) << left_shift)
///                        + requant_b((b + b_offset) << left_shift)) + output_offset)`.
///
/// The left shift (CMSIS uses 20) keeps precision while both inputs are brought to a common
/// scale; the two rescaled values are added with saturation. Fused ReLU: `act_min =
/// output_offset`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(trav_defmt, derive(defmt::Format))]
pub struct AddParams {
    /// Added to `a` (`-a_zero_point`), in [`INPUT_OFFSET_RANGE`].
    pub a_offset: i32,
    /// Scale of `a` into the common scale.
    pub a_requant: Requant,
    /// Added to `b` (`-b_zero_point`), in [`INPUT_OFFSET_RANGE`].
    pub b_offset: i32,
    /// Scale of `b` into the common scale.
    pub b_requant: Requant,
    /// Pre-shift of both inputs, `0..=MAX_ADD_LEFT_SHIFT`.
    pub left_shift: u8,
    /// Scale from the common scale to the output.
    pub out_requant: Requant,
    /// Output zero point.
    pub output_offset: i32,
    /// Lower clamp.
    pub act_min: i8,
    /// Upper clamp.
    pub act_max: i8,
}

/// The input offsets and pre-shift an element-wise kernel accepts, with the errors it
/// reports outside them: int8's ([`INT8_LIMITS`]) or 16-bit activations'
/// (`kernels::wide`).
pub(crate) struct Limits {
    pub offsets: core::ops::RangeInclusive<i32>,
    pub offset_error: &'static str,
    pub max_left_shift: u8,
    pub shift_error: &'static str,
}

/// The int8 kernels' limits.
pub(crate) const INT8_LIMITS: Limits = Limits {
    offsets: INPUT_OFFSET_RANGE,
    offset_error: "input offset outside -256..=256",
    max_left_shift: MAX_ADD_LEFT_SHIFT,
    shift_error: "add: left_shift > 20",
};

impl AddParams {
    pub(crate) fn validate(&self, a: usize, b: usize, out: usize) -> Result<(), Error> {
        self.validate_in(&INT8_LIMITS, a, b, out)
    }

    /// [`Self::validate`] within `lim` (lengths in elements of the same width).
    pub(crate) fn validate_in(
        &self,
        lim: &Limits,
        a: usize,
        b: usize,
        out: usize,
    ) -> Result<(), Error> {
        if !lim.offsets.contains(&self.a_offset) || !lim.offsets.contains(&self.b_offset) {
            return Err(Error::InvalidConfig {
                what: lim.offset_error,
            });
        }
        if self.left_shift > lim.max_left_shift {
            return Err(Error::InvalidConfig {
                what: lim.shift_error,
            });
        }
        if !(self.a_requant.is_valid() && self.b_requant.is_valid() && self.out_requant.is_valid())
        {
            return Err(Error::InvalidConfig {
                what: "requant shift outside -31..=30",
            });
        }
        if self.act_min > self.act_max {
            return Err(Error::InvalidConfig {
                what: "act_min > act_max",
            });
        }
        if a != b {
            return Err(Error::ShapeMismatch);
        }
        need("output", out, Some(a))
    }
}

/// Residual addition of two equally long `i8` tensors, see [`AddParams`]. Writes
/// `output[..a.len()]`. Bit-exact with [`super::reference::add_s8_ref`].
///
/// # Errors
/// `InvalidConfig` for offsets, shifts or clamps out of range; `ShapeMismatch` if
/// `a.len() != b.len()`; `BufferTooSmall` if `output` is shorter.
///
/// # Examples
/// ```
/// use trav_core::kernels::{add_s8, AddParams};
/// use trav_core::quant::{quantize_multiplier, Requant};
/// let p = AddParams {
///     a_offset: 0, a_requant: quantize_multiplier(0.5), b_offset: 0,
///     b_requant: quantize_multiplier(0.5), left_shift: 20,
///     out_requant: quantize_multiplier(1.0 / f64::from(1u32 << 20)), output_offset: 0,
///     act_min: -128, act_max: 127,
/// };
/// let mut out = [0i8; 3];
/// add_s8(trav_core::kernels::Kernels::detect(), &p, &[10, -10, 100], &[20, -30, 100], &mut out)?;
/// assert_eq!(out, [15, -20, 100]);
/// # Ok::<(), trav_core::Error>(())
/// ```
pub fn add_s8(
    kern: Kernels,
    p: &AddParams,
    a: &[i8],
    b: &[i8],
    output: &mut [i8],
) -> Result<(), Error> {
    p.validate(a.len(), b.len(), output.len())?;
    // 16 elements per step (vector on the AVX-512 path), bit-exact with the scalar loop
    // below (which then only sees the tail).
    let (output, a, b) = {
        let q = trav_kernels_simd::requant::AddQuant {
            a_offset: p.a_offset,
            b_offset: p.b_offset,
            left_shift: u32::from(p.left_shift),
            a_requant: (p.a_requant.multiplier, p.a_requant.shift),
            b_requant: (p.b_requant.multiplier, p.b_requant.shift),
            out_requant: (p.out_requant.multiplier, p.out_requant.shift),
            output_offset: p.output_offset,
            act_min: p.act_min,
            act_max: p.act_max,
        };
        // Equal lengths first, so the three remainders are the same tail.
        let n = a.len().min(b.len()).min(output.len());
        let (Some(output), Some(a), Some(b)) = (output.get_mut(..n), a.get(..n), b.get(..n)) else {
            return Err(Error::ShapeMismatch);
        };
        let mut ys = output.chunks_exact_mut(16);
        let mut x1s = a.chunks_exact(16);
        let mut x2s = b.chunks_exact(16);
        for ((y, x1), x2) in ys.by_ref().zip(x1s.by_ref()).zip(x2s.by_ref()) {
            if let (Ok(y), Ok(x1), Ok(x2)) = (
                <&mut [i8; 16]>::try_from(y),
                <&[i8; 16]>::try_from(x1),
                <&[i8; 16]>::try_from(x2),
            ) {
                *y = trav_kernels_simd::requant::add16(kern, x1, x2, &q);
            }
        }
        (ys.into_remainder(), x1s.remainder(), x2s.remainder())
    };
    for ((y, &x1), &x2) in output.iter_mut().zip(a).zip(b) {
        let u = (i32::from(x1) + p.a_offset) << p.left_shift;
        let v = (i32::from(x2) + p.b_offset) << p.left_shift;
        let s = requantize(u, p.a_requant).saturating_add(requantize(v, p.b_requant));
        *y = clamp_i8(
            requantize(s, p.out_requant).saturating_add(p.output_offset),
            p.act_min,
            p.act_max,
        );
    }
    Ok(())
}

/// Bytes of a residual-add table ([`add_table_s8`]): one result per `(a, b)` pair of `i8`.
pub const ADD_TABLE_LEN: usize = 256 * 256;

/// Index of the pair `(a, b)` in an add table: `256 (a as u8) + (b as u8)`.
#[inline(always)]
fn add_table_index(a: i8, b: i8) -> usize {
    (usize::from(a.to_ne_bytes()[0]) << 8) | usize::from(b.to_ne_bytes()[0])
}

/// Rows `first .. first + rows.len() / 256` of the residual-add table of `p`: entry
/// `256 * (a as u8) + (b as u8)` holds [`add_s8`]'s output for the inputs `(a, b)`. The
/// entries are computed by [`add_s8`] itself, so a lookup ([`add_s8_table`]) gives the same
/// bits by construction. Row `r` (every pair whose `a` byte is `r`) is written from its index
/// alone, so the table can be filled in parallel parts.
///
/// The residual additions of a network have fixed parameters, and one table costs as much as
/// 65,536 additions: above a few hundred thousand elements, building it and looking the
/// results up is several times faster than three requantisations per element.
///
/// # Errors
/// As [`add_s8`] for bad parameters; `ShapeMismatch` when `rows` is not whole 256-byte rows
/// or runs past row 255.
pub fn add_table_s8(
    kern: Kernels,
    p: &AddParams,
    first: usize,
    rows: &mut [i8],
) -> Result<(), Error> {
    if !rows.len().is_multiple_of(256) || first.saturating_add(rows.len() / 256) > 256 {
        return Err(Error::ShapeMismatch);
    }
    let b: [i8; 256] = core::array::from_fn(|i| i8::from_ne_bytes([i.to_ne_bytes()[0]]));
    for (i, row) in rows.chunks_exact_mut(256).enumerate() {
        let a = [i8::from_ne_bytes([(first + i).to_ne_bytes()[0]]); 256];
        add_s8(kern, p, &a, &b, row)?;
    }
    Ok(())
}

/// Residual addition by table lookup: `output[i] = table[256 * (a[i] as u8) + (b[i] as u8)]`
/// with `table` from [`add_table_s8`] (all 256 rows). Writes `output[..a.len()]`; the same
/// bits as [`add_s8`] with the table's parameters.
///
/// # Errors
/// `BufferTooSmall` for a table shorter than [`ADD_TABLE_LEN`] or a short `output`;
/// `ShapeMismatch` if `a.len() != b.len()`.
pub fn add_s8_table(table: &[i8], a: &[i8], b: &[i8], output: &mut [i8]) -> Result<(), Error> {
    need("add table", table.len(), Some(ADD_TABLE_LEN))?;
    if a.len() != b.len() {
        return Err(Error::ShapeMismatch);
    }
    need("output", output.len(), Some(a.len()))?;
    let Some(table) = table.first_chunk::<ADD_TABLE_LEN>() else {
        return Err(Error::ShapeMismatch);
    };
    for ((y, &x1), &x2) in output.iter_mut().zip(a).zip(b) {
        // The index is < 2^16 = the array's length: the check folds away.
        *y = table.get(add_table_index(x1, x2)).copied().unwrap_or(0);
    }
    Ok(())
}

/// Parameters of a channel concatenation: each input is requantised to the output scale,
/// `out = sat_i8(requant_x(x + x_offset) + output_offset)`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(trav_defmt, derive(defmt::Format))]
pub struct ConcatParams {
    /// Added to `a`, in [`INPUT_OFFSET_RANGE`].
    pub a_offset: i32,
    /// Scale of `a` relative to the output (`s_a / s_out`).
    pub a_requant: Requant,
    /// Added to `b`, in [`INPUT_OFFSET_RANGE`].
    pub b_offset: i32,
    /// Scale of `b` relative to the output.
    pub b_requant: Requant,
    /// Output zero point.
    pub output_offset: i32,
}

impl ConcatParams {
    pub(crate) fn validate(
        &self,
        n: usize,
        a: usize,
        ca: usize,
        b: usize,
        cb: usize,
        out: usize,
    ) -> Result<(), Error> {
        self.validate_in(&INT8_LIMITS, 1, n, (a, ca), (b, cb), out)
    }

    /// [`Self::validate`] within `lim`'s offsets, for `bytes` per value (lengths in bytes).
    pub(crate) fn validate_in(
        &self,
        lim: &Limits,
        bytes: usize,
        n: usize,
        (a, ca): (usize, usize),
        (b, cb): (usize, usize),
        out: usize,
    ) -> Result<(), Error> {
        if !lim.offsets.contains(&self.a_offset) || !lim.offsets.contains(&self.b_offset) {
            return Err(Error::InvalidConfig {
                what: lim.offset_error,
            });
        }
        if !(self.a_requant.is_valid() && self.b_requant.is_valid()) {
            return Err(Error::InvalidConfig {
                what: "requant shift outside -31..=30",
            });
        }
        if ca == 0 || cb == 0 {
            return Err(Error::InvalidConfig {
                what: "concat: channel counts must be >= 1",
            });
        }
        let len = |c: usize| c.checked_mul(bytes).and_then(|c| c.checked_mul(n));
        need("a", a, len(ca))?;
        need("b", b, len(cb))?;
        need("output", out, ca.checked_add(cb).and_then(len))
    }
}

#[inline(always)]
/// `rescale(x)` for every `i8` input, as a table indexed by `x as u8` (the rescale is a
/// function of one `i8`, so 256 entries give every output bit for bit).
fn rescale_table(off: i32, q: Requant, out_off: i32) -> [i8; 256] {
    let mut t = [0i8; 256];
    for (i, e) in t.iter_mut().enumerate() {
        let x = i32::from(i as u8 as i8);
        *e = sat_i8(requantize(x + off, q).saturating_add(out_off));
    }
    t
}

fn rescale_into(dst: &mut [i8], src: &[i8], table: &[i8; 256]) {
    for (y, &x) in dst.iter_mut().zip(src) {
        // `x as u8` < 256 = table.len(): `get` never misses.
        *y = table.get(usize::from(x as u8)).copied().unwrap_or(0);
    }
}

/// Concatenates `a` (`[n][ca]`) and `b` (`[n][cb]`) along channels into `output`
/// (`[n][ca + cb]`), requantising both to the output scale (MinkowskiEngine `cat` in the
/// decoder). Bit-exact with [`super::reference::concat_channels_s8_ref`].
///
/// # Errors
/// `InvalidConfig` for offsets or shifts out of range or a zero channel count;
/// `BufferTooSmall` for short slices.
pub fn concat_channels_s8(
    p: &ConcatParams,
    n: usize,
    a: &[i8],
    ca: usize,
    b: &[i8],
    cb: usize,
    output: &mut [i8],
) -> Result<(), Error> {
    p.validate(n, a.len(), ca, b.len(), cb, output.len())?;
    let Some(width) = ca.checked_add(cb) else {
        return Err(Error::ShapeMismatch);
    };
    // Rows are split off with `split_at*_checked` rather than zipped `chunks_exact`: the
    // out-of-line `Zip::new` divides by the chunk width, which keeps a divide-by-zero panic
    // reachable from the C ABI (its no-panic link check found it), whatever was validated.
    let ta = rescale_table(p.a_offset, p.a_requant, p.output_offset);
    let tb = rescale_table(p.b_offset, p.b_requant, p.output_offset);
    let (mut out, mut a, mut b) = (output, a, b);
    for _ in 0..n {
        let (Some((row, out_rest)), Some((ra, a_rest)), Some((rb, b_rest))) = (
            out.split_at_mut_checked(width),
            a.split_at_checked(ca),
            b.split_at_checked(cb),
        ) else {
            return Err(Error::ShapeMismatch);
        };
        let Some((oa, ob)) = row.split_at_mut_checked(ca) else {
            return Err(Error::ShapeMismatch);
        };
        rescale_into(oa, ra, &ta);
        rescale_into(ob, rb, &tb);
        (out, a, b) = (out_rest, a_rest, b_rest);
    }
    Ok(())
}

/// Applies a 256-entry table to `i8` logits: `probs[i] = lut[logits[i] + 128]`
/// (integer-only). Writes `probs[..logits.len()]`.
///
/// # Errors
/// `BufferTooSmall` if `probs` is shorter than `logits`.
pub fn sigmoid_lut_u8(lut: &[u8; 256], logits: &[i8], probs: &mut [u8]) -> Result<(), Error> {
    need("probs", probs.len(), Some(logits.len()))?;
    for (p, &q) in probs.iter_mut().zip(logits) {
        // (q as u8) ^ 0x80 == q + 128 for every i8, always < 256.
        *p = lut.get(usize::from((q as u8) ^ 0x80)).copied().unwrap_or(0);
    }
    Ok(())
}

/// Labels in the integer domain: `labels[i] = (probs[i] >= threshold) as u8`. Writes
/// `labels[..probs.len()]`.
///
/// # Errors
/// `BufferTooSmall` if `labels` is shorter than `probs`.
pub fn threshold_u8(probs: &[u8], threshold: u8, labels: &mut [u8]) -> Result<(), Error> {
    need("labels", labels.len(), Some(probs.len()))?;
    for (l, &p) in labels.iter_mut().zip(probs) {
        *l = u8::from(p >= threshold);
    }
    Ok(())
}
