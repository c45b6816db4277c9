//! Which instruction set the int8 kernels run on: the [`Isa`] names, CPU detection, and
//! [`Kernels`], the token that proves a path is usable on this CPU.
//!
//! Detection needs no std. On x86-64 it reads `cpuid` and `xgetbv` through `core::arch`: a
//! path counts as present only when the CPU has its instructions **and** the operating
//! system saves the registers it uses (XCR0's YMM bits for AVX2 / AVX-VNNI, the opmask and
//! ZMM bits as well for AVX-512). On aarch64 NEON is part of the base architecture; on Linux
//! the dot-product and i8mm paths are found from the ID registers (`mrs` of
//! `ID_AA64ISAR0_EL1` / `ID_AA64ISAR1_EL1`, which the kernel emulates for user space when
//! `HWCAP_CPUID` is set) or else from `HWCAP_ASIMDDP` / `HWCAP2_I8MM`, the auxiliary vector
//! read with libc's `getauxval`. A firmware build that wants one path only turns the
//! `runtime-detect` feature off: then a path is present exactly when the build enables its
//! target features (`-C target-feature=+avx2`, `+dotprod`, ...), nothing is read from the
//! CPU or the OS, and the choice is made at compile time.
//!
//! Must not: assume a feature without checking it, or hand out a [`Kernels`] for a path the
//! CPU cannot run (the SIMD entry points rely on that for soundness).

/// An implementation of the int8 microkernels.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[repr(u8)]
pub enum Isa {
    /// Portable Rust, written for the auto-vectoriser; runs everywhere.
    Portable = 0,
    /// x86-64 AVX2: exact `vpmaddubsw` + `vpmaddwd` with the sign trick (weights in
    /// `[-127, 127]`).
    Avx2 = 1,
    /// x86-64 AVX-VNNI: 256-bit VEX `vpdpbusd` (Alder Lake and later, Zen 5).
    AvxVnni = 2,
    /// x86-64 AVX-512 VNNI: 512-bit `vpdpbusd` (Ice Lake / Sapphire Rapids servers, Zen 4);
    /// detected together with AVX2, which its stem kernel and epilogues use.
    Avx512Vnni = 3,
    /// aarch64 Advanced SIMD (every ARMv8-A core): exact `smull` + `sadalp`.
    Neon = 4,
    /// aarch64 dot product (`sdot`, FEAT_DotProd: Cortex-A55 / A76 / A78AE, Neoverse N1).
    NeonDot = 5,
    /// aarch64 int8 matrix multiply (`smmla`, FEAT_I8MM: Cortex-A710, Neoverse N2 / V1).
    NeonI8mm = 6,
}

impl Isa {
    /// Every path, slowest first within each architecture.
    pub const ALL: [Isa; 7] = [
        Isa::Portable,
        Isa::Avx2,
        Isa::AvxVnni,
        Isa::Avx512Vnni,
        Isa::Neon,
        Isa::NeonDot,
        Isa::NeonI8mm,
    ];

    /// The short name used on the command line and in reports (`portable`, `avx2`,
    /// `avx-vnni`, `avx512-vnni`, `neon`, `neon-dot`, `neon-i8mm`).
    pub const fn name(self) -> &'static str {
        match self {
            Isa::Portable => "portable",
            Isa::Avx2 => "avx2",
            Isa::AvxVnni => "avx-vnni",
            Isa::Avx512Vnni => "avx512-vnni",
            Isa::Neon => "neon",
            Isa::NeonDot => "neon-dot",
            Isa::NeonI8mm => "neon-i8mm",
        }
    }

    /// The path of a [`Isa::name`], or `None`.
    pub fn from_name(s: &str) -> Option<Isa> {
        Isa::ALL.into_iter().find(|i| i.name() == s)
    }

    /// The path of a `repr(u8)` value, or `None`.
    pub const fn from_u8(v: u8) -> Option<Isa> {
        match v {
            0 => Some(Isa::Portable),
            1 => Some(Isa::Avx2),
            2 => Some(Isa::AvxVnni),
            3 => Some(Isa::Avx512Vnni),
            4 => Some(Isa::Neon),
            5 => Some(Isa::NeonDot),
            6 => Some(Isa::NeonI8mm),
            _ => None,
        }
    }

    /// Whether this CPU (and OS) can run the path, and the build contains it.
    pub fn is_supported(self) -> bool {
        match self {
            Isa::Portable => true,
            _ => supported(self),
        }
    }

    /// The fastest supported path: AVX-512 VNNI, then AVX-VNNI, then AVX2 on x86-64; i8mm,
    /// then dot product, then NEON on aarch64; else portable.
    pub fn detect() -> Isa {
        Isa::ALL
            .into_iter()
            .rev()
            .find(|i| i.is_supported())
            .unwrap_or(Isa::Portable)
    }

    /// The value added to every `i8` input inside the path's dot products (`u8` paths:
    /// 128), which the caller's `corr` compensates: [`crate::mac_tile`] adds
    /// `corr + Σ (x + input_bias) * w`.
    pub const fn input_bias(self) -> i32 {
        match self {
            Isa::AvxVnni | Isa::Avx512Vnni => 128,
            Isa::Portable | Isa::Avx2 | Isa::Neon | Isa::NeonDot | Isa::NeonI8mm => 0,
        }
    }

    /// Whether the path is exact only for weights in `[-127, 127]` (the sign trick of
    /// AVX2 cannot negate -128); the convolution drivers check the weights before using it.
    pub const fn needs_symmetric_weights(self) -> bool {
        matches!(self, Isa::Avx2)
    }
}

impl core::fmt::Display for Isa {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(self.name())
    }
}

/// A path proven usable on this CPU: only [`Kernels::new`] (which checks
/// [`Isa::is_supported`]), [`Kernels::detect`] and [`Kernels::PORTABLE`] make one, so the
/// kernels may run its instructions.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Kernels {
    isa: Isa,
}

impl Kernels {
    /// The portable path (always available).
    pub const PORTABLE: Kernels = Kernels { isa: Isa::Portable };

    /// `isa`, if this CPU supports it.
    pub fn new(isa: Isa) -> Option<Kernels> {
        isa.is_supported().then_some(Kernels { isa })
    }

    /// The fastest supported path ([`Isa::detect`]).
    pub fn detect() -> Kernels {
        Kernels { isa: Isa::detect() }
    }

    /// The path.
    pub const fn isa(self) -> Isa {
        self.isa
    }

    /// `self`, or the portable path when `self` needs weights in `[-127, 127]` and
    /// `weights_symmetric` says they are not (the drivers' fallback).
    pub const fn for_weights(self, weights_symmetric: bool) -> Kernels {
        if self.isa.needs_symmetric_weights() && !weights_symmetric {
            Kernels::PORTABLE
        } else {
            self
        }
    }

    /// Every path, `Some` where this CPU supports it (tests run each and name the others).
    pub fn each() -> [(Isa, Option<Kernels>); Isa::ALL.len()] {
        Isa::ALL.map(|isa| (isa, Kernels::new(isa)))
    }
}

impl Default for Kernels {
    fn default() -> Self {
        Kernels::detect()
    }
}

/// Whether the build enables a path's target features at compile time.
const fn compiled_in(isa: Isa) -> bool {
    match isa {
        Isa::Portable => true,
        Isa::Avx2 => cfg!(all(
            feature = "x86",
            target_arch = "x86_64",
            target_feature = "avx2"
        )),
        Isa::AvxVnni => cfg!(all(
            feature = "x86",
            target_arch = "x86_64",
            target_feature = "avx2",
            target_feature = "avxvnni"
        )),
        Isa::Avx512Vnni => cfg!(all(
            feature = "x86",
            target_arch = "x86_64",
            target_feature = "avx2",
            target_feature = "avx512f",
            target_feature = "avx512bw",
            target_feature = "avx512vnni"
        )),
        Isa::Neon => cfg!(all(
            feature = "aarch64",
            target_arch = "aarch64",
            target_feature = "neon"
        )),
        Isa::NeonDot => cfg!(all(
            feature = "aarch64",
            target_arch = "aarch64",
            target_feature = "neon",
            target_feature = "dotprod"
        )),
        Isa::NeonI8mm => cfg!(all(
            feature = "aarch64",
            target_arch = "aarch64",
            target_feature = "neon",
            target_feature = "i8mm"
        )),
    }
}

/// The CPU's answer for every path, asked once and kept: on a virtual machine each `cpuid`
/// traps to the hypervisor, and the 30-odd of `Kernels::each` were 6 % of a fuzz input's
/// time (an `Engine::new`'s detection 6 % more). The answer cannot change while the process
/// runs, so two threads that both ask first store the same bits (relaxed order suffices).
#[cfg(any(
    all(feature = "x86", feature = "runtime-detect", target_arch = "x86_64"),
    all(
        feature = "aarch64",
        feature = "runtime-detect",
        target_arch = "aarch64",
        target_os = "linux"
    )
))]
mod detected {
    use super::Isa;
    use core::sync::atomic::{AtomicU8, Ordering};

    /// The CPU query of this architecture.
    #[cfg(target_arch = "x86_64")]
    pub(super) const ASK: fn(Isa) -> bool = super::cpu::has;
    #[cfg(target_arch = "aarch64")]
    pub(super) const ASK: fn(Isa) -> bool = super::arm::has;

    /// Bit `isa as u8` for every path the CPU has, and [`ASKED`] once they are known.
    static PATHS: AtomicU8 = AtomicU8::new(0);
    const ASKED: u8 = 1 << 7;
    const _: () = assert!(Isa::ALL.len() < 8);

    /// Whether the CPU has `isa`, by [`ASK`] the first time only.
    pub(super) fn has(isa: Isa) -> bool {
        let mut bits = PATHS.load(Ordering::Relaxed);
        if bits & ASKED == 0 {
            bits = Isa::ALL
                .into_iter()
                .filter(|&i| ASK(i))
                .fold(ASKED, |b, i| b | (1 << i as u8));
            PATHS.store(bits, Ordering::Relaxed);
        }
        bits & (1 << isa as u8) != 0
    }
}

#[cfg(any(
    all(feature = "x86", feature = "runtime-detect", target_arch = "x86_64"),
    all(
        feature = "aarch64",
        feature = "runtime-detect",
        target_arch = "aarch64",
        target_os = "linux"
    )
))]
fn supported(isa: Isa) -> bool {
    compiled_in(isa) || detected::has(isa)
}

#[cfg(not(any(
    all(feature = "x86", feature = "runtime-detect", target_arch = "x86_64"),
    all(
        feature = "aarch64",
        feature = "runtime-detect",
        target_arch = "aarch64",
        target_os = "linux"
    )
)))]
fn supported(isa: Isa) -> bool {
    compiled_in(isa)
}

/// Whether the CPU has FMA3 with the AVX registers saved (the float comparator of the peak
/// bench, [`crate::peak::Mix::Avx2F32Fma`]; no int8 path needs it).
pub(crate) fn has_fma() -> bool {
    let compiled = cfg!(all(target_arch = "x86_64", target_feature = "fma"));
    #[cfg(all(feature = "x86", feature = "runtime-detect", target_arch = "x86_64"))]
    let compiled = compiled || cpu::has_fma();
    compiled
}

#[cfg(all(feature = "x86", feature = "runtime-detect", target_arch = "x86_64"))]
#[allow(unsafe_code)]
mod cpu {
    use super::Isa;
    use core::arch::x86_64::{__cpuid_count, _xgetbv, CpuidResult};

    /// `cpuid` of `leaf` / `sub_leaf`. The intrinsic is safe in recent Rust but `unsafe` in
    /// older releases, the workspace MSRV among them, so the call sits in a block that is
    /// unused on the former.
    #[allow(unused_unsafe)]
    fn cpuid(leaf: u32, sub_leaf: u32) -> CpuidResult {
        // SAFETY: `cpuid` exists on every x86-64 CPU and has no preconditions.
        unsafe { __cpuid_count(leaf, sub_leaf) }
    }

    const fn bit(x: u32, b: u32) -> bool {
        (x >> b) & 1 == 1
    }

    /// XCR0, the register state the OS saves on context switches.
    ///
    /// # Safety
    /// The CPU must report OSXSAVE (cpuid leaf 1, ECX bit 27): then `xgetbv` exists and is
    /// enabled by the OS.
    #[target_feature(enable = "xsave")]
    unsafe fn xcr0() -> u64 {
        // SAFETY: `xgetbv` with ECX = 0 is valid whenever OSXSAVE is set (caller's contract).
        unsafe { _xgetbv(0) }
    }

    /// FMA3 (cpuid leaf 1, ECX bit 12) on a CPU that has the AVX2 path (its registers saved).
    pub(super) fn has_fma() -> bool {
        has(Isa::Avx2) && bit(cpuid(1, 0).ecx, 12)
    }

    /// Whether the CPU has `isa` and the OS saves its registers.
    pub(super) fn has(isa: Isa) -> bool {
        let max_leaf = cpuid(0, 0).eax;
        if max_leaf < 7 {
            return false;
        }
        let l1 = cpuid(1, 0);
        let (osxsave, avx) = (bit(l1.ecx, 27), bit(l1.ecx, 28));
        if !(osxsave && avx) {
            return false;
        }
        // SAFETY: OSXSAVE is set (checked above).
        let xcr0 = unsafe { xcr0() };
        let ymm_saved = xcr0 & 0x6 == 0x6; // SSE + AVX state
        let zmm_saved = xcr0 & 0xe6 == 0xe6; // + opmask, ZMM_Hi256, Hi16_ZMM
        let l7 = cpuid(7, 0);
        let avx2 = ymm_saved && bit(l7.ebx, 5);
        match isa {
            Isa::Portable => true,
            Isa::Avx2 => avx2,
            Isa::AvxVnni => avx2 && bit(cpuid(7, 1).eax, 4),
            // AVX2 as well: every AVX-512 VNNI CPU has it, and the path's stem kernel
            // (`crate::pairs`) and epilogues use it.
            Isa::Avx512Vnni => {
                avx2 && zmm_saved && bit(l7.ebx, 16) && bit(l7.ebx, 30) && bit(l7.ecx, 11)
            }
            Isa::Neon | Isa::NeonDot | Isa::NeonI8mm => false,
        }
    }
}

/// aarch64 Linux: the dot-product and i8mm paths from the ID registers, or the hwcaps.
#[cfg(all(
    feature = "aarch64",
    feature = "runtime-detect",
    target_arch = "aarch64",
    target_os = "linux"
))]
#[allow(unsafe_code)]
mod arm {
    use super::Isa;

    /// `AT_HWCAP` / `AT_HWCAP2` (linux/auxvec.h) and their bits (arch/arm64 uapi hwcap.h).
    const AT_HWCAP: u64 = 16;
    const AT_HWCAP2: u64 = 26;
    const HWCAP_ASIMD: u64 = 1 << 1;
    const HWCAP_CPUID: u64 = 1 << 11;
    const HWCAP_ASIMDDP: u64 = 1 << 20;
    const HWCAP2_I8MM: u64 = 1 << 13;

    unsafe extern "C" {
        /// glibc / musl / bionic: the auxiliary vector entry `kind`, 0 when absent.
        fn getauxval(kind: core::ffi::c_ulong) -> core::ffi::c_ulong;
    }

    fn auxval(kind: u64) -> u64 {
        // c_ulong is u64 on every aarch64 Linux ABI (LP64).
        // SAFETY: getauxval has no preconditions (an unknown `kind` returns 0); the C
        // library of every Linux target provides it.
        let v: u64 = unsafe { getauxval(kind as core::ffi::c_ulong) };
        v
    }

    /// Field `at` (4 bits) of an ID register.
    const fn field(reg: u64, at: u32) -> u64 {
        (reg >> at) & 0xf
    }

    /// (ID_AA64ISAR0_EL1, ID_AA64ISAR1_EL1).
    ///
    /// # Safety
    /// The kernel emulates EL0 reads of the ID registers (`HWCAP_CPUID` is set); otherwise
    /// `mrs` traps (SIGILL).
    unsafe fn id_registers() -> (u64, u64) {
        let (isar0, isar1): (u64, u64);
        // SAFETY: reading the ID registers has no side effects; the caller's contract makes
        // the read legal at EL0 (the kernel traps and emulates it).
        unsafe {
            core::arch::asm!(
                "mrs {0}, ID_AA64ISAR0_EL1",
                "mrs {1}, ID_AA64ISAR1_EL1",
                out(reg) isar0,
                out(reg) isar1,
                options(nomem, nostack, preserves_flags),
            );
        }
        (isar0, isar1)
    }

    /// (dot product, i8mm) from the ID registers when the kernel exposes them, else from
    /// the hwcaps.
    fn features() -> (bool, bool) {
        let hwcap = auxval(AT_HWCAP);
        if hwcap & HWCAP_ASIMD == 0 {
            return (false, false);
        }
        if hwcap & HWCAP_CPUID != 0 {
            // SAFETY: HWCAP_CPUID is set: the kernel emulates the ID register reads.
            let (isar0, isar1) = unsafe { id_registers() };
            // ISAR0.DP (bits 47:44) >= 1: SDOT / UDOT; ISAR1.I8MM (bits 55:52) >= 1.
            return (field(isar0, 44) >= 1, field(isar1, 52) >= 1);
        }
        let hwcap2 = auxval(AT_HWCAP2);
        (hwcap & HWCAP_ASIMDDP != 0, hwcap2 & HWCAP2_I8MM != 0)
    }

    /// Whether the CPU has `isa` (Advanced SIMD itself is part of every aarch64 Linux
    /// system).
    pub(super) fn has(isa: Isa) -> bool {
        let (dot, i8mm) = features();
        match isa {
            Isa::Portable => true,
            Isa::Neon => auxval(AT_HWCAP) & HWCAP_ASIMD != 0,
            Isa::NeonDot => dot,
            Isa::NeonI8mm => i8mm,
            Isa::Avx2 | Isa::AvxVnni | Isa::Avx512Vnni => false,
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    extern crate std;
    use super::{Isa, Kernels};
    use std::vec::Vec;

    /// Every path this CPU runs; the others are named on stderr (the tests must say
    /// loudly what they could not check here).
    pub(crate) fn each_supported() -> Vec<Kernels> {
        let mut out = Vec::new();
        for (isa, k) in Kernels::each() {
            match k {
                Some(k) => out.push(k),
                None => {
                    std::eprintln!("SKIPPED: the {isa} kernels (this CPU does not support them)")
                }
            }
        }
        out
    }

    #[test]
    fn names_round_trip_and_detection_is_consistent() {
        for isa in Isa::ALL {
            assert_eq!(Isa::from_name(isa.name()), Some(isa));
            assert_eq!(Isa::from_u8(isa as u8), Some(isa));
        }
        assert_eq!(Isa::from_name("sse9"), None);
        assert_eq!(Isa::from_u8(7), None);
        let best = Isa::detect();
        assert!(best.is_supported());
        assert!(Isa::Portable.is_supported());
        assert!(Isa::ALL.iter().all(|&i| i <= best || !i.is_supported()));
        assert_eq!(Kernels::detect().isa(), best);
        // AVX-VNNI and AVX-512 VNNI imply AVX2 on every CPU that has them.
        if Isa::AvxVnni.is_supported() || Isa::Avx512Vnni.is_supported() {
            assert!(Isa::Avx2.is_supported());
        }
        // The dot-product and i8mm paths run NEON epilogues; aarch64 always has NEON.
        if Isa::NeonDot.is_supported() || Isa::NeonI8mm.is_supported() {
            assert!(Isa::Neon.is_supported());
        }
        assert_eq!(
            Isa::Neon.is_supported(),
            cfg!(all(feature = "aarch64", target_arch = "aarch64"))
        );
        std::eprintln!("detected: {best}");
    }

    /// The kept answer is the CPU's, asked again now, for every path.
    #[cfg(any(
        all(feature = "x86", feature = "runtime-detect", target_arch = "x86_64"),
        all(
            feature = "aarch64",
            feature = "runtime-detect",
            target_arch = "aarch64",
            target_os = "linux"
        )
    ))]
    #[test]
    fn the_kept_detection_is_the_cpus_answer() {
        for isa in Isa::ALL {
            let fresh = super::compiled_in(isa) || super::detected::ASK(isa);
            assert_eq!(isa.is_supported(), fresh || isa == Isa::Portable, "{isa}");
        }
    }
}
