//! Integer requantisation: the fixed-point arithmetic every int8 kernel ends with.
//!
//! A real scale `s` is stored as a [`Requant`]: a Q31 `multiplier` in `[2^30, 2^31)` (or 0)
//! and a power-of-two `shift` (positive = left), so that `s = multiplier * 2^shift / 2^31`.
//! [`requantize`] applies it to an `i32` accumulator bit-exactly like CMSIS-NN's
//! `arm_nn_requantize` (without `CMSIS_NN_USE_SINGLE_ROUNDING`) and TFLite's
//! `MultiplyByQuantizedMultiplier`:
//!
//! 1. `y = x << max(shift, 0)`, **saturating** to `i32` (C wraps, which is UB);
//! 2. `z = SRDHM(y, multiplier)`, the saturating rounding doubling high multiply
//!    `round(y * m / 2^31)` with ties rounded **up (towards +inf)**; `i32::MIN * i32::MIN`
//!    saturates to `i32::MAX` (gemmlowp's behaviour);
//! 3. `z / 2^max(-shift, 0)`, rounding ties **away from zero** (`RoundingDivideByPOT`).
//!
//! That is the one rounding policy of the crate (two roundings, both fixed by the rules
//! above); the table tests below and the property test against an exact `i128` model pin it.
//!
//! Only [`quantize_multiplier`] and friends use `f64`; they run offline (in `weights-gen` or
//! at start-up on the host). Nothing in this module that the inference path calls uses float,
//! and nothing here allocates or panics.

/// Smallest shift accepted (a right shift by 31).
pub const MIN_SHIFT: i8 = -31;
/// Largest shift accepted (a left shift by 30).
pub const MAX_SHIFT: i8 = 30;

/// Largest left shift of the residual add's inputs (CMSIS-NN's value): the kernels keep the
/// input offsets in `-256..=256`, so `(x + offset) << 20` fits `i32`.
pub const MAX_ADD_LEFT_SHIFT: u8 = 20;

/// A fixed-point scale: `real ≈ multiplier * 2^shift / 2^31`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Requant {
    /// Q31 multiplier, normally in `[2^30, 2^31)`; 0 encodes the scale 0.
    pub multiplier: i32,
    /// Power-of-two exponent in `MIN_SHIFT..=MAX_SHIFT`; positive shifts left.
    pub shift: i8,
}

impl Requant {
    /// The scale 1.0 (exact for `|x| < 2^30`; larger inputs saturate in the left shift).
    pub const IDENTITY: Self = Self {
        multiplier: 1 << 30,
        shift: 1,
    };

    /// Whether the shift lies in `MIN_SHIFT..=MAX_SHIFT`. Kernels reject invalid ones;
    /// [`requantize`] clamps them so it can never misbehave.
    pub const fn is_valid(&self) -> bool {
        self.shift >= MIN_SHIFT && self.shift <= MAX_SHIFT
    }

    /// `requantize(x, self)`.
    #[inline(always)]
    pub const fn apply(&self, x: i32) -> i32 {
        requantize(x, *self)
    }
}

/// Saturating rounding doubling high multiply (gemmlowp `SaturatingRoundingDoublingHighMul`):
/// `round(a * b / 2^31)` with ties towards +inf; `(i32::MIN, i32::MIN)` gives `i32::MAX`.
///
/// ```
/// use trav_spec::quant::srdhm;
/// assert_eq!(srdhm(1 << 30, 1 << 30), 1 << 29);
/// assert_eq!(srdhm(i32::MIN, i32::MIN), i32::MAX);
/// assert_eq!(srdhm(-1, 1 << 30), 0); // -0.5 rounds up to 0
/// ```
#[inline(always)]
pub const fn srdhm(a: i32, b: i32) -> i32 {
    if a == i32::MIN && b == i32::MIN {
        return i32::MAX;
    }
    let ab = a as i64 * b as i64;
    let nudge: i64 = if ab >= 0 { 1 << 30 } else { 1 - (1 << 30) };
    // |ab| < 2^62 here, so the quotient fits in i32.
    ((ab + nudge) / (1i64 << 31)) as i32
}

/// Rounding arithmetic right shift (gemmlowp `RoundingDivideByPOT`): `x / 2^exponent`,
/// ties away from zero. `exponent` is clamped to `0..=31`.
///
/// ```
/// use trav_spec::quant::rounding_divide_by_pot;
/// assert_eq!(rounding_divide_by_pot(5, 1), 3);
/// assert_eq!(rounding_divide_by_pot(-5, 1), -3);
/// assert_eq!(rounding_divide_by_pot(-4, 1), -2);
/// ```
#[inline(always)]
pub const fn rounding_divide_by_pot(x: i32, exponent: u8) -> i32 {
    let e = if exponent > 31 { 31 } else { exponent };
    let x = x as i64;
    let mask: i64 = (1i64 << e) - 1;
    let remainder = x & mask;
    let mut threshold = mask >> 1;
    if x < 0 {
        threshold += 1;
    }
    let mut result = x >> e;
    if remainder > threshold {
        result += 1;
    }
    result as i32
}

/// Applies a fixed-point scale to an accumulator, exactly as `arm_nn_requantize` (see the
/// module documentation for the rounding rules). Shifts outside `MIN_SHIFT..=MAX_SHIFT` are
/// clamped into that range.
///
/// ```
/// use trav_spec::quant::{quantize_multiplier, requantize, Requant};
/// let half = quantize_multiplier(0.5);
/// assert_eq!(requantize(7, half), 4); // 3.5 -> 4
/// assert_eq!(requantize(-7, half), -3); // -3.5 -> -3: SRDHM ties go towards +inf
/// let quarter = quantize_multiplier(0.25); // (2^30, -1): the tie is in the divide
/// assert_eq!(requantize(-6, quarter), -2); // -6 * 0.5 = -3, -3 / 2 = -1.5 -> -2 (away)
/// assert_eq!(requantize(1234, Requant::IDENTITY), 1234);
/// ```
#[inline(always)]
pub const fn requantize(x: i32, q: Requant) -> i32 {
    let shift = clamp_shift(q.shift);
    let left = if shift > 0 { shift as u32 } else { 0 };
    let right = if shift < 0 {
        (-(shift as i32)) as u8
    } else {
        0
    };
    let y = (x as i64) << left;
    let y = if y > i32::MAX as i64 {
        i32::MAX
    } else if y < i32::MIN as i64 {
        i32::MIN
    } else {
        y as i32
    };
    rounding_divide_by_pot(srdhm(y, q.multiplier), right)
}

/// `shift` clamped to `MIN_SHIFT..=MAX_SHIFT` (what the requantisations apply to an
/// invalid [`Requant`]).
#[inline(always)]
const fn clamp_shift(shift: i8) -> i8 {
    if shift < MIN_SHIFT {
        MIN_SHIFT
    } else if shift > MAX_SHIFT {
        MAX_SHIFT
    } else {
        shift
    }
}

/// Saturates to `i8`.
#[inline(always)]
pub const fn sat_i8(x: i32) -> i8 {
    if x > i8::MAX as i32 {
        i8::MAX
    } else if x < i8::MIN as i32 {
        i8::MIN
    } else {
        x as i8
    }
}

/// Saturates to `u8`.
#[inline(always)]
pub const fn sat_u8(x: i32) -> u8 {
    if x > u8::MAX as i32 {
        u8::MAX
    } else if x < 0 {
        0
    } else {
        x as u8
    }
}

/// Clamps to `[lo, hi]` (then `i8`). If `lo > hi` the result is `hi` for large `x` and `lo`
/// otherwise; kernels validate `lo <= hi` at entry.
#[inline(always)]
pub const fn clamp_i8(x: i32, lo: i8, hi: i8) -> i8 {
    let v = if x < lo as i32 { lo as i32 } else { x };
    let v = if v > hi as i32 { hi as i32 } else { v };
    sat_i8(v)
}

/// `requantize(acc, q) + offset`, clamped to `[lo, hi]`: the epilogue of every kernel.
#[inline(always)]
pub const fn requant_clamp(acc: i32, q: Requant, offset: i32, lo: i8, hi: i8) -> i8 {
    clamp_i8(requantize(acc, q).saturating_add(offset), lo, hi)
}

/// Converts a real scale into a [`Requant`] (offline helper; uses `f64`).
///
/// `real = f * 2^e` with `f` in `[0.5, 1)`; `multiplier = round(f * 2^31)` (ties away from
/// zero), `shift = e`. Scales below `2^-31` keep `shift = -31` with a smaller multiplier
/// (0 when it rounds to nothing); scales of `2^30` and more saturate to
/// `(i32::MAX, 30)`. Negative scales give a negative multiplier; NaN, infinities and 0
/// give the zero scale `(0, 0)`.
///
/// ```
/// use trav_spec::quant::{quantize_multiplier, Requant};
/// assert_eq!(quantize_multiplier(1.0), Requant { multiplier: 1 << 30, shift: 1 });
/// assert_eq!(quantize_multiplier(0.75), Requant { multiplier: 3 << 29, shift: 0 });
/// ```
pub fn quantize_multiplier(real: f64) -> Requant {
    if !real.is_finite() || real == 0.0 {
        return Requant {
            multiplier: 0,
            shift: 0,
        };
    }
    let negative = real < 0.0;
    let mut f = if negative { -real } else { real };
    let mut e: i32 = 0;
    // Scaling by 2 is exact in binary floating point; the loops are bounded by the
    // exponent range of f64 (about 2100 steps at most).
    while f >= 1.0 {
        f *= 0.5;
        e += 1;
    }
    while f < 0.5 {
        f *= 2.0;
        e -= 1;
    }
    let mut q = libm::round(f * 2_147_483_648.0) as i64;
    if q == 1i64 << 31 {
        q >>= 1;
        e += 1;
    }
    let (m, shift) = if e > i32::from(MAX_SHIFT) {
        (i64::from(i32::MAX), MAX_SHIFT)
    } else if e < i32::from(MIN_SHIFT) {
        // real * 2^62 = multiplier at shift -31; f * 2^(31 + e + 31).
        let mut g = f * 2_147_483_648.0;
        let mut k = e + 31;
        while k < 0 {
            g *= 0.5;
            k += 1;
        }
        (libm::round(g) as i64, MIN_SHIFT)
    } else {
        (q, e as i8)
    };
    if m == 0 {
        return Requant {
            multiplier: 0,
            shift: 0,
        };
    }
    let m = if negative { -m } else { m };
    Requant {
        multiplier: m.clamp(i64::from(i32::MIN), i64::from(i32::MAX)) as i32,
        shift,
    }
}

/// The real scale a [`Requant`] stands for (offline helper, `f64`).
pub fn requant_to_real(q: Requant) -> f64 {
    let mut v = f64::from(q.multiplier) / 2_147_483_648.0;
    let s = q.shift.clamp(MIN_SHIFT, MAX_SHIFT);
    let mut i = 0i8;
    while i < s {
        v *= 2.0;
        i += 1;
    }
    while i > s {
        v *= 0.5;
        i -= 1;
    }
    v
}

/// 16-bit activations ("A16"): the other activation format of the integer network.
///
/// A 16-bit code `q` in `[-32768, 32767]` is stored as two `i8` planes, `hi = q >> 8` and
/// `lo = (q & 0xff) - 128`, so `q = 256 hi + lo + 128` ([`a16::split16`], [`a16::join16`]). A tensor of
/// `n` rows and `C` channels holds, per row, the `C` high bytes and then the `C` low bytes:
/// every int8 kernel runs on each plane unchanged, and a convolution's two `i32` plane sums
/// are combined in `i64` (`256 acc_hi + acc_lo`), so no sum of 16-bit products can overflow.
///
/// Zero points are multiples of 256 (`zp = 256 zh`): the high plane's input offset is then
/// `-zh` and the low plane's is `128`, both in the int8 kernels' range. The `i8` clamps of a
/// convolution ([`a16::clamp16`]) are high bytes: `[256 lo, 256 hi + 255]`, so a fused ReLU
/// (`act_min = zh`) clamps at the zero point exactly.
pub mod a16 {
    use super::Requant;

    /// Offset of the low plane: `lo + 128` is the low byte's value.
    pub const LO_OFFSET: i32 = 128;

    /// Pre-shift of a residual addition's 16-bit inputs (`(x + offset) << 13` fits `i32` for
    /// `|x + offset| <= 65536`).
    pub const ADD_LEFT_SHIFT: u8 = 13;

    /// The two stored bytes of the code `q` (clamped to 16 bits first).
    #[inline(always)]
    pub const fn split16(q: i32) -> (i8, i8) {
        let q = if q > 32767 {
            32767
        } else if q < -32768 {
            -32768
        } else {
            q
        };
        ((q >> 8) as i8, ((q & 0xff) - 128) as i8)
    }

    /// The code stored as `(hi, lo)`.
    #[inline(always)]
    pub const fn join16(hi: i8, lo: i8) -> i32 {
        256 * hi as i32 + lo as i32 + LO_OFFSET
    }

    /// The 16-bit clamp range a convolution's `i8` clamps stand for.
    #[inline(always)]
    pub const fn clamp16(act_min: i8, act_max: i8) -> (i32, i32) {
        (256 * act_min as i32, 256 * act_max as i32 + 255)
    }

    /// `round(x * multiplier * 2^shift / 2^31)` computed exactly in `i128`, ties rounded up
    /// (towards +inf); the shift is clamped to `MIN_SHIFT..=MAX_SHIFT` and the result
    /// saturates to `i64`. The requantisation of the `i64` sums of 16-bit convolutions.
    #[inline(always)]
    pub const fn requantize_wide(x: i64, q: Requant) -> i64 {
        let shift = super::clamp_shift(q.shift);
        // 31 - shift lies in 1..=62.
        let right = (31 - shift as i32) as u32;
        let p = x as i128 * q.multiplier as i128;
        let r = (p + (1i128 << (right - 1))) >> right;
        if r > i64::MAX as i128 {
            i64::MAX
        } else if r < i64::MIN as i128 {
            i64::MIN
        } else {
            r as i64
        }
    }

    /// `requantize_wide(acc, q) + offset`, clamped to `[lo, hi]` (16-bit codes).
    #[inline(always)]
    pub const fn requant_clamp_wide(acc: i64, q: Requant, offset: i32, lo: i32, hi: i32) -> i32 {
        let v = requantize_wide(acc, q).saturating_add(offset as i64);
        let v = if v < lo as i64 { lo as i64 } else { v };
        (if v > hi as i64 { hi as i64 } else { v }) as i32
    }
}

/// 16-bit weights ("W16", with 16-bit activations only): a weight code `w` in `±MAX`
/// stored as two int8 weights, `hi = round(w / 255)` and `lo = w - 255 hi`, both in
/// `[-127, 127]` (the symmetric range every kernel path takes). A convolution runs the int8
/// kernels with each part (`trav_spec::layout::pack_conv_weights_w16` puts the two panels of
/// a 16-channel panel side by side) and combines the sums as `255 (S_hi + bias) + S_lo`: the
/// bias is stored in the high part's scale, 255 codes per unit, so it keeps the int8 range.
pub mod w16 {
    /// The base of the split: `w = BASE hi + lo`.
    pub const BASE: i32 = 255;
    /// Largest weight code: `127 * 255 + 127`.
    pub const MAX: i32 = 127 * BASE + 127;

    /// The int8 parts `(hi, lo)` of the code `w` (clamped to `±MAX` first).
    #[inline(always)]
    pub const fn split(w: i32) -> (i8, i8) {
        let w = if w > MAX {
            MAX
        } else if w < -MAX {
            -MAX
        } else {
            w
        };
        let hi = if w >= 0 {
            (w + 127) / BASE
        } else {
            -((127 - w) / BASE)
        };
        (hi as i8, (w - BASE * hi) as i8)
    }

    /// The code stored as `(hi, lo)`.
    #[inline(always)]
    pub const fn join(hi: i8, lo: i8) -> i32 {
        BASE * hi as i32 + lo as i32
    }
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn w16_codes_split_into_symmetric_int8_parts() {
        use super::w16::*;
        for w in -MAX..=MAX {
            let (h, l) = split(w);
            assert_eq!(join(h, l), w);
            assert!(h != i8::MIN && l != i8::MIN, "{w}: {h} {l}");
        }
        assert_eq!(split(MAX + 5), split(MAX));
        assert_eq!(split(-MAX - 5), split(-MAX));
    }

    #[test]
    fn a16_codes_round_trip_and_requantize_exactly() {
        use super::a16::*;
        for q in -32768..=32767 {
            let (h, l) = split16(q);
            assert_eq!(join16(h, l), q);
        }
        assert_eq!(split16(40000), split16(32767));
        assert_eq!(clamp16(-128, 127), (-32768, 32767));
        // scale 1.0 and 0.5 (ties up), a large sum beyond i32
        assert_eq!(requantize_wide(1 << 40, Requant::IDENTITY), 1 << 40);
        let half = quantize_multiplier(0.5);
        assert_eq!(requantize_wide(3, half), 2);
        assert_eq!(requantize_wide(-3, half), -1);
        assert_eq!(
            requantize_wide(
                i64::MAX,
                Requant {
                    multiplier: i32::MAX,
                    shift: 30
                }
            ),
            i64::MAX
        );
        assert_eq!(
            requant_clamp_wide(1 << 20, Requant::IDENTITY, 0, -5, 300),
            300
        );
    }

    /// Exact model of the rounding rules with `i128`, written independently of the
    /// implementation (floor division instead of masks and nudges).
    fn requantize_i128(x: i32, q: Requant) -> i32 {
        let shift = i32::from(q.shift.clamp(MIN_SHIFT, MAX_SHIFT));
        let left = shift.max(0);
        let right = (-shift).max(0);
        let y = (i128::from(x) * (1i128 << left)).clamp(i128::from(i32::MIN), i128::from(i32::MAX));
        let p = y * i128::from(q.multiplier);
        // round half up of p / 2^31
        let z = (p + (1i128 << 30)).div_euclid(1i128 << 31);
        let z = z.clamp(i128::from(i32::MIN), i128::from(i32::MAX));
        let r = if right == 0 {
            z
        } else {
            let d = 1i128 << right;
            let h = 1i128 << (right - 1);
            if z >= 0 {
                (z + h).div_euclid(d)
            } else {
                -((-z + h).div_euclid(d))
            }
        };
        i32::try_from(r).unwrap()
    }

    #[test]
    fn srdhm_table() {
        let cases: &[(i32, i32, i32)] = &[
            (0, 0, 0),
            (i32::MIN, i32::MIN, i32::MAX),
            (i32::MAX, i32::MAX, i32::MAX - 1),
            (i32::MIN, i32::MAX, -i32::MAX),
            (i32::MAX, i32::MIN, -i32::MAX),
            (1, 1 << 30, 1),   // 0.5 -> 1 (up)
            (-1, 1 << 30, 0),  // -0.5 -> 0 (up)
            (3, 1 << 30, 2),   // 1.5 -> 2
            (-3, 1 << 30, -1), // -1.5 -> -1
            (100, i32::MAX, 100),
            (-100, i32::MAX, -100),
            (i32::MIN, 1 << 30, -(1 << 30)),
        ];
        for &(a, b, want) in cases {
            assert_eq!(srdhm(a, b), want, "srdhm({a}, {b})");
        }
    }

    #[test]
    fn rounding_divide_table() {
        let cases: &[(i32, u8, i32)] = &[
            (0, 0, 0),
            (7, 0, 7),
            (1, 1, 1),
            (-1, 1, -1),
            (2, 2, 1),   // 0.5 -> 1
            (-2, 2, -1), // -0.5 -> -1
            (5, 2, 1),   // 1.25 -> 1
            (-6, 2, -2), // -1.5 -> -2
            (i32::MAX, 31, 1),
            (i32::MIN, 31, -1),
            (i32::MIN, 30, -2),
            (i32::MAX, 1, 1 << 30),
            (i32::MIN, 1, -(1 << 30)),
            (12345, 200, 0), // clamped to 31
        ];
        for &(x, e, want) in cases {
            assert_eq!(rounding_divide_by_pot(x, e), want, "rdpot({x}, {e})");
        }
    }

    #[test]
    fn requantize_table() {
        let m_max = Requant {
            multiplier: i32::MAX,
            shift: 0,
        };
        let cases: &[(i32, Requant, i32)] = &[
            (i32::MIN, m_max, -i32::MAX),
            (i32::MAX, m_max, i32::MAX - 1),
            (
                i32::MIN,
                Requant {
                    multiplier: i32::MIN,
                    shift: 0,
                },
                i32::MAX,
            ),
            (
                i32::MAX,
                Requant {
                    multiplier: i32::MAX,
                    shift: 30,
                },
                i32::MAX - 1,
            ),
            (
                i32::MIN,
                Requant {
                    multiplier: i32::MAX,
                    shift: 30,
                },
                -i32::MAX,
            ),
            (
                i32::MIN,
                Requant {
                    multiplier: i32::MAX,
                    shift: -31,
                },
                -1,
            ),
            (
                i32::MAX,
                Requant {
                    multiplier: i32::MAX,
                    shift: -31,
                },
                1,
            ),
            (
                1 << 30,
                Requant {
                    multiplier: 1 << 30,
                    shift: -31,
                },
                0,
            ),
            (
                3,
                Requant {
                    multiplier: 1 << 30,
                    shift: 0,
                },
                2,
            ), // 1.5 -> 2
            (
                -3,
                Requant {
                    multiplier: 1 << 30,
                    shift: 0,
                },
                -1,
            ), // -1.5 -> -1 (SRDHM up)
            (
                3,
                Requant {
                    multiplier: 1 << 30,
                    shift: -1,
                },
                1,
            ), // 2 / 2 = 1
            (
                -6,
                Requant {
                    multiplier: 1 << 30,
                    shift: -1,
                },
                -2,
            ), // -3/2 -> -2 (away)
            (
                1000,
                Requant {
                    multiplier: 0,
                    shift: 5,
                },
                0,
            ),
            (
                5,
                Requant {
                    multiplier: 1 << 30,
                    shift: 100,
                },
                1 << 30,
            ), // clamped to 30, saturates
            (1 << 20, Requant::IDENTITY, 1 << 20),
            (-(1 << 20), Requant::IDENTITY, -(1 << 20)),
        ];
        for &(x, q, want) in cases {
            assert_eq!(requantize(x, q), want, "requantize({x}, {q:?})");
            assert_eq!(requantize_i128(x, q), want, "i128 model({x}, {q:?})");
        }
    }

    #[test]
    fn requantize_matches_i128_on_every_shift_at_edges() {
        let xs = [
            i32::MIN,
            i32::MIN + 1,
            -65536,
            -3,
            -2,
            -1,
            0,
            1,
            2,
            3,
            65535,
            i32::MAX,
        ];
        let ms = [
            0,
            1,
            (1 << 30) - 1,
            1 << 30,
            (1 << 30) + 1,
            i32::MAX,
            -1,
            i32::MIN,
        ];
        for shift in MIN_SHIFT..=MAX_SHIFT {
            for &x in &xs {
                for &m in &ms {
                    let q = Requant {
                        multiplier: m,
                        shift,
                    };
                    assert_eq!(requantize(x, q), requantize_i128(x, q), "x={x} q={q:?}");
                }
            }
        }
    }

    #[test]
    fn quantize_multiplier_table() {
        assert_eq!(
            quantize_multiplier(0.0),
            Requant {
                multiplier: 0,
                shift: 0
            }
        );
        assert_eq!(
            quantize_multiplier(f64::NAN),
            Requant {
                multiplier: 0,
                shift: 0
            }
        );
        assert_eq!(
            quantize_multiplier(f64::INFINITY),
            Requant {
                multiplier: 0,
                shift: 0
            }
        );
        assert_eq!(
            quantize_multiplier(0.5),
            Requant {
                multiplier: 1 << 30,
                shift: 0
            }
        );
        assert_eq!(
            quantize_multiplier(-0.5),
            Requant {
                multiplier: -(1 << 30),
                shift: 0
            }
        );
        assert_eq!(
            quantize_multiplier(2.0),
            Requant {
                multiplier: 1 << 30,
                shift: 2
            }
        );
        // rounds up to 2^31 and renormalises
        assert_eq!(
            quantize_multiplier(1.0 - 1e-12),
            Requant {
                multiplier: 1 << 30,
                shift: 1
            }
        );
        assert_eq!(
            quantize_multiplier(1e30),
            Requant {
                multiplier: i32::MAX,
                shift: 30
            }
        );
        // 2^-40: below the normal range, kept at shift -31 with multiplier 2^22
        assert_eq!(
            quantize_multiplier(2f64.powi(-40)),
            Requant {
                multiplier: 1 << 22,
                shift: -31
            }
        );
        assert_eq!(
            quantize_multiplier(1e-300),
            Requant {
                multiplier: 0,
                shift: 0
            }
        );
        for &r in &[0.001, 0.0123, 0.3, 0.999, 1.7, 3.3, 250.0] {
            let q = quantize_multiplier(r);
            assert!(q.is_valid());
            assert!(q.multiplier >= 1 << 30, "{r}: {q:?}");
            assert!((requant_to_real(q) - r).abs() <= r * 1e-9, "{r}: {q:?}");
        }
    }

    #[test]
    fn saturation_helpers() {
        assert_eq!(sat_i8(1000), 127);
        assert_eq!(sat_i8(-1000), -128);
        assert_eq!(sat_i8(-5), -5);
        assert_eq!(sat_u8(-1), 0);
        assert_eq!(sat_u8(256), 255);
        assert_eq!(sat_u8(17), 17);
        assert_eq!(clamp_i8(i32::MAX, -10, 10), 10);
        assert_eq!(clamp_i8(i32::MIN, -10, 10), -10);
        assert_eq!(clamp_i8(3, -10, 10), 3);
        assert_eq!(
            requant_clamp(i32::MAX, Requant::IDENTITY, i32::MAX, -128, 127),
            127
        );
        assert_eq!(
            requant_clamp(i32::MIN, Requant::IDENTITY, i32::MIN, -128, 127),
            -128
        );
        assert_eq!(requant_clamp(-50, Requant::IDENTITY, 3, 3, 127), 3); // fused ReLU
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(20_000))]
        #[test]
        fn requantize_matches_exact_i128_model(x in any::<i32>(), m in any::<i32>(), shift in -40i8..=40) {
            let q = Requant { multiplier: m, shift };
            prop_assert_eq!(requantize(x, q), requantize_i128(x, q));
        }

        #[test]
        fn requantize_small_ties(x in -4096i32..=4096, shift in -12i8..=0) {
            // multiplier 2^30 with shift s is exactly x * 2^(s-1): ties occur often.
            let q = Requant { multiplier: 1 << 30, shift };
            prop_assert_eq!(requantize(x, q), requantize_i128(x, q));
        }

        #[test]
        fn quantize_multiplier_is_accurate(r in 1e-8f64..1e8) {
            let q = quantize_multiplier(r);
            prop_assert!(q.is_valid());
            let back = requant_to_real(q);
            prop_assert!((back - r).abs() <= r * 2.0f64.powi(-30), "{} {:?} {}", r, q, back);
        }
    }
}
