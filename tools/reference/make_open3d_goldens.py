#!/usr/bin/env python3
"""Open3D golden features (n_z, Z) for the Rust preprocessing.

Usage (from the repo root):
    OMP_NUM_THREADS=1 .venv-ref/bin/python tools/reference/make_open3d_goldens.py
        [--out tests/fixtures/open3d] [--check-reference]

Writes tests/fixtures/open3d/<name>/{features.npy, meta.json} for kitti00_000000 and
rellis00000_000104. features.npy: float32 (N_input, 2), columns (n_z, Z), rows in the
input order of the .bin file, NaN in both columns for rows that were dropped (no-return
xyz == 0 rows, or outside the 45 m crop).

--check-reference also prints the n_z == 1 cell count of KITTI 00/000000 with and
without the crop (REFERENCE.md 2.2 quotes 10,263 of 108,542 cells).
"""

import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import trav_ref as tr  # noqa: E402  (sets OMP_NUM_THREADS=1)

import numpy as np  # noqa: E402

FIXTURES = ["kitti00_000000", "rellis00000_000104"]


def make_one(name, out_root):
    raw = tr.load_bin(tr.SCANS[name])
    xyz = raw[:, :3]
    no_ret, outside, keep = tr.crop_masks(xyz)
    feats_kept, st = tr.normals_and_z(xyz[keep], stats=True)
    feats = np.full((xyz.shape[0], 2), np.nan, dtype=np.float32)
    feats[keep] = feats_kept
    d = os.path.join(out_root, name)
    os.makedirs(d, exist_ok=True)
    np.save(os.path.join(d, "features.npy"), feats)
    meta = {
        "scan": tr.SCANS[name],
        "n_input": int(xyz.shape[0]),
        "n_no_return": int(no_ret.sum()),
        "n_outside_crop": int(outside.sum()),
        "n_kept": int(keep.sum()),
        "n_cells": st["n_cells"],
        "z_min": st["z_min"],
        "z_max": st["z_max"],
        "n_cells_nz_eq_1": st["n_cells_nz_eq_1"],
        "n_cells_hybrid_neighbourhood_lt_3": st["n_cells_neigh_lt_3"],
        "crop_rule": tr.CROP_RULE,
        "cell_size": tr.CELL,
        "grid": "voxel_down_sample_and_trace(0.03, min_bound, max_bound, approximate_class=True) "
                "with the cropped cloud's own get_min_bound()/get_max_bound()",
        "normals": "estimate_normals(KDTreeSearchParamHybrid(radius=0.15, max_nn=40)); "
                   "orient_normals_to_align_with_direction() (default +z); each point gets its cell's normal",
        "Z": "(z - z_min) / (z_max - z_min) over kept points, float64, cast to float32",
        "dtype": "float32 (N_input, 2), NaN rows = dropped",
        "open3d_version": tr.open3d_version(),
        "numpy_version": np.__version__,
        "omp_num_threads": os.environ.get("OMP_NUM_THREADS"),
        "command": tr.command_line(),
    }
    tr.write_json(os.path.join(d, "meta.json"), meta)
    print(f"{name}: input {meta['n_input']} no-return {meta['n_no_return']} outside {meta['n_outside_crop']} "
          f"kept {meta['n_kept']} cells {meta['n_cells']} nz==1 {meta['n_cells_nz_eq_1']} "
          f"neigh<3 {meta['n_cells_hybrid_neighbourhood_lt_3']}")
    return meta


def check_reference():
    raw = tr.load_bin(tr.SCANS["kitti00_000000"])
    xyz = raw[:, :3]
    no_ret, _, keep = tr.crop_masks(xyz)
    for label, sel in [("no crop (all non-zero rows)", ~no_ret), ("45 m crop", keep)]:
        _, st = tr.normals_and_z(xyz[sel], stats=True)
        print(f"kitti00_000000 {label}: {st['n_cells_nz_eq_1']} of {st['n_cells']} cells n_z == 1; "
              f"{st['n_cells_neigh_lt_3']} cells with < 3 neighbours")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=os.path.join(tr.REPO, "tests", "fixtures", "open3d"))
    ap.add_argument("--check-reference", action="store_true")
    a = ap.parse_args()
    for n in FIXTURES:
        make_one(n, a.out)
    if a.check_reference:
        check_reference()


if __name__ == "__main__":
    main()
