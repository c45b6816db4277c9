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
//! - Requantisation: `trav_core::quant::quantize_multiplier(s_in * s_w[c] / s_out)`, applied
//!   by `trav_core::quant::requantize` (CMSIS-NN `arm_nn_requantize` rounding).
//! - Head: `final` to int32, requantised to an int8 logit over at most `[-8, 8]`, a 256-entry
//!   sigmoid table to a u8 probability, and the model threshold as `round(255 * t)`.
//!
//! The arithmetic lives in [`plan`], which `trav-core`'s build script compiles from source
//! (it cannot depend on this crate: this crate depends on `trav-core`). This module supplies
//! the names `plan` imports and adds nothing else. It does no I/O.

pub use crate::checkpoint::Checkpoint;
pub use trav_core::model::{ConvKind, ConvLayer, LayerId, MinkUNetConfig};
pub use trav_core::quant::{Requant, quantize_multiplier};

pub mod plan;

pub use plan::{
    Plan, QAdd, QConcat, QConv, Range, Ranges, TensorQuant, card_threshold, config_from_checkpoint,
    plan, point_names, ranges_from_json, relu_after, sidecars,
};

use anyhow::{Context, Result, anyhow};
use std::path::Path;
use trav_core::kernels::{AddParams, ConcatParams, ConvParams};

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

/// A [`Plan`] in the core's plain-data form, owned (host side; firmware uses the generated
/// `trav_core::weights`).
#[derive(Clone, Debug)]
pub struct HostModel {
    /// The plan.
    pub plan: Plan,
    packed: Vec<Vec<u8>>,
    adds: Vec<AddParams>,
    concats: Vec<ConcatParams>,
}

/// The core's conv parameters of a planned conv.
pub fn conv_params(c: &QConv) -> ConvParams {
    ConvParams {
        input_offset: c.input_offset,
        output_offset: c.output_offset,
        act_min: c.act_min,
        act_max: c.act_max,
    }
}

/// The core's add parameters of a planned add (ReLU fused: `act_min = output_offset`).
pub fn add_params(a: &QAdd) -> AddParams {
    AddParams {
        a_offset: a.a_offset,
        a_requant: a.a_requant,
        b_offset: a.b_offset,
        b_requant: a.b_requant,
        left_shift: a.left_shift,
        out_requant: a.out_requant,
        output_offset: a.output_offset,
        act_min: a.output_offset.clamp(-128, 127) as i8,
        act_max: 127,
    }
}

/// The core's concat parameters.
pub fn concat_params(c: &QConcat) -> ConcatParams {
    ConcatParams {
        a_offset: c.a_offset,
        a_requant: c.a_requant,
        b_offset: c.b_offset,
        b_requant: c.b_requant,
        output_offset: c.output_offset,
    }
}

impl HostModel {
    /// Owns the plan's data in the core's formats.
    pub fn new(plan: Plan) -> Self {
        let packed = plan
            .convs
            .iter()
            .map(|c| c.packed.iter().map(|&b| b as u8).collect())
            .collect();
        let adds = plan.adds.iter().map(add_params).collect();
        let concats = plan.concats.iter().map(concat_params).collect();
        Self {
            plan,
            packed,
            adds,
            concats,
        }
    }

    /// The per-layer views (pass them to [`HostModel::model`]).
    pub fn convs(&self) -> Vec<trav_core::model::QConv<'_>> {
        self.plan
            .convs
            .iter()
            .zip(&self.packed)
            .map(|(c, p)| trav_core::model::QConv {
                k: c.layer.kind.kernel_volume(),
                c_in: c.layer.c_in,
                c_out: c.layer.c_out,
                params: conv_params(c),
                requant: &c.requant,
                bias: &c.bias,
                packed: p,
            })
            .collect()
    }

    /// The model over `convs` (from [`HostModel::convs`]).
    pub fn model<'a>(
        &'a self,
        convs: &'a [trav_core::model::QConv<'a>],
    ) -> trav_core::model::QuantizedModel<'a> {
        trav_core::model::QuantizedModel {
            config: self.plan.config,
            input_inv_scale: self.plan.input_inv_scale,
            input_zero_point: self.plan.input_zero_point,
            convs,
            adds: &self.adds,
            concats: &self.concats,
            logit_requant: &self.plan.logit_requant,
            logit_zero_point: self.plan.logit_zero_point,
            sigmoid_lut: self.plan.sigmoid_lut,
            threshold_u8: self.plan.threshold_u8,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use trav_core::kernels::{build_sigmoid_lut, pack_conv_weights, packed_conv_len};

    #[test]
    fn pack_matches_the_core_packer() {
        for &(k, ci, co) in &[
            (1usize, 1usize, 1usize),
            (27, 5, 17),
            (8, 32, 16),
            (125, 2, 8),
            (1, 96, 1),
        ] {
            let w: Vec<i8> = (0..k * ci * co)
                .map(|i| ((i * 37 + 11) % 255) as i8)
                .collect();
            let mut want = vec![0i8; packed_conv_len(k, ci, co)];
            pack_conv_weights(k, ci, co, &w, &mut want).unwrap();
            assert_eq!(
                plan::pack(k, ci, co, &w),
                want,
                "k {k} c_in {ci} c_out {co}"
            );
        }
    }

    #[test]
    fn sigmoid_lut_matches_the_core_builder() {
        for &(s, z) in &[(0.0627, 3), (0.01, -128), (0.2, 0), (1.0, 127)] {
            assert_eq!(plan::sigmoid_lut(s, z), build_sigmoid_lut(s, z));
        }
    }

    #[test]
    fn the_clamped_logit_range_keeps_both_saturated_output_codes() {
        // The widest logit range the plan allows, and a lopsided one clamped at one end.
        for (lo, hi) in [(-plan::LOGIT_CLAMP, plan::LOGIT_CLAMP), (-plan::LOGIT_CLAMP, 2.0)] {
            let t = TensorQuant::signed(Range { lo, hi });
            let lut = plan::sigmoid_lut(t.scale, t.zero_point);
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
