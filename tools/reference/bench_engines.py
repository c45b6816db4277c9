#!/usr/bin/env python3
"""MinkUNet34C per scan, side by side in one run: MinkowskiEngine 0.5.4 (float, CPU, 1
thread), spconv 2.3.8 (float, CPU, 1 thread; skipped, and said so, when not installed),
trav's float reference and trav's int8 core (both single-threaded), on the same KITTI scan,
same machine, back to back.

  OMP_NUM_THREADS=1 .venv-ref/bin/python tools/reference/bench_engines.py [--voxels 0.1,0.2,0.5] [--runs 3]

What each time covers:
- MinkowskiEngine: TensorField.sparse() + forward (kernel maps built inside) + slice +
  sigmoid (bench_minkowski.py; synthetic weights, features from Open3D);
- spconv: voxelisation + forward (indice pairs built inside) + gather + sigmoid
  (bench_spconv.py; random weights, the same features and voxel set);
- trav float / int8: `trav infer --engine float|int8` wall time of preprocessing (crop,
  3 cm normals, features, ~0.1 s) + voxelisation + kernel maps + network + slice, with the
  shipped trained weights; preprocessing alone is reported on its own row. int8 runs with
  `--threads 1` (the comparison) and, in the last column, `--threads 2`.
Medians of --runs.
"""

import argparse
import os
import re
import statistics
import subprocess
import sys

REPO = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
SCAN = "data/semantickitti/sequences/00/velodyne/000000.bin"


def trav_ms(args):
    out = subprocess.run([os.path.join(REPO, "target/release/trav"), *args], cwd=REPO, check=True,
                         capture_output=True, text=True).stdout
    m = re.search(r"([0-9.]+) ms", out)
    return float(m.group(1)), out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--voxels", default="0.1,0.2,0.5")
    ap.add_argument("--runs", type=int, default=3)
    a = ap.parse_args()
    subprocess.run(["cargo", "build", "--release", "-q", "-p", "trav-host", "--bin", "trav"], cwd=REPO, check=True)
    voxels = [float(v) for v in a.voxels.split(",")]
    me = subprocess.run([sys.executable, os.path.join(REPO, "tools/reference/bench_minkowski.py"),
                         "--voxels", a.voxels, "--threads", "1", "--runs", str(a.runs)],
                        cwd=REPO, check=True, capture_output=True, text=True).stdout
    sp_ms = {}
    try:
        sp = subprocess.run([sys.executable, os.path.join(REPO, "tools/reference/bench_spconv.py"),
                             "--voxels", a.voxels, "--threads", "1", "--runs", str(a.runs)],
                            cwd=REPO, check=True, capture_output=True, text=True).stdout
        for line in sp.splitlines():
            cells = [c.strip() for c in line.strip("|").split("|")]
            if len(cells) == 3 and "(" in cells[2] and re.fullmatch(r"[0-9.]+", cells[0]):
                sp_ms[float(cells[0])] = float(cells[2].split()[0])
    except subprocess.CalledProcessError as e:
        print(f"spconv skipped (`pip install spconv==2.3.8` into this venv to compare): {e.stderr.strip().splitlines()[-1:]}\n")
    me_ms, me_macs, me_vox = {}, {}, {}
    for line in me.splitlines():
        cells = [c.strip() for c in line.strip("|").split("|")]
        if len(cells) == 4 and "(" in cells[3] and re.fullmatch(r"[0-9.]+", cells[0]):
            v = float(cells[0])
            me_vox[v], me_macs[v] = int(cells[1]), float(cells[2])
            me_ms[v] = float(cells[3].split()[0])
    tmp = os.path.join(REPO, "target", "bench-engines")
    os.makedirs(tmp, exist_ok=True)
    pre = statistics.median(trav_ms(["features", SCAN, "--out", os.path.join(tmp, "f.npy")])[0] for _ in range(a.runs))
    cpu = next((l.split(":", 1)[1].strip() for l in open("/proc/cpuinfo") if l.startswith("model name")), "unknown CPU")
    isa = re.search(r"([a-z0-9-]+) kernels", trav_ms(["infer", SCAN, "--threads", "1", "--out", os.path.join(tmp, "i")])[1])
    print(f"## MinkUNet34C on {SCAN} (122,253 points after the 45 m crop), one run, back to back\n")
    print(f"CPU: {cpu} ({os.cpu_count()} cores); trav int8 kernels: {isa.group(1) if isa else '?'} (auto-detected)\n")
    print("Command: `OMP_NUM_THREADS=1 .venv-ref/bin/python tools/reference/bench_engines.py "
          f"--voxels {a.voxels} --runs {a.runs}`; median of {a.runs}; 1 thread each.\n")
    print(f"trav preprocessing alone (crop, 3 cm normals, features): {pre:.0f} ms\n")
    print("| voxel m | voxels | GMACs | MinkowskiEngine float ms | spconv float ms | trav float ms | trav int8 ms | int8 vs ME | int8 vs spconv | int8 vs trav float | trav int8 ms, 2 threads |")
    print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for v in voxels:
        fl = statistics.median(trav_ms(["infer", SCAN, "--engine", "float", "--voxel", str(v), "--out", os.path.join(tmp, "f")])[0] for _ in range(a.runs))
        i8 = statistics.median(trav_ms(["infer", SCAN, "--engine", "int8", "--threads", "1", "--voxel", str(v), "--out", os.path.join(tmp, "i")])[0] for _ in range(a.runs))
        i8t = statistics.median(trav_ms(["infer", SCAN, "--engine", "int8", "--threads", "2", "--voxel", str(v), "--out", os.path.join(tmp, "i")])[0] for _ in range(a.runs))
        spv = sp_ms.get(v, float("nan"))
        print(f"| {v} | {me_vox.get(v, '')} | {me_macs.get(v, float('nan')):.1f} | {me_ms.get(v, float('nan')):.0f} | {spv:.0f} | {fl:.0f} | {i8:.0f} | "
              f"{me_ms.get(v, float('nan')) / i8:.1f}x | {spv / i8:.1f}x | {fl / i8:.1f}x | {i8t:.0f} |", flush=True)
    with open("/proc/loadavg") as f:
        print(f"\nLoad average at the end (2 shared CPUs): {f.read().split()[0]}")


if __name__ == "__main__":
    main()
