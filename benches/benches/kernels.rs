//! Criterion benches of the int8 kernels on every distinct MinkUNet34C convolution shape.
//!
//! One group per layer shape, named after the first layer of that shape
//! (`sparse_conv_s8/enc2_b1_conv1`), parameter `{voxels=..,cin=..,cout=..,k=..}`, with
//! `Throughput::Elements` = multiply-accumulates actually performed (present neighbours
//! only), so criterion's `elem/s` reads as MAC/s. Inputs are synthetic and seeded:
//! neighbour tables with LiDAR-like density (k3 sub-manifold 7-10 of 27 present at fine
//! strides, 10-14 at coarse ones; k5 stem 20-30 of 125; k2 down 1-8 children; transposed
//! up exactly one), neighbour indices drawn near the output's own index (the partial memory
//! locality of coordinate-sorted voxels).
//!
//! One id per instruction set this CPU supports (`portable`, `avx2`, `avx-vnni`,
//! `avx512-vnni`: the optimised kernel at the level's voxel count, side by side in one run);
//! `ref` is the reference kernel at 1/16 of it (it is ~10x slower and its MAC/s does not
//! depend on the count). Set `TRAV_BENCH_NO_REF=1` to skip the reference and
//! `TRAV_BENCH_ISA=avx2,portable` to run only those paths. Must not assert on timings.

#![allow(missing_docs)] // criterion_group! generates undocumented items
#![allow(clippy::unwrap_used)] // a bench aborts on bad synthetic parameters

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use std::hint::black_box;
use std::time::Duration;
use trav_core::kernels::reference::{conv1x1_s8_ref, conv1x1_s8_s32_ref, sparse_conv_s8_ref};
use trav_core::kernels::{
    ConvDims, ConvParams, Kernels, NONE, PerChannelQuant, conv1x1_s8, conv1x1_s8_s32,
    pack_conv_weights, packed_conv_len, sparse_conv_s8,
};
use trav_core::model::config::{ConvKind, LayerId, MinkUNetConfig};
use trav_core::quant::Requant;

struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn below(&mut self, n: u64) -> u64 {
        self.next() % n.max(1)
    }
}

/// Voxels of a typical scan per tensor stride (0.1 m voxels, 45 m crop).
fn voxels_at(stride: u8) -> usize {
    match stride {
        1 => 24_000,
        2 => 12_000,
        4 => 5_000,
        8 => 2_000,
        _ => 800,
    }
}

fn layer_name(id: LayerId) -> String {
    let stage = |s: u8| {
        if s <= 4 {
            format!("enc{s}")
        } else {
            format!("dec{}", s - 4)
        }
    };
    match id {
        LayerId::Stem => "stem".into(),
        LayerId::Down(s) => format!("down{s}"),
        LayerId::BlockConv {
            stage: s,
            block,
            conv,
        } => format!("{}_b{block}_conv{conv}", stage(s)),
        LayerId::BlockDownsample { stage: s, block } => format!("{}_b{block}_ds", stage(s)),
        LayerId::Up(s) => format!("up{s}"),
        LayerId::Final => "final".into(),
    }
}

struct Problem {
    d: ConvDims,
    nbr: Vec<u32>,
    input: Vec<i8>,
    weights: Vec<i8>,
    packed: Vec<i8>,
    bias: Vec<i32>,
    requant: Vec<Requant>,
    macs: u64,
}

fn problem(kind: ConvKind, c_in: usize, c_out: usize, n_out: usize, seed: u64) -> Problem {
    let mut r = Rng(seed);
    let k = kind.kernel_volume() as usize;
    let coarse = n_out <= 5_000;
    let (n_in, lo, hi) = match kind {
        ConvKind::Submanifold { size: 5 } => (n_out, 20, 30),
        ConvKind::Submanifold { size: 3 } if coarse => (n_out, 10, 14),
        ConvKind::Submanifold { size: 3 } => (n_out, 7, 10),
        ConvKind::Submanifold { .. } => (n_out, 1, 1),
        ConvKind::Down2 => (n_out * 3, 1, 8),
        ConvKind::Up2 => (n_out / 3 + 1, 1, 1),
    };
    let mut nbr = vec![NONE; n_out * k];
    let mut present = 0u64;
    for (o, row) in nbr.chunks_exact_mut(k).enumerate() {
        let want = lo + r.below((hi - lo + 1) as u64) as usize;
        let centre = o * n_in / n_out.max(1);
        let mut placed = 0;
        if matches!(kind, ConvKind::Submanifold { .. }) {
            row[k / 2] = o as u32;
            placed = 1;
        }
        while placed < want {
            let j = r.below(k as u64) as usize;
            if row[j] == NONE {
                let d = r.below(4_001) as i64 - 2_000;
                row[j] = (centre as i64 + d).clamp(0, n_in as i64 - 1) as u32;
                placed += 1;
            }
        }
        present += placed as u64;
    }
    let input: Vec<i8> = (0..n_in * c_in).map(|_| r.next() as i8).collect();
    let weights: Vec<i8> = (0..k * c_in * c_out)
        .map(|_| (r.next() as i8) / 4)
        .collect();
    let mut packed = vec![0; packed_conv_len(k, c_in, c_out)];
    pack_conv_weights(k, c_in, c_out, &weights, &mut packed).unwrap();
    Problem {
        d: ConvDims {
            n_in,
            n_out,
            k,
            c_in,
            c_out,
        },
        nbr,
        input,
        weights,
        packed,
        bias: (0..c_out)
            .map(|_| (r.next() % 20_000) as i32 - 10_000)
            .collect(),
        requant: vec![
            Requant {
                multiplier: 1_518_500_250,
                shift: -12
            };
            c_out
        ],
        macs: present * (c_in * c_out) as u64,
    }
}

fn bench_layers(c: &mut Criterion) {
    let with_ref = std::env::var_os("TRAV_BENCH_NO_REF").is_none();
    let p = ConvParams {
        input_offset: 3,
        output_offset: -5,
        act_min: -5,
        act_max: 127,
    };
    let mut seen: Vec<(ConvKind, u16, u16, u8)> = Vec::new();
    for (i, l) in MinkUNetConfig::MINKUNET34C.conv_layers().enumerate() {
        let key = (l.kind, l.c_in, l.c_out, l.stride_in);
        if seen.contains(&key) {
            continue;
        }
        seen.push(key);
        let (c_in, c_out) = (usize::from(l.c_in), usize::from(l.c_out));
        // Outputs live at the input stride, except for the strided convolutions.
        let out_stride = match l.kind {
            ConvKind::Down2 => l.stride_in.saturating_mul(2),
            ConvKind::Up2 => l.stride_in / 2,
            ConvKind::Submanifold { .. } => l.stride_in,
        };
        let n = voxels_at(out_stride);
        let op = match (l.id, l.kind) {
            (LayerId::Final, _) => "conv1x1_s8_s32",
            (_, ConvKind::Submanifold { size: 1 }) => "conv1x1_s8",
            _ => "sparse_conv_s8",
        };
        let mut g = c.benchmark_group(format!("{op}/{}", layer_name(l.id)));
        g.sample_size(10).warm_up_time(Duration::from_millis(500));
        g.measurement_time(Duration::from_secs(2));
        let k = l.kind.kernel_volume();
        let mut runs: Vec<(&str, Option<Kernels>, usize)> = trav_benches::bench_kernels()
            .into_iter()
            .map(|k| (k.isa().name(), Some(k), n))
            .collect();
        if with_ref {
            runs.push(("ref", None, (n / 16).max(64)));
        }
        for (which, kern, n) in runs {
            let pr = problem(l.kind, c_in, c_out, n, i as u64 + 1);
            g.throughput(Throughput::Elements(pr.macs));
            let id = BenchmarkId::new(
                which,
                format!("{{voxels={n},cin={c_in},cout={c_out},k={k}}}"),
            );
            let q = PerChannelQuant {
                requant: &pr.requant,
            };
            if op == "conv1x1_s8_s32" {
                let mut out = vec![0i32; n * c_out];
                g.bench_function(id, |b| {
                    b.iter(|| {
                        let r = if kern.is_some() {
                            conv1x1_s8_s32(3, &pr.d, &pr.packed, &pr.bias, &pr.input, &mut out)
                        } else {
                            conv1x1_s8_s32_ref(3, &pr.d, &pr.weights, &pr.bias, &pr.input, &mut out)
                        };
                        black_box(r).unwrap();
                    })
                });
            } else if op == "conv1x1_s8" {
                let mut out = vec![0i8; n * c_out];
                g.bench_function(id, |b| {
                    b.iter(|| {
                        let r = if let Some(kern) = kern {
                            conv1x1_s8(
                                kern, &p, &q, &pr.d, &pr.packed, &pr.bias, &pr.input, &mut out,
                            )
                        } else {
                            conv1x1_s8_ref(
                                &p,
                                &q,
                                &pr.d,
                                &pr.weights,
                                &pr.bias,
                                &pr.input,
                                &mut out,
                            )
                        };
                        black_box(r).unwrap();
                    })
                });
            } else {
                let mut out = vec![0i8; n * c_out];
                g.bench_function(id, |b| {
                    b.iter(|| {
                        let r = if let Some(kern) = kern {
                            sparse_conv_s8(
                                kern, &p, &q, &pr.d, &pr.packed, &pr.bias, &pr.nbr, &pr.input,
                                &mut out,
                            )
                        } else {
                            sparse_conv_s8_ref(
                                &p,
                                &q,
                                &pr.d,
                                &pr.weights,
                                &pr.bias,
                                &pr.nbr,
                                &pr.input,
                                &mut out,
                            )
                        };
                        black_box(r).unwrap();
                    })
                });
            }
        }
        g.finish();
    }
}

criterion_group!(benches, bench_layers);
criterion_main!(benches);
