#!/usr/bin/env python3
"""Float forward time of MinkUNet34C (synthetic weights) in MinkowskiEngine 0.5.4 on the CPU.

Usage (from the repo root):
    OMP_NUM_THREADS=1 .venv-ref/bin/python tools/reference/bench_minkowski.py [--scan kitti00_000000]
        [--voxels 0.05,0.1,0.2,0.35,0.5] [--threads 1,2] [--runs 5] > tools/reference/bench_minkowski.out.md

Whole scan after the 45 m crop; features from the Open3D pipeline; input built as the
authors do (make_field). Kernels from SYNTHETIC_WEIGHTS.md, BN calibrated on the input
(as in the fixtures). Timed: net(field.sparse()) + slice + sigmoid, eval, no_grad, median
of --runs after one warm-up, for torch.set_num_threads(t). The field is rebuilt for
every run (ME caches kernel maps in the coordinate manager: a fresh field means every
kernel map is built inside the timed forward, as in a real per-scan inference).
MACs = sum over the 63 convolutions of kernel-map pairs x C_in x C_out (pairs counted
with numpy from the coordinates each convolution sees).
"""

import argparse
import os
import platform
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import me_common as mc  # noqa: E402
import trav_ref as tr  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402
import MinkowskiEngine as ME  # noqa: E402

import minkunet  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--scan", default="kitti00_000000")
    ap.add_argument("--voxels", default="0.05,0.1,0.2,0.35,0.5")
    ap.add_argument("--threads", default="1,2")
    ap.add_argument("--runs", type=int, default=5)
    a = ap.parse_args()
    voxels = [float(x) for x in a.voxels.split(",")]
    threads = [int(x) for x in a.threads.split(",")]

    xyz, pts, feats = tr.cropped_scan(a.scan)

    rows = []
    for v in voxels:
        torch.set_num_threads(1)
        field, _ = mc.make_field(pts, feats, v)
        sinput = field.sparse()
        net = minkunet.MinkUNet34C(2, 1)
        mc.set_synthetic_kernels(net)
        mc.calibrate_bn(net, sinput, 7, lambda: mc.make_field(pts, feats, v)[0].sparse())
        net.eval()
        recs, remove = mc.record_convs(net)
        with torch.no_grad():
            net(sinput)
        remove()
        pairs = mc.conv_pair_table(recs)
        assert len(pairs) == 63
        macs = sum(r["macs"] for r in pairs)
        n_vox = len(sinput)
        times = {}
        for t in threads:
            torch.set_num_threads(t)
            ts = []
            for rep in range(a.runs + 1):
                f, _ = mc.make_field(pts, feats, v)
                t0 = time.perf_counter()
                with torch.no_grad():
                    s = f.sparse()
                    out = net(s)
                    p = torch.sigmoid(out.slice(f).F)
                t1 = time.perf_counter()
                if rep > 0:
                    ts.append(t1 - t0)
            times[t] = (float(np.median(ts)), float(np.min(ts)))
        rows.append((v, n_vox, macs, times, pairs))
        print(f"voxel {v}: {n_vox} voxels, {macs / 1e9:.3f} GMACs, " +
              ", ".join(f"{t} thr {m * 1e3:.0f} ms" for t, (m, _) in times.items()), file=sys.stderr)

    torch.set_num_threads(1)
    print(f"## MinkowskiEngine {ME.__version__} MinkUNet34C float forward, {a.scan} "
          f"({xyz.shape[0]} points, {len(pts)} after the 45 m crop)\n")
    print(f"torch {torch.__version__}, numpy {np.__version__}, Python {platform.python_version()}, "
          f"{os.cpu_count()} logical CPUs, OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS')}; "
          f"synthetic weights; time = field.sparse() + forward + slice + sigmoid, eval, no_grad, "
          f"median (min) of {a.runs} runs after one warm-up, fresh TensorField per run.\n")
    print(f"Command: `{tr.command_line()}`\n")
    print(f"Load average (1/5/15 min) at the end: {os.getloadavg()[0]:.1f} / {os.getloadavg()[1]:.1f} / "
          f"{os.getloadavg()[2]:.1f} on {os.cpu_count()} CPUs (other jobs share this machine).\n")
    hdr = "| voxel m | voxels | GMACs | " + " | ".join(f"{t} thread{'s' if t > 1 else ''} ms" for t in threads) + " |"
    print(hdr)
    print("|---:|---:|---:|" + "---:|" * len(threads))
    for v, n, macs, times, _ in rows:
        print(f"| {v} | {n} | {macs / 1e9:.3f} | " +
              " | ".join(f"{times[t][0] * 1e3:.0f} ({times[t][1] * 1e3:.0f})" for t in threads) + " |")
    print("\nPer-stride voxel counts (tensor stride: coordinates):\n")
    print("| voxel m | s1 | s2 | s4 | s8 | s16 |")
    print("|---:|---:|---:|---:|---:|---:|")
    for v, n, macs, times, pairs in rows:
        cnt = {}
        for r in pairs:
            cnt[r["out_stride"]] = r["n_out"]
        print(f"| {v} | " + " | ".join(str(cnt.get(s, "")) for s in [1, 2, 4, 8, 16]) + " |")


if __name__ == "__main__":
    main()
