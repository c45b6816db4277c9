#!/usr/bin/env python3
"""MinkowskiEngine float-oracle golden fixtures for the Rust network.

Usage (from the repo root, after `bash tools/reference/setup.sh me`):
    OMP_NUM_THREADS=1 .venv-ref/bin/python tools/reference/make_me_goldens.py [--only NAME] [--out DIR]

Fixtures (tests/fixtures/minkowski/<name>/):
  narrow_os1_64_v0.05, narrow_os1_64_v0.2 : MinkUNet14-style narrow net (full checkpoint
      stored: model.pth + model.safetensors) on the whole data/ouster/os1-64_frame0.bin
      (no-return rows dropped, 45 m crop).
  minkunet34c_kitti_crop_v0.1, minkunet34c_kitti_crop_v0.2 : full-width MinkUNet34C on
      KITTI 00/000000 points with -24 <= x < -8 and -12 <= y < 12 (after the 45 m crop);
      kernels from the PRNG spec (SYNTHETIC_WEIGHTS.md); every BN tensor and final.bias
      stored in bn_and_bias.pth (torch.save) and bn_and_bias.safetensors (same tensors).
Each folder: points.npy (N,3 f32), features.npy (N,2 f32: n_z, Z), voxel_coords.npy
(M,3 i32, ME's voxel order, no batch column), voxel_features.npy (M,2 f32),
point_to_voxel.npy (N i32), voxel_logits.npy (M f32), point_probs.npy (N f32), meta.json.
"""

import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import me_common as mc  # noqa: E402  (imports trav_ref first: OMP_NUM_THREADS=1)
import trav_ref as tr  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402
import MinkowskiEngine as ME  # noqa: E402

import minkunet  # noqa: E402
import synthetic_weights as sw  # noqa: E402

NARROW = dict(layers=(1, 1, 1, 1, 1, 1, 1, 1), planes=(8, 12, 16, 20, 16, 12, 12, 8), init_dim=8)
FULL = dict(layers=minkunet.LAYERS_34, planes=minkunet.PLANES_34C, init_dim=32)
KITTI_BOX = (-24.0, -8.0, -12.0, 12.0)  # x0 <= x < x1, y0 <= y < y1

FIXTURES = {
    "narrow_os1_64_v0.05": dict(arch="narrow", scan="os1_64_frame0", voxel=0.05, seed=1005),
    "narrow_os1_64_v0.2": dict(arch="narrow", scan="os1_64_frame0", voxel=0.2, seed=1020),
    "minkunet34c_kitti_crop_v0.1": dict(arch="34c", scan="kitti00_000000", voxel=0.1, seed=3410),
    "minkunet34c_kitti_crop_v0.2": dict(arch="34c", scan="kitti00_000000", voxel=0.2, seed=3420),
}


def fixture_points(spec):
    xyz = tr.load_bin(tr.SCANS[spec["scan"]])[:, :3]
    _, _, keep = tr.crop_masks(xyz)
    p = xyz[keep]
    sel = "no-return rows dropped, 45 m crop (" + tr.CROP_RULE + ")"
    if spec["arch"] == "34c":
        x0, x1, y0, y1 = KITTI_BOX
        m = (p[:, 0] >= x0) & (p[:, 0] < x1) & (p[:, 1] >= y0) & (p[:, 1] < y1)
        p = p[m]
        sel += f"; then {x0} <= x < {x1} and {y0} <= y < {y1} (float32 compares)"
    return np.ascontiguousarray(p, dtype=np.float32), sel


def _seq_avg(feats, inv, cnt, order, fma):
    """acc = acc + f * r (r = f32(1/count)) over each voxel's members in the given order,
    float32; fma=True rounds once per step (f*r + acc in float64 is exact enough)."""
    M = len(cnt)
    g = inv[order]
    start = np.r_[0, np.cumsum(cnt)[:-1]]
    pos = np.arange(len(inv)) - start[g]
    r = (np.float32(1.0) / cnt.astype(np.float32)).astype(np.float32)
    acc = np.zeros((M, feats.shape[1]), np.float32)
    for t in range(int(cnt.max())):
        sel = order[pos == t]
        v = inv[sel]
        if fma:
            acc[v] = (acc[v].astype(np.float64) + feats[sel].astype(np.float64) * r[v][:, None].astype(np.float64)).astype(np.float32)
        else:
            acc[v] = (acc[v] + (feats[sel] * r[v][:, None]).astype(np.float32)).astype(np.float32)
    return acc


def _ulps(a, b):
    ia = a.view(np.int32).astype(np.int64)
    ib = b.view(np.int32).astype(np.int64)
    ia = np.where(ia < 0, -(ia & 0x7FFFFFFF), ia)
    ib = np.where(ib < 0, -(ib & 0x7FFFFFFF), ib)
    return np.abs(ia - ib)


def checks_avg(points, feats, voxel, inv, vfeat):
    """Which float recipe reproduces ME's UNWEIGHTED_AVERAGE bits (CPU: spmm_average sorts
    the point->voxel rows with torch.sort (not stable), vals = f32(1/count), then a torch
    sparse COO x dense matmul = one saxpy (FMA) per member, in that order)."""
    M = vfeat.shape[0]
    cnt = np.bincount(inv, minlength=M)
    asc = np.lexsort((np.arange(len(inv)), inv))  # by voxel, then point index
    _, torch_order = torch.sort(torch.from_numpy(inv))
    torch_order = torch_order.numpy()
    a64 = np.zeros((M, 2))
    np.add.at(a64, inv, feats.astype(np.float64))
    mean64 = (a64 / cnt[:, None]).astype(np.float32)
    fma_asc = _seq_avg(feats, inv, cnt, asc, True)
    res = {
        "fma_f32_reciprocal_in_torch_sort_order": int(np.count_nonzero(_seq_avg(feats, inv, cnt, torch_order, True) != vfeat)),
        "fma_f32_reciprocal_ascending_point_index": int(np.count_nonzero(fma_asc != vfeat)),
        "mul_add_f32_reciprocal_ascending_point_index": int(np.count_nonzero(_seq_avg(feats, inv, cnt, asc, False) != vfeat)),
        "f64_mean_rounded_to_f32": int(np.count_nonzero(mean64 != vfeat)),
        "max_ulp_fma_ascending": int(_ulps(fma_asc, vfeat).max()),
        "max_ulp_f64_mean": int(_ulps(mean64, vfeat).max()),
        "max_abs_diff_f64_mean": float(np.abs(mean64.astype(np.float64) - vfeat).max()),
        "n_values": int(vfeat.size),
    }
    return res, int(cnt.max())


def float32_coord_check(points, feats, voxel, inv_ref, vc_ref):
    """How many points change voxel when ME gets float32 coordinates instead."""
    q64 = np.floor(points.astype(np.float64) / voxel)
    q32 = np.floor((points.astype(np.float64) / voxel).astype(np.float32).astype(np.float64))
    n_numpy = int(np.count_nonzero(np.any(q64 != q32, axis=1)))
    f = mc.make_field_f32coords(points, feats, voxel)
    s = f.sparse()
    inv = f.inverse_mapping(s.coordinate_map_key).numpy().astype(np.int64)
    c = s.C[:, 1:].numpy()
    per_point_ref = vc_ref[inv_ref]
    per_point = c[inv]
    n_me = int(np.count_nonzero(np.any(per_point != per_point_ref, axis=1)))
    return {"points_whose_voxel_changes_numpy": n_numpy, "points_whose_voxel_changes_me": n_me,
            "n_voxels_f32coords": int(len(c))}


def stats(t):
    F = t.F.detach().double().numpy()
    return {"tensor_stride": int(t.tensor_stride[0]), "n_coords": int(F.shape[0]), "channels": int(F.shape[1]),
            "sum": float(F.sum()), "sum_sq": float((F * F).sum()),
            "sum_abs": float(np.abs(F).sum())}


def make_one(name, spec, out_root):
    torch.manual_seed(0)
    arch = NARROW if spec["arch"] == "narrow" else FULL
    v = spec["voxel"]
    points, sel = fixture_points(spec)
    feats = tr.normals_and_z(points)
    field, bcoords = mc.make_field(points, feats, v)
    sinput = field.sparse()
    inv = field.inverse_mapping(sinput.coordinate_map_key).numpy().astype(np.int64)
    vcoords = sinput.C[:, 1:].numpy().astype(np.int32)
    assert (sinput.C[:, 0] == 0).all()
    vfeat = sinput.F.detach().numpy().astype(np.float32)

    net = minkunet.MinkUNet(2, 1, **arch)
    mc.set_synthetic_kernels(net)
    mc.calibrate_bn(net, sinput, spec["seed"], lambda: mc.make_field(points, feats, v)[0].sparse())
    net.eval()
    taps = {}
    recs, remove = mc.record_convs(net)
    with torch.no_grad():
        out = net(sinput, taps=taps)
        out_field = out.slice(field)
        probs = torch.sigmoid(out_field.F).numpy()[:, 0].astype(np.float32)
    remove()
    logits = out.F.detach().numpy()[:, 0].astype(np.float32)
    same_coords = bool(np.array_equal(out.C.numpy(), sinput.C.numpy()))
    sliced_equals_gather = bool(np.array_equal(out_field.F.numpy()[:, 0], logits[inv]))
    sig = torch.sigmoid(torch.from_numpy(logits)).numpy()
    assert np.array_equal(probs, sig[inv])

    # voxel order: first occurrence of each voxel in point order?
    first = np.full(len(vcoords), len(inv))
    np.minimum.at(first, inv, np.arange(len(inv)))
    first_occurrence_order = bool(np.all(np.diff(first) > 0))
    floor64 = np.floor(points.astype(np.float64) / v).astype(np.int32)
    assert np.array_equal(floor64, vcoords[inv]), "voxel of each point must be floor(p64 / v)"

    avg, max_pts = checks_avg(points, feats, v, inv, vfeat)
    f32chk = float32_coord_check(points, feats, v, inv, vcoords)
    pairs = mc.conv_pair_table(recs)
    total_macs = int(sum(r["macs"] for r in pairs))

    # determinism with 2 threads
    torch.set_num_threads(2)
    with torch.no_grad():
        field2, _ = mc.make_field(points, feats, v)
        out2 = net(field2.sparse())
    torch.set_num_threads(1)
    same_2_threads = bool(np.array_equal(out2.F.numpy()[:, 0], logits))
    diff_2_threads = float(np.abs(out2.F.numpy()[:, 0].astype(np.float64) - logits).max())

    d = os.path.join(out_root, name)
    os.makedirs(d, exist_ok=True)
    np.save(os.path.join(d, "points.npy"), points)
    np.save(os.path.join(d, "features.npy"), feats)
    np.save(os.path.join(d, "voxel_coords.npy"), vcoords)
    np.save(os.path.join(d, "voxel_features.npy"), vfeat)
    np.save(os.path.join(d, "point_to_voxel.npy"), inv.astype(np.int32))
    np.save(os.path.join(d, "voxel_logits.npy"), logits)
    np.save(os.path.join(d, "point_probs.npy"), probs)
    sd = net.state_dict()
    files = []
    if spec["arch"] == "narrow":
        torch.save(sd, os.path.join(d, "model.pth"))
        files.append("model.pth")
        try:
            from safetensors.torch import save_file
            save_file({k: t.contiguous() for k, t in sd.items()}, os.path.join(d, "model.safetensors"))
            files.append("model.safetensors")
        except ImportError:
            pass
    else:
        # the real torch.save format, and its safetensors twin (same keys and tensors)
        from safetensors.torch import save_file
        bn = mc.bn_and_bias_state(net)
        torch.save(bn, os.path.join(d, "bn_and_bias.pth"))
        files.append("bn_and_bias.pth")
        save_file({k: t.contiguous() for k, t in bn.items()}, os.path.join(d, "bn_and_bias.safetensors"))
        files.append("bn_and_bias.safetensors")

    # round trip: a fresh network built from the stored files gives the same logits
    net_rt = minkunet.MinkUNet(2, 1, **arch)
    if spec["arch"] == "narrow":
        net_rt.load_state_dict(torch.load(os.path.join(d, "model.pth")), strict=True)
    else:
        mc.set_synthetic_kernels(net_rt)
        from safetensors.torch import load_file
        bn_pth = torch.load(os.path.join(d, "bn_and_bias.pth"))
        bn_st = load_file(os.path.join(d, "bn_and_bias.safetensors"))
        assert bn_pth.keys() == bn_st.keys() and all(torch.equal(bn_pth[k], bn_st[k]) for k in bn_pth)
        missing, unexpected = net_rt.load_state_dict(bn_pth, strict=False)
        assert not unexpected and all(k.endswith(".kernel") for k in missing), (missing, unexpected)
    net_rt.eval()
    with torch.no_grad():
        lg_rt = net_rt(mc.make_field(points, feats, v)[0].sparse()).F.numpy()[:, 0]
    assert np.array_equal(lg_rt, logits), "stored weights do not reproduce the logits"

    n_params = int(sum(p.numel() for p in net.parameters()))
    n_buffers = int(sum(b.numel() for b in net.buffers()))
    n_nbt = int(sum(b.numel() for k, b in net.named_buffers() if k.endswith("num_batches_tracked")))
    bn_rm = np.concatenate([m.bn.running_mean.numpy() for _, m in minkunet.bn_modules(net)])
    bn_rv = np.concatenate([m.bn.running_var.numpy() for _, m in minkunet.bn_modules(net)])
    meta = {
        "fixture": name,
        "architecture": "MinkUNet34C" if spec["arch"] == "34c" else "MinkUNet14-narrow",
        "block": "BasicBlock",
        "layers": list(arch["layers"]), "planes": list(arch["planes"]), "init_dim": arch["init_dim"],
        "in_channels": 2, "out_channels": 1,
        "n_convolutions": len(minkunet.conv_modules(net)),
        "n_parameters": n_params,
        "n_buffer_elements": n_buffers,
        "n_num_batches_tracked": n_nbt,
        "voxel_size": v,
        "scan": tr.SCANS[spec["scan"]],
        "point_selection": sel,
        "n_points": int(len(points)),
        "n_voxels": int(len(vcoords)),
        "max_points_per_voxel": max_pts,
        "features": "Open3D pipeline of trav_ref.normals_and_z on exactly these points (Z normalised over them)",
        "pipeline": "coords = points.astype(float64) / voxel_size; ME.utils.sparse_collate([coords], [feats]) "
                    "(torch.floor in float64, int32, batch column 0 first); ME.TensorField(feats f32, coordinates, "
                    "quantization_mode=UNWEIGHTED_AVERAGE, minkowski_algorithm=SPEED_OPTIMIZED); sinput = field.sparse(); "
                    "out = net(sinput) (eval, no_grad); probs = sigmoid(out.slice(field).F)",
        "voxel_order_is_first_occurrence": first_occurrence_order,
        "output_coords_equal_input_coords_in_order": same_coords,
        "slice_equals_logits_gathered_by_point_to_voxel": sliced_equals_gather,
        "average_recipe_mismatches": avg,
        "float32_coordinates_variant": f32chk,
        "identical_logits_with_2_threads": same_2_threads,
        "max_abs_logit_diff_2_threads": diff_2_threads,
        "stored_weights_reproduce_logits_bitwise": True,
        "logits": {"mean": float(logits.mean()), "std": float(logits.std()), "min": float(logits.min()),
                   "max": float(logits.max())},
        "probs_fraction_in_0.02_0.98": float(np.mean((probs > 0.02) & (probs < 0.98))),
        "probs_fraction_gt_0.5": float(np.mean(probs > 0.5)),
        "bn_running_mean_range": [float(bn_rm.min()), float(bn_rm.max())],
        "bn_running_var_range": [float(bn_rv.min()), float(bn_rv.max())],
        "kernels": "SYNTHETIC_WEIGHTS.md (fnv1a64 + splitmix64), GAIN = %r" % sw.GAIN,
        "gain": sw.GAIN,
        "bn_seed": spec["seed"],
        "bn_calibration": mc.calibrate_bn.__doc__.strip(),
        "weights_files": files,
        "total_macs": total_macs,
        "conv_pairs": pairs,
        "versions": {"MinkowskiEngine": ME.__version__, "torch": torch.__version__, "numpy": np.__version__,
                     "open3d": tr.open3d_version()},
        "torch_threads": 1,
        "command": tr.command_line(),
    }
    if name == "minkunet34c_kitti_crop_v0.2":
        meta["intermediate_checksums"] = {
            "note": "float64 sums over the float32 output features of each stage; stem = "
                    "relu(bn0(conv0p1s1(x))), blockN = output of the whole blockN sequence, final = logits",
            **{k: stats(taps[k]) for k in ["stem", "block1", "block2", "block3", "block4", "block5",
                                              "block6", "block7", "block8", "final"]},
        }
    tr.write_json(os.path.join(d, "meta.json"), meta)
    print(f"{name}: N={len(points)} M={len(vcoords)} logits mean {logits.mean():.3f} std {logits.std():.3f} "
          f"probs in (0.02,0.98) {meta['probs_fraction_in_0.02_0.98']:.3f} >0.5 {meta['probs_fraction_gt_0.5']:.3f} "
          f"first-occ {first_occurrence_order} avg {avg} f32 {f32chk} 2thr {same_2_threads} MACs {total_macs:.4g}")
    return meta


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=os.path.join(tr.REPO, "tests", "fixtures", "minkowski"))
    ap.add_argument("--only", default=None)
    a = ap.parse_args()
    torch.set_num_threads(1)
    for n, spec in FIXTURES.items():
        if a.only and a.only != n:
            continue
        make_one(n, spec, a.out)


if __name__ == "__main__":
    main()
