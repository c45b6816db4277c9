//! Sixteen-lane requantisation: the `arm_nn_requantize` rounding of `trav_spec::quant`
//! (saturating left shift, saturating rounding doubling high multiply with ties towards
//! +inf, rounding right shift with ties away from zero), then an offset, a clamp and `i8`.
//!
//! [`requant_clamp16`] is the convolution epilogue for one panel of [`NR`] channels,
//! [`add16`] the residual add. On the AVX-512, AVX2 and aarch64 (NEON) paths each is a
//! straight-line vector sequence (no per-lane branch); on the portable path, and as the
//! oracle of the vector paths' tests, a scalar loop computes the same bits. `trav-core`'s tests check both against `trav_spec::quant`.
//!
//! Must not: allocate, panic, or read/write outside its arguments.

use crate::{Kernels, NR};
use trav_spec::quant::{self, MAX_ADD_LEFT_SHIFT, Requant};

/// [`MAX_ADD_LEFT_SHIFT`] as the kernels' shift type.
pub(crate) const LEFT_SHIFT_MAX: u32 = MAX_ADD_LEFT_SHIFT as u32;

/// Per-channel scales of one panel: `multiplier` (Q31) and `shift` (positive: left), shifts
/// clamped into `-31..=30` as `trav_spec::quant::requantize` does.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Requant16 {
    /// Q31 multipliers.
    pub multiplier: [i32; NR],
    /// Power-of-two exponents.
    pub shift: [i8; NR],
}

/// Per-tensor parameters of the residual add (`trav_core::kernels::AddParams`, flattened).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct AddQuant {
    /// Added to `a`.
    pub a_offset: i32,
    /// Added to `b`.
    pub b_offset: i32,
    /// Left shift of both inputs (`0..=trav_spec::quant::MAX_ADD_LEFT_SHIFT`).
    pub left_shift: u32,
    /// `a`'s scale: (multiplier, shift).
    pub a_requant: (i32, i8),
    /// `b`'s scale.
    pub b_requant: (i32, i8),
    /// The sum's scale.
    pub out_requant: (i32, i8),
    /// Output zero point.
    pub output_offset: i32,
    /// Lower clamp.
    pub act_min: i8,
    /// Upper clamp.
    pub act_max: i8,
}

/// `clamp(requantize(acc[c] + bias[c], q_c) + offset, lo, hi)` per lane (wrapping add of
/// the bias, saturating add of the offset), as `trav_spec::quant::requant_clamp`.
#[inline(always)]
pub fn requant_clamp16(
    k: Kernels,
    acc: &[i32; NR],
    bias: &[i32; NR],
    q: &Requant16,
    offset: i32,
    lo: i8,
    hi: i8,
) -> [i8; NR] {
    #[cfg(all(feature = "x86", target_arch = "x86_64"))]
    if let Some(v) = x86::requant_clamp16_on(k, acc, bias, q, offset, lo, hi) {
        return v;
    }
    #[cfg(all(feature = "aarch64", target_arch = "aarch64"))]
    if matches!(
        k.isa(),
        crate::Isa::Neon | crate::Isa::NeonDot | crate::Isa::NeonI8mm
    ) {
        return crate::aarch64::requant_clamp16(acc, bias, q, offset, lo, hi);
    }
    let _ = k;
    requant_clamp16_portable(acc, bias, q, offset, lo, hi)
}

/// The portable definition of [`requant_clamp16`].
pub fn requant_clamp16_portable(
    acc: &[i32; NR],
    bias: &[i32; NR],
    q: &Requant16,
    offset: i32,
    lo: i8,
    hi: i8,
) -> [i8; NR] {
    let mut out = [0i8; NR];
    let lanes = acc.iter().zip(bias).zip(q.multiplier.iter().zip(&q.shift));
    for (o, ((&a, &b), (&m, &s))) in out.iter_mut().zip(lanes) {
        let y = requantize((m, s), a.wrapping_add(b));
        *o = quant::clamp_i8(y.saturating_add(offset), lo, hi);
    }
    out
}

/// The residual add of 16 elements: `clamp(requantize(requantize((a + a_off) << ls, qa) +
/// requantize((b + b_off) << ls, qb), q_out) + output_offset, act_min, act_max)`, saturating
/// adds, as `trav_core::kernels::add_s8` (whose validation keeps the offsets in -256..=256
/// and the shift at most 20, so the shifted inputs fit `i32`).
#[inline(always)]
pub fn add16(k: Kernels, a: &[i8; NR], b: &[i8; NR], p: &AddQuant) -> [i8; NR] {
    #[cfg(all(feature = "x86", target_arch = "x86_64"))]
    if let Some(v) = x86::add16_on(k, a, b, p) {
        return v;
    }
    #[cfg(all(feature = "aarch64", target_arch = "aarch64"))]
    if matches!(
        k.isa(),
        crate::Isa::Neon | crate::Isa::NeonDot | crate::Isa::NeonI8mm
    ) {
        return crate::aarch64::add16(a, b, p);
    }
    let _ = k;
    add16_portable(a, b, p)
}

/// The portable definition of [`add16`].
pub fn add16_portable(a: &[i8; NR], b: &[i8; NR], p: &AddQuant) -> [i8; NR] {
    let ls = p.left_shift.min(LEFT_SHIFT_MAX);
    let mut out = [0i8; NR];
    for (o, (&x1, &x2)) in out.iter_mut().zip(a.iter().zip(b)) {
        let u = (i32::from(x1) + p.a_offset) << ls;
        let v = (i32::from(x2) + p.b_offset) << ls;
        let s = requantize(p.a_requant, u).saturating_add(requantize(p.b_requant, v));
        let y = requantize(p.out_requant, s);
        *o = quant::clamp_i8(y.saturating_add(p.output_offset), p.act_min, p.act_max);
    }
    out
}

/// The scalar definition the vector code reproduces: `trav_spec::quant::requantize` on a
/// `(multiplier, shift)` pair.
#[inline(always)]
fn requantize((multiplier, shift): (i32, i8), x: i32) -> i32 {
    quant::requantize(x, Requant { multiplier, shift })
}

#[cfg(all(feature = "x86", target_arch = "x86_64"))]
#[allow(unsafe_code)]
mod x86 {
    use super::{AddQuant, NR, Requant16};
    use crate::{Isa, Kernels};
    use core::arch::x86_64::*;

    /// [`requant_clamp16`] on `k`'s vector unit (AVX-512, or AVX2 for the AVX2 and
    /// AVX-VNNI paths), `None` for the portable path.
    #[inline(always)]
    pub(super) fn requant_clamp16_on(
        k: Kernels,
        acc: &[i32; NR],
        bias: &[i32; NR],
        q: &Requant16,
        offset: i32,
        lo: i8,
        hi: i8,
    ) -> Option<[i8; NR]> {
        match k.isa() {
            // SAFETY: `k` is a Kernels for AVX-512 VNNI, so the CPU has avx512f.
            Isa::Avx512Vnni => Some(unsafe { requant_clamp16(acc, bias, q, offset, lo, hi) }),
            Isa::Avx2 | Isa::AvxVnni => {
                // SAFETY: both paths require avx2, which `k` proves.
                Some(unsafe { super::avx2::requant_clamp16(acc, bias, q, offset, lo, hi) })
            }
            Isa::Portable | Isa::Neon | Isa::NeonDot | Isa::NeonI8mm => None,
        }
    }

    /// [`add16`] on `k`'s vector unit, `None` for the portable path.
    #[inline(always)]
    pub(super) fn add16_on(
        k: Kernels,
        a: &[i8; NR],
        b: &[i8; NR],
        p: &AddQuant,
    ) -> Option<[i8; NR]> {
        match k.isa() {
            // SAFETY: as in `requant_clamp16_on`.
            Isa::Avx512Vnni => Some(unsafe { add16(a, b, p) }),
            // SAFETY: as in `requant_clamp16_on`.
            Isa::Avx2 | Isa::AvxVnni => Some(unsafe { super::avx2::add16(a, b, p) }),
            Isa::Portable | Isa::Neon | Isa::NeonDot | Isa::NeonI8mm => None,
        }
    }

    /// `a + b` per lane, saturating (AVX-512 has no 32-bit saturating add).
    #[target_feature(enable = "avx512f")]
    #[inline]
    fn adds_epi32(a: __m512i, b: __m512i) -> __m512i {
        let s = _mm512_add_epi32(a, b);
        // Overflow iff a and b share a sign that s does not have.
        let ovf = _mm512_movepi32_mask_f(_mm512_and_si512(
            _mm512_xor_si512(a, s),
            _mm512_xor_si512(b, s),
        ));
        let neg = _mm512_cmplt_epi32_mask(a, _mm512_setzero_si512());
        let sat = _mm512_mask_blend_epi32(
            neg,
            _mm512_set1_epi32(i32::MAX),
            _mm512_set1_epi32(i32::MIN),
        );
        _mm512_mask_blend_epi32(ovf, s, sat)
    }

    /// Sign bits of 16 `i32` lanes as a mask (`vpmovd2m` needs avx512dq; this is f-only).
    #[target_feature(enable = "avx512f")]
    #[inline]
    fn _mm512_movepi32_mask_f(x: __m512i) -> __mmask16 {
        _mm512_cmplt_epi32_mask(x, _mm512_setzero_si512())
    }

    /// `round(p / 2^31)` of 64-bit products with the gemmlowp nudge, truncating division.
    #[target_feature(enable = "avx512f")]
    #[inline]
    fn high_half(p: __m512i) -> __m512i {
        let nonneg = _mm512_cmpge_epi64_mask(p, _mm512_setzero_si512());
        let nudge = _mm512_mask_blend_epi64(
            nonneg,
            _mm512_set1_epi64(1 - (1i64 << 30)),
            _mm512_set1_epi64(1i64 << 30),
        );
        let n = _mm512_add_epi64(p, nudge);
        // Truncation towards zero: add 2^31 - 1 to negative numerators before the shift.
        let adj = _mm512_and_si512(_mm512_srai_epi64::<63>(n), _mm512_set1_epi64(0x7fff_ffff));
        _mm512_srai_epi64::<31>(_mm512_add_epi64(n, adj))
    }

    /// `requantize` of 16 lanes with per-lane multiplier and (unclamped) shift.
    #[target_feature(enable = "avx512f")]
    #[inline]
    fn requantize(x: __m512i, mult: __m512i, shift: __m512i) -> __m512i {
        let zero = _mm512_setzero_si512();
        let shift = _mm512_min_epi32(
            _mm512_max_epi32(shift, _mm512_set1_epi32(-31)),
            _mm512_set1_epi32(30),
        );
        let left = _mm512_max_epi32(shift, zero);
        let right = _mm512_max_epi32(_mm512_sub_epi32(zero, shift), zero);
        // Saturating x << left: overflow iff shifting back does not give x.
        let y = _mm512_sllv_epi32(x, left);
        let ovf = _mm512_cmpneq_epi32_mask(_mm512_srav_epi32(y, left), x);
        let neg = _mm512_cmplt_epi32_mask(x, zero);
        let sat = _mm512_mask_blend_epi32(
            neg,
            _mm512_set1_epi32(i32::MAX),
            _mm512_set1_epi32(i32::MIN),
        );
        let y = _mm512_mask_blend_epi32(ovf, y, sat);
        // Doubling high multiply: even lanes, then odd lanes moved down.
        let q_even = high_half(_mm512_mul_epi32(y, mult));
        let q_odd = high_half(_mm512_mul_epi32(
            _mm512_srli_epi64::<32>(y),
            _mm512_srli_epi64::<32>(mult),
        ));
        let s = _mm512_mask_blend_epi32(0xAAAA, q_even, _mm512_slli_epi64::<32>(q_odd));
        let both_min = _mm512_cmpeq_epi32_mask(y, _mm512_set1_epi32(i32::MIN))
            & _mm512_cmpeq_epi32_mask(mult, _mm512_set1_epi32(i32::MIN));
        let s = _mm512_mask_blend_epi32(both_min, s, _mm512_set1_epi32(i32::MAX));
        // Rounding divide by 2^right, ties away from zero.
        let one = _mm512_set1_epi32(1);
        let mask = _mm512_sub_epi32(_mm512_sllv_epi32(one, right), one);
        let rem = _mm512_and_si512(s, mask);
        let half = _mm512_srli_epi32::<1>(mask);
        let thr = _mm512_mask_add_epi32(half, _mm512_cmplt_epi32_mask(s, zero), half, one);
        let res = _mm512_srav_epi32(s, right);
        _mm512_mask_add_epi32(res, _mm512_cmpgt_epi32_mask(rem, thr), res, one)
    }

    /// `clamp(v, lo, hi)` then `i8` (saturating pack).
    #[target_feature(enable = "avx512f")]
    #[inline]
    fn clamp_pack(v: __m512i, lo: i8, hi: i8) -> [i8; NR] {
        let v = _mm512_min_epi32(
            _mm512_max_epi32(v, _mm512_set1_epi32(i32::from(lo))),
            _mm512_set1_epi32(i32::from(hi)),
        );
        let packed = _mm512_cvtsepi32_epi8(v);
        let mut out = [0i8; NR];
        // SAFETY: `out` is 16 writable bytes; `packed` is one 128-bit vector; unaligned store.
        unsafe { _mm_storeu_si128(out.as_mut_ptr().cast(), packed) };
        out
    }

    #[target_feature(enable = "avx512f")]
    #[inline]
    fn load_i32(x: &[i32; NR]) -> __m512i {
        // SAFETY: 16 i32 = 64 readable bytes; unaligned load.
        unsafe { _mm512_loadu_si512(x.as_ptr().cast()) }
    }

    #[target_feature(enable = "avx512f")]
    #[inline]
    fn load_i8_widened(x: &[i8; NR]) -> __m512i {
        // SAFETY: 16 i8 = 16 readable bytes; unaligned load.
        let v = unsafe { _mm_loadu_si128(x.as_ptr().cast()) };
        _mm512_cvtepi8_epi32(v)
    }

    /// # Safety
    /// The CPU has avx512f.
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn requant_clamp16(
        acc: &[i32; NR],
        bias: &[i32; NR],
        q: &Requant16,
        offset: i32,
        lo: i8,
        hi: i8,
    ) -> [i8; NR] {
        let x = _mm512_add_epi32(load_i32(acc), load_i32(bias));
        let y = requantize(x, load_i32(&q.multiplier), load_i8_widened(&q.shift));
        clamp_pack(adds_epi32(y, _mm512_set1_epi32(offset)), lo, hi)
    }

    /// # Safety
    /// The CPU has avx512f.
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn add16(a: &[i8; NR], b: &[i8; NR], p: &AddQuant) -> [i8; NR] {
        let ls = _mm512_set1_epi32(p.left_shift.min(super::LEFT_SHIFT_MAX) as i32);
        let u = _mm512_sllv_epi32(
            _mm512_add_epi32(load_i8_widened(a), _mm512_set1_epi32(p.a_offset)),
            ls,
        );
        let v = _mm512_sllv_epi32(
            _mm512_add_epi32(load_i8_widened(b), _mm512_set1_epi32(p.b_offset)),
            ls,
        );
        let q = |(m, s): (i32, i8)| (_mm512_set1_epi32(m), _mm512_set1_epi32(i32::from(s)));
        let (am, ash) = q(p.a_requant);
        let (bm, bsh) = q(p.b_requant);
        let (om, osh) = q(p.out_requant);
        let s = adds_epi32(requantize(u, am, ash), requantize(v, bm, bsh));
        let y = requantize(s, om, osh);
        clamp_pack(
            adds_epi32(y, _mm512_set1_epi32(p.output_offset)),
            p.act_min,
            p.act_max,
        )
    }
}

/// The AVX2 form of the AVX-512 sequence above, 8 lanes at a time (two halves per panel):
/// AVX2 has no 64-bit arithmetic shift, but only the low 32 bits of `(n + adj) >> 31` are
/// kept, and those are the same for a logical shift.
#[cfg(all(feature = "x86", target_arch = "x86_64"))]
#[allow(unsafe_code)]
mod avx2 {
    use super::{AddQuant, NR, Requant16};
    use core::arch::x86_64::*;

    /// `a + b` per lane, saturating.
    #[target_feature(enable = "avx2")]
    #[inline]
    fn adds_epi32(a: __m256i, b: __m256i) -> __m256i {
        let s = _mm256_add_epi32(a, b);
        let ovf = _mm256_and_si256(_mm256_xor_si256(a, s), _mm256_xor_si256(b, s));
        let ovf = _mm256_srai_epi32::<31>(ovf);
        let neg = _mm256_srai_epi32::<31>(a);
        // a < 0: i32::MIN, else i32::MAX (= MAX ^ all-ones for the negative lanes)
        let sat = _mm256_xor_si256(_mm256_set1_epi32(i32::MAX), neg);
        _mm256_blendv_epi8(s, sat, ovf)
    }

    /// Low 32 bits of `round(p / 2^31)` of 64-bit products (gemmlowp nudge, truncation).
    #[target_feature(enable = "avx2")]
    #[inline]
    fn high_half(p: __m256i) -> __m256i {
        let zero = _mm256_setzero_si256();
        let neg_p = _mm256_cmpgt_epi64(zero, p);
        let nudge = _mm256_blendv_epi8(
            _mm256_set1_epi64x(1i64 << 30),
            _mm256_set1_epi64x(1 - (1i64 << 30)),
            neg_p,
        );
        let n = _mm256_add_epi64(p, nudge);
        let adj = _mm256_and_si256(_mm256_cmpgt_epi64(zero, n), _mm256_set1_epi64x(0x7fff_ffff));
        _mm256_srli_epi64::<31>(_mm256_add_epi64(n, adj))
    }

    /// `requantize` of 8 lanes with per-lane multiplier and (unclamped) shift.
    #[target_feature(enable = "avx2")]
    #[inline]
    fn requantize(x: __m256i, mult: __m256i, shift: __m256i) -> __m256i {
        let zero = _mm256_setzero_si256();
        let shift = _mm256_min_epi32(
            _mm256_max_epi32(shift, _mm256_set1_epi32(-31)),
            _mm256_set1_epi32(30),
        );
        let left = _mm256_max_epi32(shift, zero);
        let right = _mm256_max_epi32(_mm256_sub_epi32(zero, shift), zero);
        // Saturating x << left: overflow iff shifting back does not give x.
        let y = _mm256_sllv_epi32(x, left);
        let same = _mm256_cmpeq_epi32(_mm256_srav_epi32(y, left), x);
        let sat = _mm256_xor_si256(_mm256_set1_epi32(i32::MAX), _mm256_srai_epi32::<31>(x));
        let y = _mm256_blendv_epi8(sat, y, same);
        // Doubling high multiply: even lanes, then odd lanes moved down.
        let q_even = high_half(_mm256_mul_epi32(y, mult));
        let q_odd = high_half(_mm256_mul_epi32(
            _mm256_srli_epi64::<32>(y),
            _mm256_srli_epi64::<32>(mult),
        ));
        let s = _mm256_blend_epi32::<0xAA>(q_even, _mm256_slli_epi64::<32>(q_odd));
        let min = _mm256_set1_epi32(i32::MIN);
        let both_min = _mm256_and_si256(_mm256_cmpeq_epi32(y, min), _mm256_cmpeq_epi32(mult, min));
        let s = _mm256_blendv_epi8(s, _mm256_set1_epi32(i32::MAX), both_min);
        // Rounding divide by 2^right, ties away from zero.
        let one = _mm256_set1_epi32(1);
        let mask = _mm256_sub_epi32(_mm256_sllv_epi32(one, right), one);
        let rem = _mm256_and_si256(s, mask);
        let half = _mm256_srli_epi32::<1>(mask);
        // s < 0: threshold half + 1 (subtracting the all-ones sign mask adds 1)
        let thr = _mm256_sub_epi32(half, _mm256_srai_epi32::<31>(s));
        let res = _mm256_srav_epi32(s, right);
        _mm256_sub_epi32(res, _mm256_cmpgt_epi32(rem, thr))
    }

    /// `clamp(v, lo, hi)` of 16 lanes (two vectors), then `i8`.
    #[target_feature(enable = "avx2")]
    #[inline]
    fn clamp_pack(v0: __m256i, v1: __m256i, lo: i8, hi: i8) -> [i8; NR] {
        let (l, h) = (
            _mm256_set1_epi32(i32::from(lo)),
            _mm256_set1_epi32(i32::from(hi)),
        );
        let v0 = _mm256_min_epi32(_mm256_max_epi32(v0, l), h);
        let v1 = _mm256_min_epi32(_mm256_max_epi32(v1, l), h);
        // Within i8 after the clamp: the saturating packs are exact; packs work per 128-bit
        // lane, so the 64-bit quarters come out in the order 0, 2, 1, 3.
        let w = _mm256_packs_epi32(v0, v1);
        let b = _mm256_packs_epi16(w, w);
        let b = _mm256_permutevar8x32_epi32(b, _mm256_setr_epi32(0, 4, 1, 5, 2, 6, 3, 7));
        let mut out = [0i8; NR];
        // SAFETY: `out` is 16 writable bytes; the low 128 bits hold the 16 results.
        unsafe { _mm_storeu_si128(out.as_mut_ptr().cast(), _mm256_castsi256_si128(b)) };
        out
    }

    #[target_feature(enable = "avx2")]
    #[inline]
    fn load8(x: &[i32; NR], half: usize) -> __m256i {
        let half = half.min(1);
        // SAFETY: 8 i32 = 32 readable bytes at lane 8 * half <= 8 of a 16-lane array.
        unsafe { _mm256_loadu_si256(x.as_ptr().add(8 * half).cast()) }
    }

    #[target_feature(enable = "avx2")]
    #[inline]
    fn load8_i8_widened(x: &[i8; NR], half: usize) -> __m256i {
        let half = half.min(1);
        // SAFETY: 8 bytes at 8 * half <= 8 of a 16-byte array; unaligned 64-bit load.
        let v = unsafe { _mm_loadl_epi64(x.as_ptr().add(8 * half).cast()) };
        _mm256_cvtepi8_epi32(v)
    }

    /// # Safety
    /// The CPU has avx2.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn requant_clamp16(
        acc: &[i32; NR],
        bias: &[i32; NR],
        q: &Requant16,
        offset: i32,
        lo: i8,
        hi: i8,
    ) -> [i8; NR] {
        let off = _mm256_set1_epi32(offset);
        let half = |h: usize| {
            let x = _mm256_add_epi32(load8(acc, h), load8(bias, h));
            let y = requantize(x, load8(&q.multiplier, h), load8_i8_widened(&q.shift, h));
            adds_epi32(y, off)
        };
        clamp_pack(half(0), half(1), lo, hi)
    }

    /// # Safety
    /// The CPU has avx2.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn add16(a: &[i8; NR], b: &[i8; NR], p: &AddQuant) -> [i8; NR] {
        let ls = _mm256_set1_epi32(p.left_shift.min(super::LEFT_SHIFT_MAX) as i32);
        let q = |(m, s): (i32, i8)| (_mm256_set1_epi32(m), _mm256_set1_epi32(i32::from(s)));
        let (am, ash) = q(p.a_requant);
        let (bm, bsh) = q(p.b_requant);
        let (om, osh) = q(p.out_requant);
        let off = _mm256_set1_epi32(p.output_offset);
        let half = |h: usize| {
            let u = _mm256_sllv_epi32(
                _mm256_add_epi32(load8_i8_widened(a, h), _mm256_set1_epi32(p.a_offset)),
                ls,
            );
            let v = _mm256_sllv_epi32(
                _mm256_add_epi32(load8_i8_widened(b, h), _mm256_set1_epi32(p.b_offset)),
                ls,
            );
            let s = adds_epi32(requantize(u, am, ash), requantize(v, bm, bsh));
            adds_epi32(requantize(s, om, osh), off)
        };
        clamp_pack(half(0), half(1), p.act_min, p.act_max)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::test_rng::Rng;

    trait I32 {
        fn i32(&mut self) -> i32;
    }
    impl I32 for Rng {
        fn i32(&mut self) -> i32 {
            // extremes often
            match self.next() % 8 {
                0 => i32::MIN,
                1 => i32::MAX,
                2 => (self.next() as i32) >> (self.next() % 31),
                _ => self.next() as i32,
            }
        }
    }

    #[test]
    fn vector_requant_matches_portable() {
        for k in crate::isa::tests::each_supported() {
            let mut r = Rng(0x9e37_79b9_7f4a_7c15);
            for _ in 0..20_000 {
                let acc: [i32; NR] = core::array::from_fn(|_| r.i32());
                let bias: [i32; NR] = core::array::from_fn(|_| r.i32() >> (r.next() % 32));
                let q = Requant16 {
                    multiplier: core::array::from_fn(|_| r.i32()),
                    shift: core::array::from_fn(|_| (r.next() % 70) as i8 - 35),
                };
                let off = (r.next() % 600) as i32 - 300;
                let (lo, hi) = ((r.next() % 256) as i8, (r.next() % 256) as i8);
                assert_eq!(
                    requant_clamp16(k, &acc, &bias, &q, off, lo, hi),
                    requant_clamp16_portable(&acc, &bias, &q, off, lo, hi)
                );
                let a: [i8; NR] = core::array::from_fn(|_| r.next() as i8);
                let b: [i8; NR] = core::array::from_fn(|_| r.next() as i8);
                let sh = |r: &mut Rng| (r.next() % 70) as i8 - 35;
                let p = AddQuant {
                    a_offset: (r.next() % 513) as i32 - 256,
                    b_offset: (r.next() % 513) as i32 - 256,
                    left_shift: (r.next() % 21) as u32,
                    a_requant: (r.i32(), sh(&mut r)),
                    b_requant: (r.i32(), sh(&mut r)),
                    out_requant: (r.i32(), sh(&mut r)),
                    output_offset: off,
                    act_min: lo,
                    act_max: hi,
                };
                assert_eq!(add16(k, &a, &b, &p), add16_portable(&a, &b, &p));
            }
        }
    }
}
