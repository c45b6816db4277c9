//! Peak int8 multiply-accumulate rate of each path's inner-loop instruction mix, measured on
//! the machine at hand (the denominator of the kernels' efficiency figures in
//! `docs/BENCHMARKS.md`): 12 independent accumulator chains, each with its own weight
//! vector re-read from L1 every iteration (through `black_box`, so the optimiser cannot
//! hoist the products out of the loop), so only the execution ports limit it.
//!
//! - [`Mix::Avx2Exact`]: `vpsignb + vpmaddubsw + vpmaddwd + vpaddd`, the AVX2 kernel's exact
//!   form (32 MACs per 4 instructions);
//! - [`Mix::Avx2Saturating`]: `vpmaddubsw + vpmaddwd + vpaddd` without the sign step (the
//!   usual, saturating, AVX2 int8 idiom: the upper bound no exact AVX2 kernel reaches);
//! - [`Mix::AvxVnni`]: 256-bit `vpdpbusd` (32 MACs);
//! - [`Mix::Avx512Vnni`]: 512-bit `vpdpbusd` (64 MACs);
//! - [`Mix::Sse2F32`]: `mulps + addps` on 128-bit f32 (4 MACs per 2 instructions), baseline
//!   x86-64 float arithmetic (it runs wherever the portable path does);
//! - [`Mix::Avx2F32Fma`]: 256-bit `vfmadd231ps` (8 MACs), what trav's float reference
//!   reaches through `matrixmultiply`'s run-time FMA kernel: the denominator of the "int8
//!   against trav float" ratio (on the AVX2 path, when the CPU has FMA3);
//! - [`Mix::NeonExact`]: `smull + smull2 + 2 sadalp`, the aarch64 NEON kernel's form (16
//!   MACs per 4 instructions);
//! - [`Mix::NeonDot`]: `sdot` (16 MACs);
//! - [`Mix::NeonI8mm`]: `smmla` (32 MACs);
//! - [`Mix::NeonF32Fma`]: 128-bit `fmla` (4 MACs), aarch64's float comparator.
//!
//! Must not: be used for results (the sums are a checksum only).

use crate::{Isa, Kernels};

/// An instruction mix.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mix {
    /// AVX2 exact (sign trick).
    Avx2Exact,
    /// AVX2 saturating (no sign step).
    Avx2Saturating,
    /// AVX-VNNI.
    AvxVnni,
    /// AVX-512 VNNI.
    Avx512Vnni,
    /// Baseline x86-64 f32 (SSE2 multiply + add).
    Sse2F32,
    /// AVX2-era f32 fused multiply-add (FMA3).
    Avx2F32Fma,
    /// aarch64 NEON exact (`smull` + `sadalp`).
    NeonExact,
    /// aarch64 dot product (`sdot`).
    NeonDot,
    /// aarch64 int8 matrix multiply (`smmla`).
    NeonI8mm,
    /// aarch64 f32 fused multiply-add (`fmla`).
    NeonF32Fma,
}

impl Mix {
    /// Every mix.
    pub const ALL: [Mix; 10] = [
        Mix::Avx2Exact,
        Mix::Avx2Saturating,
        Mix::AvxVnni,
        Mix::Avx512Vnni,
        Mix::Sse2F32,
        Mix::Avx2F32Fma,
        Mix::NeonExact,
        Mix::NeonDot,
        Mix::NeonI8mm,
        Mix::NeonF32Fma,
    ];

    /// The path whose instructions the mix uses.
    pub const fn isa(self) -> Isa {
        match self {
            Mix::Avx2Exact | Mix::Avx2Saturating | Mix::Avx2F32Fma => Isa::Avx2,
            Mix::AvxVnni => Isa::AvxVnni,
            Mix::Avx512Vnni => Isa::Avx512Vnni,
            Mix::Sse2F32 => Isa::Portable,
            Mix::NeonExact | Mix::NeonF32Fma => Isa::Neon,
            Mix::NeonDot => Isa::NeonDot,
            Mix::NeonI8mm => Isa::NeonI8mm,
        }
    }

    /// Whether this build's architecture has the mix (the x86 float mix runs on the
    /// portable path's token, but only on x86-64).
    pub const fn native(self) -> bool {
        !matches!(self, Mix::Sse2F32) || cfg!(all(feature = "x86", target_arch = "x86_64"))
    }

    /// Multiply-accumulates per chain and iteration.
    pub const fn lanes(self) -> u64 {
        match self {
            Mix::Avx512Vnni => 64,
            Mix::Sse2F32 | Mix::NeonF32Fma => 4,
            Mix::Avx2F32Fma => 8,
            Mix::NeonExact | Mix::NeonDot => 16,
            Mix::Avx2Exact | Mix::Avx2Saturating | Mix::AvxVnni | Mix::NeonI8mm => 32,
        }
    }

    /// A short name for reports.
    pub const fn name(self) -> &'static str {
        match self {
            Mix::Avx2Exact => "avx2-exact",
            Mix::Avx2Saturating => "avx2-saturating",
            Mix::AvxVnni => "avx-vnni",
            Mix::Avx512Vnni => "avx512-vnni",
            Mix::Sse2F32 => "sse2-f32",
            Mix::Avx2F32Fma => "avx2-f32-fma",
            Mix::NeonExact => "neon-exact",
            Mix::NeonDot => "neon-dot",
            Mix::NeonI8mm => "neon-i8mm",
            Mix::NeonF32Fma => "neon-f32-fma",
        }
    }
}

/// Chains per loop iteration.
#[cfg_attr(
    not(any(
        all(feature = "x86", target_arch = "x86_64"),
        all(feature = "aarch64", target_arch = "aarch64")
    )),
    allow(dead_code)
)]
const CHAINS: usize = 12;

/// Runs `iters` iterations of `mix` on `k`'s CPU and returns (multiply-accumulates done, a
/// checksum that keeps the work alive); `None` when `k` is not the mix's path (or, for
/// [`Mix::Avx2F32Fma`], the CPU has no FMA3).
pub fn run(k: Kernels, mix: Mix, iters: u64) -> Option<(u64, i32)> {
    if k.isa() != mix.isa() || !mix.native() || (mix == Mix::Avx2F32Fma && !crate::isa::has_fma()) {
        return None;
    }
    #[cfg(all(feature = "x86", target_arch = "x86_64"))]
    {
        let sum = x86::run(mix, iters);
        Some((iters * CHAINS as u64 * mix.lanes(), sum))
    }
    #[cfg(all(feature = "aarch64", target_arch = "aarch64"))]
    {
        let sum = arm::run(mix, iters);
        Some((iters * CHAINS as u64 * mix.lanes(), sum))
    }
    #[cfg(not(any(
        all(feature = "x86", target_arch = "x86_64"),
        all(feature = "aarch64", target_arch = "aarch64")
    )))]
    {
        let _ = iters;
        None
    }
}

#[cfg(all(feature = "aarch64", target_arch = "aarch64"))]
#[allow(unsafe_code)]
mod arm {
    use super::{CHAINS, Mix};
    use crate::aarch64::{sdot, smmla};
    use core::arch::aarch64::*;
    use core::hint::black_box;

    /// Only called by `super::run` after checking that its `Kernels` (which exists only for
    /// supported paths) is the mix's path.
    pub(super) fn run(mix: Mix, iters: u64) -> i32 {
        // SAFETY: `super::run` checked that the CPU has the mix's instructions (its Kernels
        // is the mix's path: NEON for the exact and float mixes).
        unsafe {
            match mix {
                Mix::NeonExact => exact(iters),
                Mix::NeonDot => dot(iters),
                Mix::NeonI8mm => mmla(iters),
                Mix::NeonF32Fma => fma(iters),
                _ => 0,
            }
        }
    }

    #[target_feature(enable = "neon")]
    fn sum(v: &[int32x4_t; CHAINS]) -> i32 {
        let mut t = vdupq_n_s32(0);
        for &x in v {
            t = vaddq_s32(t, x);
        }
        vaddvq_s32(t)
    }

    #[target_feature(enable = "neon")]
    fn exact(iters: u64) -> i32 {
        let a = black_box(vdupq_n_s8(3));
        let ws: [int8x16_t; CHAINS] = core::array::from_fn(|i| vdupq_n_s8(i as i8 - 6));
        let mut v = [vdupq_n_s32(0); CHAINS];
        for _ in 0..iters {
            let ws = black_box(&ws);
            for (x, &w) in v.iter_mut().zip(ws) {
                let lo = vpadalq_s16(*x, vmull_s8(vget_low_s8(w), vget_low_s8(a)));
                *x = vpadalq_s16(lo, vmull_high_s8(w, a));
            }
        }
        sum(&v)
    }

    #[target_feature(enable = "neon,dotprod")]
    fn dot(iters: u64) -> i32 {
        let a = black_box(vdupq_n_s8(3));
        let ws: [int8x16_t; CHAINS] = core::array::from_fn(|i| vdupq_n_s8(i as i8 - 6));
        let mut v = [vdupq_n_s32(0); CHAINS];
        for _ in 0..iters {
            let ws = black_box(&ws);
            for (x, &w) in v.iter_mut().zip(ws) {
                *x = sdot(*x, w, a);
            }
        }
        sum(&v)
    }

    #[target_feature(enable = "neon,i8mm")]
    fn mmla(iters: u64) -> i32 {
        let a = black_box(vdupq_n_s8(3));
        let ws: [int8x16_t; CHAINS] = core::array::from_fn(|i| vdupq_n_s8(i as i8 - 6));
        let mut v = [vdupq_n_s32(0); CHAINS];
        for _ in 0..iters {
            let ws = black_box(&ws);
            for (x, &w) in v.iter_mut().zip(ws) {
                *x = smmla(*x, a, w);
            }
        }
        sum(&v)
    }

    #[target_feature(enable = "neon")]
    fn fma(iters: u64) -> i32 {
        let a = black_box(vdupq_n_f32(1.000_001));
        let ws: [float32x4_t; CHAINS] = core::array::from_fn(|i| vdupq_n_f32(i as f32 * 1e-3));
        let mut v = [vdupq_n_f32(0.0); CHAINS];
        for _ in 0..iters {
            let ws = black_box(&ws);
            for (x, &w) in v.iter_mut().zip(ws) {
                *x = vfmaq_f32(*x, a, w);
            }
        }
        let mut t = vdupq_n_f32(0.0);
        for &x in &v {
            t = vaddq_f32(t, x);
        }
        vaddvq_f32(t) as i32
    }
}

#[cfg(all(feature = "x86", target_arch = "x86_64"))]
#[allow(unsafe_code)]
mod x86 {
    use super::{CHAINS, Mix};
    use core::arch::x86_64::*;
    use core::hint::black_box;

    /// Only called by `super::run` after checking that its `Kernels` (which exists only for
    /// supported paths) is the mix's path, and FMA3 for the FMA mix.
    pub(super) fn run(mix: Mix, iters: u64) -> i32 {
        // SAFETY: `super::run` checked that the CPU has the mix's instructions (its Kernels
        // is the mix's path; `has_fma` for the FMA mix).
        unsafe {
            match mix {
                Mix::Avx2Exact => avx2::<true>(iters),
                Mix::Avx2Saturating => avx2::<false>(iters),
                Mix::AvxVnni => avxvnni(iters),
                Mix::Avx512Vnni => avx512(iters),
                Mix::Sse2F32 => sse2_f32(iters),
                Mix::Avx2F32Fma => fma_f32(iters),
                Mix::NeonExact | Mix::NeonDot | Mix::NeonI8mm | Mix::NeonF32Fma => 0,
            }
        }
    }

    #[target_feature(enable = "avx2,fma")]
    fn fma_f32(iters: u64) -> i32 {
        let a = black_box(_mm256_set1_ps(1.000_001));
        let ws: [__m256; CHAINS] = core::array::from_fn(|i| _mm256_set1_ps(i as f32 * 1e-3));
        let mut v = [_mm256_setzero_ps(); CHAINS];
        for _ in 0..iters {
            let ws = black_box(&ws);
            for (x, &w) in v.iter_mut().zip(ws) {
                *x = _mm256_fmadd_ps(a, w, *x);
            }
        }
        let mut t = _mm256_setzero_ps();
        for &x in &v {
            t = _mm256_add_ps(t, x);
        }
        _mm256_cvtss_f32(t) as i32
    }

    /// SSE2 is part of x86-64 (always present; named for the intrinsics' contract).
    #[target_feature(enable = "sse2")]
    fn sse2_f32(iters: u64) -> i32 {
        let a = black_box(_mm_set1_ps(1.000_001));
        let ws: [__m128; CHAINS] = core::array::from_fn(|i| _mm_set1_ps(i as f32 * 1e-3));
        let mut v = [_mm_setzero_ps(); CHAINS];
        for _ in 0..iters {
            let ws = black_box(&ws);
            for (x, &w) in v.iter_mut().zip(ws) {
                *x = _mm_add_ps(*x, _mm_mul_ps(a, w));
            }
        }
        let mut t = _mm_setzero_ps();
        for &x in &v {
            t = _mm_add_ps(t, x);
        }
        _mm_cvtss_f32(t) as i32
    }

    #[target_feature(enable = "avx2")]
    fn sum256(v: &[__m256i; CHAINS]) -> i32 {
        let mut t = _mm256_setzero_si256();
        for &x in v {
            t = _mm256_add_epi32(t, x);
        }
        _mm256_extract_epi32::<0>(t) ^ _mm256_extract_epi32::<7>(t)
    }

    #[target_feature(enable = "avx2")]
    fn avx2<const EXACT: bool>(iters: u64) -> i32 {
        let a = black_box(_mm256_set1_epi8(3));
        let s = black_box(_mm256_set1_epi8(-1));
        let ones = black_box(_mm256_set1_epi16(1));
        let ws: [__m256i; CHAINS] = core::array::from_fn(|i| _mm256_set1_epi8(i as i8 - 6));
        let mut v = [_mm256_setzero_si256(); CHAINS];
        for _ in 0..iters {
            let ws = black_box(&ws);
            for (x, &w) in v.iter_mut().zip(ws) {
                let w2 = if EXACT { _mm256_sign_epi8(w, s) } else { w };
                let p = _mm256_madd_epi16(_mm256_maddubs_epi16(a, w2), ones);
                *x = _mm256_add_epi32(*x, p);
            }
        }
        sum256(&v)
    }

    #[target_feature(enable = "avx2,avxvnni")]
    fn avxvnni(iters: u64) -> i32 {
        let a = black_box(_mm256_set1_epi8(3));
        let ws: [__m256i; CHAINS] = core::array::from_fn(|i| _mm256_set1_epi8(i as i8 - 6));
        let mut v = [_mm256_setzero_si256(); CHAINS];
        for _ in 0..iters {
            let ws = black_box(&ws);
            for (x, &w) in v.iter_mut().zip(ws) {
                *x = _mm256_dpbusd_avx_epi32(*x, a, w);
            }
        }
        sum256(&v)
    }

    #[target_feature(enable = "avx512f,avx512vnni")]
    fn avx512(iters: u64) -> i32 {
        let a = black_box(_mm512_set1_epi8(3));
        let ws: [__m512i; CHAINS] = core::array::from_fn(|i| _mm512_set1_epi8(i as i8 - 6));
        let mut v = [_mm512_setzero_si512(); CHAINS];
        for _ in 0..iters {
            let ws = black_box(&ws);
            for (x, &w) in v.iter_mut().zip(ws) {
                *x = _mm512_dpbusd_epi32(*x, a, w);
            }
        }
        let mut t = _mm512_setzero_si512();
        for &x in &v {
            t = _mm512_add_epi32(t, x);
        }
        _mm512_reduce_add_epi32(t)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_supported_mix_runs_and_counts() {
        let mut ran = 0;
        for mix in Mix::ALL {
            let Some(k) = Kernels::new(mix.isa()).filter(|_| mix.native()) else {
                assert!(run(Kernels::PORTABLE, mix, 1).is_none() || mix.isa() == Isa::Portable);
                continue;
            };
            if mix == Mix::Avx2F32Fma && !crate::isa::has_fma() {
                continue;
            }
            let (macs, sum) = run(k, mix, 10).expect("the mix's own path");
            assert_eq!(macs, 10 * CHAINS as u64 * mix.lanes(), "{}", mix.name());
            let _ = sum;
            if mix.isa() != Isa::Portable {
                assert!(run(Kernels::PORTABLE, mix, 1).is_none());
            }
            ran += 1;
        }
        // Every x86-64 CPU has SSE2, every aarch64 one NEON: at least one mix runs on each.
        let native = cfg!(any(
            all(feature = "x86", target_arch = "x86_64"),
            all(feature = "aarch64", target_arch = "aarch64")
        ));
        assert!(ran >= 1 || !native);
    }
}
