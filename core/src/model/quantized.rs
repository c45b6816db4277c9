//! The plain-data description of a quantised MinkUNet: per-layer shapes, zero points,
//! per-channel requantisation, int32 biases, packed int8 weights, the add / concatenation
//! parameters and the sigmoid table. Built at compile time from a checkpoint (`build.rs`,
//! the generated [`crate::weights`]) or at run time on a host (`trav_weights_gen::quantize`).
//!
//! Holds data and checks it; runs nothing (the forward pass is [`super::minkunet`]), and has
//! no float in it except the input feature scale, which belongs to the one float-to-int step
//! at the network input, and the head's accumulator scale, which places a new threshold
//! ([`QuantizedModel::set_threshold`], once per run).

use crate::Error;
use crate::kernels::{AddParams, ConcatParams, ConvParams};
use crate::model::MinkUNetConfig;
use crate::quant::Requant;

/// One quantised convolution (`out = requant(bias + Σ (x + input_offset) w) + output_offset`).
#[derive(Clone, Copy, Debug)]
pub struct QConv<'a> {
    /// Kernel volume (125, 27, 8 or 1).
    pub k: u32,
    /// Input channels.
    pub c_in: u16,
    /// Output channels.
    pub c_out: u16,
    /// Offsets and clamps.
    pub params: ConvParams,
    /// Per output channel.
    pub requant: &'a [Requant],
    /// Per output channel, in the accumulator scale (16-bit weights: the high part's scale,
    /// `trav_spec::quant::w16`).
    pub bias: &'a [i32],
    /// Weights in `trav_core::kernels::pack_conv_weights` layout (16-bit weights:
    /// `pack_conv_weights_w16`), as bytes (`i8` bit patterns; generated models
    /// `include_bytes!` them).
    pub packed: &'a [u8],
}

/// A quantised MinkUNet.
#[derive(Clone, Copy, Debug)]
pub struct QuantizedModel<'a> {
    /// Architecture.
    pub config: MinkUNetConfig,
    /// Input features to int8: `q = round(f * input_inv_scale[c]) + input_zero_point`.
    pub input_inv_scale: [f32; 2],
    /// Zero point of both input channels.
    pub input_zero_point: i32,
    /// Convolutions in `MinkUNetConfig::conv_layers` (state-dict) order.
    pub convs: &'a [QConv<'a>],
    /// Residual additions in forward order (stage 1 block 0 first).
    pub adds: &'a [AddParams],
    /// Decoder concatenations, stages 5 to 8.
    pub concats: &'a [ConcatParams],
    /// `final`'s int32 accumulator to an int8 logit, per output channel.
    pub logit_requant: &'a [Requant],
    /// Zero point of the int8 logit.
    pub logit_zero_point: i32,
    /// `lut[q + 128]`: u8 probability of int8 logit `q`.
    pub sigmoid_lut: [u8; 256],
    /// A voxel is traversable when its u8 probability is at least this.
    pub threshold_u8: u8,
    /// The real logit of one unit of `final`'s accumulator (0: unknown).
    pub logit_acc_scale: f64,
    /// `threshold_u8`'s threshold on that accumulator
    /// ([`trav_spec::sigmoid::logit_acc_threshold`]): the head moves each voxel's logit code
    /// to the side of `threshold_u8` its accumulator calls for
    /// ([`trav_spec::sigmoid::Decision`]), so the label is exact on the accumulator. `None`:
    /// the u8 probability alone decides. Set it with `threshold_u8` by
    /// [`QuantizedModel::set_threshold`].
    pub threshold_acc: Option<i64>,
}

impl QuantizedModel<'_> {
    /// Sets the decision threshold (a probability) in both its forms, `threshold_u8` and
    /// `threshold_acc` (offline helper, `f64`: once per run, not per voxel).
    pub fn set_threshold(&mut self, p: f64) {
        self.threshold_u8 = trav_spec::sigmoid::prob_threshold_u8(p);
        self.threshold_acc = trav_spec::sigmoid::logit_acc_threshold(p, self.logit_acc_scale);
    }

    /// This model with the decision threshold `p` ([`QuantizedModel::set_threshold`]).
    #[must_use]
    pub fn with_threshold(mut self, p: f64) -> Self {
        self.set_threshold(p);
        self
    }

    /// Whether every convolution weight lies in `[-127, 127]` (what trav's quantiser writes;
    /// the AVX2 kernels rely on it, see [`crate::kernels::Isa::needs_symmetric_weights`]).
    pub fn weights_symmetric(&self) -> bool {
        self.convs.iter().all(|q| {
            let packed: &[i8] = bytemuck::cast_slice(q.packed);
            trav_spec::layout::packed_weights_symmetric(packed, usize::from(q.c_in))
        })
    }

    /// Checks that the model matches its configuration: one [`QConv`] per layer with the
    /// layer's shape, enough requant and bias entries, packed weights of the right length,
    /// one add per block and four concatenations.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] naming the first mismatch.
    pub fn validate(&self) -> Result<(), Error> {
        let bad = |what| Err(Error::InvalidConfig { what });
        if self.config.in_channels != 2 {
            return bad("quantized model: 2 input channels required");
        }
        if !matches!(self.config.activation_bytes, 1 | 2) {
            return bad("quantized model: activation_bytes must be 1 (int8) or 2 (16-bit)");
        }
        if !matches!(self.config.weight_bytes, 1 | 2) {
            return bad("quantized model: weight_bytes must be 1 (int8) or 2 (16-bit)");
        }
        if self.config.weight_bytes == 2 && self.config.activation_bytes != 2 {
            return bad("quantized model: 16-bit weights need 16-bit activations");
        }
        let parts = crate::kernels::WeightParts::of_bytes(self.config.weight_bytes);
        if self.convs.len() != self.config.conv_count() {
            return bad("quantized model: conv count differs from the configuration");
        }
        for (q, l) in self.convs.iter().zip(self.config.conv_layers()) {
            if q.k != l.kind.kernel_volume() || q.c_in != l.c_in || q.c_out != l.c_out {
                return bad("quantized model: conv shape differs from the configuration");
            }
            let c = usize::from(q.c_out);
            if q.requant.len() < c || q.bias.len() < c {
                return bad("quantized model: short requant or bias");
            }
            let n = parts.packed_len(q.k as usize, usize::from(q.c_in), c);
            if q.packed.len() != n {
                return bad("quantized model: packed weight length");
            }
        }
        let blocks: usize = self.config.layers.iter().map(|&b| usize::from(b)).sum();
        if self.adds.len() != blocks {
            return bad("quantized model: one add per block");
        }
        if self.concats.len() != 4 {
            return bad("quantized model: four concatenations");
        }
        if self.logit_requant.len() < usize::from(self.config.out_channels) {
            return bad("quantized model: short logit requant");
        }
        if self.config.out_channels != 1 {
            return bad("quantized model: one output channel required");
        }
        Ok(())
    }

    /// Bytes of packed weights (16-bit weights: both parts).
    pub fn weight_bytes(&self) -> usize {
        self.convs.iter().map(|c| c.packed.len()).sum()
    }
}
