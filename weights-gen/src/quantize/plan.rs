//! The quantisation plan: a float checkpoint plus calibrated activation ranges in, every
//! integer parameter of the network out (weights packed for the core's kernels, biases,
//! per-channel requantisation, zero points, add / concat parameters, sigmoid table).
//!
//! `trav-core`'s build script runs this plan to generate the compiled-in weights; hosts run it
//! to quantise at start-up. The number formats and their arithmetic (requantisation, the
//! packed weight layout, the sigmoid table) are `trav-spec`'s: this module chooses scales and
//! zero points and writes them in those formats, and defines no format of its own. It does
//! no file I/O.
//!
//! Number formats (see `docs` in `trav_weights_gen::quantize`): real = scale * (q - zp).
//! - weights: int8, symmetric per output channel, `[-127, 127]`, BN folded in first;
//! - biases: int32 in the accumulator scale `s_in * s_w[c]`;
//! - activations: int8 per tensor; post-ReLU tensors use `zp = -128` (range `[0, hi]` over
//!   all 256 codes), signed tensors an asymmetric range with its own zero point;
//!   or, with [`ActivationFormat::a16`], 16-bit codes over ranges widened `range_scale`
//!   times (post-ReLU `zp = -32768`, signed zero points rounded to multiples of 256;
//!   `trav_spec::quant::a16`), the input features and the logit staying int8;
//! - the two input features are quantised per channel with a common zero point; the
//!   per-channel scales are folded into the stem weights, so the stem sees scale 1;
//! - requantisation: `quantize_multiplier(s_in * s_w[c] / s_out)`, CMSIS-NN rounding.

use crate::checkpoint::Checkpoint;
use std::collections::BTreeMap;
use trav_spec::config::{ConvKind, ConvLayer, LayerId, MinkUNetConfig};
use trav_spec::layout::{
    PackError, pack_conv_weights, pack_conv_weights_w16, packed_conv_len, packed_conv_len_w16,
};
use trav_spec::quant::{MAX_ADD_LEFT_SHIFT, Requant, quantize_multiplier};
use trav_spec::sigmoid::{build_sigmoid_lut, logit_acc_threshold, prob_threshold_u8};

/// BatchNorm epsilon (PyTorch default, as MinkowskiEngine uses it).
pub const BN_EPS: f64 = 1e-5;
/// Pre-shift of residual additions (CMSIS-NN's value, the largest the kernels take).
pub const ADD_LEFT_SHIFT: u8 = MAX_ADD_LEFT_SHIFT;
/// Logit ranges are clamped to `[-LOGIT_CLAMP, LOGIT_CLAMP]`: just past `±ln(511)`, where
/// the u8 probability saturates (`255 * sigmoid(-ln 511) = 0.498` rounds to 0, `255 *
/// sigmoid(ln 511) = 254.502` to 255), with room for half a step of zero-point rounding.
/// No output code is lost, and all 256 logit codes fall where the u8 output can still tell
/// values apart, the finest step near the decision threshold (the clamp was 8 before:
/// a 15 % coarser step for the shipped model). A test checks both ends of the table.
pub const LOGIT_CLAMP: f64 = 6.3;

/// A calibrated real range of one tensor.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Range {
    /// Lower end (<= 0 after [`Range::with_zero`]).
    pub lo: f64,
    /// Upper end.
    pub hi: f64,
}

impl Range {
    fn with_zero(self) -> Self {
        let lo = self.lo.min(0.0);
        let mut hi = self.hi.max(0.0);
        if hi - lo <= 1e-12 {
            hi = lo + 1e-6;
        }
        Self { lo, hi }
    }
}

/// Scale and zero point of an int8 tensor.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TensorQuant {
    /// Real value of one step.
    pub scale: f64,
    /// Code of real 0.
    pub zero_point: i32,
}

impl TensorQuant {
    /// A post-ReLU tensor `[0, hi]`: zero point -128, all 256 codes used.
    pub fn relu(r: Range) -> Self {
        let hi = r.hi.max(1e-6);
        Self {
            scale: hi / 255.0,
            zero_point: -128,
        }
    }

    /// A post-ReLU 16-bit tensor `[0, hi]`: zero point -32768, all 65,536 codes used.
    pub fn relu16(r: Range) -> Self {
        let hi = r.hi.max(1e-6);
        Self {
            scale: hi / 65535.0,
            zero_point: -32768,
        }
    }

    /// A signed 16-bit tensor: asymmetric over `[lo, hi]` (extended to contain 0), the zero
    /// point rounded to a multiple of 256 (`trav_spec::quant::a16`; a shift of at most 128
    /// codes, 0.2 % of the range).
    pub fn signed16(r: Range) -> Self {
        let r = r.with_zero();
        let scale = (r.hi - r.lo) / 65535.0;
        let zp = libm::round(-32768.0 - r.lo / scale);
        let zp = (libm::round(zp / 256.0) * 256.0).clamp(-32768.0, 32512.0) as i32;
        Self {
            scale,
            zero_point: zp,
        }
    }

    /// A signed tensor: asymmetric over `[lo, hi]` (extended to contain 0).
    pub fn signed(r: Range) -> Self {
        let r = r.with_zero();
        let scale = (r.hi - r.lo) / 255.0;
        let zp = libm::round(-128.0 - r.lo / scale).clamp(-128.0, 127.0) as i32;
        Self {
            scale,
            zero_point: zp,
        }
    }
}

/// How each output channel's int8 weight scale is chosen: a calibration file's optional
/// `"weights": {"clip": "max" | "mse"}` ([`weight_clip_from_json`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum WeightClip {
    /// The channel's largest |w| maps to 127: nothing is clipped (files without a
    /// `weights` object).
    #[default]
    MaxAbs,
    /// The clip of least squared error (rounding inside, clipping outside) over
    /// [`WEIGHT_CLIP_STEPS`]` + 1` fractions of the largest |w|, from 1 down to 1/2: a few
    /// outlier weights no longer set the step of the whole channel (docs/QUANTISATION.md,
    /// "Weights").
    Mse,
}

/// The candidates of [`WeightClip::Mse`]: `1 - i / (2 * WEIGHT_CLIP_STEPS)` of the largest
/// |w|, `i = 0..=WEIGHT_CLIP_STEPS`.
pub const WEIGHT_CLIP_STEPS: u32 = 40;

/// The number format of the weights: `bits` 8 (int8, `[-127, 127]`) or 16 (codes in
/// `±trav_spec::quant::w16::MAX` stored as two int8 parts, with 16-bit activations only),
/// each output channel's scale chosen by `clip`. A calibration file's optional `weights`
/// object, `{"bits": 16, "clip": "max"}` ([`weight_format_from_json`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct WeightFormat {
    /// 8 or 16 (0 reads as 8).
    pub bits: u8,
    /// How each channel's scale is chosen.
    pub clip: WeightClip,
}

impl WeightFormat {
    /// int8 weights, each channel's largest |w| at 127 (the format of every model before).
    pub const INT8: Self = Self {
        bits: 8,
        clip: WeightClip::MaxAbs,
    };

    fn wide(&self) -> bool {
        self.bits == 16
    }

    /// Largest weight code.
    fn qmax(&self) -> f64 {
        if self.wide() {
            f64::from(trav_spec::quant::w16::MAX)
        } else {
            127.0
        }
    }
}

impl WeightClip {
    /// The scale of one output channel's weights `col` (`maxabs` their largest |w|) with
    /// codes in `±qmax`, at least `floor`.
    fn scale(self, col: &[f64], maxabs: f64, floor: f64, qmax: f64) -> f64 {
        let at = |f: f64| (maxabs * f / qmax).max(floor).max(1e-12);
        match self {
            Self::MaxAbs => at(1.0),
            Self::Mse => {
                let err = |s: f64| -> f64 {
                    col.iter()
                        .map(|&x| {
                            let e = libm::round(x / s).clamp(-qmax, qmax) * s - x;
                            e * e
                        })
                        .sum()
                };
                let mut best = (at(1.0), err(at(1.0)));
                for i in 1..=WEIGHT_CLIP_STEPS {
                    let s = at(1.0 - f64::from(i) / f64::from(2 * WEIGHT_CLIP_STEPS));
                    let e = err(s);
                    if e < best.1 {
                        best = (s, e);
                    }
                }
                best.0
            }
        }
    }
}

/// The number format of the network's activations after the input features.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ActivationFormat {
    /// 8 (int8) or 16 (`trav_spec::quant::a16`: two int8 planes).
    pub bits: u8,
    /// Every calibrated range is widened this many times before quantisation (room for
    /// the outliers of unseen scenes, which 16 bits can afford: docs/QUANTISATION.md).
    pub range_scale: f64,
}

impl ActivationFormat {
    /// int8 activations over the calibrated ranges (the shipped format).
    pub const INT8: Self = Self {
        bits: 8,
        range_scale: 1.0,
    };

    /// The range widening of 16-bit activations that the simulation measured best
    /// (`tools/reference/quant_sensitivity.py --wide activations --wide-range-scale 4`).
    pub const A16_RANGE_SCALE: f64 = 4.0;

    /// 16-bit activations over ranges widened `range_scale` times.
    pub const fn a16(range_scale: f64) -> Self {
        Self {
            bits: 16,
            range_scale,
        }
    }

    fn wide(&self) -> bool {
        self.bits == 16
    }

    /// The quantisation of a post-ReLU tensor of calibrated range `r`.
    fn relu(&self, r: Range) -> TensorQuant {
        if self.wide() {
            TensorQuant::relu16(self.scaled(r))
        } else {
            TensorQuant::relu(self.scaled(r))
        }
    }

    /// The quantisation of a signed tensor of calibrated range `r`.
    fn signed(&self, r: Range) -> TensorQuant {
        if self.wide() {
            TensorQuant::signed16(self.scaled(r))
        } else {
            TensorQuant::signed(self.scaled(r))
        }
    }

    fn scaled(&self, r: Range) -> Range {
        let f = if self.range_scale.is_finite() && self.range_scale > 0.0 {
            self.range_scale
        } else {
            1.0
        };
        Range {
            lo: r.lo * f,
            hi: r.hi * f,
        }
    }

    /// Lowest code (the zero point of post-ReLU tensors).
    fn min_code(&self) -> i32 {
        if self.wide() { -32768 } else { -128 }
    }
}

/// Activation ranges by quantisation-point name (see [`point_names`]).
pub type Ranges = BTreeMap<String, Range>;

/// One quantised convolution.
#[derive(Clone, Debug, PartialEq)]
pub struct QConv {
    /// State-dict name (`conv0p1s1`, `block1.0.conv1`, ...).
    pub name: String,
    /// The layer.
    pub layer: ConvLayer,
    /// `-zero_point` of the input.
    pub input_offset: i32,
    /// Zero point of the output.
    pub output_offset: i32,
    /// Lower clamp (`output_offset` when a ReLU is fused).
    pub act_min: i8,
    /// Upper clamp.
    pub act_max: i8,
    /// Per output channel.
    pub requant: Vec<Requant>,
    /// Per output channel, accumulator scale.
    pub bias: Vec<i32>,
    /// Weight codes `[K][C_in][C_out]` (MinkowskiEngine layout): int8 values, or 16-bit
    /// codes ([`WeightFormat`]).
    pub weights: Vec<i16>,
    /// The same, packed for the core's kernels ([`pack`]).
    pub packed: Vec<i8>,
    /// Per output channel weight scale (for reports).
    pub weight_scale: Vec<f64>,
}

/// A residual addition `relu(a + b)`.
#[derive(Clone, Debug, PartialEq)]
pub struct QAdd {
    /// Block name (`block1.0`).
    pub name: String,
    /// `-zp` of the conv2 output.
    pub a_offset: i32,
    /// conv2 output to the common scale.
    pub a_requant: Requant,
    /// `-zp` of the residual.
    pub b_offset: i32,
    /// Residual to the common scale.
    pub b_requant: Requant,
    /// Pre-shift.
    pub left_shift: u8,
    /// Common scale to the output.
    pub out_requant: Requant,
    /// Output zero point (-128: ReLU by clamping).
    pub output_offset: i32,
}

/// A decoder concatenation `cat(up, skip)`.
#[derive(Clone, Debug, PartialEq)]
pub struct QConcat {
    /// `-zp` of the up-sampled tensor.
    pub a_offset: i32,
    /// Its scale relative to the output.
    pub a_requant: Requant,
    /// `-zp` of the skip tensor.
    pub b_offset: i32,
    /// Its scale relative to the output.
    pub b_requant: Requant,
    /// Output zero point.
    pub output_offset: i32,
}

/// Everything the integer network needs.
#[derive(Clone, Debug, PartialEq)]
pub struct Plan {
    /// Architecture.
    pub config: MinkUNetConfig,
    /// Input quantisation `q = round(f * inv_scale[c]) + zero_point` (the one float step).
    pub input_inv_scale: [f32; 2],
    /// Input zero point (shared by both channels).
    pub input_zero_point: i32,
    /// Convolutions in state-dict order (`MinkUNetConfig::conv_layers`).
    pub convs: Vec<QConv>,
    /// Residual additions in forward order (stage, block).
    pub adds: Vec<QAdd>,
    /// Decoder concatenations, stages 5..=8.
    pub concats: Vec<QConcat>,
    /// `final` accumulator (i32) to i8 logits, per output channel.
    pub logit_requant: Vec<Requant>,
    /// i8 logit zero point.
    pub logit_zero_point: i32,
    /// i8 logit scale.
    pub logit_scale: f64,
    /// `lut[q + 128] = round(255 * sigmoid(logit_scale * (q - zp)))`.
    pub sigmoid_lut: [u8; 256],
    /// `round(255 * threshold)`: a point is traversable when its u8 probability is >= it.
    pub threshold_u8: u8,
    /// The real logit of one unit of `final`'s accumulator (`s_in * s_w`).
    pub logit_acc_scale: f64,
    /// The threshold on that accumulator (`trav_spec::sigmoid::logit_acc_threshold`): the
    /// head moves each logit code to the side of `threshold_u8` this calls for
    /// (`trav_spec::sigmoid::Decision`).
    pub threshold_acc: Option<i64>,
    /// The real threshold they came from.
    pub threshold: f64,
}

impl Plan {
    /// Replaces the decision threshold (a user's, or a named card's) and its u8 and
    /// accumulator forms.
    pub fn set_threshold(&mut self, threshold: f64) {
        self.threshold = threshold;
        self.threshold_u8 = prob_threshold_u8(threshold);
        self.threshold_acc = logit_acc_threshold(threshold, self.logit_acc_scale);
    }
}

/// Names of every quantisation point of `config`, in forward order: `input.0`, `input.1`,
/// each conv's output (by its state-dict name; after BN, and after the ReLU for the stem,
/// down, up and block `conv1`), each block's output `block{s}.{b}` (after add + ReLU), and
/// `final` (the logits). Concatenations take the larger of their two input scales and need
/// no range of their own.
pub fn point_names(config: &MinkUNetConfig) -> Vec<String> {
    let mut v = vec!["input.0".to_string(), "input.1".to_string()];
    for l in config.conv_layers() {
        v.push(l.id.to_string());
        if let LayerId::BlockConv {
            stage,
            block,
            conv: 2,
        } = l.id
        {
            let ds = LayerId::BlockDownsample { stage, block };
            if !config.conv_layers().any(|x| x.id == ds) {
                v.push(format!("block{stage}.{block}"));
            }
        }
        if let LayerId::BlockDownsample { stage, block } = l.id {
            v.push(format!("block{stage}.{block}"));
        }
    }
    v
}

/// Whether a conv's output is taken after a ReLU.
pub fn relu_after(id: LayerId) -> bool {
    matches!(
        id,
        LayerId::Stem | LayerId::Down(_) | LayerId::Up(_) | LayerId::BlockConv { conv: 1, .. }
    )
}

/// Reads the architecture from the kernel shapes of a MinkUNet checkpoint (any widths and
/// depths, not only the named family members).
pub fn config_from_checkpoint(ck: &Checkpoint) -> Result<MinkUNetConfig, String> {
    let shape = |k: &str| {
        ck.get(k)
            .map(|t| t.shape.clone())
            .ok_or(format!("missing `{k}`"))
    };
    let stem = shape("conv0p1s1.kernel")?;
    let (in_channels, init_dim) = match stem.as_slice() {
        [_, i, o] => (*i, *o),
        _ => return Err("conv0p1s1.kernel is not [K, C_in, C_out]".into()),
    };
    let fin = shape("final.kernel")?;
    let out_channels = *fin.last().ok_or("final.kernel has no shape")?;
    let mut layers = [0u8; 8];
    let mut planes = [0u16; 8];
    for s in 0..8 {
        let mut n = 0u8;
        while ck
            .get(&format!("block{}.{n}.conv1.kernel", s + 1))
            .is_some()
        {
            n = n.checked_add(1).ok_or("too many blocks")?;
        }
        if n == 0 {
            return Err(format!("no blocks in stage {}", s + 1));
        }
        layers[s] = n;
        let c2 = shape(&format!("block{}.0.conv2.kernel", s + 1))?;
        planes[s] = u16::try_from(*c2.last().ok_or("empty shape")?).map_err(|e| e.to_string())?;
    }
    let u = |x: usize| u16::try_from(x).map_err(|e| e.to_string());
    Ok(MinkUNetConfig {
        layers,
        planes,
        init_dim: u(init_dim)?,
        in_channels: u(in_channels)?,
        out_channels: u(out_channels)?,
        activation_bytes: 1,
        weight_bytes: 1,
    })
}

/// The activation format a calibration file asks for: its optional `activations` object,
/// `{"bits": 16, "range_scale": 4.0}` (`range_scale` defaults to 1 for 8 bits and to
/// [`ActivationFormat::A16_RANGE_SCALE`] for 16); int8 without one.
///
/// # Errors
/// Bits other than 8 or 16, or a range scale that is not a positive number.
pub fn activation_format_from_json(v: &serde_json::Value) -> Result<ActivationFormat, String> {
    let Some(a) = v.get("activations") else {
        return Ok(ActivationFormat::INT8);
    };
    let bits = a
        .get("bits")
        .and_then(serde_json::Value::as_u64)
        .unwrap_or(8);
    let default_scale = if bits == 16 {
        ActivationFormat::A16_RANGE_SCALE
    } else {
        1.0
    };
    let range_scale = match a.get("range_scale") {
        None => default_scale,
        Some(x) => x
            .as_f64()
            .ok_or("`activations.range_scale` is not a number")?,
    };
    if !(range_scale.is_finite() && range_scale > 0.0) {
        return Err(format!(
            "`activations.range_scale` {range_scale}: a positive number"
        ));
    }
    match bits {
        8 => Ok(ActivationFormat {
            bits: 8,
            range_scale,
        }),
        16 => Ok(ActivationFormat::a16(range_scale)),
        b => Err(format!("`activations.bits` {b}: 8 or 16")),
    }
}

/// The weight format a calibration file asks for: its optional `weights` object,
/// `{"bits": 8 | 16, "clip": "max" | "mse"}` (defaults 8 and `max`);
/// [`WeightFormat::INT8`] without one.
///
/// # Errors
/// Bits other than 8 or 16, a clip other than `max` or `mse`.
pub fn weight_format_from_json(v: &serde_json::Value) -> Result<WeightFormat, String> {
    let Some(w) = v.get("weights") else {
        return Ok(WeightFormat::INT8);
    };
    let clip = match w.get("clip").and_then(serde_json::Value::as_str) {
        None | Some("max") => WeightClip::MaxAbs,
        Some("mse") => WeightClip::Mse,
        Some(x) => return Err(format!("`weights.clip` {x:?}: \"max\" or \"mse\"")),
    };
    match w
        .get("bits")
        .and_then(serde_json::Value::as_u64)
        .unwrap_or(8)
    {
        8 => Ok(WeightFormat { bits: 8, clip }),
        16 => Ok(WeightFormat { bits: 16, clip }),
        b => Err(format!("`weights.bits` {b}: 8 or 16")),
    }
}

/// Parses the `tensors` object of a calibration JSON (`{"name": {"lo": .., "hi": ..}}`).
pub fn ranges_from_json(v: &serde_json::Value) -> Result<Ranges, String> {
    let t = v
        .get("tensors")
        .and_then(|t| t.as_object())
        .ok_or("calibration has no `tensors` object")?;
    let mut out = Ranges::new();
    for (k, r) in t {
        let lo = r
            .get("lo")
            .and_then(serde_json::Value::as_f64)
            .ok_or(format!("`{k}` has no lo"))?;
        let hi = r
            .get("hi")
            .and_then(serde_json::Value::as_f64)
            .ok_or(format!("`{k}` has no hi"))?;
        if !(lo.is_finite() && hi.is_finite() && lo <= hi) {
            return Err(format!("`{k}`: bad range [{lo}, {hi}]"));
        }
        out.insert(k.clone(), Range { lo, hi });
    }
    Ok(out)
}

/// Packs `[K][C_in][C_out]` int8 weights into the kernels' layout
/// (`trav_spec::layout::pack_conv_weights`).
///
/// # Errors
/// A zero dimension or too few weights.
pub fn pack(k: usize, c_in: usize, c_out: usize, w: &[i8]) -> Result<Vec<i8>, PackError> {
    let mut out = vec![0i8; packed_conv_len(k, c_in, c_out)];
    pack_conv_weights(k, c_in, c_out, w, &mut out)?;
    Ok(out)
}

/// [`pack`] for 16-bit weight codes (`trav_spec::layout::pack_conv_weights_w16`).
///
/// # Errors
/// As [`pack`].
pub fn pack_w16(k: usize, c_in: usize, c_out: usize, w: &[i16]) -> Result<Vec<i8>, PackError> {
    let mut out = vec![0i8; packed_conv_len_w16(k, c_in, c_out)];
    pack_conv_weights_w16(k, c_in, c_out, w, &mut out)?;
    Ok(out)
}

struct Folded {
    /// `[K][C_in][C_out]`.
    w: Vec<f64>,
    b: Vec<f64>,
}

fn fold(ck: &Checkpoint, l: &ConvLayer) -> Result<Folded, String> {
    let name = l.id.to_string();
    let kt = ck
        .get(&format!("{name}.kernel"))
        .ok_or(format!("missing `{name}.kernel`"))?;
    let c_out = usize::from(l.c_out);
    let n = l.kind.kernel_volume() as usize * usize::from(l.c_in) * c_out;
    if kt.data.len() != n {
        return Err(format!(
            "`{name}.kernel` has {} values, expected {n}",
            kt.data.len()
        ));
    }
    let mut w: Vec<f64> = kt.data.iter().map(|&x| f64::from(x)).collect();
    let mut b = vec![0.0f64; c_out];
    if l.has_bn {
        let mut bn = String::new();
        let _ = l.id.fmt_bn(&mut bn);
        let get = |s: &str| -> Result<Vec<f64>, String> {
            let t = ck
                .get(&format!("{bn}.bn.{s}"))
                .ok_or(format!("missing `{bn}.bn.{s}`"))?;
            if t.data.len() != c_out {
                return Err(format!(
                    "`{bn}.bn.{s}` has {} values, expected {c_out}",
                    t.data.len()
                ));
            }
            Ok(t.data.iter().map(|&x| f64::from(x)).collect())
        };
        let (g, be, m, v) = (
            get("weight")?,
            get("bias")?,
            get("running_mean")?,
            get("running_var")?,
        );
        for c in 0..c_out {
            // Scale computed as the float reference does (f32 sqrt), so folding adds no drift.
            let s = f64::from(g[c] as f32 / ((v[c] as f32) + BN_EPS as f32).sqrt());
            b[c] = be[c] - m[c] * s;
            for row in w.chunks_exact_mut(c_out) {
                row[c] *= s;
            }
        }
    } else if l.has_bias {
        let t = ck
            .get(&format!("{name}.bias"))
            .ok_or(format!("missing `{name}.bias`"))?;
        if t.data.len() != c_out {
            return Err(format!("`{name}.bias` has {} values", t.data.len()));
        }
        b = t.data.iter().map(|&x| f64::from(x)).collect();
    }
    Ok(Folded { w, b })
}

#[allow(clippy::too_many_arguments)]
fn quant_conv(
    ck: &Checkpoint,
    l: &ConvLayer,
    fmt: &ActivationFormat,
    wf: WeightFormat,
    input: TensorQuant,
    in_channel_scale: Option<&[f64]>,
    output: TensorQuant,
    relu: bool,
    s32_out: bool,
) -> Result<QConv, String> {
    // Biases stay well inside i32: below 2^28 (int8: 2^26, the accumulator also bounds the
    // sums), clamped at 2^29 (2^28); 16-bit sums are combined in i64, after the int8 plane
    // sums whose bound the kernels check.
    let (floor_bits, clamp_bits) = if fmt.wide() { (28, 29) } else { (26, 28) };
    if wf.wide() && !fmt.wide() {
        return Err("16-bit weights need 16-bit activations".into());
    }
    let qmax = wf.qmax();
    let bias_unit = if wf.wide() {
        f64::from(trav_spec::quant::w16::BASE)
    } else {
        1.0
    };
    let mut f = fold(ck, l)?;
    let c_in = usize::from(l.c_in);
    let c_out = usize::from(l.c_out);
    if let Some(cs) = in_channel_scale {
        for (i, row) in f.w.chunks_exact_mut(c_out).enumerate() {
            let s = cs.get(i % c_in).copied().unwrap_or(1.0);
            row.iter_mut().for_each(|x| *x *= s);
        }
    }
    let mut weight_scale = vec![0.0f64; c_out];
    let mut col = Vec::with_capacity(f.w.len() / c_out.max(1));
    for c in 0..c_out {
        col.clear();
        col.extend(f.w.chunks_exact(c_out).map(|r| r[c]));
        let maxabs = col.iter().map(|x| x.abs()).fold(0.0f64, f64::max);
        // Large enough that the bias fits well inside i32 even for a dead channel (16-bit
        // weights keep their bias in the high part's scale, `bias_unit` weight codes).
        let floor = f.b[c].abs() / (input.scale * bias_unit * f64::from(1u32 << floor_bits));
        weight_scale[c] = wf.clip.scale(&col, maxabs, floor, qmax);
    }
    let mut weights = vec![0i16; f.w.len()];
    for (q, (i, &x)) in weights.iter_mut().zip(f.w.iter().enumerate()) {
        *q = libm::round(x / weight_scale[i % c_out]).clamp(-qmax, qmax) as i16;
    }
    let bias: Vec<i32> = (0..c_out)
        .map(|c| {
            libm::round(f.b[c] / (input.scale * bias_unit * weight_scale[c]))
                .clamp(-(2f64.powi(clamp_bits)), 2f64.powi(clamp_bits)) as i32
        })
        .collect();
    let requant = (0..c_out)
        .map(|c| quantize_multiplier(input.scale * weight_scale[c] / output.scale))
        .collect();
    let k = l.kind.kernel_volume() as usize;
    let packed = if wf.wide() {
        pack_w16(k, c_in, c_out, &weights)
    } else {
        let w8: Vec<i8> = weights.iter().map(|&w| w as i8).collect();
        pack(k, c_in, c_out, &w8)
    }
    .map_err(|e| format!("packing {}: {e:?}", l.id))?;
    let (output_offset, act_min) = if s32_out {
        (0, -128)
    } else if relu && fmt.wide() {
        // a16 clamps are high bytes: the zero point is a multiple of 256
        (
            output.zero_point,
            (output.zero_point >> 8).clamp(-128, 127) as i8,
        )
    } else if relu {
        (output.zero_point, output.zero_point.clamp(-128, 127) as i8)
    } else {
        (output.zero_point, -128)
    };
    Ok(QConv {
        name: l.id.to_string(),
        layer: *l,
        input_offset: -input.zero_point,
        output_offset,
        act_min,
        act_max: 127,
        requant,
        bias,
        weights,
        packed,
        weight_scale,
    })
}

fn range(r: &Ranges, name: &str) -> Result<Range, String> {
    r.get(name)
        .copied()
        .ok_or(format!("calibration has no range for `{name}`"))
}

/// Quantises `ck` (architecture `config`) with the activation ranges `ranges` and the
/// decision threshold `threshold` (probability).
///
/// # Errors
/// A missing or mis-shaped tensor, a missing range.
#[allow(clippy::type_complexity)]
pub fn plan(
    ck: &Checkpoint,
    config: &MinkUNetConfig,
    ranges: &Ranges,
    threshold: f64,
) -> Result<Plan, String> {
    plan_with_format(
        ck,
        config,
        ranges,
        threshold,
        ActivationFormat::INT8,
        WeightFormat::INT8,
    )
}

/// [`plan`] with the activations in `fmt`: int8, or 16-bit over widened ranges (the
/// network's `activation_bytes` becomes 2), and the weights in `wf` (16-bit weights:
/// `weight_bytes` 2, with 16-bit activations only). The input features and the logit stay
/// int8.
///
/// # Errors
/// As [`plan`], a format other than 8 or 16 bits, 16-bit weights with int8 activations.
#[allow(clippy::type_complexity)]
pub fn plan_with_format(
    ck: &Checkpoint,
    config: &MinkUNetConfig,
    ranges: &Ranges,
    threshold: f64,
    fmt: ActivationFormat,
    wf: WeightFormat,
) -> Result<Plan, String> {
    if !matches!(fmt.bits, 8 | 16) {
        return Err(format!("activations of {} bits: 8 or 16 only", fmt.bits));
    }
    if !matches!(wf.bits, 8 | 16) {
        return Err(format!("weights of {} bits: 8 or 16 only", wf.bits));
    }
    if wf.wide() && !fmt.wide() {
        return Err("16-bit weights need 16-bit activations".into());
    }
    let mut config = *config;
    config.activation_bytes = if fmt.wide() { 2 } else { 1 };
    config.weight_bytes = if wf.wide() { 2 } else { 1 };
    let config = &config;
    if config.in_channels != 2 {
        return Err(format!(
            "the integer engine takes 2 input channels, the model {}",
            config.in_channels
        ));
    }
    let add_shift = if fmt.wide() {
        trav_spec::quant::a16::ADD_LEFT_SHIFT
    } else {
        ADD_LEFT_SHIFT
    };
    let layers: Vec<ConvLayer> = config.conv_layers().collect();
    let mut convs = Vec::with_capacity(layers.len());
    let mut adds = Vec::new();
    let mut concats = Vec::new();
    let mut it = layers.iter().peekable();
    let mut next = |want: &dyn Fn(LayerId) -> bool| -> Result<ConvLayer, String> {
        match it.next() {
            Some(l) if want(l.id) => Ok(*l),
            Some(l) => Err(format!("unexpected layer {} in the walk", l.id)),
            None => Err("ran out of layers".into()),
        }
    };
    // Input: per-channel scales with a common zero point (-128 when both ranges are
    // non-negative, else 0 and symmetric), folded into the stem.
    let r0 = range(ranges, "input.0")?;
    let r1 = range(ranges, "input.1")?;
    let nonneg = r0.lo >= 0.0 && r1.lo >= 0.0;
    let (in_zp, cs) = if nonneg {
        (-128, [r0.hi.max(1e-6) / 255.0, r1.hi.max(1e-6) / 255.0])
    } else {
        (
            0,
            [
                r0.lo.abs().max(r0.hi).max(1e-6) / 127.0,
                r1.lo.abs().max(r1.hi).max(1e-6) / 127.0,
            ],
        )
    };
    let input = TensorQuant {
        scale: 1.0,
        zero_point: in_zp,
    };
    let l = next(&|id| id == LayerId::Stem)?;
    let out = fmt.relu(range(ranges, "conv0p1s1")?);
    convs.push(quant_conv(
        ck,
        &l,
        &fmt,
        wf,
        input,
        Some(&cs),
        out,
        true,
        false,
    )?);
    let mut skips = vec![out];
    let stage = |stage_no: u8,
                 mut x: TensorQuant,
                 next: &mut dyn FnMut(&dyn Fn(LayerId) -> bool) -> Result<ConvLayer, String>,
                 convs: &mut Vec<QConv>,
                 adds: &mut Vec<QAdd>|
     -> Result<TensorQuant, String> {
        let n = config
            .layers
            .get(usize::from(stage_no - 1))
            .copied()
            .unwrap_or(0);
        for block in 0..n {
            let l1 = next(&|id| {
                id == LayerId::BlockConv {
                    stage: stage_no,
                    block,
                    conv: 1,
                }
            })?;
            let h1 = fmt.relu(range(ranges, &l1.id.to_string())?);
            convs.push(quant_conv(ck, &l1, &fmt, wf, x, None, h1, true, false)?);
            let l2 = next(&|id| {
                id == LayerId::BlockConv {
                    stage: stage_no,
                    block,
                    conv: 2,
                }
            })?;
            let h2 = fmt.signed(range(ranges, &l2.id.to_string())?);
            convs.push(quant_conv(ck, &l2, &fmt, wf, h1, None, h2, false, false)?);
            let needs_ds = block == 0 && l1.c_in != l1.c_out;
            let res = if needs_ds {
                let ld = next(&|id| {
                    id == LayerId::BlockDownsample {
                        stage: stage_no,
                        block,
                    }
                })?;
                let r = fmt.signed(range(ranges, &ld.id.to_string())?);
                convs.push(quant_conv(ck, &ld, &fmt, wf, x, None, r, false, false)?);
                r
            } else {
                x
            };
            let name = format!("block{stage_no}.{block}");
            let o = fmt.relu(range(ranges, &name)?);
            let twice = 2.0 * h2.scale.max(res.scale);
            adds.push(QAdd {
                name,
                a_offset: -h2.zero_point,
                a_requant: quantize_multiplier(h2.scale / twice),
                b_offset: -res.zero_point,
                b_requant: quantize_multiplier(res.scale / twice),
                left_shift: add_shift,
                out_requant: quantize_multiplier(twice / (f64::from(1u32 << add_shift) * o.scale)),
                output_offset: o.zero_point,
            });
            x = o;
        }
        Ok(x)
    };
    for s in 1..=4u8 {
        let prev = *skips.last().ok_or("no skip")?;
        let l = next(&|id| id == LayerId::Down(s))?;
        let d = fmt.relu(range(ranges, &l.id.to_string())?);
        convs.push(quant_conv(ck, &l, &fmt, wf, prev, None, d, true, false)?);
        let x = stage(s, d, &mut next, &mut convs, &mut adds)?;
        skips.push(x);
    }
    let mut x = skips.pop().ok_or("no encoder output")?;
    for s in 4..=7u8 {
        let l = next(&|id| id == LayerId::Up(s))?;
        let up = fmt.relu(range(ranges, &l.id.to_string())?);
        convs.push(quant_conv(ck, &l, &fmt, wf, x, None, up, true, false)?);
        let skip = skips.pop().ok_or("no skip")?;
        let cat = TensorQuant {
            scale: up.scale.max(skip.scale),
            zero_point: fmt.min_code(),
        };
        concats.push(QConcat {
            a_offset: -up.zero_point,
            a_requant: quantize_multiplier(up.scale / cat.scale),
            b_offset: -skip.zero_point,
            b_requant: quantize_multiplier(skip.scale / cat.scale),
            output_offset: cat.zero_point,
        });
        x = stage(s + 1, cat, &mut next, &mut convs, &mut adds)?;
    }
    let l = next(&|id| id == LayerId::Final)?;
    if !matches!(l.kind, ConvKind::Submanifold { size: 1 }) {
        return Err("final is not a 1x1 convolution".into());
    }
    let lr = range(ranges, "final")?;
    let lr = Range {
        lo: lr.lo.max(-LOGIT_CLAMP),
        hi: lr.hi.min(LOGIT_CLAMP),
    };
    let logit = TensorQuant::signed(lr);
    let fc = quant_conv(ck, &l, &fmt, wf, x, None, logit, false, true)?;
    let logit_requant = fc
        .weight_scale
        .iter()
        .map(|&sw| quantize_multiplier(x.scale * sw / logit.scale))
        .collect();
    let logit_acc_scale = x.scale * fc.weight_scale.first().copied().unwrap_or(0.0);
    convs.push(fc);
    let thr = if threshold.is_finite() {
        threshold.clamp(0.0, 1.0)
    } else {
        0.5
    };
    Ok(Plan {
        config: *config,
        input_inv_scale: [(1.0 / cs[0]) as f32, (1.0 / cs[1]) as f32],
        input_zero_point: in_zp,
        convs,
        adds,
        concats,
        logit_requant,
        logit_zero_point: logit.zero_point,
        logit_scale: logit.scale,
        sigmoid_lut: build_sigmoid_lut(logit.scale, logit.zero_point),
        threshold_u8: prob_threshold_u8(thr),
        logit_acc_scale,
        threshold_acc: logit_acc_threshold(thr, logit_acc_scale),
        threshold: thr,
    })
}

/// The calibration and model-card files stored beside a model `M.safetensors` / `M.pth`:
/// `M.calib.json` and `M.json`.
pub fn sidecars(model: &std::path::Path) -> (std::path::PathBuf, std::path::PathBuf) {
    let stem = model.with_extension("");
    let mut calib = stem.clone().into_os_string();
    calib.push(".calib.json");
    let mut card = stem.into_os_string();
    card.push(".json");
    (calib.into(), card.into())
}

/// Whether `path` names a model card (`*.json`, not a `*.calib.json` calibration): a card
/// can be named in place of its weights (its `weights` and `calibration` fields name the
/// files beside it).
pub fn is_card(path: &std::path::Path) -> bool {
    path.extension().is_some_and(|e| e == "json")
        && !path
            .file_name()
            .is_some_and(|n| n.to_string_lossy().ends_with(".calib.json"))
}

/// The decision threshold recorded in a model card (`{"threshold": t}`), 0.5 without one.
pub fn card_threshold(card: Option<&serde_json::Value>) -> f64 {
    card.and_then(|c| c.get("threshold"))
        .and_then(serde_json::Value::as_f64)
        .unwrap_or(0.5)
}
