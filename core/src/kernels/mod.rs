//! int8 kernels of the network path: sparse convolution, pointwise convolution, residual
//! add, channel concatenation and the sigmoid lookup.
//!
//! Conventions (CMSIS-NN style, adapted to sparse tensors):
//!
//! - activations are row-major `[n_voxels][C]` `i8` slices; weights arrive in
//!   MinkowskiEngine's layout `[K][C_in][C_out]` and are packed once by
//!   [`pack_conv_weights`] (size [`packed_conv_len`]) for the optimised kernels;
//! - a kernel map is a neighbour table `nbr: &[u32]`, row-major `[n_out][K]`, where
//!   `nbr[o * K + j]` is the input voxel feeding output `o` through offset `j`, or [`NONE`];
//! - argument order: params, quant, dims, weights, bias, geometry, input, output;
//! - every kernel validates all lengths and parameter ranges **once at entry** and returns an
//!   [`Error`]; after that the loops are iterator/`get` based, accumulate with wrapping
//!   arithmetic that the entry check proves never wraps, and cannot panic;
//! - the epilogue is always `requantize(acc + bias) + output_offset`, clamped to
//!   `[act_min, act_max]` (fused ReLU: `act_min = output_offset`), see [`crate::quant`].
//!
//! - 16-bit activations (`trav_spec::quant::a16`) have their own entry points in [`wide`],
//!   which run the same int8 drivers on each of their two byte planes.
//!
//! [`reference`](mod@reference) holds the naive kernels, the oracle the optimised ones are tested against
//! bit for bit. Nothing here allocates or uses float (the host-side LUT builder in
//! [`pointwise`] is the one `f64` function, documented as offline).

pub mod conv;
pub mod pointwise;
pub mod reference;
mod stem;
pub mod tiled;
pub mod wide;

#[cfg(test)]
mod tests;

pub use conv::{conv1x1_s8, conv1x1_s8_s32, sparse_conv_s8};
pub use pointwise::{
    ADD_TABLE_LEN, AddParams, ConcatParams, add_s8, add_s8_table, add_table_s8, concat_channels_s8,
    sigmoid_lut_u8, threshold_u8,
};
/// The packed weight layout (defined once in `trav-spec`).
pub use trav_spec::layout::{
    NR, PackError, pack_conv_weights, pack_conv_weights_w16, packed_block_len, packed_conv_len,
    packed_conv_len_w16,
};
/// The head's table and threshold (defined once in `trav-spec`).
pub use trav_spec::sigmoid::{Decision, build_sigmoid_lut, logit_acc_threshold, prob_threshold_u8};
pub use wide::{
    A16_OFFSET_MAX, InputPlanes, WeightParts, add_a16, concat_a16, conv1x1_a16, conv1x1_a16_logits,
    sparse_conv_a16,
};

use crate::Error;
use crate::quant::Requant;

/// The instruction set a convolution runs on, and the token proving the CPU has it
/// (`trav-kernels-simd`): [`Kernels::detect`] picks the fastest; with the `simd` feature off
/// only [`Kernels::PORTABLE`] exists.
pub use trav_kernels_simd::{Isa, Kernels};

/// "No input voxel" marker in a neighbour table.
pub const NONE: u32 = u32::MAX;

/// Allowed range of [`ConvParams::input_offset`] (zero points of `i8` or `u8`-like tensors).
pub const INPUT_OFFSET_RANGE: core::ops::RangeInclusive<i32> = -256..=256;

/// Quantisation parameters of a convolution (CMSIS `cmsis_nn_conv_params` without the
/// dense geometry).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(trav_defmt, derive(defmt::Format))]
pub struct ConvParams {
    /// Added to every input value before the multiply (`-input_zero_point`), in
    /// [`INPUT_OFFSET_RANGE`].
    pub input_offset: i32,
    /// Added after requantisation (`output_zero_point`).
    pub output_offset: i32,
    /// Lower clamp of the output (fused ReLU: `output_offset`).
    pub act_min: i8,
    /// Upper clamp of the output.
    pub act_max: i8,
}

impl ConvParams {
    /// No offsets, full `i8` range.
    pub const PLAIN: Self = Self {
        input_offset: 0,
        output_offset: 0,
        act_min: -128,
        act_max: 127,
    };
}

/// Per-output-channel requantisation (CMSIS `cmsis_nn_per_channel_quant_params`).
#[derive(Clone, Copy, Debug)]
pub struct PerChannelQuant<'a> {
    /// One scale per output channel; at least `c_out` entries.
    pub requant: &'a [Requant],
}

/// Shape of a convolution.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(trav_defmt, derive(defmt::Format))]
pub struct ConvDims {
    /// Input voxels (rows of `input`).
    pub n_in: usize,
    /// Output voxels (rows of `output` and of the neighbour table).
    pub n_out: usize,
    /// Kernel volume (125, 27, 8 or 1; any value >= 1 is accepted).
    pub k: usize,
    /// Input channels (>= 1).
    pub c_in: usize,
    /// Output channels (>= 1).
    pub c_out: usize,
}

pub(crate) fn len_u32(n: usize) -> u32 {
    u32::try_from(n).unwrap_or(u32::MAX)
}

pub(crate) fn need(what: &'static str, have: usize, needed: Option<usize>) -> Result<(), Error> {
    match needed {
        Some(n) if have >= n => Ok(()),
        Some(n) => Err(Error::BufferTooSmall {
            what,
            needed: len_u32(n),
        }),
        None => Err(Error::BufferTooSmall {
            what,
            needed: u32::MAX,
        }),
    }
}

pub(crate) fn check_requant(q: &[Requant], n: usize) -> Result<(), Error> {
    need("requant", q.len(), Some(n))?;
    if q.iter().take(n).all(Requant::is_valid) {
        Ok(())
    } else {
        Err(Error::InvalidConfig {
            what: "requant shift outside -31..=30",
        })
    }
}

/// Checks everything a convolution needs (`q = None`: raw `i32` output) except the weight buffer, whose length depends on
/// its layout. Also proves the `i32` accumulator cannot overflow:
/// `max|bias| + k * c_in * 128 * (128 + |input_offset|) <= i32::MAX`.
pub(crate) fn validate_conv(
    p: &ConvParams,
    q: Option<&PerChannelQuant<'_>>,
    d: &ConvDims,
    bias: &[i32],
    nbr: Option<&[u32]>,
    input_len: usize,
    output_len: usize,
) -> Result<(), Error> {
    if d.k == 0 || d.c_in == 0 || d.c_out == 0 {
        return Err(Error::InvalidConfig {
            what: "conv dims: k, c_in and c_out must be >= 1",
        });
    }
    if !INPUT_OFFSET_RANGE.contains(&p.input_offset) {
        return Err(Error::InvalidConfig {
            what: "input_offset outside -256..=256",
        });
    }
    if p.act_min > p.act_max {
        return Err(Error::InvalidConfig {
            what: "act_min > act_max",
        });
    }
    if let Some(q) = q {
        check_requant(q.requant, d.c_out)?;
    }
    need("bias", bias.len(), Some(d.c_out))?;
    need("input", input_len, d.n_in.checked_mul(d.c_in))?;
    need("output", output_len, d.n_out.checked_mul(d.c_out))?;
    let max_bias = bias
        .iter()
        .take(d.c_out)
        .map(|b| u64::from(b.unsigned_abs()))
        .max();
    let per_term = 128u64 * (128 + u64::from(p.input_offset.unsigned_abs()));
    let terms = (d.k as u64).saturating_mul(d.c_in as u64);
    let bound = terms
        .saturating_mul(per_term)
        .saturating_add(max_bias.unwrap_or(0));
    if bound > i32::MAX as u64 {
        return Err(Error::InvalidConfig {
            what: "k * c_in too large for the i32 accumulator",
        });
    }
    if let Some(nbr) = nbr {
        let n = d.n_out.checked_mul(d.k);
        need("nbr", nbr.len(), n)?;
        let n_in = len_u32(d.n_in);
        // `i + 1` wraps NONE to 0 and maps a valid index to 1..=n_in, so one (vectorised)
        // max finds any index >= n_in; a short-circuiting `any` was 7 % of a forward pass.
        let worst = nbr
            .iter()
            .take(n.unwrap_or(0))
            .fold(0u32, |m, &i| m.max(i.wrapping_add(1)));
        if worst > n_in {
            return Err(Error::InvalidConfig {
                what: "kernel map: neighbour index >= n_in",
            });
        }
    }
    Ok(())
}
