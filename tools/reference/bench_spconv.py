#!/usr/bin/env python3
"""Float forward time of MinkUNet34C in spconv 2.3.8 on the CPU: the other sparse-convolution
engine a robot team would try (TOOLS.md: `pip install spconv`, CPU build).

Usage (from the repo root):
    OMP_NUM_THREADS=1 .venv-ref/bin/python tools/reference/bench_spconv.py [--scan kitti00_000000]
        [--voxels 0.2,0.5] [--threads 1] [--runs 5]

The same network as `minkunet.MinkUNet34C` (MinkowskiEngine's layout: k5 stem, k2 s2
down-sampling, BasicBlocks 2/3/4/6/2/2/2/2 with 1x1 shortcuts where the width changes,
k2 transposed up-sampling back onto the finer level's coordinates, concatenated skips, 1x1
head), built from `SubMConv3d`, `SparseConv3d` and `SparseInverseConv3d` with BatchNorm1d
+ ReLU on the features. Weights are PyTorch's random init (the time does not depend on the
values); eval mode, no_grad.

Same input as bench_minkowski.py: the whole scan after the 45 m crop, features
`(n_z, Z)` from the Open3D pipeline, voxel coordinates `floor(p / v)` (MinkowskiEngine's
quantisation, so both engines see the same voxel set) with the features averaged per voxel.
Timed per run: the voxelisation (numpy `unique` with the inverse map, then the mean), the
`SparseConvTensor`, the forward (every indice pair built inside, spconv keeps none across
tensors), the gather back to the points and the sigmoid. Median (min) of --runs after one
warm-up, for torch.set_num_threads(t). Prints one markdown row per voxel size.
"""

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import trav_ref as tr  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402
import torch.nn.functional as F  # noqa: E402
from torch import nn  # noqa: E402
import spconv  # noqa: E402
import spconv.pytorch as spc  # noqa: E402

LAYERS = (2, 3, 4, 6, 2, 2, 2, 2)
PLANES = (32, 64, 128, 256, 256, 128, 96, 96)
INIT_DIM = 32


def relu_bn(bn, x):
    return x.replace_feature(F.relu(bn(x.features)))


class BasicBlock(nn.Module):
    """ME's BasicBlock: conv3-bn-relu-conv3-bn, + (1x1 conv-bn of) the input, relu."""

    def __init__(self, cin, cout, key):
        super().__init__()
        self.conv1 = spc.SubMConv3d(cin, cout, 3, bias=False, indice_key=key)
        self.bn1 = nn.BatchNorm1d(cout)
        self.conv2 = spc.SubMConv3d(cout, cout, 3, bias=False, indice_key=key)
        self.bn2 = nn.BatchNorm1d(cout)
        self.ds = None
        if cin != cout:
            self.ds = spc.SubMConv3d(cin, cout, 1, bias=False, indice_key=key + "_1x1")
            self.ds_bn = nn.BatchNorm1d(cout)

    def forward(self, x):
        idt = x.features if self.ds is None else self.ds_bn(self.ds(x).features)
        out = relu_bn(self.bn1, self.conv1(x))
        out = self.conv2(out)
        return out.replace_feature(F.relu(self.bn2(out.features) + idt))


class MinkUNet34C(nn.Module):
    def __init__(self, cin=2, cout=1):
        super().__init__()
        self.stem = spc.SubMConv3d(cin, INIT_DIM, 5, bias=False, indice_key="s1k5")
        self.stem_bn = nn.BatchNorm1d(INIT_DIM)
        self.down, self.down_bn, self.enc = nn.ModuleList(), nn.ModuleList(), nn.ModuleList()
        inp = INIT_DIM
        for s in range(4):
            self.down.append(spc.SparseConv3d(inp, inp, 2, stride=2, bias=False, indice_key=f"down{s}"))
            self.down_bn.append(nn.BatchNorm1d(inp))
            blocks = []
            for b in range(LAYERS[s]):
                blocks.append(BasicBlock(inp, PLANES[s], f"s{2 ** (s + 1)}"))
                inp = PLANES[s]
            self.enc.append(nn.ModuleList(blocks))
        skips = [INIT_DIM] + list(PLANES[:3])  # widths of the skips, finest first
        self.up, self.up_bn, self.dec = nn.ModuleList(), nn.ModuleList(), nn.ModuleList()
        for d in range(4):
            s = 3 - d  # the down-sampling this up-sampling inverts
            self.up.append(spc.SparseInverseConv3d(inp, PLANES[4 + d], 2, bias=False, indice_key=f"down{s}"))
            self.up_bn.append(nn.BatchNorm1d(PLANES[4 + d]))
            inp = PLANES[4 + d] + skips[s]
            blocks = []
            for b in range(LAYERS[4 + d]):
                blocks.append(BasicBlock(inp, PLANES[4 + d], f"s{2 ** s}"))
                inp = PLANES[4 + d]
            self.dec.append(nn.ModuleList(blocks))
        self.final = spc.SubMConv3d(inp, cout, 1, bias=True, indice_key="s1_head")

    def forward(self, x):
        x = relu_bn(self.stem_bn, self.stem(x))
        skips = [x]
        for s in range(4):
            x = relu_bn(self.down_bn[s], self.down[s](x))
            for b in self.enc[s]:
                x = b(x)
            if s < 3:
                skips.append(x)
        for d in range(4):
            x = relu_bn(self.up_bn[d], self.up[d](x))
            x = x.replace_feature(torch.cat([x.features, skips[3 - d].features], 1))
            for b in self.dec[d]:
                x = b(x)
        return self.final(x)


def voxelise(pts, feats, v):
    """`floor(p / v)` voxels (MinkowskiEngine's quantisation), features averaged per voxel;
    returns the SparseConvTensor and the point -> voxel index."""
    q = np.floor(pts / v).astype(np.int32)
    uniq, inv = np.unique(q, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    cnt = np.bincount(inv, minlength=len(uniq)).astype(np.float32)
    f = np.zeros((len(uniq), feats.shape[1]), np.float32)
    np.add.at(f, inv, feats)
    f /= cnt[:, None]
    lo = uniq.min(0)
    idx = np.concatenate([np.zeros((len(uniq), 1), np.int32), uniq - lo], 1)
    shape = (uniq - lo).max(0) + 1
    t = spc.SparseConvTensor(torch.from_numpy(f), torch.from_numpy(idx), shape.tolist(), 1)
    return t, torch.from_numpy(inv.astype(np.int64))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--scan", default="kitti00_000000")
    ap.add_argument("--voxels", default="0.2,0.5")
    ap.add_argument("--threads", default="1")
    ap.add_argument("--runs", type=int, default=5)
    a = ap.parse_args()
    voxels = [float(x) for x in a.voxels.split(",")]
    threads = [int(x) for x in a.threads.split(",")]
    xyz, pts, feats = tr.cropped_scan(a.scan)
    torch.manual_seed(0)
    net = MinkUNet34C().eval()
    rows = []
    for v in voxels:
        n_vox = len(voxelise(pts, feats, v)[0].indices)
        times = {}
        for t in threads:
            torch.set_num_threads(t)
            ts = []
            for rep in range(a.runs + 1):
                t0 = time.perf_counter()
                with torch.no_grad():
                    x, inv = voxelise(pts, feats, v)
                    out = net(x)
                    p = torch.sigmoid(out.features[inv, 0])
                t1 = time.perf_counter()
                assert p.shape[0] == len(pts)
                if rep > 0:
                    ts.append(t1 - t0)
            times[t] = (float(np.median(ts)), float(np.min(ts)))
        rows.append((v, n_vox, times))
        print(f"voxel {v}: {n_vox} voxels, " +
              ", ".join(f"{t} thr {m * 1e3:.0f} ms" for t, (m, _) in times.items()), file=sys.stderr)
    print(f"## spconv {spconv.__version__} MinkUNet34C float forward (CPU), {a.scan} "
          f"({xyz.shape[0]} points, {len(pts)} after the 45 m crop)\n")
    print(f"torch {torch.__version__}; time = voxelisation + forward + gather + sigmoid, eval, no_grad, "
          f"median (min) of {a.runs} runs after one warm-up.\n")
    print("| voxel m | voxels | " + " | ".join(f"{t} thread{'s' if t > 1 else ''} ms" for t in threads) + " |")
    print("|---:|---:|" + "---:|" * len(threads))
    for v, n, times in rows:
        print(f"| {v} | {n} | " + " | ".join(f"{times[t][0] * 1e3:.0f} ({times[t][1] * 1e3:.0f})" for t in threads) + " |")


if __name__ == "__main__":
    main()
