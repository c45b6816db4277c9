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

pub use plan::{Plan, QAdd, QConcat, QConv, Range, Ranges, TensorQuant, config_from_checkpoint, plan, point_names, ranges_from_json};

#[cfg(test)]
mod tests {
    use super::*;
    use trav_core::kernels::{build_sigmoid_lut, pack_conv_weights, packed_conv_len};

    #[test]
    fn pack_matches_the_core_packer() {
        for &(k, ci, co) in &[(1usize, 1usize, 1usize), (27, 5, 17), (8, 32, 16), (125, 2, 8), (1, 96, 1)] {
            let w: Vec<i8> = (0..k * ci * co).map(|i| ((i * 37 + 11) % 255) as i8).collect();
            let mut want = vec![0i8; packed_conv_len(k, ci, co)];
            pack_conv_weights(k, ci, co, &w, &mut want).unwrap();
            assert_eq!(plan::pack(k, ci, co, &w), want, "k {k} c_in {ci} c_out {co}");
        }
    }

    #[test]
    fn sigmoid_lut_matches_the_core_builder() {
        for &(s, z) in &[(0.0627, 3), (0.01, -128), (0.2, 0), (1.0, 127)] {
            assert_eq!(plan::sigmoid_lut(s, z), build_sigmoid_lut(s, z));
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
        assert_eq!(TensorQuant::signed(Range { lo: 1.0, hi: 2.0 }).zero_point, -128);
    }
}
