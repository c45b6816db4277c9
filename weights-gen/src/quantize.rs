//! Post-training quantisation of a MinkUNet checkpoint to the integer-only format the core
//! runs (TFLite-Micro / CMSIS-NN conventions, adapted to sparse convolutions).
//!
//! - BatchNorm is folded into the preceding convolution:
//!   `w' = w * gamma / sqrt(var + eps)`, `b' = beta - mean * gamma / sqrt(var + eps)`.
//! - Weights: int8, symmetric, one scale per output channel (`max|w'| / 127`).
//! - Biases: int32 in the accumulator scale `s_in * s_w[c]`.
//! - Activations: int8 per tensor. Post-ReLU tensors (stem, down, up, block `conv1`, block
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
    Plan, QAdd, QConcat, QConv, Range, Ranges, TensorQuant, card_threshold, config_from_checkpoint,
    is_card, plan, point_names, ranges_from_json, relu_after, sidecars,
};

use anyhow::{Context, Result, anyhow};
use std::path::Path;

/// Loads `model` with the calibration and card beside it ([`sidecars`]) and quantises it.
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
    let card: Option<serde_json::Value> = std::fs::read(&card)
        .ok()
        .and_then(|b| serde_json::from_slice(&b).ok());
    plan(&ck, &config, &ranges, card_threshold(card.as_ref())).map_err(|e| anyhow!("{e}"))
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
}
