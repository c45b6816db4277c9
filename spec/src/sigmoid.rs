//! The head of the integer network: the 256-entry table from an int8 logit to a u8
//! probability, and the u8 form of a probability threshold.
//!
//! Both are offline helpers (`f64`, run by the quantiser or at start-up); the inference
//! path only indexes the table and compares bytes. Must not: allocate or panic.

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
