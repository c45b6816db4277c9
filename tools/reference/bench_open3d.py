#!/usr/bin/env python3
"""Times the authors' preprocessing step by step on one scan, one thread.

Usage (from the repo root):
    OMP_NUM_THREADS=1 .venv-ref/bin/python tools/reference/bench_open3d.py [--scan kitti00_000000] [--runs 7]
        > tools/reference/bench_open3d.out.md

Steps: crop (zero rows + 45 m, float64 norm), down-sample (Open3D 3 cm
voxel_down_sample_and_trace), normals (estimate_normals hybrid 0.15 m / 40 +
orient to +z), features (scatter cell normals to points + normalised Z), voxelise
(numpy: floor(p / 0.2) in float64, np.unique rows + inverse, per-voxel mean of the
features with np.bincount). Median (and min) of --runs runs; each run rebuilds every
object so that no step sees state left by a previous run.
"""

import argparse
import os
import platform
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import trav_ref as tr  # noqa: E402

import numpy as np  # noqa: E402
import open3d as o3d  # noqa: E402


def one_run(xyz, voxel):
    t = {}
    t0 = time.perf_counter()
    _, _, keep = tr.crop_masks(xyz)
    p = xyz[keep].astype(np.float64)
    t1 = time.perf_counter()
    t["crop"] = t1 - t0

    pcd = o3d.geometry.PointCloud()
    pcd.points = o3d.utility.Vector3dVector(p)
    down, _, traces = pcd.voxel_down_sample_and_trace(
        tr.CELL, pcd.get_min_bound(), pcd.get_max_bound(), approximate_class=True)
    t2 = time.perf_counter()
    t["down-sample 3 cm"] = t2 - t1

    down.estimate_normals(search_param=o3d.geometry.KDTreeSearchParamHybrid(
        radius=tr.NORMAL_RADIUS, max_nn=tr.NORMAL_MAX_NN))
    down.orient_normals_to_align_with_direction()
    t3 = time.perf_counter()
    t["normals"] = t3 - t2

    cn = np.asarray(down.normals)
    nz = np.empty(p.shape[0])
    for k, tt in enumerate(traces):
        nz[np.asarray(tt)] = cn[k, 2]
    z = p[:, 2]
    zmin, zmax = z.min(), z.max()
    feats = np.stack([nz, (z - zmin) / (zmax - zmin)], axis=1).astype(np.float32)
    t4 = time.perf_counter()
    t["features"] = t4 - t3

    c = np.floor(p / voxel).astype(np.int32)
    uc, inv = np.unique(c, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    cnt = np.bincount(inv, minlength=len(uc)).astype(np.float32)
    vf = np.stack([np.bincount(inv, weights=feats[:, j], minlength=len(uc)) for j in range(2)], axis=1)
    vf = (vf / cnt[:, None]).astype(np.float32)
    t5 = time.perf_counter()
    t["voxelise 0.2 m"] = t5 - t4
    t["total"] = t5 - t0
    sizes = {"kept": int(p.shape[0]), "cells": len(down.points), "voxels": int(len(uc))}
    return t, sizes


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--scan", default="kitti00_000000")
    ap.add_argument("--runs", type=int, default=7)
    ap.add_argument("--voxel", type=float, default=0.2)
    a = ap.parse_args()
    xyz = tr.load_bin(tr.SCANS[a.scan])[:, :3]
    one_run(xyz, a.voxel)  # warm-up (page cache, lazy init)
    runs = []
    for _ in range(a.runs):
        t, sizes = one_run(xyz, a.voxel)
        runs.append(t)
    keys = list(runs[0].keys())
    print(f"## Open3D preprocessing, {a.scan} ({xyz.shape[0]} points in, {sizes['kept']} kept, "
          f"{sizes['cells']} 3 cm cells, {sizes['voxels']} voxels at {a.voxel} m)\n")
    print(f"open3d {o3d.__version__}, numpy {np.__version__}, Python {platform.python_version()}, "
          f"OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS')}, {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} logical CPUs; median and min of {a.runs} runs after one warm-up.\n")
    print(f"Command: `{tr.command_line()}`\n")
    print(f"Load average (1/5/15 min) at the end: {os.getloadavg()[0]:.1f} / {os.getloadavg()[1]:.1f} / "
          f"{os.getloadavg()[2]:.1f} on {os.cpu_count()} CPUs (other jobs share this machine).\n")
    print("| step | median ms | min ms |")
    print("|---|---:|---:|")
    for k in keys:
        v = np.array([r[k] for r in runs]) * 1e3
        print(f"| {k} | {np.median(v):.1f} | {v.min():.1f} |")


if __name__ == "__main__":
    main()
