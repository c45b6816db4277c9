#!/usr/bin/env python3
"""The aarch64 cost model of docs/BENCHMARKS.md (issue 24): expected int8 network time per
board from the kernels' inner-loop instruction counts and published core throughputs.

Nothing here is measured on an aarch64 CPU (none is available to the project); the inputs:
- instruction counts per path: counted in `aarch64-linux-gnu-objdump -d` of the aarch64
  release build (`bash scripts/aarch64.sh cargo test --release -p trav-kernels-simd --target
  aarch64-unknown-linux-gnu --no-run`), symbols trav_kernels_simd::aarch64::{neon,dot,mmla}::mac_tile;
- throughputs: Arm's Software Optimization Guides (Cortex-A76, Cortex-A78AE, Neoverse N1) as
  recalled, not re-read for this: two 128-bit ASIMD pipes (V0, V1), SDOT 2 per cycle, SMULL
  on V0 only and SADALP on V1 only (1 per cycle each), ZIP / EXT / ADD / MOV 2 per cycle, two
  loads per cycle, 4 instructions decoded per cycle. Estimates;
- the MAC split by input channels: MinkUNet34C's 63 convolutions on the KITTI 00/000000
  voxel counts (docs/BENCHMARKS.md, "MAC counts"), k3 neighbours 8 / 9 / 10 / 11 / 12 per
  level (which reproduces the measured 33.0 GMACs at 0.2 m to 0.3 %);
- what the driver costs beyond the microkernel (gathers, partial tiles, requantisation):
  the per-layer share of the exact peak that the same driver reaches on the AVX2 path
  (docs/BENCHMARKS.md, Zen 3 per-layer table: 57-75 % for the big layers, 34-40 % for 32 /
  64 channels), and the Zen 3 run's time outside the convolutions (986 / 395 ms in all at
  0.2 / 0.5 m, about 200 / 150 ms of it outside them, 80 ms of that preprocessing), scaled
  by clock.

Usage: python3 tools/aarch64_cost_model.py   (prints the Markdown tables)
"""

# Per-path inner loop, from the objdump (one loop iteration):
#   neon-dot : 6 rows x 8 channels x 16 inputs = 768 MACs in 61 instructions:
#              48 sdot (by element), 10 loads (6 row q + 8 weight q in 4 ldp), 3 integer
#   neon-i8mm: 6 rows x 8 channels x 8 inputs = 384 MACs in 27 instructions:
#              12 smmla, 4 zip, 4 loads (7 q), 7 integer / branch
#   neon     : 2 rows x 16 channels x 4 inputs = 128 MACs in 42 instructions:
#              16 smull, 16 sadalp, 4 ext, 4 loads (ldp x2, ld1r x2), 2 integer / branch
PATHS = {
    # name: (MACs per iteration, instructions, cycles per iteration on a 2 x 128-bit core)
    "neon-dot": (768, 61, 48 / 2),            # V-bound: 48 sdot at 2 / cycle
    "neon-i8mm": (384, 27, (12 + 4) / 2),     # N2 / V1 class: 12 smmla + 4 zip at 2 / cycle
    "neon": (128, 42, max(16, 16, (16 + 16 + 4) / 2)),  # SMULL V0-only, SADALP V1-only
}
# Per 8-channel pass of 6 rows (neon-dot): accumulator set-up + the epilogue (12 load-add-
# store of the output rows): about 22 vector instructions, 12 cycles; per input group the
# pass costs 6 cycles (12 sdot).
DOT_PASS_OVERHEAD_CYCLES = 12

BOARDS = [
    # name, core, GHz, cores
    ("Raspberry Pi 5 / RK3588 (Cortex-A76)", "A76", 2.4, 4),
    ("Jetson AGX Orin 32 GB (Cortex-A78AE)", "A78AE", 2.2, 8),
    ("Jetson AGX Orin 64 GB (Cortex-A78AE)", "A78AE", 2.2, 12),
    ("Graviton2 (Neoverse N1)", "N1", 2.5, 4),
]

# MAC share by C_in at 0.2 m (see macs_by_cin) and the driver's efficiency on top of the
# microkernel per class (the Zen 3 AVX2 per-layer figures: the same tiled driver).
DRIVER = {2: 0.03, 32: 0.34, 64: 0.40, 96: 0.59, 128: 0.63, 192: 0.68, 256: 0.62, 384: 0.75}
ZEN3_GHZ = 3.5            # Zen 3 EPYC boost clock (the measurement's host; KVM, estimate)
ZEN3_OTHER_MS = {0.2: 200.0, 0.5: 150.0}   # outside the convolutions, 1 thread
GMACS = {0.2: 33.0, 0.5: 9.8}
VOXELS = {0.2: [29506, 12637, 4826, 1677, 507], 0.5: [9372, 3370, 1107, 363, 124]}
THREAD_SPEEDUP = {1: 1.0, 4: 3.2}   # 2 threads measured 1.5-1.84x; 4 assumed 3.2x


def layers(v, n=(8, 9, 10, 11, 12), n5=40):
    """(c_in, c_out, pairs) of MinkUNet34C's 63 convolutions."""
    out = [(2, 32, v[0] * n5), (32, 32, v[0])]
    out += [(32, 32, v[1] * n[1])] * 4 + [(32, 32, v[1])]
    out += [(32, 64, v[2] * n[2]), (32, 64, v[2])] + [(64, 64, v[2] * n[2])] * 5 + [(64, 64, v[2])]
    out += [(64, 128, v[3] * n[3]), (64, 128, v[3])] + [(128, 128, v[3] * n[3])] * 7
    out += [(128, 128, v[3])]
    out += [(128, 256, v[4] * n[4]), (128, 256, v[4])] + [(256, 256, v[4] * n[4])] * 11
    out += [(256, 256, v[3]), (384, 256, v[3] * n[3]), (384, 256, v[3])]
    out += [(256, 256, v[3] * n[3])] * 3
    out += [(256, 128, v[2]), (192, 128, v[2] * n[2]), (192, 128, v[2])]
    out += [(128, 128, v[2] * n[2])] * 3
    out += [(128, 96, v[1]), (128, 96, v[1] * n[1]), (128, 96, v[1])] + [(96, 96, v[1] * n[1])] * 3
    out += [(96, 96, v[0]), (128, 96, v[0] * n[0]), (128, 96, v[0])] + [(96, 96, v[0] * n[0])] * 3
    out += [(96, 1, v[0])]
    return out


def kernel_eff(c_in):
    """neon-dot microkernel efficiency at this reduction length (epilogue amortised)."""
    g = c_in / 4
    return 6 * g / (6 * g + DOT_PASS_OVERHEAD_CYCLES)


def main():
    print("| path | MACs / iteration | instructions / MAC | vector ops / MAC | MACs / cycle (2 x 128-bit) |")
    print("|---|---:|---:|---:|---:|")
    vops = {"neon-dot": 48, "neon-i8mm": 16, "neon": 36}
    for name, (macs, ins, cyc) in PATHS.items():
        print(f"| {name} | {macs} | {ins / macs:.3f} | {vops[name] / macs:.3f} | {macs / cyc:.1f} |")
    print()
    print("| board | GMAC/s per core at the sdot rate | 0.2 m, 1 core | 0.2 m, 4 cores | "
          "0.5 m, 1 core | 0.5 m, 4 cores | 0.2 m, all cores |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for board, core, ghz, cores in BOARDS:
        peak = 32 * ghz  # neon-dot GMAC/s per core at the sdot issue rate
        cells = []
        for voxel in (0.2, 0.5):
            ls = layers(VOXELS[voxel])
            scale = GMACS[voxel] * 1e9 / sum(c * o * p for c, o, p in ls)
            t_conv = sum(c * o * p * scale / (peak * 1e9 * kernel_eff(max(c, 4)) * DRIVER[c])
                         for c, o, p in ls)
            t_one = t_conv + ZEN3_OTHER_MS[voxel] / 1e3 * ZEN3_GHZ / ghz
            cells += [f"{1e3 * t_one / THREAD_SPEEDUP[th]:.0f} ms" for th in (1, 4)]
            if voxel == 0.2:
                t_all = t_one / min(cores * 0.8, 8.0)
        print(f"| {board} | {peak:.1f} | " + " | ".join(cells) + f" | {1e3 * t_all:.0f} ms ({cores}) |")
    print()
    for voxel in (0.2, 0.5):
        ls = layers(VOXELS[voxel])
        print(f"voxel {voxel} m: model {sum(c * o * p for c, o, p in ls) / 1e9:.2f} GMACs "
              f"(measured {GMACS[voxel]}; the split is scaled to it)")
    print("microkernel efficiency (epilogue amortised), neon-dot: "
          + ", ".join(f"C_in {c}: {100 * kernel_eff(c):.0f} %" for c in (32, 64, 96, 128, 256, 384)))


if __name__ == "__main__":
    main()
