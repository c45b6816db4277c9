//! NEON [`crate::requant::requant_clamp16`] and [`crate::requant::add16`] (every aarch64
//! path): `trav_spec::quant::requantize` lane for lane, four `int32x4_t` per 16 channels.
//! `sqshl` is its saturating left shift; `sqrdmulh` is its SRDHM exactly (`(2 a b + 2^31) >>
//! 32`, ties towards +inf, `MIN x MIN` saturating to `MAX`); the rounding right shift with
//! ties away from zero is gemmlowp's NEON form: add -1 to negative inputs when the shift is
//! not zero (saturating), then `srshl` by the negative shift (ties towards +inf).
//!
//! Must not: be reached from a path other than an aarch64 one (see `super`).

use crate::NR;
use crate::requant::{AddQuant, LEFT_SHIFT_MAX, Requant16};
use core::arch::aarch64::{
    int8x16_t, int32x4_t, vaddq_s32, vandq_s32, vcombine_s8, vcombine_s16, vdupq_n_s32,
    vget_low_s8, vget_low_s16, vld1q_s8, vld1q_s32, vmaxq_s32, vminq_s32, vmovl_high_s8,
    vmovl_high_s16, vmovl_s8, vmovl_s16, vmovn_s16, vmovn_s32, vnegq_s32, vqaddq_s32,
    vqrdmulhq_s32, vqshlq_s32, vrshlq_s32, vshlq_s32, vshrq_n_s32, vst1q_s8,
};
use trav_spec::quant::{MAX_SHIFT, MIN_SHIFT};

/// `requantize(x, (multiplier, shift))` per lane; `left` = max(shift, 0), `right` =
/// max(-shift, 0), shifts already clamped.
#[target_feature(enable = "neon")]
#[inline]
fn requant4(x: int32x4_t, mult: int32x4_t, left: int32x4_t, right: int32x4_t) -> int32x4_t {
    let y = vqrdmulhq_s32(vqshlq_s32(x, left), mult);
    let neg = vnegq_s32(right);
    // -1 for y < 0 when right > 0 (the sign bit of -right is set exactly then).
    let fixup = vshrq_n_s32::<31>(vandq_s32(y, neg));
    vrshlq_s32(vqaddq_s32(y, fixup), neg)
}

/// (left, right) shift vectors of a clamped exponent.
#[target_feature(enable = "neon")]
#[inline]
fn shifts(shift: int32x4_t) -> (int32x4_t, int32x4_t) {
    let s = vminq_s32(
        vmaxq_s32(shift, vdupq_n_s32(MIN_SHIFT.into())),
        vdupq_n_s32(MAX_SHIFT.into()),
    );
    let zero = vdupq_n_s32(0);
    (vmaxq_s32(s, zero), vmaxq_s32(vnegq_s32(s), zero))
}

/// Clamps four vectors to `[lo, hi]` (lower first, as `trav_spec::quant::clamp_i8`) and
/// narrows them to 16 `i8`.
#[target_feature(enable = "neon")]
#[inline]
fn clamp_pack(v: [int32x4_t; 4], lo: i8, hi: i8) -> [i8; NR] {
    let (l, h) = (vdupq_n_s32(lo.into()), vdupq_n_s32(hi.into()));
    let c = v.map(|x| vminq_s32(vmaxq_s32(x, l), h));
    let [c0, c1, c2, c3] = c;
    let w0 = vcombine_s16(vmovn_s32(c0), vmovn_s32(c1));
    let w1 = vcombine_s16(vmovn_s32(c2), vmovn_s32(c3));
    let b: int8x16_t = vcombine_s8(vmovn_s16(w0), vmovn_s16(w1));
    let mut out = [0i8; NR];
    // SAFETY: `out` is 16 writable bytes.
    unsafe { vst1q_s8(out.as_mut_ptr(), b) };
    out
}

/// 16 `i8` widened to four `int32x4_t`.
#[target_feature(enable = "neon")]
#[inline]
fn widen(x: &[i8; NR]) -> [int32x4_t; 4] {
    // SAFETY: `x` is 16 readable bytes.
    let v = unsafe { vld1q_s8(x.as_ptr()) };
    let (lo, hi) = (vmovl_s8(vget_low_s8(v)), vmovl_high_s8(v));
    [
        vmovl_s16(vget_low_s16(lo)),
        vmovl_high_s16(lo),
        vmovl_s16(vget_low_s16(hi)),
        vmovl_high_s16(hi),
    ]
}

/// 16 `i32` as four vectors.
#[target_feature(enable = "neon")]
#[inline]
fn load(x: &[i32; NR]) -> [int32x4_t; 4] {
    // SAFETY: each load reads 4 of the 16 i32 of `x` (offsets 0, 4, 8, 12).
    core::array::from_fn(|i| unsafe { vld1q_s32(x.as_ptr().add(4 * i)) })
}

/// [`crate::requant::requant_clamp16`] on NEON.
#[target_feature(enable = "neon")]
pub(super) fn requant_clamp16(
    acc: &[i32; NR],
    bias: &[i32; NR],
    q: &Requant16,
    offset: i32,
    lo: i8,
    hi: i8,
) -> [i8; NR] {
    let (a, b, m) = (load(acc), load(bias), load(&q.multiplier));
    let s = widen(&q.shift);
    let off = vdupq_n_s32(offset);
    let mut v = [vdupq_n_s32(0); 4];
    for (o, (((&a, &b), &m), &s)) in v.iter_mut().zip(a.iter().zip(&b).zip(&m).zip(&s)) {
        let (l, r) = shifts(s);
        *o = vqaddq_s32(requant4(vaddq_s32(a, b), m, l, r), off);
    }
    clamp_pack(v, lo, hi)
}

/// [`crate::requant::add16`] on NEON.
#[target_feature(enable = "neon")]
pub(super) fn add16(a: &[i8; NR], b: &[i8; NR], p: &AddQuant) -> [i8; NR] {
    let ls = vdupq_n_s32(p.left_shift.min(LEFT_SHIFT_MAX) as i32);
    let per = |(m, s): (i32, i8)| {
        let (l, r) = shifts(vdupq_n_s32(s.into()));
        (vdupq_n_s32(m), l, r)
    };
    let (qa, qb, qo) = (per(p.a_requant), per(p.b_requant), per(p.out_requant));
    let (ao, bo, oo) = (
        vdupq_n_s32(p.a_offset),
        vdupq_n_s32(p.b_offset),
        vdupq_n_s32(p.output_offset),
    );
    let (wa, wb) = (widen(a), widen(b));
    let mut v = [vdupq_n_s32(0); 4];
    for (o, (&x1, &x2)) in v.iter_mut().zip(wa.iter().zip(&wb)) {
        // (x + off) << ls: the offsets and the shift are validated to fit (add_s8), and the
        // portable form's `<<` wraps the same way.
        let u = vshlq_s32(vaddq_s32(x1, ao), ls);
        let w = vshlq_s32(vaddq_s32(x2, bo), ls);
        let s = vqaddq_s32(requant4(u, qa.0, qa.1, qa.2), requant4(w, qb.0, qb.1, qb.2));
        *o = vqaddq_s32(requant4(s, qo.0, qo.1, qo.2), oo);
    }
    clamp_pack(v, p.act_min, p.act_max)
}
