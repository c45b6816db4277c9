//! The quantisation plan as the core's plain-data model: [`HostModel`] owns a
//! `trav_weights_gen::quantize::Plan` in the types of `trav_core::model` and
//! `trav_core::kernels`, for running the int8 engine on a host without regenerating
//! `trav_core::weights`.
//!
//! The one place where the plan (`trav-weights-gen`, which depends on `trav-spec` only) meets
//! the core's types; it converts field by field and computes nothing. Must not: quantise
//! (that is the plan's) or run the network (that is the core's).

use trav_core::kernels::{AddParams, ConcatParams, ConvParams};
use trav_weights_gen::quantize::{Plan, QAdd, QConcat, QConv};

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
            logit_acc_scale: self.plan.logit_acc_scale,
            threshold_acc: self.plan.threshold_acc,
        }
    }
}
