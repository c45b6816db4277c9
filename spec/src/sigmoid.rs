//! The head of the integer network: the 256-entry table from an int8 logit to a u8
//! probability, the u8 form of a probability threshold, and the exact decision on the
//! head's accumulator ([`Decision`]).
//!
//! The table and the thresholds are offline helpers (`f64`, run by the quantiser or once
//! per run); the inference path only indexes the table, compares integers and moves a code
//! ([`Decision::apply`]). Must not: allocate or panic.

/// Builds the table `lut[q + 128] = round(255 * sigmoid(logit_scale * (q - zero_point)))`
/// for every `i8` logit `q` (offline helper: uses `f64`, run in `weights-gen` or at start-up;
/// the result is a plain table the inference path only indexes). A non-finite scale is
/// treated as 0, which gives `sigmoid(0)`: every entry 128.
pub fn build_sigmoid_lut(logit_scale: f64, zero_point: i32) -> [u8; 256] {
    let mut lut = [0u8; 256];
    let scale = if logit_scale.is_finite() {
        logit_scale
    } else {
        0.0
    };
    for (i, e) in lut.iter_mut().enumerate() {
        let q = i as i32 - 128;
        let x = scale * f64::from(q.saturating_sub(zero_point));
        let s = 1.0 / (1.0 + libm::exp(-x));
        *e = libm::round(255.0 * s).clamp(0.0, 255.0) as u8;
    }
    lut
}

/// The `u8` threshold for a real probability threshold `p` (offline helper, `f64`):
/// `round(255 * p)` clamped to `0..=255` (NaN gives 128). Because the table rounds
/// `255 * sigmoid` the same way, `sigmoid >= p` implies `prob_u8 >= prob_threshold_u8(p)`
/// (monotone rounding); the converse holds up to half a step (1/510).
pub fn prob_threshold_u8(p: f64) -> u8 {
    if p.is_nan() {
        128
    } else {
        libm::round(255.0 * p).clamp(0.0, 255.0) as u8
    }
}

/// The smallest value `a` of the head's accumulator (`final`'s bias plus its sum, whose
/// real logit is `a * acc_scale`) with `a * acc_scale >= ln(p / (1 - p))`: the decision
/// `sigmoid(logit) >= p` made on the accumulator, before the logit is rounded to int8
/// (offline helper, `f64`, run once per threshold). NaN `p` is read as 0.5, as by
/// [`prob_threshold_u8`]; `p <= 0` gives `i64::MIN` (every voxel), `p >= 1` `i64::MAX`.
/// `None` when `acc_scale` is not a positive finite number (a model without one decides on
/// its u8 probability alone).
pub fn logit_acc_threshold(p: f64, acc_scale: f64) -> Option<i64> {
    if !(acc_scale.is_finite() && acc_scale > 0.0) {
        return None;
    }
    let p = if p.is_nan() { 0.5 } else { p };
    if p <= 0.0 {
        return Some(i64::MIN);
    }
    if p >= 1.0 {
        return Some(i64::MAX);
    }
    let a = libm::ceil(libm::log(p / (1.0 - p)) / acc_scale);
    // 2^63 as f64: `as` saturates, the bounds make it explicit.
    Some(if a >= 9.223_372_036_854_775e18 {
        i64::MAX
    } else if a <= -9.223_372_036_854_775e18 {
        i64::MIN
    } else {
        a as i64
    })
}

/// The head's decision, exact on the accumulator: a voxel is traversable when its
/// accumulator reaches the threshold's ([`logit_acc_threshold`]), and its int8 logit code
/// is moved to the matching side of the table's first code at or above `threshold_u8`, so
/// that `lut[code + 128] >= threshold_u8` (the label rule of the core and of every reader of
/// its u8 probabilities) gives that label. Rounding the logit to 256 codes places the
/// boundary up to half a code (about 0.005 in probability near 0.7) away from the threshold,
/// and every voxel in between flips against the float model: this removes that band. The
/// move is at most a code or two, towards the exact value.
///
/// Built once per run from the table; [`Decision::apply`] runs per voxel. Must not: panic.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Decision {
    /// Accumulator threshold; `None`: the u8 rule alone (codes left as they are).
    acc: Option<i64>,
    /// First code whose table entry is at least `threshold_u8`; `None` if none is.
    first_above: Option<i8>,
}

impl Decision {
    /// The decision for `threshold_u8` and its accumulator form `acc` over `lut` (monotone,
    /// as [`build_sigmoid_lut`] makes it for a positive scale).
    pub fn new(lut: &[u8; 256], threshold_u8: u8, acc: Option<i64>) -> Self {
        let first_above = lut
            .iter()
            .position(|&p| p >= threshold_u8)
            .and_then(|i| i8::try_from(i as i32 - 128).ok());
        Self { acc, first_above }
    }

    /// The int8 logit `code` of a voxel whose accumulator is `acc`, on the side of the
    /// threshold code that `acc` calls for. Where the table cannot express that side (every
    /// code above the threshold, or none), the code is kept.
    #[inline]
    pub fn apply(&self, code: i8, acc: i64) -> i8 {
        match (self.acc, self.first_above) {
            (Some(a), Some(t)) if acc >= a => code.max(t),
            (Some(_), Some(t)) if t > i8::MIN => code.min(t - 1),
            _ => code,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_accumulator_threshold_is_the_logit_of_the_probability() {
        let s = 1.0 / 1024.0;
        let a = logit_acc_threshold(0.714, s).unwrap();
        let z = libm::log(0.714 / 0.286);
        assert!((a as f64) * s >= z && ((a - 1) as f64) * s < z, "{a}");
        assert_eq!(logit_acc_threshold(0.5, s), Some(0));
        assert_eq!(logit_acc_threshold(f64::NAN, s), Some(0));
        assert_eq!(logit_acc_threshold(0.0, s), Some(i64::MIN));
        assert_eq!(logit_acc_threshold(1.0, s), Some(i64::MAX));
        assert_eq!(logit_acc_threshold(1.0 - 1e-16, 1e-300), Some(i64::MAX));
        assert_eq!(logit_acc_threshold(0.7, 0.0), None);
        assert_eq!(logit_acc_threshold(0.7, f64::NAN), None);
    }

    #[test]
    fn the_decision_puts_each_code_on_the_side_of_its_accumulator() {
        // A logit scale of 0.05 with zero point 0; accumulator units of 1/100 of a code.
        let (s, zp) = (0.05, 0);
        let lut = build_sigmoid_lut(s, zp);
        let p = 0.714;
        let t = prob_threshold_u8(p);
        let acc_scale = s / 100.0;
        let d = Decision::new(&lut, t, logit_acc_threshold(p, acc_scale));
        let z_t = libm::log(p / (1.0 - p));
        for acc in -20_000i64..20_000 {
            let z = acc as f64 * acc_scale;
            let code = libm::round(z / s).clamp(-128.0, 127.0) as i8;
            let q = d.apply(code, acc);
            let label = lut[(i32::from(q) + 128) as usize] >= t;
            assert_eq!(label, z >= z_t, "acc {acc}");
            assert!(
                (i32::from(q) - i32::from(code)).abs() <= 1,
                "acc {acc}: {code} -> {q}"
            );
        }
        // No accumulator threshold: codes untouched.
        let none = Decision::new(&lut, t, None);
        assert_eq!(none.apply(5, i64::MIN), 5);
        // Every code above the threshold: nothing can be lowered; none above: nothing raised.
        let all = Decision::new(&lut, 0, Some(0));
        assert_eq!(all.apply(-128, -1), -128);
        let nothing = Decision::new(&[0; 256], 1, Some(0));
        assert_eq!(nothing.apply(3, 10), 3);
    }
}
