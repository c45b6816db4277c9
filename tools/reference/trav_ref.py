"""Shared helpers of the reference (oracle) scripts: scan loading and the authors'
Open3D preprocessing (normals + normalised height), as in
antonio-santo/traversability_analysis src/dataloader2f.py (mode "test").

Import this module before anything that loads OpenMP (it pins the thread count to 1
unless the caller already set OMP_NUM_THREADS).
"""

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import json  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402

import numpy as np  # noqa: E402

REPO = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))

SCANS = {
    "kitti00_000000": "data/semantickitti/sequences/00/velodyne/000000.bin",
    "kitti00_000001": "data/semantickitti/sequences/00/velodyne/000001.bin",
    "kitti00_000002": "data/semantickitti/sequences/00/velodyne/000002.bin",
    "rellis00000_000104": "data/rellis3d/00000/os1_cloud_node_kitti_bin/000104.bin",
    "os1_64_frame0": "data/ouster/os1-64_frame0.bin",
}

CROP_RADIUS = 45.0
CELL = 0.03  # 3 cm down-sampling grid of the normals
NORMAL_RADIUS = 0.15
NORMAL_MAX_NN = 40

CROP_RULE = (
    "keep rows with xyz != (0,0,0) and sqrt(x^2+y^2+z^2) < 45.0; norm computed as "
    "np.linalg.norm(p.astype(float64), axis=1) i.e. sqrt((x*x + y*y) + z*z) in float64 "
    "(the authors' pattern: distances = np.linalg.norm(points, axis=1); "
    "np.delete(points, np.where(distances >= R)))"
)


def load_bin(path):
    """N x 4 little-endian f32 (x, y, z, intensity)."""
    if not os.path.isabs(path):
        path = os.path.join(REPO, path)
    a = np.fromfile(path, dtype="<f4")
    assert a.size % 4 == 0, path
    return a.reshape(-1, 4)


def crop_masks(xyz32, radius=CROP_RADIUS):
    """Returns (no_return, outside_crop, keep) boolean masks over the input rows."""
    no_return = np.all(xyz32 == 0.0, axis=1)
    p = xyz32.astype(np.float64)
    d = np.linalg.norm(p, axis=1)
    keep = (~no_return) & (d < radius)
    outside = (~no_return) & ~keep
    return no_return, outside, keep


def cropped_scan(name):
    """Bench input: the scan `SCANS[name]`'s xyz, its points inside the crop and their
    `(n_z, Z)` features (float32); returns (xyz, pts, feats)."""
    xyz = load_bin(SCANS[name])[:, :3]
    _, _, keep = crop_masks(xyz)
    pts = np.ascontiguousarray(xyz[keep])
    return xyz, pts, normals_and_z(pts).astype(np.float32)


def open3d_version():
    import open3d as o3d

    return o3d.__version__


def normals_and_z(pts32, cell=CELL, radius=NORMAL_RADIUS, max_nn=NORMAL_MAX_NN, stats=False):
    """The authors' feature pipeline on the points given (already cropped).

    pts32: (N, 3) float32 (or float64) points.  Returns features (N, 2) float32
    (n_z, Z) and, if stats, a dict of diagnostics about the 3 cm cells.
    """
    import open3d as o3d

    p64 = np.asarray(pts32, dtype=np.float64)
    pcd = o3d.geometry.PointCloud()
    pcd.points = o3d.utility.Vector3dVector(p64)
    down, _cubic_id, traces = pcd.voxel_down_sample_and_trace(
        cell, pcd.get_min_bound(), pcd.get_max_bound(), approximate_class=True
    )
    down.estimate_normals(
        search_param=o3d.geometry.KDTreeSearchParamHybrid(radius=radius, max_nn=max_nn)
    )
    down.orient_normals_to_align_with_direction()  # default (0, 0, 1)
    cell_normals = np.asarray(down.normals)
    n = p64.shape[0]
    nz = np.full(n, np.nan, dtype=np.float64)
    for k, t in enumerate(traces):
        nz[np.asarray(t)] = cell_normals[k, 2]
    assert not np.isnan(nz).any(), "every point must belong to a cell"
    z = p64[:, 2]
    zmin, zmax = float(z.min()), float(z.max())
    zn = (z - zmin) / (zmax - zmin)
    feats = np.stack([nz, zn], axis=1).astype(np.float32)
    if not stats:
        return feats
    kd = o3d.geometry.KDTreeFlann(down)
    dpts = np.asarray(down.points)
    n_small = 0
    for q in dpts:
        k, _, _ = kd.search_hybrid_vector_3d(q, radius, max_nn)
        if k < 3:
            n_small += 1
    st = {
        "n_cells": int(len(dpts)),
        "n_cells_nz_eq_1": int(np.count_nonzero(cell_normals[:, 2] == 1.0)),
        "n_cells_neigh_lt_3": int(n_small),
        "z_min": zmin,
        "z_max": zmax,
        "cell_normals": cell_normals,
        "cell_points": dpts,
    }
    return feats, st


def command_line():
    return "cd " + REPO + " && OMP_NUM_THREADS=" + os.environ.get("OMP_NUM_THREADS", "") + \
        " .venv-ref/bin/python " + " ".join([os.path.relpath(os.path.abspath(sys.argv[0]), REPO)] + sys.argv[1:])


def git_rev():
    try:
        return subprocess.check_output(["git", "-C", REPO, "rev-parse", "HEAD"], stderr=subprocess.DEVNULL).decode().strip()
    except Exception:
        return None


def write_json(path, obj):
    with open(path, "w") as f:
        json.dump(obj, f, indent=1, sort_keys=False)
        f.write("\n")
