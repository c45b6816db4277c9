//! Post-training quantisation of a MinkUNet checkpoint to the integer-only format the core
//! runs (TFLite-Micro / CMSIS-NN conventions, adapted to sparse convolutions).
//!
//! - BatchNorm is folded into the preceding convolution:
//!   `w' = w * gamma / sqrt(var + eps)`, `b' = beta - mean * gamma / sqrt(var + eps)`.
//! - Weights: int8, symmetric, one scale per output channel (`max|w'| / 127`).
//! - Biases: int32 in the accumulator scale `s_in * s_w[c]`.
//! - Activations: int8 per tensor, or, where the calibration file asks for it
//!   (`"activations": {"bits": 16}`), 16 bits over ranges widened 4x
//!   (`trav_spec::quant::a16`; the input features and the logit stay int8). Post-ReLU tensors (stem, down, up, block `conv1`, block
//!   outputs) use zero point -128, so the fused ReLU is the lower clamp and all 256 codes
//!   cover `[0, hi]`; signed tensors (block `conv2`, downsample branches, logits) use an
//!   asymmetric range with its own zero point. Residual additions and concatenations get
//!   their own output scales (CMSIS `arm_elementwise_add_s8` with a left shift of 20; the
//!   concatenation takes the larger input scale).
//! - Requantisation: `trav_spec::quant::quantize_multiplier(s_in * s_w[c] / s_out)`, applied
//!   by `trav_spec::quant::requantize` (CMSIS-NN `arm_nn_requantize` rounding).
//! - Head: `final` to int32, requantised to an int8 logit over at most `[-8, 8]`, a 256-entry
//!   sigmoid table to a u8 probability, and the model threshold as `round(255 * t)`.
//!
//! The arithmetic lives in [`plan`], which `trav-core`'s build script also runs (a
//! build-dependency: this crate depends on `trav-spec` only, never on `trav-core`); the
//! number formats it writes are `trav-spec`'s. This module adds the loading glue
//! ([`load_plan`]); the plan as the core's own types is `trav_host::int8::HostModel`.

pub mod plan;

pub use plan::{
    ActivationFormat, Plan, QAdd, QConcat, QConv, Range, Ranges, TensorQuant, WeightClip,
    WeightFormat, activation_format_from_json, card_threshold, config_from_checkpoint, is_card,
    plan, plan_with_format, point_names, ranges_from_json, relu_after, sidecars,
    weight_format_from_json,
};

use anyhow::{Context, Result, anyhow};
use std::path::Path;

/// Loads `model` with the calibration and card beside it ([`sidecars`]) and quantises it,
/// in the activation format the calibration asks for ([`activation_format_from_json`]).
///
/// # Errors
/// Unreadable files, a missing calibration, any [`plan()`] error.
pub fn load_plan(model: &Path) -> Result<Plan> {
    load_plan_with(model, None)
}

/// [`load_plan`] with the calibration file given explicitly (`None`: beside the model).
///
/// # Errors
/// As [`load_plan`].
pub fn load_plan_with(model: &Path, calib: Option<&Path>) -> Result<Plan> {
    let (side, card) = sidecars(model);
    let calib = calib.map_or(side, Path::to_path_buf);
    let ck = crate::load(model)?;
    let config = config_from_checkpoint(&ck).map_err(|e| anyhow!("{}: {e}", model.display()))?;
    let cal: serde_json::Value = serde_json::from_slice(
        &std::fs::read(&calib)
            .with_context(|| format!("reading calibration {}", calib.display()))?,
    )?;
    let ranges = ranges_from_json(&cal).map_err(|e| anyhow!("{}: {e}", calib.display()))?;
    let fmt = activation_format_from_json(&cal).map_err(|e| anyhow!("{}: {e}", calib.display()))?;
    let wf = weight_format_from_json(&cal).map_err(|e| anyhow!("{}: {e}", calib.display()))?;
    let card: Option<serde_json::Value> = std::fs::read(&card)
        .ok()
        .and_then(|b| serde_json::from_slice(&b).ok());
    plan_with_format(
        &ck,
        &config,
        &ranges,
        card_threshold(card.as_ref()),
        fmt,
        wf,
    )
    .map_err(|e| anyhow!("{e}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_clamped_logit_range_keeps_both_saturated_output_codes() {
        // The widest logit range the plan allows, and a lopsided one clamped at one end.
        for (lo, hi) in [
            (-plan::LOGIT_CLAMP, plan::LOGIT_CLAMP),
            (-plan::LOGIT_CLAMP, 2.0),
        ] {
            let t = TensorQuant::signed(Range { lo, hi });
            let lut = trav_spec::sigmoid::build_sigmoid_lut(t.scale, t.zero_point);
            assert_eq!(lut[0], 0, "range {lo}..{hi}");
            if hi == plan::LOGIT_CLAMP {
                assert_eq!(lut[255], 255);
            }
        }
    }

    #[test]
    fn relu_and_signed_tensor_quant() {
        let r = TensorQuant::relu(Range { lo: 0.0, hi: 2.55 });
        assert_eq!(r.zero_point, -128);
        assert!((r.scale - 0.01).abs() < 1e-12);
        let s = TensorQuant::signed(Range { lo: -1.0, hi: 3.0 });
        assert!((s.scale - 4.0 / 255.0).abs() < 1e-12);
        // real 0 maps to -128 + 1/scale = -64.25 -> -64
        assert_eq!(s.zero_point, -64);
        // positive-only range still contains 0
        assert_eq!(
            TensorQuant::signed(Range { lo: 1.0, hi: 2.0 }).zero_point,
            -128
        );
    }

    #[test]
    fn sixteen_bit_tensor_quant_and_the_calibration_format_field() {
        let r = TensorQuant::relu16(Range {
            lo: 0.0,
            hi: 6.5535,
        });
        assert_eq!(r.zero_point, -32768);
        assert!((r.scale - 1e-4).abs() < 1e-12);
        // zero points of signed 16-bit tensors are multiples of 256, and 0 stays in range
        for (lo, hi) in [(-1.0, 3.0), (-3.0, 0.01), (0.5, 2.0), (-2.0, 2.0)] {
            let t = TensorQuant::signed16(Range { lo, hi });
            assert_eq!(t.zero_point % 256, 0, "{lo}..{hi}");
            let zero_code = f64::from(t.zero_point);
            assert!((-32768.0..=32767.0).contains(&zero_code));
            let lo_real = (-32768.0 - zero_code) * t.scale;
            let hi_real = (32767.0 - zero_code) * t.scale;
            // the range is covered up to the 128-code shift of the rounded zero point
            assert!(
                lo_real <= lo.min(0.0) + 129.0 * t.scale,
                "{lo}..{hi}: {lo_real}"
            );
            assert!(
                hi_real >= hi.max(0.0) - 129.0 * t.scale,
                "{lo}..{hi}: {hi_real}"
            );
        }
        let v = |j: &str| serde_json::from_str::<serde_json::Value>(j).unwrap();
        assert_eq!(
            activation_format_from_json(&v(r#"{"tensors": {}}"#)).unwrap(),
            ActivationFormat::INT8
        );
        let a = activation_format_from_json(&v(r#"{"activations": {"bits": 16}}"#)).unwrap();
        assert_eq!(a, ActivationFormat::a16(ActivationFormat::A16_RANGE_SCALE));
        let b = v(r#"{"activations": {"bits": 16, "range_scale": 2.5}}"#);
        assert_eq!(activation_format_from_json(&b).unwrap().range_scale, 2.5);
        for bad in [
            r#"{"activations": {"bits": 12}}"#,
            r#"{"activations": {"bits": 16, "range_scale": -1}}"#,
            r#"{"activations": {"bits": 16, "range_scale": "x"}}"#,
        ] {
            assert!(activation_format_from_json(&v(bad)).is_err(), "{bad}");
        }
    }

    #[test]
    fn the_weight_format_comes_from_the_calibration_file() {
        let v = |j: &str| serde_json::from_str::<serde_json::Value>(j).unwrap();
        assert_eq!(
            weight_format_from_json(&v(r#"{"tensors": {}}"#)).unwrap(),
            WeightFormat::INT8
        );
        let w = weight_format_from_json(&v(r#"{"weights": {"bits": 16}}"#)).unwrap();
        assert_eq!((w.bits, w.clip), (16, WeightClip::MaxAbs));
        let m = weight_format_from_json(&v(r#"{"weights": {"clip": "mse"}}"#)).unwrap();
        assert_eq!((m.bits, m.clip), (8, WeightClip::Mse));
        for bad in [
            r#"{"weights": {"bits": 4}}"#,
            r#"{"weights": {"clip": "kl"}}"#,
        ] {
            assert!(weight_format_from_json(&v(bad)).is_err(), "{bad}");
        }
    }
}
