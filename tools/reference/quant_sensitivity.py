#!/usr/bin/env python3
"""Per-layer int8 sensitivity of a trav model: which quantisation point carries the error.

Simulates trav's int8 number formats in float (fake quantisation, MinkowskiEngine network)
and measures, against the unquantised network, the share of points whose label flips and
the mean |probability difference|, for:
  - `all`: every point quantised as the int8 engine does (weights per output channel in
    [-127, 127]; activations to 256 codes over the calibrated range: post-ReLU [0, hi],
    signed tensors asymmetric; the logit to 256 codes then the sigmoid table; the output
    probability to u8);
  - `only:<point>`: one point quantised, the rest float: its own contribution;
  - `all-but:<point>`: every point but one: what keeping that point wider would buy;
  - `acts`: every activation point quantised, weights / input / output float;
  - `--range-scale F`: every activation range widened F times (how much clipping costs);
  - `--wide G1,G2`: one `all` row per group, with the group's points at 16 bits (65,536 codes
    over the same range) instead of 8; a group is `+`-joined prefixes (`block1+block2`), or
    `activations` for every activation point: what a 16-bit kernel path would buy.
Point names are those of `<model>.calib.json` (trav_weights_gen::quantize::point_names),
plus `weights` (all weights) and `output_u8` (the u8 probability).

This is a guide for choosing precision, not the oracle: `trav compare` measures the real
integer engine. It uses the features `trav features` computes (tools/train/data.py).

  .venv-ref/bin/python tools/reference/quant_sensitivity.py models/minkunet34c_v0.2 \\
      SCAN.bin... [--calib C.json] [--points all,only,all-but] [--json OUT.json]
"""

import argparse
import json
import os
import sys

import numpy as np
import torch

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "train"))
import data  # noqa: E402
import train  # noqa: E402


LOGIT_CLAMP = 6.3  # trav_weights_gen::quantize::plan::LOGIT_CLAMP


def fq(t, lo, hi, bits=8):
    """Quantise-dequantise to 2^bits codes over [lo, hi] (lo <= 0 <= hi), zero exact."""
    lo, hi = min(lo, 0.0), max(hi, 0.0)
    if hi - lo <= 0:
        return torch.zeros_like(t)
    qmin, qmax = -(2 ** (bits - 1)), 2 ** (bits - 1) - 1
    s = (hi - lo) / float(qmax - qmin)
    zp = float(np.clip(np.round(qmin - lo / s), qmin, qmax))
    q = torch.clamp(torch.round(t / s) + zp, qmin, qmax)
    return (q - zp) * s


WEIGHT_BITS = 8  # --weight-bits
WEIGHT_SCALE = "max"  # --weight-scale


def fq_weights(w):
    """Per output channel symmetric [-127, 127] (at --weight-bits 8); ME kernels are [k, c_in, c_out].
    --weight-scale mse picks each channel's clip of least squared error (40 candidates, 0.5-1 x max)."""
    qmax = 2 ** (WEIGHT_BITS - 1) - 1
    dims = tuple(range(w.dim() - 1))
    m = w.abs().amax(dim=dims, keepdim=True).clamp_min(1e-12)
    if WEIGHT_SCALE == "max":
        s = m / qmax
        return torch.clamp(torch.round(w / s), -qmax, qmax) * s
    best, best_err = None, None
    for f in np.linspace(0.5, 1.0, 40):
        s = m * f / qmax
        q = torch.clamp(torch.round(w / s), -qmax, qmax) * s
        err = ((q - w) ** 2).sum(dim=dims, keepdim=True)
        if best is None:
            best, best_err = q, err
        else:
            better = err < best_err
            best = torch.where(better, q, best)
            best_err = torch.where(better, err, best_err)
    return best


class FakeQuant:
    """Forward hooks on the MinkowskiEngine network at trav's quantisation points."""

    def __init__(self, net, ranges):
        self.net, self.ranges, self.active, self.wide = net, ranges, set(), set()
        self.wide_scale = 1.0
        self.handles = []
        for name, mod in self.point_modules():
            self.handles.append(mod.register_forward_hook(self.hook(name)))

    def point_modules(self):
        n = self.net
        out = [("conv0p1s1", n.bn0), ("conv1p1s2", n.bn1), ("conv2p2s2", n.bn2),
               ("conv3p4s2", n.bn3), ("conv4p8s2", n.bn4), ("convtr4p16s2", n.bntr4),
               ("convtr5p8s2", n.bntr5), ("convtr6p4s2", n.bntr6), ("convtr7p2s2", n.bntr7),
               ("final", n.final)]
        for s in range(1, 9):
            for b, blk in enumerate(getattr(n, f"block{s}")):
                p = f"block{s}.{b}"
                out += [(p + ".conv1", blk.norm1), (p + ".conv2", blk.norm2), (p, blk)]
                if blk.downsample is not None:
                    out.append((p + ".downsample.0", blk.downsample))
        return out

    def hook(self, name):
        def f(_mod, _inp, out):
            if name not in self.active or name not in self.ranges:
                return None
            import MinkowskiEngine as ME
            lo, hi = self.ranges[name]
            bits = 16 if name in self.wide else 8
            if bits == 16:
                lo, hi = lo * self.wide_scale, hi * self.wide_scale
            return ME.SparseTensor(fq(out.F, lo, hi, bits), coordinate_map_key=out.coordinate_map_key,
                                   coordinate_manager=out.coordinate_manager)
        return f


def run(model, fqm, scan, active, weights_q, float_sd, thr, wide=frozenset()):
    fqm.active = {a for a in active if a not in ("weights", "output_u8", "input")}
    fqm.wide = set(wide)
    if weights_q:
        # `weights-float:<prefix>` in `active` keeps those layers' kernels float.
        keep = tuple(a.split(":", 1)[1] for a in active if a.startswith("weights-float:"))
        model.net.load_state_dict({k: (fq_weights(v) if k.endswith("kernel") and not k.startswith(keep) else v)
                                   for k, v in float_sd.items()})
    feats = scan.feats
    if "input" in active:
        r0, r1 = fqm.ranges["input.0"], fqm.ranges["input.1"]
        feats = np.stack([fq(torch.from_numpy(feats[:, 0]), *r0).numpy(),
                          fq(torch.from_numpy(feats[:, 1]), *r1).numpy()], 1).astype(np.float32)
    with torch.no_grad():
        p = torch.sigmoid(model.point_logits([(scan.xyz, feats)])).numpy()
    if weights_q:
        model.net.load_state_dict(float_sd)
    if "output_u8" in active:
        p = np.round(p * 255.0) / 255.0
    return p


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("base", help="model path without extension (.safetensors, .json, .calib.json beside)")
    ap.add_argument("scans", nargs="+")
    ap.add_argument("--calib", default=None)
    ap.add_argument("--points", default="all,only", help="all, acts, only, all-but (comma-separated)")
    ap.add_argument("--json", default=None)
    ap.add_argument("--select", default="", help="only:/all-but: rows for points starting with these (comma-separated)")
    ap.add_argument("--wide", default="", help="groups (comma-separated) of +-joined point prefixes run at 16 bits in an all row")
    ap.add_argument("--range-scale", type=float, default=1.0,
                    help="multiply every activation range (not the input's or the logit's) by this")
    ap.add_argument("--wide-range-scale", type=float, default=1.0,
                    help="widen the ranges of the --wide (16-bit) points by this: room for unseen outliers")
    ap.add_argument("--wide-base", default="",
                    help="a group (as --wide) run at 16 bits in every row, only: and all-but: included: "
                         "the residual of a 16-bit engine")
    ap.add_argument("--weights-float", default="",
                    help="layer prefixes (comma-separated, state-dict keys: conv0p1s1, block4, final): one all row "
                         "each with that layer's weights float: which layer's int8 weights carry the error")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--weight-bits", type=int, default=8)
    ap.add_argument("--weight-scale", default="max", choices=["max", "mse"])
    a = ap.parse_args()
    global WEIGHT_BITS, WEIGHT_SCALE
    WEIGHT_BITS, WEIGHT_SCALE = a.weight_bits, a.weight_scale
    torch.set_num_threads(a.threads)
    card = json.load(open(a.base + ".json"))
    cal = json.load(open(a.calib or a.base + ".calib.json"))
    ranges = {k: (v["lo"], v["hi"]) for k, v in cal["tensors"].items()}
    if a.range_scale != 1.0:  # widen every activation range (not the logit's): how much clipping costs
        ranges = {k: (lo * a.range_scale, hi * a.range_scale) if k != "final" and not k.startswith("input")
                  else (lo, hi) for k, (lo, hi) in ranges.items()}
    if "final" in ranges:  # the plan clamps the logit range (weights-gen LOGIT_CLAMP)
        lo, hi = ranges["final"]
        ranges["final"] = (max(lo, -LOGIT_CLAMP), min(hi, LOGIT_CLAMP))
    m = train.Model(card["architecture"], "me", card["voxel_size"])
    train.load_weights(m.net, a.base + ".safetensors")
    m.net.eval()
    float_sd = {k: v.clone() for k, v in m.net.state_dict().items()}
    fqm = FakeQuant(m.net, ranges)
    fqm.wide_scale = a.wide_range_scale
    thr = card["threshold"]
    scans = []
    for p in a.scans:
        scans.append(data.Scan(p, data.label_path(p), data.dataset_of(p)))
    points = ["input", "weights", "output_u8"] + [n for n, _ in fqm.point_modules()]
    every = set(points)
    if a.select:
        points = [p for p in points if any(p.startswith(x) for x in a.select.split(","))]
    configs = []
    modes = a.points.split(",")
    acts = [n for n, _ in fqm.point_modules() if n != "final"]
    base_wide = frozenset()
    if a.wide_base:
        pre = acts if a.wide_base == "activations" else a.wide_base.split("+")
        base_wide = frozenset(n for n in acts if any(n.startswith(x) for x in pre))
    if "all" in modes:
        configs.append(("all", every, base_wide))
    if "acts" in modes:
        configs.append(("acts", set(acts), base_wide))
    for g in filter(None, a.wide.split(",")):
        pre = acts if g == "activations" else g.split("+")
        w = frozenset(n for n in acts if any(n.startswith(x) for x in pre))
        configs.append((f"all,wide16:{g}", every, w))
        if "acts" in modes:
            configs.append((f"acts,wide16:{g}", set(acts), w))
    for w in filter(None, a.weights_float.split(",")):
        configs.append((f"all,weights-float:{w}", every | {f"weights-float:{w}"}, base_wide))
    if "only" in modes:
        configs += [(f"only:{p}", {p}, base_wide) for p in points]
    if "all-but" in modes:
        configs += [(f"all-but:{p}", every - {p}, base_wide) for p in points]
    ref = [run(m, fqm, s, set(), False, float_sd, thr) for s in scans]
    # How many points lie near the threshold: a flip needs |dp| at least their distance to it.
    margin = np.concatenate([np.abs(r - thr) for r in ref])
    near = {d: 100 * float(np.mean(margin < d)) for d in (0.002, 0.005, 0.01, 0.02, 0.05)}
    print("float points within d of the threshold: "
          + ", ".join(f"{d}: {v:.3f} %" for d, v in near.items()), flush=True)
    rows = []
    for name, active, wide in configs:
        flips, dps = [], []
        for s, r in zip(scans, ref):
            p = run(m, fqm, s, active, "weights" in active, float_sd, thr, wide)
            flips.append(float(np.mean((p >= thr) != (r >= thr))))
            dps.append(float(np.mean(np.abs(p - r))))
        row = {"config": name, "flip_pct": 100 * float(np.mean(flips)), "mean_abs_dp": float(np.mean(dps))}
        rows.append(row)
        print(f"{name:32s} flips {row['flip_pct']:.4f} %  mean|dp| {row['mean_abs_dp']:.5f}", flush=True)
    if a.json:
        json.dump({"model": a.base, "calibration": a.calib or a.base + ".calib.json",
                   "scans": a.scans, "near_threshold_pct": near, "rows": rows}, open(a.json, "w"), indent=1)


if __name__ == "__main__":
    main()
