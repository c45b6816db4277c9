//! MinkUNet architecture descriptions with MinkowskiEngine's layer names.
//!
//! Mirrors `examples/minkunet.py` and `examples/resnet.py` of MinkowskiEngine 0.5.4 with
//! `BasicBlock` (expansion 1). [`MinkUNetConfig::conv_layers`] yields every convolution in
//! state-dict order; [`LayerId`]'s `Display` writes the state-dict key prefix
//! (`block2.0.downsample.0`, `convtr4p16s2`, ...), so weight loaders and the forward pass
//! agree on names without strings being stored here.

use core::fmt;

/// One MinkUNet architecture: `BasicBlock`, residual stages of `layers[i]` blocks with
/// `planes[i]` channels, a stem of `init_dim` channels.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct MinkUNetConfig {
    /// Blocks per stage: encoder 1-4 then decoder 5-8.
    pub layers: [u8; 8],
    /// Output channels per stage.
    pub planes: [u16; 8],
    /// Channels of the stem convolution.
    pub init_dim: u16,
    /// Input feature channels (2 for `(n_z, Z)`).
    pub in_channels: u16,
    /// Output channels (1: the traversability logit).
    pub out_channels: u16,
    /// Bytes per stored activation of the integer network: 1 (int8) or 2 (16-bit, stored as
    /// two int8 planes: [`crate::quant::a16`]). The workspace sizes its activation buffers by
    /// it; the float network and the weight loaders ignore it.
    pub activation_bytes: u8,
    /// Bytes per weight of the integer network: 1 (int8) or 2 (16-bit, with 16-bit
    /// activations only: [`crate::quant::w16`]). The packed weights of every convolution are
    /// then twice as long ([`crate::layout::packed_conv_len_w16`]).
    pub weight_bytes: u8,
}

const PLANES_A14: [u16; 8] = [32, 64, 128, 256, 128, 128, 96, 96];
const PLANES_B14: [u16; 8] = [32, 64, 128, 256, 128, 128, 128, 128];
const PLANES_C14: [u16; 8] = [32, 64, 128, 256, 192, 192, 128, 128];
const PLANES_A34: [u16; 8] = [32, 64, 128, 256, 256, 128, 64, 64];
const PLANES_B34: [u16; 8] = [32, 64, 128, 256, 256, 128, 64, 32];
const PLANES_C34: [u16; 8] = [32, 64, 128, 256, 256, 128, 96, 96];
const LAYERS_14: [u8; 8] = [1; 8];
const LAYERS_18: [u8; 8] = [2; 8];
const LAYERS_34: [u8; 8] = [2, 3, 4, 6, 2, 2, 2, 2];

impl MinkUNetConfig {
    const fn make(layers: [u8; 8], planes: [u16; 8]) -> Self {
        Self {
            layers,
            planes,
            init_dim: 32,
            in_channels: 2,
            out_channels: 1,
            activation_bytes: 1,
            weight_bytes: 1,
        }
    }

    /// MinkUNet34C, the paper's network.
    pub const MINKUNET34C: Self = Self::make(LAYERS_34, PLANES_C34);

    /// Every named member of MinkowskiEngine's example family with `BasicBlock`, with the
    /// paper's 2 input and 1 output channels.
    pub const FAMILY: [(&'static str, Self); 11] = [
        ("MinkUNet14", Self::make(LAYERS_14, PLANES_C34)),
        ("MinkUNet14A", Self::make(LAYERS_14, PLANES_A14)),
        ("MinkUNet14B", Self::make(LAYERS_14, PLANES_B14)),
        ("MinkUNet14C", Self::make(LAYERS_14, PLANES_C14)),
        ("MinkUNet18", Self::make(LAYERS_18, PLANES_C34)),
        ("MinkUNet18A", Self::make(LAYERS_18, PLANES_A14)),
        ("MinkUNet18B", Self::make(LAYERS_18, PLANES_B14)),
        ("MinkUNet34", Self::make(LAYERS_34, PLANES_C34)),
        ("MinkUNet34A", Self::make(LAYERS_34, PLANES_A34)),
        ("MinkUNet34B", Self::make(LAYERS_34, PLANES_B34)),
        ("MinkUNet34C", Self::MINKUNET34C),
    ];

    /// The family member of this name (`"MinkUNet34C"`, ...), with 2 in and 1 out channels.
    pub fn by_name(name: &str) -> Option<Self> {
        Self::FAMILY
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(_, c)| *c)
    }

    /// The family name of this configuration, if it is one of [`Self::FAMILY`] up to the
    /// input and output channel counts.
    pub fn family_name(&self) -> Option<&'static str> {
        Self::FAMILY
            .iter()
            .find(|(_, c)| {
                c.layers == self.layers && c.planes == self.planes && c.init_dim == self.init_dim
            })
            .map(|(n, _)| *n)
    }

    /// Channels entering each decoder stage's first block (after concatenation):
    /// `planes[4 + i] + skip channels` for `i` in 0..4.
    const fn decoder_in(&self, i: usize) -> u16 {
        let [p0, p1, p2, _, p4, p5, p6, p7] = self.planes;
        let (up, skip) = match i {
            0 => (p4, p2),
            1 => (p5, p1),
            2 => (p6, p0),
            _ => (p7, self.init_dim),
        };
        up.saturating_add(skip)
    }

    /// Number of convolutions (63 for MinkUNet34C).
    pub fn conv_count(&self) -> usize {
        self.conv_layers().count()
    }

    /// Every convolution, in MinkowskiEngine's state-dict order.
    pub fn conv_layers(&self) -> ConvLayers {
        ConvLayers {
            cfg: *self,
            state: Cursor::Stem,
        }
    }

    /// Number of learnable parameters as PyTorch's `model.parameters()` counts them:
    /// convolution kernels, the final bias, and BN weight and bias (running statistics are
    /// buffers, not parameters).
    pub fn parameter_count(&self) -> u64 {
        self.conv_layers()
            .map(|l| {
                let k = u64::from(l.kind.kernel_volume());
                let w = k * u64::from(l.c_in) * u64::from(l.c_out);
                let bn = if l.has_bn { 2 * u64::from(l.c_out) } else { 0 };
                let bias = if l.has_bias { u64::from(l.c_out) } else { 0 };
                w + bn + bias
            })
            .sum()
    }
}

/// What a convolution does to coordinates.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum ConvKind {
    /// Sub-manifold, stride 1, odd kernel size `n` (5, 3 or 1): output coordinates are the
    /// input coordinates.
    Submanifold {
        /// Kernel size per axis.
        size: u8,
    },
    /// Kernel 2, stride 2 down-sampling.
    Down2,
    /// Transposed kernel 2, stride 2 up-sampling onto the cached finer coordinate set.
    Up2,
}

impl ConvKind {
    /// Kernel volume `K` (125, 27, 8 or 1).
    pub const fn kernel_volume(&self) -> u32 {
        match self {
            Self::Submanifold { size } => {
                let s = *size as u32;
                s * s * s
            }
            Self::Down2 | Self::Up2 => 8,
        }
    }
}

/// Which convolution of the network, in MinkowskiEngine's naming.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum LayerId {
    /// `conv0p1s1` (k5), BN `bn0`.
    Stem,
    /// `conv{s}p{2^(s-1)}s2` for encoder stage `s` in 1..=4, BN `bn{s}`.
    Down(u8),
    /// `block{stage}.{block}.conv{conv}`, `stage` in 1..=8, `conv` in 1..=2, BN `norm{conv}`.
    BlockConv {
        /// Stage, 1..=8.
        stage: u8,
        /// Block index inside the stage.
        block: u8,
        /// 1 or 2.
        conv: u8,
    },
    /// `block{stage}.{block}.downsample.0` (k1), BN `downsample.1`.
    BlockDownsample {
        /// Stage, 1..=8.
        stage: u8,
        /// Block index inside the stage (always 0 in MinkUNet).
        block: u8,
    },
    /// `convtr{s}p{2^(8-s)}s2` for decoder stage `s` in 4..=7, BN `bntr{s}`.
    Up(u8),
    /// `final` (k1 with bias, no BN).
    Final,
}

impl LayerId {
    /// Writes the state-dict key prefix of this layer's BN (`bn0`, `block1.0.norm2`,
    /// `block2.0.downsample.1`, ...); `final` has none and writes nothing.
    pub fn fmt_bn(&self, f: &mut dyn fmt::Write) -> fmt::Result {
        match *self {
            Self::Stem => f.write_str("bn0"),
            Self::Down(s) => write!(f, "bn{s}"),
            Self::BlockConv { stage, block, conv } => write!(f, "block{stage}.{block}.norm{conv}"),
            Self::BlockDownsample { stage, block } => {
                write!(f, "block{stage}.{block}.downsample.1")
            }
            Self::Up(s) => write!(f, "bntr{s}"),
            Self::Final => Ok(()),
        }
    }
}

impl fmt::Display for LayerId {
    /// The state-dict key prefix of the convolution (append `.kernel`, or `.bias` for final).
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Self::Stem => f.write_str("conv0p1s1"),
            Self::Down(s) => write!(f, "conv{s}p{}s2", 1u32 << (s.saturating_sub(1) & 7)),
            Self::BlockConv { stage, block, conv } => write!(f, "block{stage}.{block}.conv{conv}"),
            Self::BlockDownsample { stage, block } => {
                write!(f, "block{stage}.{block}.downsample.0")
            }
            Self::Up(s) => write!(f, "convtr{s}p{}s2", 1u32 << (8u8.saturating_sub(s) & 7)),
            Self::Final => f.write_str("final"),
        }
    }
}

/// One convolution of the network.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct ConvLayer {
    /// Its name.
    pub id: LayerId,
    /// Its geometry.
    pub kind: ConvKind,
    /// Input channels.
    pub c_in: u16,
    /// Output channels.
    pub c_out: u16,
    /// Followed by a BatchNorm.
    pub has_bn: bool,
    /// Has a bias (`final` only).
    pub has_bias: bool,
    /// Tensor stride of the layer's input (1, 2, 4, 8 or 16).
    pub stride_in: u8,
}

impl ConvLayer {
    /// Kernel tensor shape as MinkowskiEngine stores it: `[K, C_in, C_out]`, or
    /// `[C_in, C_out]` (leading 1 elided) when `K == 1`.
    pub fn kernel_shape(&self) -> ([u32; 3], usize) {
        let k = self.kind.kernel_volume();
        if k == 1 {
            ([u32::from(self.c_in), u32::from(self.c_out), 0], 2)
        } else {
            ([k, u32::from(self.c_in), u32::from(self.c_out)], 3)
        }
    }
}

#[derive(Clone, Copy, Debug)]
enum Cursor {
    Stem,
    Down(u8),
    Block { stage: u8, block: u8, conv: u8 },
    Up(u8),
    Final,
    Done,
}

/// Iterator over a configuration's convolutions, see [`MinkUNetConfig::conv_layers`].
#[derive(Clone, Debug)]
pub struct ConvLayers {
    cfg: MinkUNetConfig,
    state: Cursor,
}

impl ConvLayers {
    fn stage_planes(&self, stage: u8) -> u16 {
        self.cfg
            .planes
            .get(usize::from(stage.saturating_sub(1)))
            .copied()
            .unwrap_or(0)
    }

    fn stage_layers(&self, stage: u8) -> u8 {
        self.cfg
            .layers
            .get(usize::from(stage.saturating_sub(1)))
            .copied()
            .unwrap_or(0)
    }

    /// Channels entering the first block of `stage`.
    fn stage_in(&self, stage: u8) -> u16 {
        match stage {
            1 => self.cfg.init_dim,
            2..=4 => self.stage_planes(stage - 1),
            5..=8 => self.cfg.decoder_in(usize::from(stage - 5)),
            _ => 0,
        }
    }

    /// Tensor stride inside `stage`.
    fn stage_stride(stage: u8) -> u8 {
        match stage {
            1 | 7 => 2,
            2 | 6 => 4,
            3 | 5 => 8,
            4 => 16,
            _ => 1,
        }
    }

    /// Channels of the tensor entering a `Down(s)` convolution (its output keeps them).
    fn down_channels(&self, s: u8) -> u16 {
        if s == 1 {
            self.cfg.init_dim
        } else {
            self.stage_planes(s - 1)
        }
    }

    /// After the blocks of `stage`, where the walk goes next.
    fn after_stage(stage: u8) -> Cursor {
        match stage {
            1..=3 => Cursor::Down(stage + 1),
            4..=7 => Cursor::Up(stage),
            _ => Cursor::Final,
        }
    }

    fn first_block(stage: u8) -> Cursor {
        Cursor::Block {
            stage,
            block: 0,
            conv: 1,
        }
    }
}

impl Iterator for ConvLayers {
    type Item = ConvLayer;

    fn next(&mut self) -> Option<ConvLayer> {
        let cfg = self.cfg;
        match self.state {
            Cursor::Stem => {
                self.state = Cursor::Down(1);
                Some(ConvLayer {
                    id: LayerId::Stem,
                    kind: ConvKind::Submanifold { size: 5 },
                    c_in: cfg.in_channels,
                    c_out: cfg.init_dim,
                    has_bn: true,
                    has_bias: false,
                    stride_in: 1,
                })
            }
            Cursor::Down(s) => {
                self.state = Self::first_block(s);
                let c = self.down_channels(s);
                Some(ConvLayer {
                    id: LayerId::Down(s),
                    kind: ConvKind::Down2,
                    c_in: c,
                    c_out: c,
                    has_bn: true,
                    has_bias: false,
                    stride_in: 1u8 << (s - 1),
                })
            }
            Cursor::Block { stage, block, conv } => {
                let planes = self.stage_planes(stage);
                let c_in_block = if block == 0 {
                    self.stage_in(stage)
                } else {
                    planes
                };
                let stride = Self::stage_stride(stage);
                let n_blocks = self.stage_layers(stage);
                let needs_ds = block == 0 && c_in_block != planes;
                // Where the walk goes after this block's last convolution.
                let after_block = if block + 1 < n_blocks {
                    Cursor::Block {
                        stage,
                        block: block + 1,
                        conv: 1,
                    }
                } else {
                    Self::after_stage(stage)
                };
                // Order inside a block: conv1, (norm1), conv2, (norm2), downsample.0/1.
                let (layer, next) = match conv {
                    1 => (
                        ConvLayer {
                            id: LayerId::BlockConv {
                                stage,
                                block,
                                conv: 1,
                            },
                            kind: ConvKind::Submanifold { size: 3 },
                            c_in: c_in_block,
                            c_out: planes,
                            has_bn: true,
                            has_bias: false,
                            stride_in: stride,
                        },
                        Cursor::Block {
                            stage,
                            block,
                            conv: 2,
                        },
                    ),
                    2 => {
                        let next = if needs_ds {
                            Cursor::Block {
                                stage,
                                block,
                                conv: 3,
                            }
                        } else {
                            after_block
                        };
                        (
                            ConvLayer {
                                id: LayerId::BlockConv {
                                    stage,
                                    block,
                                    conv: 2,
                                },
                                kind: ConvKind::Submanifold { size: 3 },
                                c_in: planes,
                                c_out: planes,
                                has_bn: true,
                                has_bias: false,
                                stride_in: stride,
                            },
                            next,
                        )
                    }
                    _ => (
                        ConvLayer {
                            id: LayerId::BlockDownsample { stage, block },
                            kind: ConvKind::Submanifold { size: 1 },
                            c_in: c_in_block,
                            c_out: planes,
                            has_bn: true,
                            has_bias: false,
                            stride_in: stride,
                        },
                        after_block,
                    ),
                };
                self.state = next;
                Some(layer)
            }
            Cursor::Up(s) => {
                // convtr4 follows stage 4, convtr5 stage 5, ...: input channels are the
                // previous stage's planes, output planes[s] (0-based index s).
                self.state = Self::first_block(s + 1);
                Some(ConvLayer {
                    id: LayerId::Up(s),
                    kind: ConvKind::Up2,
                    c_in: self.stage_planes(s),
                    c_out: self.stage_planes(s + 1),
                    has_bn: true,
                    has_bias: false,
                    stride_in: Self::stage_stride(s),
                })
            }
            Cursor::Final => {
                self.state = Cursor::Done;
                Some(ConvLayer {
                    id: LayerId::Final,
                    kind: ConvKind::Submanifold { size: 1 },
                    c_in: self.stage_planes(8),
                    c_out: cfg.out_channels,
                    has_bn: false,
                    has_bias: true,
                    stride_in: 1,
                })
            }
            Cursor::Done => None,
        }
    }
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use std::string::String;
    use std::vec::Vec;

    #[test]
    fn minkunet34c_has_63_convolutions_and_the_reference_parameter_count() {
        let c = MinkUNetConfig::MINKUNET34C;
        assert_eq!(c.conv_count(), 63);
        assert_eq!(c.parameter_count(), 37_850_209);
    }

    #[test]
    fn names_follow_minkowski_state_dict_keys() {
        let names: Vec<String> = MinkUNetConfig::MINKUNET34C
            .conv_layers()
            .map(|l| std::format!("{}", l.id))
            .collect();
        assert_eq!(names[0], "conv0p1s1");
        assert_eq!(names[1], "conv1p1s2");
        assert!(names.contains(&String::from("conv4p8s2")));
        assert!(names.contains(&String::from("block2.0.downsample.0")));
        assert!(!names.contains(&String::from("block1.0.downsample.0")));
        assert!(names.contains(&String::from("convtr4p16s2")));
        assert!(names.contains(&String::from("convtr7p2s2")));
        assert!(names.contains(&String::from("block8.1.conv2")));
        assert_eq!(names.last().map(String::as_str), Some("final"));
        let ds: Vec<&String> = names.iter().filter(|n| n.contains("downsample")).collect();
        assert_eq!(ds.len(), 7);
    }

    #[test]
    fn decoder_channels_follow_the_concatenation() {
        let l: Vec<ConvLayer> = MinkUNetConfig::MINKUNET34C.conv_layers().collect();
        let find = |id: LayerId| l.iter().find(|x| x.id == id).copied().unwrap();
        assert_eq!(find(LayerId::Up(4)).c_in, 256);
        assert_eq!(
            find(LayerId::BlockConv {
                stage: 5,
                block: 0,
                conv: 1
            })
            .c_in,
            384
        );
        assert_eq!(
            find(LayerId::BlockConv {
                stage: 6,
                block: 0,
                conv: 1
            })
            .c_in,
            192
        );
        assert_eq!(
            find(LayerId::BlockConv {
                stage: 7,
                block: 0,
                conv: 1
            })
            .c_in,
            128
        );
        assert_eq!(
            find(LayerId::BlockConv {
                stage: 8,
                block: 0,
                conv: 1
            })
            .c_in,
            128
        );
        assert_eq!(find(LayerId::Final).c_in, 96);
        assert_eq!(find(LayerId::Up(7)).stride_in, 2);
    }
}
