//! Optimised kernels against their references, bit for bit (tract's `MMMKernel!` ->
//! `test_mmm_kernel!` pattern): [`kernel_tests!`] generates, for one case type, a fixed
//! edge-case test and a proptest over random shapes, values and parameters. Plus a few
//! hand-computed values, so that a bug shared by both paths cannot hide.

extern crate std;

use super::reference::*;
use super::*;
use crate::quant::{Requant, requantize};
use core::fmt::Debug;
use proptest::prelude::*;
use std::vec;
use std::vec::Vec;

/// One kernel invocation: everything both paths need, owned.
trait KernelCase: Debug + Sized + Clone {
    type Out: PartialEq + Debug;
    /// The optimised kernel on the instruction set of `k`.
    fn run_opt(&self, k: Kernels) -> Self::Out;
    fn run_ref(&self) -> Self::Out;
    fn edge_cases() -> Vec<Self>;
    fn strategy() -> BoxedStrategy<Self>;
}

macro_rules! kernel_tests {
    ($name:ident, $case:ty, $cases:expr) => {
        mod $name {
            use super::*;

            #[test]
            fn edge_cases_bit_exact() {
                let cases = <$case as KernelCase>::edge_cases();
                assert!(!cases.is_empty());
                for k in supported() {
                    for c in &cases {
                        assert_eq!(c.run_opt(k), c.run_ref(), "{} case {c:?}", k.isa());
                    }
                }
            }

            proptest! {
                #![proptest_config(ProptestConfig::with_cases($cases))]
                #[test]
                fn random_bit_exact(c in <$case as KernelCase>::strategy()) {
                    let want = c.run_ref();
                    for k in supported() {
                        prop_assert_eq!(c.run_opt(k), want.clone(), "{}", k.isa());
                    }
                }
            }
        }
    };
}

/// Every instruction set this CPU runs (the others named on stderr: a skipped path must be
/// visible in the test log).
fn supported() -> Vec<Kernels> {
    Kernels::each()
        .into_iter()
        .filter_map(|(isa, k)| {
            if k.is_none() {
                std::eprintln!("SKIPPED: the {isa} kernels (this CPU does not support them)");
            }
            k
        })
        .collect()
}

/// SplitMix64: deterministic case expansion from a proptest-chosen seed.
#[derive(Clone, Debug)]
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn i8(&mut self) -> i8 {
        self.next() as i8
    }
    fn below(&mut self, n: u64) -> u64 {
        if n == 0 { 0 } else { self.next() % n }
    }
    fn range(&mut self, lo: i64, hi: i64) -> i64 {
        lo + self.below((hi - lo + 1) as u64) as i64
    }
    fn i8s(&mut self, n: usize) -> Vec<i8> {
        (0..n).map(|_| self.i8()).collect()
    }
}

/// Random requant: mostly scales that keep outputs inside i8 for the given reduction
/// length, sometimes anything valid.
fn random_requant(r: &mut Rng, reduction: usize) -> Requant {
    let multiplier = r.range(1 << 30, i64::from(i32::MAX)) as i32;
    if r.below(8) == 0 {
        return Requant {
            multiplier,
            shift: r.range(-31, 30) as i8,
        };
    }
    // accumulators are around sqrt(reduction) * 128 * 64: bring them to ~ +-100.
    let bits = (64 - ((reduction as u64).max(1) * 128 * 64).leading_zeros()) as i64 / 2 + 6;
    Requant {
        multiplier,
        shift: (-bits + r.range(-3, 3)).clamp(-31, 30) as i8,
    }
}

/// A random Q31 multiplier with the power-of-two `shift` (clamped to the valid range).
fn requant_at(r: &mut Rng, shift: i64) -> Requant {
    Requant {
        multiplier: r.range(1 << 30, i64::from(i32::MAX)) as i32,
        shift: shift.clamp(-31, 30) as i8,
    }
}

/// A random scale near 1 (shift -2..=1), the relative scales of a concatenation.
fn requant_near_one(r: &mut Rng) -> Requant {
    Requant {
        multiplier: r.range(1 << 30, i64::from(i32::MAX)) as i32,
        shift: r.range(-2, 1) as i8,
    }
}

const SENTINEL: i8 = 0x55;

#[derive(Clone, Debug)]
struct ConvCase {
    p: ConvParams,
    requant: Vec<Requant>,
    d: ConvDims,
    weights: Vec<i8>,
    bias: Vec<i32>,
    nbr: Vec<u32>,
    input: Vec<i8>,
}

impl ConvCase {
    fn random(r: &mut Rng, k: usize, n_in: usize, n_out: usize, c_in: usize, c_out: usize) -> Self {
        let present_pct = r.below(101);
        let nbr = (0..n_out * k)
            .map(|_| {
                if n_in > 0 && r.below(100) < present_pct {
                    r.below(n_in as u64) as u32
                } else {
                    NONE
                }
            })
            .collect();
        let act_a = r.i8();
        let act_b = r.i8();
        let p = ConvParams {
            input_offset: r.range(-256, 256) as i32,
            output_offset: r.range(-128, 127) as i32,
            act_min: act_a.min(act_b),
            act_max: act_a.max(act_b),
        };
        let p = match r.below(3) {
            0 => ConvParams {
                act_min: -128,
                act_max: 127,
                ..p
            },
            1 => ConvParams {
                act_min: sat(p.output_offset),
                act_max: 127,
                ..p
            }, // ReLU
            _ => p,
        };
        let reduction = k * c_in;
        ConvCase {
            p,
            requant: (0..c_out).map(|_| random_requant(r, reduction)).collect(),
            d: ConvDims {
                n_in,
                n_out,
                k,
                c_in,
                c_out,
            },
            // Half the cases in trav's symmetric weight range [-127, 127] (the AVX2 path runs
            // only there), half over all of i8 (-128 sends AVX2 to its portable fallback).
            weights: {
                let symmetric = r.below(2) == 0;
                let w = r.i8s(k * c_in * c_out);
                if symmetric {
                    w.into_iter().map(|x| x.max(-127)).collect()
                } else {
                    w
                }
            },
            bias: (0..c_out)
                .map(|_| r.range(-(1 << 20), 1 << 20) as i32)
                .collect(),
            nbr,
            input: r.i8s(n_in * c_in),
        }
    }

    fn q(&self) -> PerChannelQuant<'_> {
        PerChannelQuant {
            requant: &self.requant,
        }
    }

    fn packed(&self) -> Result<Vec<i8>, Error> {
        let mut packed = vec![SENTINEL; packed_conv_len(self.d.k, self.d.c_in, self.d.c_out)];
        pack_conv_weights(
            self.d.k,
            self.d.c_in,
            self.d.c_out,
            &self.weights,
            &mut packed,
        )?;
        Ok(packed)
    }

    fn out_buf(&self) -> Vec<i8> {
        vec![SENTINEL; self.d.n_out * self.d.c_out + 3]
    }
}

fn sat(x: i32) -> i8 {
    crate::quant::sat_i8(x)
}

fn conv_strategy(ks: &'static [usize], dense: bool) -> BoxedStrategy<ConvCase> {
    (
        any::<u64>(),
        0..ks.len(),
        0usize..=40,
        // past one 64-row tile of the VNNI driver, now and then
        prop_oneof![3 => 0usize..=40, 1 => 60usize..=150],
        // multiples of 4 take the register-blocked VNNI path on simd builds
        prop_oneof![1usize..=70, (1usize..=40).prop_map(|x| 4 * x)],
        1usize..=70,
    )
        .prop_map(move |(seed, ki, n_in, n_out, c_in, c_out)| {
            let k = ks.get(ki).copied().unwrap_or(1);
            let mut r = Rng(seed);
            let n_in = if dense { n_out } else { n_in };
            ConvCase::random(&mut r, k, n_in, n_out, c_in, c_out)
        })
        .boxed()
}

fn conv_edge_cases(k: usize) -> Vec<ConvCase> {
    let mut r = Rng(7);
    let mut cases = Vec::new();
    // zero voxels, one voxel, channel counts around the panel width
    cases.push(ConvCase::random(&mut r, k, 0, 0, 3, 5));
    cases.push(ConvCase::random(&mut r, k, 1, 1, 1, 1));
    for &(ci, co) in &[(1, 15), (2, 16), (3, 17), (16, 33), (70, 70), (4, 1)] {
        cases.push(ConvCase::random(&mut r, k, 9, 9, ci, co));
    }
    // no neighbours at all, and all-NONE rows between full rows
    let mut c = ConvCase::random(&mut r, k, 5, 6, 7, 19);
    c.nbr.iter_mut().for_each(|n| *n = NONE);
    cases.push(c.clone());
    c.nbr.iter_mut().enumerate().for_each(|(i, n)| {
        *n = if (i / k).is_multiple_of(2) {
            (i % 5) as u32
        } else {
            NONE
        }
    });
    cases.push(c);
    // saturating sums: inputs at the rails, weights -128, extreme offsets and requants
    for &(x, off) in &[(127i8, 256i32), (-128, -256), (-128, 256), (127, 0)] {
        let mut c = ConvCase::random(&mut r, k, 4, 4, 70, 20);
        c.input.iter_mut().for_each(|v| *v = x);
        c.weights.iter_mut().for_each(|w| *w = -128);
        c.nbr
            .iter_mut()
            .enumerate()
            .for_each(|(i, n)| *n = (i % 4) as u32);
        c.p.input_offset = off;
        c.bias.iter_mut().for_each(|b| *b = i32::from(x) << 12);
        for (i, q) in c.requant.iter_mut().enumerate() {
            *q = match i % 4 {
                0 => Requant {
                    multiplier: i32::MAX,
                    shift: 30,
                },
                1 => Requant {
                    multiplier: i32::MAX,
                    shift: -31,
                },
                2 => Requant::IDENTITY,
                _ => Requant {
                    multiplier: 1 << 30,
                    shift: -20,
                },
            };
        }
        cases.push(c);
    }
    // every clamp: degenerate interval, ReLU, full range
    for &(lo, hi, oo) in &[
        (5i8, 5i8, 0i32),
        (-3, -3, 127),
        (-128, 127, -128),
        (0, 127, 0),
    ] {
        let mut c = ConvCase::random(&mut r, k, 6, 6, 8, 18);
        c.p.act_min = lo;
        c.p.act_max = hi;
        c.p.output_offset = oo;
        cases.push(c);
    }
    cases
}

#[derive(Clone, Debug)]
struct SparseConv(ConvCase);

impl KernelCase for SparseConv {
    type Out = Result<Vec<i8>, Error>;
    fn run_opt(&self, k: Kernels) -> Self::Out {
        let c = &self.0;
        let packed = c.packed()?;
        let mut out = c.out_buf();
        sparse_conv_s8(
            k,
            &c.p,
            &c.q(),
            &c.d,
            &packed,
            &c.bias,
            &c.nbr,
            &c.input,
            &mut out,
        )?;
        Ok(out)
    }
    fn run_ref(&self) -> Self::Out {
        let c = &self.0;
        let mut out = c.out_buf();
        sparse_conv_s8_ref(
            &c.p,
            &c.q(),
            &c.d,
            &c.weights,
            &c.bias,
            &c.nbr,
            &c.input,
            &mut out,
        )?;
        Ok(out)
    }
    fn edge_cases() -> Vec<Self> {
        [1, 8, 27, 125]
            .iter()
            .flat_map(|&k| conv_edge_cases(k))
            .map(SparseConv)
            .collect()
    }
    fn strategy() -> BoxedStrategy<Self> {
        conv_strategy(&[1, 8, 27, 125], false)
            .prop_map(SparseConv)
            .boxed()
    }
}

#[derive(Clone, Debug)]
struct Conv1x1(ConvCase);

impl KernelCase for Conv1x1 {
    type Out = Result<Vec<i8>, Error>;
    fn run_opt(&self, k: Kernels) -> Self::Out {
        let c = &self.0;
        let packed = c.packed()?;
        let mut out = c.out_buf();
        conv1x1_s8(k, &c.p, &c.q(), &c.d, &packed, &c.bias, &c.input, &mut out)?;
        Ok(out)
    }
    fn run_ref(&self) -> Self::Out {
        let c = &self.0;
        let mut out = c.out_buf();
        conv1x1_s8_ref(&c.p, &c.q(), &c.d, &c.weights, &c.bias, &c.input, &mut out)?;
        Ok(out)
    }
    fn edge_cases() -> Vec<Self> {
        conv_edge_cases(1)
            .into_iter()
            .filter(|c| c.d.n_in == c.d.n_out)
            .map(Conv1x1)
            .collect()
    }
    fn strategy() -> BoxedStrategy<Self> {
        conv_strategy(&[1], true).prop_map(Conv1x1).boxed()
    }
}

#[derive(Clone, Debug)]
struct Conv1x1S32(ConvCase);

impl KernelCase for Conv1x1S32 {
    type Out = Result<Vec<i32>, Error>;
    fn run_opt(&self, _k: Kernels) -> Self::Out {
        let c = &self.0;
        let packed = c.packed()?;
        let mut out = vec![0x5555_5555; c.d.n_out * c.d.c_out + 1];
        conv1x1_s8_s32(c.p.input_offset, &c.d, &packed, &c.bias, &c.input, &mut out)?;
        Ok(out)
    }
    fn run_ref(&self) -> Self::Out {
        let c = &self.0;
        let mut out = vec![0x5555_5555; c.d.n_out * c.d.c_out + 1];
        conv1x1_s8_s32_ref(
            c.p.input_offset,
            &c.d,
            &c.weights,
            &c.bias,
            &c.input,
            &mut out,
        )?;
        Ok(out)
    }
    fn edge_cases() -> Vec<Self> {
        Conv1x1::edge_cases()
            .into_iter()
            .map(|c| Conv1x1S32(c.0))
            .collect()
    }
    fn strategy() -> BoxedStrategy<Self> {
        conv_strategy(&[1], true).prop_map(Conv1x1S32).boxed()
    }
}

#[derive(Clone, Debug)]
struct Add {
    p: AddParams,
    a: Vec<i8>,
    b: Vec<i8>,
}

impl Add {
    fn random(r: &mut Rng, n: usize) -> Self {
        let left_shift = r.range(0, 20) as u8;
        let (lo, hi) = (r.i8(), r.i8());
        let output_offset = r.range(-128, 127) as i32;
        let q = requant_at;
        let (sa, sb, so) = (r.range(-3, 0), r.range(-3, 0), r.range(-2, 2));
        let a_requant = q(r, sa);
        let b_requant = q(r, sb);
        let out_requant = q(r, -i64::from(left_shift) + so);
        Add {
            p: AddParams {
                a_offset: r.range(-256, 256) as i32,
                a_requant,
                b_offset: r.range(-256, 256) as i32,
                b_requant,
                left_shift,
                out_requant,
                output_offset,
                act_min: if r.below(2) == 0 {
                    lo.min(hi)
                } else {
                    sat(output_offset)
                },
                act_max: if r.below(2) == 0 { lo.max(hi) } else { 127 },
            },
            a: r.i8s(n),
            b: r.i8s(n),
        }
        .fix_clamp()
    }
    fn fix_clamp(mut self) -> Self {
        if self.p.act_min > self.p.act_max {
            core::mem::swap(&mut self.p.act_min, &mut self.p.act_max);
        }
        self
    }
}

impl KernelCase for Add {
    type Out = Result<Vec<i8>, Error>;
    fn run_opt(&self, k: Kernels) -> Self::Out {
        let mut out = vec![SENTINEL; self.a.len() + 2];
        add_s8(k, &self.p, &self.a, &self.b, &mut out)?;
        Ok(out)
    }
    fn run_ref(&self) -> Self::Out {
        let mut out = vec![SENTINEL; self.a.len() + 2];
        add_s8_ref(&self.p, &self.a, &self.b, &mut out)?;
        Ok(out)
    }
    fn edge_cases() -> Vec<Self> {
        let mut r = Rng(11);
        let mut v = vec![Add::random(&mut r, 0), Add::random(&mut r, 1)];
        let mut c = Add::random(&mut r, 256);
        c.a = (0..256).map(|i: i32| (i - 128) as i8).collect();
        c.b = c.a.iter().rev().copied().collect();
        v.push(c.clone());
        c.p.a_requant = Requant {
            multiplier: i32::MAX,
            shift: 30,
        };
        c.p.b_requant = Requant {
            multiplier: i32::MAX,
            shift: 30,
        };
        c.p.a_offset = 256;
        c.p.b_offset = 256;
        v.push(c.clone());
        c.p.a_offset = -256;
        c.p.b_offset = -256;
        v.push(c);
        v
    }
    fn strategy() -> BoxedStrategy<Self> {
        (any::<u64>(), 0usize..=300)
            .prop_map(|(s, n)| Add::random(&mut Rng(s), n))
            .boxed()
    }
}

#[derive(Clone, Debug)]
struct Concat {
    p: ConcatParams,
    n: usize,
    a: Vec<i8>,
    ca: usize,
    b: Vec<i8>,
    cb: usize,
}

impl Concat {
    fn random(r: &mut Rng, n: usize, ca: usize, cb: usize) -> Self {
        let q = requant_near_one;
        Concat {
            p: ConcatParams {
                a_offset: r.range(-256, 256) as i32,
                a_requant: q(r),
                b_offset: r.range(-256, 256) as i32,
                b_requant: q(r),
                output_offset: r.range(-128, 127) as i32,
            },
            n,
            a: r.i8s(n * ca),
            ca,
            b: r.i8s(n * cb),
            cb,
        }
    }
}

impl KernelCase for Concat {
    type Out = Result<Vec<i8>, Error>;
    fn run_opt(&self, _k: Kernels) -> Self::Out {
        let mut out = vec![SENTINEL; self.n * (self.ca + self.cb) + 1];
        concat_channels_s8(
            &self.p, self.n, &self.a, self.ca, &self.b, self.cb, &mut out,
        )?;
        Ok(out)
    }
    fn run_ref(&self) -> Self::Out {
        let mut out = vec![SENTINEL; self.n * (self.ca + self.cb) + 1];
        concat_channels_s8_ref(
            &self.p, self.n, &self.a, self.ca, &self.b, self.cb, &mut out,
        )?;
        Ok(out)
    }
    fn edge_cases() -> Vec<Self> {
        let mut r = Rng(13);
        vec![
            Concat::random(&mut r, 0, 1, 1),
            Concat::random(&mut r, 1, 1, 1),
            Concat::random(&mut r, 5, 96, 32),
            Concat::random(&mut r, 3, 0, 4), // rejected by both
        ]
    }
    fn strategy() -> BoxedStrategy<Self> {
        (any::<u64>(), 0usize..=40, 1usize..=70, 1usize..=70)
            .prop_map(|(s, n, ca, cb)| Concat::random(&mut Rng(s), n, ca, cb))
            .boxed()
    }
}

#[derive(Clone, Debug)]
struct Lut {
    lut: [u8; 256],
    logits: Vec<i8>,
}

impl KernelCase for Lut {
    type Out = Result<Vec<u8>, Error>;
    fn run_opt(&self, _k: Kernels) -> Self::Out {
        let mut out = vec![0xAA; self.logits.len() + 1];
        sigmoid_lut_u8(&self.lut, &self.logits, &mut out)?;
        Ok(out)
    }
    fn run_ref(&self) -> Self::Out {
        let mut out = vec![0xAA; self.logits.len() + 1];
        sigmoid_lut_u8_ref(&self.lut, &self.logits, &mut out)?;
        Ok(out)
    }
    fn edge_cases() -> Vec<Self> {
        let lut = build_sigmoid_lut(0.0625, -3);
        vec![
            Lut {
                lut,
                logits: vec![],
            },
            Lut {
                lut,
                logits: (-128..=127).map(|x| x as i8).collect(),
            },
        ]
    }
    fn strategy() -> BoxedStrategy<Self> {
        (any::<u64>(), 0usize..=500)
            .prop_map(|(s, n)| {
                let mut r = Rng(s);
                let mut lut = [0u8; 256];
                lut.iter_mut().for_each(|e| *e = r.next() as u8);
                Lut {
                    lut,
                    logits: r.i8s(n),
                }
            })
            .boxed()
    }
}

kernel_tests!(sparse_conv_s8_vs_ref, SparseConv, 96);
kernel_tests!(conv1x1_s8_vs_ref, Conv1x1, 128);
kernel_tests!(conv1x1_s8_s32_vs_ref, Conv1x1S32, 128);
kernel_tests!(add_s8_vs_ref, Add, 256);
kernel_tests!(concat_channels_s8_vs_ref, Concat, 256);
kernel_tests!(sigmoid_lut_u8_vs_ref, Lut, 256);

/// The add table gives the reference addition's bits for all 65,536 input pairs, on every
/// path, built in two parts as a parallel run builds it; bad parameters fail the build.
#[test]
fn add_table_lookup_matches_the_reference_on_every_pair() {
    let a_all: Vec<i8> = (0..ADD_TABLE_LEN).map(|i| (i >> 8) as u8 as i8).collect();
    let b_all: Vec<i8> = (0..ADD_TABLE_LEN).map(|i| i as u8 as i8).collect();
    let mut r = Rng(29);
    let mut cases = Add::edge_cases();
    cases.extend((0..4).map(|_| Add::random(&mut r, 0)));
    for c in cases {
        let mut direct = vec![0i8; ADD_TABLE_LEN];
        let want = add_s8_ref(&c.p, &a_all, &b_all, &mut direct);
        for k in supported() {
            let mut table = vec![0i8; ADD_TABLE_LEN];
            let (lo, hi) = table.split_at_mut(100 * 256);
            let built = add_table_s8(k, &c.p, 0, lo).and_then(|()| add_table_s8(k, &c.p, 100, hi));
            assert_eq!(built.is_ok(), want.is_ok(), "{}: {:?}", k.isa(), c.p);
            if built.is_err() {
                continue;
            }
            let mut looked = vec![0i8; ADD_TABLE_LEN];
            add_s8_table(&table, &a_all, &b_all, &mut looked).unwrap();
            assert_eq!(looked, direct, "{}: {:?}", k.isa(), c.p);
        }
    }
}

#[test]
fn add_table_shapes_are_checked() {
    let p = Add::random(&mut Rng(3), 0).p;
    let k = Kernels::detect();
    let mut t = vec![0i8; ADD_TABLE_LEN];
    assert_eq!(
        add_table_s8(k, &p, 0, &mut t[..255]),
        Err(Error::ShapeMismatch)
    );
    assert_eq!(
        add_table_s8(k, &p, 200, &mut t[..57 * 256]),
        Err(Error::ShapeMismatch)
    );
    assert_eq!(add_table_s8(k, &p, 255, &mut t[..256]), Ok(()));
    assert!(matches!(
        add_s8_table(&t[..ADD_TABLE_LEN - 1], &[0], &[0], &mut [0]),
        Err(Error::BufferTooSmall { .. })
    ));
    assert_eq!(
        add_s8_table(&t, &[0, 1], &[0], &mut [0; 2]),
        Err(Error::ShapeMismatch)
    );
    assert!(matches!(
        add_s8_table(&t, &[0, 1], &[0, 1], &mut [0]),
        Err(Error::BufferTooSmall { .. })
    ));
}

// ---- hand-computed values (catch bugs both paths would share) ----

/// The optimised sparse convolution on every supported path; they must agree.
fn run_sparse(c: &ConvCase) -> Result<Vec<i8>, Error> {
    let s = SparseConv(c.clone());
    let first = s.run_opt(Kernels::PORTABLE);
    for k in supported() {
        assert_eq!(s.run_opt(k), first, "{}", k.isa());
    }
    first
}

/// The stem's shapes (2 input channels, 16 or 32 outputs: the pair driver `kernels::stem`)
/// against the reference on every path, with -128 weights, extreme offsets and dense and
/// sparse neighbourhoods; a 3-channel input (the tiled driver) alongside.
#[test]
fn stem_shapes_match_the_reference_on_every_path() {
    let mut r = Rng(0x57e4);
    for &(k, c_in, c_out) in &[
        (125usize, 2usize, 32usize),
        (27, 2, 16),
        (125, 2, 16),
        (8, 2, 32),
        (27, 3, 32),
    ] {
        for round in 0..4 {
            let mut c = ConvCase::random(&mut r, k, 40, 33, c_in, c_out);
            if round == 1 {
                c.weights.iter_mut().step_by(3).for_each(|w| *w = -128);
                c.p.input_offset = 256;
            }
            if round == 2 {
                c.input.iter_mut().for_each(|x| *x = -128);
                c.p.input_offset = -256;
            }
            let s = SparseConv(c.clone());
            let want = s.run_ref();
            for kern in supported() {
                assert_eq!(
                    s.run_opt(kern),
                    want,
                    "{} k {k} c_in {c_in} c_out {c_out} round {round}",
                    kern.isa()
                );
            }
        }
    }
}

#[test]
fn sparse_conv_hand_computed() {
    // 3 inputs, 2 outputs, k = 3, c_in = 2, c_out = 2, identity requant.
    let c = ConvCase {
        p: ConvParams {
            input_offset: 1,
            output_offset: -2,
            act_min: -128,
            act_max: 127,
        },
        requant: vec![Requant::IDENTITY; 2],
        d: ConvDims {
            n_in: 3,
            n_out: 2,
            k: 3,
            c_in: 2,
            c_out: 2,
        },
        // w[j][ci][co]
        weights: vec![1, 0, 0, 1, 2, 0, 0, 2, -1, 0, 0, -1],
        bias: vec![10, -10],
        nbr: vec![0, 1, 2, NONE, 2, NONE],
        input: vec![1, 2, 3, 4, 5, 6],
    };
    // x + 1: rows (2,3), (4,5), (6,7)
    // o0: co0 = 10 + 2 + 2*4 - 6 = 14 -> 12; co1 = -10 + 3 + 2*5 - 7 = -4 -> -6
    // o1: only j = 1 -> row 2: co0 = 10 + 2*6 = 22 -> 20; co1 = -10 + 2*7 = 4 -> 2
    let want = vec![12, -6, 20, 2, SENTINEL, SENTINEL, SENTINEL];
    assert_eq!(run_sparse(&c).unwrap(), want);
    assert_eq!(SparseConv(c).run_ref().unwrap(), want);
}

#[test]
fn all_none_rows_give_requantised_bias() {
    let mut r = Rng(3);
    let mut c = ConvCase::random(&mut r, 27, 4, 3, 5, 20);
    c.nbr.iter_mut().for_each(|n| *n = NONE);
    let out = run_sparse(&c).unwrap();
    for o in 0..3 {
        for co in 0..20 {
            let want = crate::quant::requant_clamp(
                c.bias[co],
                c.requant[co],
                c.p.output_offset,
                c.p.act_min,
                c.p.act_max,
            );
            assert_eq!(out[o * 20 + co], want);
        }
    }
}

#[test]
fn saturating_sums_hit_the_rails() {
    let mut r = Rng(5);
    let mut c = ConvCase::random(&mut r, 125, 2, 2, 70, 3);
    c.p = ConvParams::PLAIN;
    c.requant = vec![Requant::IDENTITY; 3];
    c.bias = vec![0; 3];
    c.weights.iter_mut().for_each(|w| *w = -128);
    c.nbr.iter_mut().for_each(|n| *n = 0);
    c.input = vec![127; 140];
    assert!(run_sparse(&c).unwrap()[..6].iter().all(|&y| y == -128));
    c.input = vec![-128; 140];
    assert!(run_sparse(&c).unwrap()[..6].iter().all(|&y| y == 127));
    // the accumulator itself is exact: 125 * 70 * (-128)^2 fits i32
    let mut acc = vec![0; 7];
    let d = ConvDims {
        n_in: 2,
        n_out: 2,
        k: 1,
        c_in: 70,
        c_out: 3,
    };
    let mut pk = vec![0; packed_conv_len(1, 70, 3)];
    pack_conv_weights(1, 70, 3, &c.weights[..210], &mut pk).unwrap();
    conv1x1_s8_s32(0, &d, &pk, &[5, 6, 7], &c.input, &mut acc).unwrap();
    assert_eq!(
        acc[..6],
        [70 * 16384 + 5, 70 * 16384 + 6, 70 * 16384 + 7].repeat(2)[..]
    );
}

#[test]
fn errors_are_reported_not_panics() {
    let mut r = Rng(9);
    let c = ConvCase::random(&mut r, 8, 4, 4, 3, 5);
    let mut bad = c.clone();
    bad.nbr[3] = 4; // == n_in
    assert!(matches!(run_sparse(&bad), Err(Error::InvalidConfig { .. })));
    let mut bad = c.clone();
    bad.p.input_offset = 257;
    assert!(matches!(run_sparse(&bad), Err(Error::InvalidConfig { .. })));
    let mut bad = c.clone();
    bad.p.act_min = 1;
    bad.p.act_max = 0;
    assert!(matches!(run_sparse(&bad), Err(Error::InvalidConfig { .. })));
    let mut bad = c.clone();
    bad.requant[4].shift = 31;
    assert!(matches!(run_sparse(&bad), Err(Error::InvalidConfig { .. })));
    let mut bad = c.clone();
    bad.requant.pop();
    assert!(matches!(
        run_sparse(&bad),
        Err(Error::BufferTooSmall {
            what: "requant",
            ..
        })
    ));
    let mut bad = c.clone();
    bad.input.pop();
    assert!(matches!(
        run_sparse(&bad),
        Err(Error::BufferTooSmall { what: "input", .. })
    ));
    let mut bad = c.clone();
    bad.nbr.pop();
    assert!(matches!(
        run_sparse(&bad),
        Err(Error::BufferTooSmall { what: "nbr", .. })
    ));
    let mut bad = c.clone();
    bad.bias.pop();
    assert!(matches!(
        run_sparse(&bad),
        Err(Error::BufferTooSmall { what: "bias", .. })
    ));
    // output too small
    let packed = c.packed().unwrap();
    let mut out = vec![0; 19];
    let e = sparse_conv_s8(
        Kernels::detect(),
        &c.p,
        &c.q(),
        &c.d,
        &packed,
        &c.bias,
        &c.nbr,
        &c.input,
        &mut out,
    );
    assert_eq!(
        e,
        Err(Error::BufferTooSmall {
            what: "output",
            needed: 20
        })
    );
    // packed too small
    let mut out = vec![0; 20];
    let e = sparse_conv_s8(
        Kernels::detect(),
        &c.p,
        &c.q(),
        &c.d,
        &packed[1..],
        &c.bias,
        &c.nbr,
        &c.input,
        &mut out,
    );
    assert!(matches!(
        e,
        Err(Error::BufferTooSmall {
            what: "packed weights",
            ..
        })
    ));
    // accumulator bound: k * c_in too long
    let d = ConvDims {
        n_in: 0,
        n_out: 0,
        k: 125,
        c_in: 1000,
        c_out: 1,
    };
    let e = sparse_conv_s8(
        Kernels::detect(),
        &c.p,
        &c.q(),
        &d,
        &[],
        &[0],
        &[],
        &[],
        &mut [],
    );
    assert!(matches!(e, Err(Error::InvalidConfig { .. })));
    // zero dims
    let d = ConvDims { c_in: 0, ..c.d };
    assert!(matches!(
        sparse_conv_s8(
            Kernels::detect(),
            &c.p,
            &c.q(),
            &d,
            &packed,
            &c.bias,
            &c.nbr,
            &c.input,
            &mut out
        ),
        Err(Error::InvalidConfig { .. })
    ));
    // add: length mismatch
    let a = Add::random(&mut r, 4);
    assert_eq!(
        add_s8(Kernels::detect(), &a.p, &a.a, &a.b[..3], &mut [0; 4]),
        Err(Error::ShapeMismatch)
    );
    assert!(matches!(
        add_s8(Kernels::detect(), &a.p, &a.a, &a.b, &mut [0; 3]),
        Err(Error::BufferTooSmall {
            what: "output",
            needed: 4
        })
    ));
}

#[test]
fn pack_layout_is_panel_major() {
    // k = 2, c_in = 1, c_out = 17: two panels of 16, blocks of 64 weight + 64 sum bytes
    let w: Vec<i8> = (0..34).map(|i| i as i8).collect();
    let mut p = vec![SENTINEL; packed_conv_len(2, 1, 17)];
    assert_eq!(packed_block_len(1), 128);
    assert_eq!(p.len(), 2 * 2 * 128);
    pack_conv_weights(2, 1, 17, &w, &mut p).unwrap();
    let sum_at = |off: usize, c: usize| {
        let b = &p[off + 64 + 4 * c..off + 68 + 4 * c];
        i32::from_le_bytes([b[0] as u8, b[1] as u8, b[2] as u8, b[3] as u8])
    };
    for c in 0..16 {
        assert_eq!(p[4 * c], w[c]); // panel 0, j 0: [group][co][ci % 4]
        assert_eq!(&p[4 * c + 1..4 * c + 4], &[0, 0, 0]); // ci padding
        assert_eq!(p[128 + 4 * c], w[17 + c]); // panel 0, j 1
        assert_eq!(sum_at(0, c), i32::from(w[c]));
        assert_eq!(sum_at(128, c), i32::from(w[17 + c]));
    }
    assert_eq!(p[256], 16); // panel 1, j 0, co 16
    assert!(p[257..320].iter().all(|&x| x == 0)); // co 17.. padding
    assert_eq!(p[384], 33); // panel 1, j 1, co 16
    assert_eq!(sum_at(384, 0), 33);
    assert_eq!(sum_at(384, 1), 0);
    // sums over several input channels
    let w: Vec<i8> = vec![-128; 3 * 5 * 2];
    let mut p = vec![0; packed_conv_len(3, 5, 2)];
    pack_conv_weights(3, 5, 2, &w, &mut p).unwrap();
    let blen = packed_block_len(5);
    for j in 0..3 {
        let b = &p[j * blen + blen - 64..j * blen + blen - 60];
        assert_eq!(
            i32::from_le_bytes([b[0] as u8, b[1] as u8, b[2] as u8, b[3] as u8]),
            -640
        );
    }
}

#[test]
fn add_hand_computed_with_fused_relu() {
    let p = AddParams {
        a_offset: 3,
        a_requant: Requant::IDENTITY,
        b_offset: 0,
        b_requant: crate::quant::quantize_multiplier(0.5),
        left_shift: 0,
        out_requant: Requant::IDENTITY,
        output_offset: -10,
        act_min: -10,
        act_max: 127,
    };
    let mut out = [0i8; 4];
    add_s8(
        Kernels::detect(),
        &p,
        &[1, -20, 100, 127],
        &[4, 3, 100, 127],
        &mut out,
    )
    .unwrap();
    // (1+3) + 2 - 10 = -4; (-17) + 2 (1.5 -> 2) - 10 = -25 -> -10; 103 + 50 - 10 = 143 -> 127
    assert_eq!(out, [-4, -10, 127, 127]);
    assert_eq!(requantize(3, p.b_requant), 2);
}

#[test]
fn sigmoid_lut_is_monotone_and_thresholds_agree() {
    let lut = build_sigmoid_lut(0.1, 5);
    assert!(lut.windows(2).all(|w| w[0] <= w[1]));
    assert_eq!(lut[(5 + 128) as usize], 128); // sigmoid(0) = 0.5 -> 127.5 -> 128
    assert_eq!(lut[0], 0); // sigmoid(-13.3) * 255 = 4e-4
    assert_eq!(lut[255], 255);
    assert_eq!(build_sigmoid_lut(f64::NAN, 0), [128u8; 256]);
    let t = prob_threshold_u8(0.5);
    assert_eq!(t, 128);
    assert_eq!(prob_threshold_u8(-1.0), 0);
    assert_eq!(prob_threshold_u8(2.0), 255);
    let logits: Vec<i8> = (-128..=127).map(|x| x as i8).collect();
    let mut probs = vec![0u8; 256];
    sigmoid_lut_u8(&lut, &logits, &mut probs).unwrap();
    let mut labels = vec![9u8; 256];
    threshold_u8(&probs, t, &mut labels).unwrap();
    for (&q, &l) in logits.iter().zip(&labels) {
        // integer label == float decision sigmoid(0.1 (q - 5)) >= 0.5  <=>  q >= 5
        assert_eq!(l, u8::from(q >= 5), "q={q}");
    }
    assert!(threshold_u8(&probs, t, &mut labels[..10]).is_err());
    assert!(sigmoid_lut_u8(&lut, &logits, &mut probs[..10]).is_err());
}

#[test]
fn random_conv_cases_are_mostly_unsaturated() {
    // guards the generator: bit-exactness on all-clamped outputs would prove little.
    let (mut inside, mut total) = (0usize, 0usize);
    for seed in 0..40 {
        let mut r = Rng(seed);
        let mut c = ConvCase::random(&mut r, 27, 30, 30, 16, 16);
        c.p.act_min = -128;
        c.p.act_max = 127;
        let out = SparseConv(c.clone()).run_ref().unwrap();
        let out = &out[..30 * 16];
        inside += out.iter().filter(|&&y| y > -128 && y < 127).count();
        total += out.len();
    }
    assert!(inside * 2 > total, "{inside} of {total} unsaturated");
}

proptest! {
    /// The 16-lane requantisation of `trav-kernels-simd` (vector on AVX-512 builds) equals
    /// `quant::requant_clamp` lane by lane, extremes included.
    #[test]
    fn simd_requant_clamp16_equals_quant(
        acc in proptest::array::uniform16(prop_oneof![Just(i32::MIN), Just(i32::MAX), any::<i32>()]),
        bias in proptest::array::uniform16(any::<i32>()),
        mult in proptest::array::uniform16(prop_oneof![Just(i32::MIN), Just(i32::MAX), Just(0), any::<i32>()]),
        shift in proptest::array::uniform16(-40i8..40),
        offset in -300i32..300,
        lo in any::<i8>(),
        hi in any::<i8>(),
    ) {
        use trav_kernels_simd::requant::{Requant16, requant_clamp16};
        let q = Requant16 { multiplier: mult, shift };
        for k in supported() {
            let got = requant_clamp16(k, &acc, &bias, &q, offset, lo, hi);
            for c in 0..16 {
                let r = Requant { multiplier: mult[c], shift: shift[c] };
                let want = crate::quant::requant_clamp(acc[c].wrapping_add(bias[c]), r, offset, lo, hi);
                prop_assert_eq!(got[c], want, "{} lane {}", k.isa(), c);
            }
        }
    }
}

/// Few input channels (the stem's 2 features, zero-padded to 4 by the AVX-512 driver) over
/// every kernel volume and input offsets across the whole allowed range, against the
/// reference.
#[test]
fn few_input_channels_match_the_reference() {
    let mut r = Rng(0x5eed_57e3);
    for c_in in 1..=4 {
        for &k in &[1usize, 8, 27, 125] {
            for &off in &[-256, -129, -128, -127, 0, 7, 128, 129, 256] {
                for &(n_in, n_out, c_out) in &[(40usize, 70usize, 32usize), (9, 13, 17), (1, 5, 2)]
                {
                    let mut c = ConvCase::random(&mut r, k, n_in, n_out, c_in, c_out);
                    c.p.input_offset = off;
                    let s = SparseConv(c);
                    let want = s.run_ref();
                    for kern in supported() {
                        assert_eq!(
                            s.run_opt(kern),
                            want,
                            "{} c_in {c_in} k {k} off {off} n_out {n_out}",
                            kern.isa()
                        );
                    }
                }
            }
        }
    }
}

// ---- 16-bit activations (`kernels::wide`) ----

/// `n` random 16-bit codes stored as two planes of `c` channels per row.
fn a16_tensor(r: &mut Rng, n: usize, c: usize) -> Vec<i8> {
    let mut t = vec![0i8; 2 * n * c];
    for i in 0..n * c {
        let (row, ch) = (i / c, i % c);
        let q = match r.below(8) {
            0 => [-32768, 32767, 0, -1, 255, -256][r.below(6) as usize],
            _ => r.range(-32768, 32767) as i32,
        };
        let (h, l) = crate::quant::a16::split16(q);
        t[2 * row * c + ch] = h;
        t[(2 * row + 1) * c + ch] = l;
    }
    t
}

/// Random 16-bit weight codes for `c`'s shape, every fifth at a rail.
fn w16_codes(r: &mut Rng, n: usize) -> Vec<i16> {
    let m = i64::from(crate::quant::w16::MAX);
    (0..n)
        .map(|i| match i % 5 {
            0 => (if r.below(2) == 0 { m } else { -m }) as i16,
            _ => r.range(-m, m) as i16,
        })
        .collect()
}

/// The packed form of 16-bit weight codes.
fn packed_w16(d: &ConvDims, w: &[i16]) -> Result<Vec<i8>, Error> {
    let mut packed = vec![SENTINEL; packed_conv_len_w16(d.k, d.c_in, d.c_out)];
    pack_conv_weights_w16(d.k, d.c_in, d.c_out, w, &mut packed)?;
    Ok(packed)
}

#[derive(Clone, Debug)]
struct A16Conv {
    c: ConvCase,
    planes: InputPlanes,
    dense: bool,
    /// 16-bit weight codes instead of `c.weights`.
    w16: Option<Vec<i16>>,
}

impl A16Conv {
    fn parts(&self) -> WeightParts {
        if self.w16.is_some() {
            WeightParts::Two
        } else {
            WeightParts::One
        }
    }

    fn packed(&self) -> Result<Vec<i8>, Error> {
        match &self.w16 {
            Some(w) => packed_w16(&self.c.d, w),
            None => self.c.packed(),
        }
    }

    fn ref_weights(&self) -> RefWeights<'_> {
        match &self.w16 {
            Some(w) => RefWeights::W16(w),
            None => RefWeights::I8(&self.c.weights),
        }
    }

    fn from_case(
        mut c: ConvCase,
        r: &mut Rng,
        planes: InputPlanes,
        dense: bool,
        w16: bool,
    ) -> Self {
        if planes == InputPlanes::Two {
            c.input = a16_tensor(r, c.d.n_in, c.d.c_in);
            c.p.input_offset = 256 * r.range(-256, 256) as i32;
        }
        let zh = r.range(-128, 127) as i32;
        c.p.output_offset = 256 * zh;
        if r.below(2) == 0 {
            // ReLU at the zero point
            c.p.act_min = zh as i8;
            c.p.act_max = 127;
        }
        // 16-bit outputs: 256x the int8 scale for int8 inputs; 16-bit inputs bring their
        // own factor of 256.
        // 16-bit weights: 255x the int8 scale.
        let up = if planes == InputPlanes::One { 8 } else { 0 } - if w16 { 8 } else { 0 };
        for q in c.requant.iter_mut() {
            q.shift = (i32::from(q.shift) + up).clamp(-31, 30) as i8;
        }
        c.bias
            .iter_mut()
            .for_each(|b| *b = r.range(-(1 << 28), 1 << 28) as i32);
        let w16 = w16.then(|| w16_codes(r, c.weights.len()));
        A16Conv {
            c,
            planes,
            dense,
            w16,
        }
    }

    fn out_buf(&self) -> Vec<i8> {
        vec![SENTINEL; 2 * self.c.d.n_out * self.c.d.c_out + 3]
    }

    fn cases(ks: &'static [usize], dense: bool) -> Vec<Self> {
        let mut r = Rng(16);
        let mut v = Vec::new();
        for &k in ks {
            for c in conv_edge_cases(k) {
                if c.d.c_out < 2 || (dense && c.d.n_in != c.d.n_out) {
                    continue;
                }
                let planes = if !dense && c.d.c_in == 2 && r.below(2) == 0 {
                    InputPlanes::One
                } else {
                    InputPlanes::Two
                };
                let w16 = v.len() % 3 == 1;
                let mut a = Self::from_case(c, &mut r, planes, dense, w16);
                if v.len() % 5 == 0 && planes == InputPlanes::Two {
                    // the rails: every code at one end, the largest offsets
                    let x = if v.len() % 2 == 0 {
                        (127, 127)
                    } else {
                        (-128, -128)
                    };
                    for (i, b) in a.c.input.iter_mut().enumerate() {
                        let row_plane = i / a.c.d.c_in;
                        *b = if row_plane % 2 == 0 { x.0 } else { x.1 };
                    }
                    a.c.p.input_offset = if x.0 > 0 { -65536 } else { 65536 };
                }
                v.push(a);
            }
        }
        v
    }

    fn strategy(ks: &'static [usize], dense: bool) -> BoxedStrategy<Self> {
        (
            conv_strategy(ks, dense),
            any::<u64>(),
            any::<bool>(),
            any::<bool>(),
        )
            .prop_filter_map("c_out >= 2", move |(c, seed, one, w16)| {
                (c.d.c_out >= 2).then(|| {
                    let mut r = Rng(seed);
                    // the stem's form: int8 input features, 2 channels, 16 or 32 outputs
                    let planes = if one && !dense {
                        InputPlanes::One
                    } else {
                        InputPlanes::Two
                    };
                    A16Conv::from_case(c, &mut r, planes, dense, w16)
                })
            })
            .boxed()
    }
}

impl KernelCase for A16Conv {
    type Out = Result<Vec<i8>, Error>;
    fn run_opt(&self, k: Kernels) -> Self::Out {
        let c = &self.c;
        let packed = self.packed()?;
        let parts = self.parts();
        let mut out = self.out_buf();
        if self.dense {
            conv1x1_a16(
                k,
                &c.p,
                &c.q(),
                &c.d,
                parts,
                &packed,
                &c.bias,
                &c.input,
                &mut out,
            )?;
        } else {
            sparse_conv_a16(
                k,
                &c.p,
                &c.q(),
                &c.d,
                self.planes,
                parts,
                &packed,
                &c.bias,
                &c.nbr,
                &c.input,
                &mut out,
            )?;
        }
        Ok(out)
    }
    fn run_ref(&self) -> Self::Out {
        let c = &self.c;
        let mut out = self.out_buf();
        let nbr = (!self.dense).then_some(c.nbr.as_slice());
        sparse_conv_a16_ref(
            &c.p,
            &c.q(),
            &c.d,
            self.planes,
            self.ref_weights(),
            &c.bias,
            nbr,
            &c.input,
            &mut out,
        )?;
        Ok(out)
    }
    fn edge_cases() -> Vec<Self> {
        Self::cases(&[1, 8, 27, 125], false)
    }
    fn strategy() -> BoxedStrategy<Self> {
        Self::strategy(&[1, 8, 27, 125], false)
    }
}

#[derive(Clone, Debug)]
struct A16Conv1x1(A16Conv);

impl KernelCase for A16Conv1x1 {
    type Out = Result<Vec<i8>, Error>;
    fn run_opt(&self, k: Kernels) -> Self::Out {
        self.0.run_opt(k)
    }
    fn run_ref(&self) -> Self::Out {
        self.0.run_ref()
    }
    fn edge_cases() -> Vec<Self> {
        A16Conv::cases(&[1], true)
            .into_iter()
            .map(A16Conv1x1)
            .collect()
    }
    fn strategy() -> BoxedStrategy<Self> {
        A16Conv::strategy(&[1], true).prop_map(A16Conv1x1).boxed()
    }
}

#[derive(Clone, Debug)]
struct A16Head {
    c: ConvCase,
    requant: Requant,
    offset: i32,
    decision: Decision,
    /// 16-bit weight codes instead of `c.weights`.
    w16: Option<Vec<i16>>,
}

impl A16Head {
    fn random(seed: u64, n: usize, c_in: usize) -> Self {
        let mut r = Rng(seed);
        let mut c = ConvCase::random(&mut r, 1, n, n, c_in, 1);
        c.input = a16_tensor(&mut r, n, c_in);
        c.p.input_offset = 256 * r.range(-256, 256) as i32;
        let w16 = seed % 2 == 1;
        let mut requant = random_requant(&mut r, c_in);
        let down = if w16 { 16 } else { 8 };
        requant.shift = (i32::from(requant.shift) - down).clamp(-31, 30) as i8;
        let offset = r.range(-128, 127) as i32;
        // A threshold somewhere in the accumulators' range, so both sides are moved.
        let lut = build_sigmoid_lut(0.05, offset);
        let acc = (!seed.is_multiple_of(3)).then(|| r.range(-(1 << 20), 1 << 20));
        let decision = Decision::new(&lut, r.range(1, 254) as u8, acc);
        let w16 = w16.then(|| w16_codes(&mut r, c_in));
        A16Head {
            c,
            requant,
            offset,
            decision,
            w16,
        }
    }
}

impl KernelCase for A16Head {
    type Out = Result<Vec<i8>, Error>;
    fn run_opt(&self, _k: Kernels) -> Self::Out {
        let c = &self.c;
        let (packed, parts) = match &self.w16 {
            Some(w) => (packed_w16(&c.d, w)?, WeightParts::Two),
            None => (c.packed()?, WeightParts::One),
        };
        let mut out = vec![SENTINEL; c.d.n_out + 2];
        let mut wide = vec![0i32; c.d.n_out];
        conv1x1_a16_logits(
            c.p.input_offset,
            &c.d,
            &packed,
            &c.bias,
            self.requant,
            self.offset,
            &self.decision,
            parts,
            &c.input,
            &mut wide,
            &mut out,
        )?;
        Ok(out)
    }
    fn run_ref(&self) -> Self::Out {
        let c = &self.c;
        let mut out = vec![SENTINEL; c.d.n_out + 2];
        let w = match &self.w16 {
            Some(w) => RefWeights::W16(w),
            None => RefWeights::I8(&c.weights),
        };
        conv1x1_a16_logits_ref(
            c.p.input_offset,
            &c.d,
            w,
            &c.bias,
            self.requant,
            self.offset,
            &self.decision,
            &c.input,
            &mut out,
        )?;
        Ok(out)
    }
    fn edge_cases() -> Vec<Self> {
        [(0, 1), (1, 1), (5, 96), (70, 33), (9, 384)]
            .iter()
            .enumerate()
            .map(|(i, &(n, c))| Self::random(i as u64, n, c))
            .collect()
    }
    fn strategy() -> BoxedStrategy<Self> {
        (any::<u64>(), 0usize..=80, 1usize..=130)
            .prop_map(|(s, n, c)| Self::random(s, n, c))
            .boxed()
    }
}

#[derive(Clone, Debug)]
struct A16Add {
    p: AddParams,
    c: usize,
    a: Vec<i8>,
    b: Vec<i8>,
}

impl A16Add {
    fn random(seed: u64, n: usize, c: usize) -> Self {
        let mut r = Rng(seed);
        let left_shift = r.range(0, 13) as u8;
        let q = requant_at;
        let (sa, sb, so) = (r.range(-3, 0), r.range(-3, 0), r.range(-2, 2));
        let (lo, hi) = (r.i8(), r.i8());
        let zh = r.range(-128, 127) as i32;
        A16Add {
            p: AddParams {
                a_offset: r.range(-65536, 65536) as i32,
                a_requant: q(&mut r, sa),
                b_offset: r.range(-65536, 65536) as i32,
                b_requant: q(&mut r, sb),
                left_shift,
                out_requant: q(&mut r, -i64::from(left_shift) + so),
                output_offset: 256 * zh,
                act_min: if r.below(2) == 0 {
                    lo.min(hi)
                } else {
                    zh as i8
                },
                act_max: if r.below(2) == 0 {
                    lo.max(hi).max(zh as i8)
                } else {
                    127
                },
            },
            c,
            a: a16_tensor(&mut r, n, c),
            b: a16_tensor(&mut r, n, c),
        }
    }
}

impl KernelCase for A16Add {
    type Out = Result<Vec<i8>, Error>;
    fn run_opt(&self, _k: Kernels) -> Self::Out {
        let mut out = vec![SENTINEL; self.a.len() + 2];
        add_a16(&self.p, self.c, &self.a, &self.b, &mut out)?;
        Ok(out)
    }
    fn run_ref(&self) -> Self::Out {
        let mut out = vec![SENTINEL; self.a.len() + 2];
        add_a16_ref(&self.p, self.c, &self.a, &self.b, &mut out)?;
        Ok(out)
    }
    fn edge_cases() -> Vec<Self> {
        [(0, 1), (1, 1), (7, 64), (3, 5)]
            .iter()
            .enumerate()
            .map(|(i, &(n, c))| Self::random(100 + i as u64, n, c))
            .collect()
    }
    fn strategy() -> BoxedStrategy<Self> {
        (any::<u64>(), 0usize..=40, 1usize..=70)
            .prop_map(|(s, n, c)| Self::random(s, n, c))
            .boxed()
    }
}

#[derive(Clone, Debug)]
struct A16Concat {
    p: ConcatParams,
    n: usize,
    ca: usize,
    cb: usize,
    a: Vec<i8>,
    b: Vec<i8>,
}

impl A16Concat {
    fn random(seed: u64, n: usize, ca: usize, cb: usize) -> Self {
        let mut r = Rng(seed);
        let q = requant_near_one;
        A16Concat {
            p: ConcatParams {
                a_offset: r.range(-65536, 65536) as i32,
                a_requant: q(&mut r),
                b_offset: r.range(-65536, 65536) as i32,
                b_requant: q(&mut r),
                output_offset: 256 * r.range(-128, 127) as i32,
            },
            n,
            ca,
            cb,
            a: a16_tensor(&mut r, n, ca),
            b: a16_tensor(&mut r, n, cb),
        }
    }
    fn out_len(&self) -> usize {
        2 * self.n * (self.ca + self.cb) + 2
    }
}

impl KernelCase for A16Concat {
    type Out = Result<Vec<i8>, Error>;
    fn run_opt(&self, _k: Kernels) -> Self::Out {
        let mut out = vec![SENTINEL; self.out_len()];
        concat_a16(
            &self.p, self.n, &self.a, self.ca, &self.b, self.cb, &mut out,
        )?;
        Ok(out)
    }
    fn run_ref(&self) -> Self::Out {
        let mut out = vec![SENTINEL; self.out_len()];
        concat_a16_ref(
            &self.p, self.n, &self.a, self.ca, &self.b, self.cb, &mut out,
        )?;
        Ok(out)
    }
    fn edge_cases() -> Vec<Self> {
        [(0, 1, 1), (1, 1, 1), (5, 96, 32), (3, 7, 2)]
            .iter()
            .enumerate()
            .map(|(i, &(n, a, b))| Self::random(200 + i as u64, n, a, b))
            .collect()
    }
    fn strategy() -> BoxedStrategy<Self> {
        (any::<u64>(), 0usize..=30, 1usize..=50, 1usize..=50)
            .prop_map(|(s, n, a, b)| Self::random(s, n, a, b))
            .boxed()
    }
}

kernel_tests!(sparse_conv_a16_vs_ref, A16Conv, 64);
kernel_tests!(conv1x1_a16_vs_ref, A16Conv1x1, 64);
kernel_tests!(conv1x1_a16_logits_vs_ref, A16Head, 64);
kernel_tests!(add_a16_vs_ref, A16Add, 128);
kernel_tests!(concat_a16_vs_ref, A16Concat, 128);

#[test]
fn a16_hand_computed_values_and_errors() {
    // One voxel sees itself and one neighbour; codes 1000 and -300, weights 2 and 3, input
    // offset 0, bias 7, scale 1: 2 * 1000 + 3 * -300 + 7 = 1107.
    let d = ConvDims {
        n_in: 2,
        n_out: 1,
        k: 2,
        c_in: 1,
        c_out: 2,
    };
    let w = [2i8, 2, 3, 3]; // [K][C_in][C_out]
    let mut packed = vec![0i8; packed_conv_len(2, 1, 2)];
    pack_conv_weights(2, 1, 2, &w, &mut packed).unwrap();
    let (h0, l0) = crate::quant::a16::split16(1000);
    let (h1, l1) = crate::quant::a16::split16(-300);
    let input = [h0, l0, h1, l1];
    let rq = [Requant::IDENTITY; 2];
    let q = PerChannelQuant { requant: &rq };
    let mut out = [0i8; 4];
    for k in supported() {
        sparse_conv_a16(
            k,
            &ConvParams::PLAIN,
            &q,
            &d,
            InputPlanes::Two,
            WeightParts::One,
            &packed,
            &[7, 7],
            &[0, 1],
            &input,
            &mut out,
        )
        .unwrap();
        let (h, l) = crate::quant::a16::split16(1107);
        assert_eq!(out, [h, h, l, l], "{}", k.isa());
    }
    // 16-bit weights 1000 and -3000 on codes 10 and -3, bias 7 in units of 255 codes:
    // 255 * 7 + 1000 * 10 + -3000 * -3 = 20785.
    let w16 = [1000i16, 1000, -3000, -3000];
    let packed16 = packed_w16(&d, &w16).unwrap();
    let (h0, l0) = crate::quant::a16::split16(10);
    let (h1, l1) = crate::quant::a16::split16(-3);
    let small = [h0, l0, h1, l1];
    for k in supported() {
        sparse_conv_a16(
            k,
            &ConvParams::PLAIN,
            &q,
            &d,
            InputPlanes::Two,
            WeightParts::Two,
            &packed16,
            &[7, 7],
            &[0, 1],
            &small,
            &mut out,
        )
        .unwrap();
        let (h, l) = crate::quant::a16::split16(20785);
        assert_eq!(out, [h, h, l, l], "w16 {}", k.isa());
    }
    // an offset that is not a multiple of 256, one output channel
    let bad = ConvParams {
        input_offset: 3,
        ..ConvParams::PLAIN
    };
    let k = Kernels::detect();
    let args = |p: &ConvParams, d: &ConvDims, out: &mut [i8]| {
        sparse_conv_a16(
            k,
            p,
            &q,
            d,
            InputPlanes::Two,
            WeightParts::One,
            &packed,
            &[7, 7],
            &[0, 1],
            &input,
            out,
        )
    };
    assert!(matches!(
        args(&bad, &d, &mut out),
        Err(Error::InvalidConfig { .. })
    ));
    let one = ConvDims { c_out: 1, ..d };
    assert!(matches!(
        args(&ConvParams::PLAIN, &one, &mut out),
        Err(Error::InvalidConfig { .. })
    ));
    assert!(matches!(
        args(&ConvParams::PLAIN, &d, &mut out[..3]),
        Err(Error::BufferTooSmall { .. })
    ));
}
