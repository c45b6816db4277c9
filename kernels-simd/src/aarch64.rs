//! The aarch64 dot-product path: the documented extension point (not compiled yet).
//!
//! Robot compute modules with Armv8.2-A dot-product instructions (Jetson Orin's Cortex-A78AE,
//! Raspberry Pi 5's Cortex-A76, RK3588's A76 cores) run `sdot` / `udot`: four `i8 x i8`
//! products summed into each `i32` lane of a 128-bit vector, the same `[C_in / 4][NR][4]`
//! group layout `trav_spec::layout::pack_conv_weights` writes for `vpdpbusd`. No machine
//! of this project builds or runs aarch64 yet (no cross toolchain or target is installable
//! here), so this module holds no code yet; until then aarch64 runs `portable`'s
//! auto-vectorised loop (NEON `smlal`), which is bit-identical by construction.
//!
//! To add it (one file, one implementation, the shape of `x86/avxvnni.rs`):
//! 1. `Isa::NeonDot` in `isa.rs` with `input_bias() == 0` (`sdot` is signed x signed: no
//!    `u8` flip, no correction) and detection through `HWCAP_ASIMDDP` (Linux `getauxval`,
//!    which needs std: the host passes it in) or `ID_AA64ISAR0_EL1.DP` on bare metal;
//! 2. here, `#[target_feature(enable = "dotprod")] unsafe fn mac_tile(acc, at, t)`: per
//!    panel of 16 channels four `int32x4_t` accumulators per row, `vld1q_s8` of the 64
//!    group bytes, `vdupq_n_s32` of the row's 4 inputs as one word, `vdotq_laneq_s32`;
//!    `MR = 6` rows x 4 vectors = 24 of the 32 NEON registers;
//! 3. dispatch in `crate::mac_tile`, and the tests run it like every other path
//!    (`every_path_matches_portable_and_the_definition`, `extreme_sums_are_exact_on_every_path`,
//!    the core's kernel proptests and the full-network cross-ISA test pick it up through
//!    `Kernels::each`).
