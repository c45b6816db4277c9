//! The float (f32) MinkUNet forward pass with MinkowskiEngine semantics, for any
//! [`MinkUNetConfig`] of the family.
//!
//! Topology of MinkowskiEngine's `examples/minkunet.py` (REFERENCE section 3): stem k5, four
//! encoder stages (k2 s2 down-sampling + BasicBlocks), four decoder stages (transposed k2 s2,
//! concatenation decoder-first, BasicBlocks), final k1 with bias. Sparse convolutions are
//! gather-GEMM per kernel offset, summed in ascending kernel-offset order; single-threaded, so
//! the result bits do not depend on a thread count. This module validates weight shapes; it
//! does not read files.

use super::gemm::gemm_acc;
use super::geometry::{Geometry, Table, level_of_stride};
use anyhow::{Result, anyhow, bail, ensure};
use std::collections::BTreeMap;
use trav_core::model::{ConvKind, ConvLayer, LayerId, MinkUNetConfig};
use trav_weights_gen::Checkpoint;

/// BatchNorm epsilon of MinkowskiEngine's `MinkowskiBatchNorm` (PyTorch's default).
pub const BN_EPS: f32 = 1e-5;

/// One convolution's weights, with its BN folded to a per-channel scale and shift.
#[derive(Clone, Debug)]
pub struct ConvWeights {
    /// The layer.
    pub layer: ConvLayer,
    /// Kernel `[K][C_in][C_out]`.
    pub kernel: Vec<f32>,
    /// BN as `y = x * scale + shift` (`scale = w / sqrt(var + eps)`, `shift = b - mean *
    /// scale`), or the bias of `final` with `scale = 1`.
    pub scale: Vec<f32>,
    /// See `scale`.
    pub shift: Vec<f32>,
}

/// A MinkUNet with float weights.
#[derive(Clone, Debug)]
pub struct FloatModel {
    /// The architecture.
    pub config: MinkUNetConfig,
    /// Weights by layer name (`conv0p1s1`, `block1.0.conv1`, ...).
    pub convs: BTreeMap<String, ConvWeights>,
}

/// A dense feature matrix, row-major `[n][c]`.
#[derive(Clone, Debug, PartialEq)]
pub struct Features {
    /// Rows (voxels).
    pub n: usize,
    /// Channels.
    pub c: usize,
    /// `n * c` values.
    pub data: Vec<f32>,
}

impl Features {
    /// Zeros.
    pub fn zeros(n: usize, c: usize) -> Self {
        Self {
            n,
            c,
            data: vec![0.0; n * c],
        }
    }

    fn relu(mut self) -> Self {
        for v in &mut self.data {
            *v = v.max(0.0);
        }
        self
    }

    /// `cat(self, other)` along channels (MinkowskiEngine's `ME.cat`: self first).
    fn cat(&self, other: &Features) -> Result<Self> {
        ensure!(self.n == other.n, "cat of {} and {} rows", self.n, other.n);
        let c = self.c + other.c;
        let mut data = Vec::with_capacity(self.n * c);
        for (a, b) in self
            .data
            .chunks_exact(self.c.max(1))
            .zip(other.data.chunks_exact(other.c.max(1)))
        {
            data.extend_from_slice(a);
            data.extend_from_slice(b);
        }
        Ok(Self { n: self.n, c, data })
    }
}

/// What the forward pass returns.
#[derive(Clone, Debug)]
pub struct Output {
    /// Per level-0 voxel logits, `[n_voxels][out_channels]`.
    pub logits: Features,
    /// `sigmoid(logits)`.
    pub probs: Vec<f32>,
    /// Per-layer outputs (after BN, before ReLU and residual) by layer name, when asked for.
    pub dumps: BTreeMap<String, Features>,
}

fn tensor<'c>(
    ck: &'c Checkpoint,
    key: &str,
    shape: &[usize],
    problems: &mut Vec<String>,
) -> Option<&'c [f32]> {
    match ck.get(key) {
        None => {
            problems.push(format!("missing key `{key}` (expected shape {shape:?})"));
            None
        }
        Some(t) if t.shape != shape || !t.is_consistent() => {
            problems.push(format!(
                "key `{key}` has shape {:?}, expected {shape:?}",
                t.shape
            ));
            None
        }
        Some(t) => Some(&t.data),
    }
}

impl FloatModel {
    /// Takes the weights of `config` from `ck` (MinkowskiEngine state-dict keys).
    ///
    /// # Errors
    /// One error naming every missing or mis-shaped key. Extra keys are ignored (the
    /// checkpoint validator in `trav_weights_gen` reports them).
    pub fn from_checkpoint(config: MinkUNetConfig, ck: &Checkpoint) -> Result<Self> {
        let mut problems = Vec::new();
        let mut convs = BTreeMap::new();
        for layer in config.conv_layers() {
            let name = layer.id.to_string();
            let (shape, rank) = layer.kernel_shape();
            let shape: Vec<usize> = shape.iter().take(rank).map(|&s| s as usize).collect();
            let kernel =
                tensor(ck, &format!("{name}.kernel"), &shape, &mut problems).map(<[f32]>::to_vec);
            let c = usize::from(layer.c_out);
            let (scale, shift) = if layer.has_bn {
                let mut bn = String::new();
                let _ = layer.id.fmt_bn(&mut bn);
                let w = tensor(ck, &format!("{bn}.bn.weight"), &[c], &mut problems);
                let b = tensor(ck, &format!("{bn}.bn.bias"), &[c], &mut problems);
                let m = tensor(ck, &format!("{bn}.bn.running_mean"), &[c], &mut problems);
                let v = tensor(ck, &format!("{bn}.bn.running_var"), &[c], &mut problems);
                match (w, b, m, v) {
                    (Some(w), Some(b), Some(m), Some(v)) => {
                        let scale: Vec<f32> = w
                            .iter()
                            .zip(v)
                            .map(|(&w, &v)| w / (v + BN_EPS).sqrt())
                            .collect();
                        let shift = b
                            .iter()
                            .zip(m)
                            .zip(&scale)
                            .map(|((&b, &m), &s)| b - m * s)
                            .collect();
                        (scale, shift)
                    }
                    _ => (Vec::new(), Vec::new()),
                }
            } else if layer.has_bias {
                let b = tensor(ck, &format!("{name}.bias"), &[1, c], &mut problems);
                (vec![1.0; c], b.map(<[f32]>::to_vec).unwrap_or_default())
            } else {
                (vec![1.0; c], vec![0.0; c])
            };
            if let Some(kernel) = kernel {
                convs.insert(
                    name,
                    ConvWeights {
                        layer,
                        kernel,
                        scale,
                        shift,
                    },
                );
            }
        }
        if !problems.is_empty() {
            bail!(
                "checkpoint does not fit {}: {}",
                config.family_name().unwrap_or("the configuration"),
                problems.join("; ")
            );
        }
        Ok(Self { config, convs })
    }

    fn conv(&self, id: LayerId) -> Result<&ConvWeights> {
        let name = id.to_string();
        self.convs
            .get(&name)
            .ok_or_else(|| anyhow!("no weights for layer `{name}`"))
    }

    /// Runs the network on level-0 voxel features `feats` (`[n_voxels][in_channels]`).
    ///
    /// # Errors
    /// Shape mismatches between features, geometry and weights.
    pub fn forward(&self, geom: &Geometry, feats: &Features, dump: bool) -> Result<Output> {
        let cfg = &self.config;
        ensure!(
            feats.n == geom.len(0),
            "features for {} voxels, geometry has {}",
            feats.n,
            geom.len(0)
        );
        ensure!(
            feats.c == usize::from(cfg.in_channels),
            "{} feature channels, model takes {}",
            feats.c,
            cfg.in_channels
        );
        let mut run = Run {
            geom,
            dumps: BTreeMap::new(),
            dump,
        };
        let out = run.conv_bn(self.conv(LayerId::Stem)?, feats)?.relu();
        let mut skips = vec![out];
        // Encoder.
        for s in 1..=4u8 {
            let prev = skips.last().ok_or_else(|| anyhow!("no skip"))?;
            let x = run.conv_bn(self.conv(LayerId::Down(s))?, prev)?.relu();
            let x = self.stage(&mut run, s, x)?;
            skips.push(x);
        }
        // Decoder: convtr{s} on the previous output, cat with the skip of the finer level.
        let mut x = skips.pop().ok_or_else(|| anyhow!("no encoder output"))?;
        for s in 4..=7u8 {
            let up = run.conv_bn(self.conv(LayerId::Up(s))?, &x)?.relu();
            let skip = skips
                .pop()
                .ok_or_else(|| anyhow!("no skip for stage {}", s + 1))?;
            x = self.stage(&mut run, s + 1, up.cat(&skip)?)?;
        }
        let logits = run.conv_bn(self.conv(LayerId::Final)?, &x)?;
        let probs = logits.data.iter().map(|&z| sigmoid(z)).collect();
        Ok(Output {
            logits,
            probs,
            dumps: run.dumps,
        })
    }

    fn stage(&self, run: &mut Run<'_>, stage: u8, mut x: Features) -> Result<Features> {
        let n_blocks = self
            .config
            .layers
            .get(usize::from(stage - 1))
            .copied()
            .unwrap_or(0);
        for block in 0..n_blocks {
            let c1 = self.conv(LayerId::BlockConv {
                stage,
                block,
                conv: 1,
            })?;
            let c2 = self.conv(LayerId::BlockConv {
                stage,
                block,
                conv: 2,
            })?;
            let h = run.conv_bn(c1, &x)?.relu();
            let mut h = run.conv_bn(c2, &h)?;
            let ds_name = LayerId::BlockDownsample { stage, block }.to_string();
            let residual = match self.convs.get(&ds_name) {
                Some(ds) => run.conv_bn(ds, &x)?,
                None => x,
            };
            ensure!(
                residual.data.len() == h.data.len(),
                "residual shape in stage {stage} block {block}"
            );
            for (a, b) in h.data.iter_mut().zip(&residual.data) {
                *a += *b;
            }
            x = h.relu();
        }
        Ok(x)
    }
}

fn sigmoid(z: f32) -> f32 {
    1.0 / (1.0 + (-z).exp())
}

struct Run<'g> {
    geom: &'g Geometry,
    dumps: BTreeMap<String, Features>,
    dump: bool,
}

impl Run<'_> {
    /// Convolution + BN (or bias) of `w` on `x`.
    fn conv_bn(&mut self, w: &ConvWeights, x: &Features) -> Result<Features> {
        let l = &w.layer;
        let (c_in, c_out) = (usize::from(l.c_in), usize::from(l.c_out));
        ensure!(
            x.c == c_in,
            "layer {} takes {} channels, got {}",
            l.id,
            c_in,
            x.c
        );
        let level = level_of_stride(l.stride_in);
        let mut y = match l.kind {
            ConvKind::Submanifold { size: 1 } => {
                let mut y = Features::zeros(x.n, c_out);
                gemm_acc(x.n, c_in, c_out, &x.data, &w.kernel, &mut y.data);
                y
            }
            ConvKind::Submanifold { size } => {
                let t = match size {
                    5 if level == 0 => &self.geom.k5,
                    3 => self
                        .geom
                        .k3
                        .get(level)
                        .ok_or_else(|| anyhow!("no k3 at level {level}"))?,
                    _ => bail!("no kernel map for size {size} at level {level}"),
                };
                sparse_conv(t, x, &w.kernel, c_in, c_out)?
            }
            ConvKind::Down2 => {
                let t = self
                    .geom
                    .down
                    .get(level)
                    .ok_or_else(|| anyhow!("no down map at level {level}"))?;
                sparse_conv(t, x, &w.kernel, c_in, c_out)?
            }
            ConvKind::Up2 => {
                let t = level
                    .checked_sub(1)
                    .and_then(|f| self.geom.up.get(f))
                    .ok_or_else(|| anyhow!("no up map from level {level}"))?;
                sparse_conv(t, x, &w.kernel, c_in, c_out)?
            }
        };
        for row in y.data.chunks_exact_mut(c_out.max(1)) {
            for ((v, &s), &b) in row.iter_mut().zip(&w.scale).zip(&w.shift) {
                *v = *v * s + b;
            }
        }
        if self.dump {
            self.dumps.insert(l.id.to_string(), y.clone());
        }
        Ok(y)
    }
}

/// Gather-GEMM sparse convolution over a kernel map: for every kernel offset `j` in
/// ascending order, gather the input rows of its pairs, multiply by `W[j]` and add into the
/// output rows.
///
/// # Errors
/// When the input rows or the kernel do not match the table.
pub fn sparse_conv(
    t: &Table,
    x: &Features,
    kernel: &[f32],
    c_in: usize,
    c_out: usize,
) -> Result<Features> {
    let k = t.k as usize;
    ensure!(
        kernel.len() == k * c_in * c_out,
        "kernel has {} values, table needs {}",
        kernel.len(),
        k * c_in * c_out
    );
    ensure!(x.c == c_in, "input channels");
    let mut y = Features::zeros(t.n_out as usize, c_out);
    let mut a = Vec::new();
    let mut c = Vec::new();
    for (j, (outs, ins)) in t.out_idx.iter().zip(&t.in_idx).enumerate() {
        let p = outs.len();
        if p == 0 {
            continue;
        }
        a.clear();
        for &i in ins {
            let row = x
                .data
                .get(i as usize * c_in..(i as usize + 1) * c_in)
                .ok_or_else(|| anyhow!("input index {i} out of range"))?;
            a.extend_from_slice(row);
        }
        c.clear();
        c.resize(p * c_out, 0.0);
        gemm_acc(
            p,
            c_in,
            c_out,
            &a,
            &kernel[j * c_in * c_out..(j + 1) * c_in * c_out],
            &mut c,
        );
        for (&o, src) in outs.iter().zip(c.chunks_exact(c_out)) {
            let dst = y
                .data
                .get_mut(o as usize * c_out..(o as usize + 1) * c_out)
                .ok_or_else(|| anyhow!("output index {o} out of range"))?;
            for (d, s) in dst.iter_mut().zip(src) {
                *d += *s;
            }
        }
    }
    Ok(y)
}

/// Multiply-accumulates of one forward pass of `config` on `geom`: the sum over every
/// convolution of (kernel-map pairs) x C_in x C_out, k1 convolutions counting one pair per
/// voxel.
pub fn macs(config: &MinkUNetConfig, geom: &Geometry) -> u64 {
    config
        .conv_layers()
        .map(|l| {
            let level = level_of_stride(l.stride_in);
            let pairs = match l.kind {
                ConvKind::Submanifold { size: 1 } => geom.len(level) as u64,
                ConvKind::Submanifold { size: 5 } => geom.k5.pairs(),
                ConvKind::Submanifold { .. } => geom.k3.get(level).map_or(0, Table::pairs),
                ConvKind::Down2 => geom.down.get(level).map_or(0, Table::pairs),
                ConvKind::Up2 => level
                    .checked_sub(1)
                    .and_then(|f| geom.up.get(f))
                    .map_or(0, Table::pairs),
            };
            pairs * u64::from(l.c_in) * u64::from(l.c_out)
        })
        .sum()
}

/// Slices per-voxel values back to points: point `i` gets `voxel_values[point_to_voxel[i]]`,
/// NaN where the point has no voxel.
pub fn slice_to_points(voxel_values: &[f32], point_to_voxel: &[u32]) -> Vec<f32> {
    point_to_voxel
        .iter()
        .map(|&v| voxel_values.get(v as usize).copied().unwrap_or(f32::NAN))
        .collect()
}
