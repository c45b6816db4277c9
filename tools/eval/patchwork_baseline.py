#!/usr/bin/env python3
"""Patchwork++ ground segmentation as a traversability baseline for `trav eval`.

Runs Patchwork++ (PyPI `pypatchworkpp`) on every scan of a dataset folder (the layouts of
`trav eval`: SemanticKITTI `sequences/NN/velodyne/X.bin` + `labels/X.label`, RELLIS-3D
`SEQ/os1_cloud_node_kitti_bin/X.bin` + `SEQ/os1_cloud_node_semantickitti_label_id/X.label`,
or a plain folder of `X.bin` + `X.label`), calls ground = traversable, and writes into OUT:

  patchwork/<seq>_<frame>.npy   one float32 per point: 1 ground, 0 not, NaN for points
                                Patchwork++ returned in neither set;
  patchwork_baseline.json       the index `trav eval` reads (`--baseline FILE`, or found in
                                its `--out` folder): method, parameters, and per scan the
                                predictions path and this script's own metrics.

The script's metrics follow `trav eval` (within 45 m, the dataset's label map from
`data/labels/*.toml`, ignored labels left out; per scan then averaged over scans, and
pooled); `trav eval` recomputes them from the predictions, so its column is authoritative.

Usage:
  .venv-ref/bin/pip install pypatchworkpp numpy
  .venv-ref/bin/python tools/eval/patchwork_baseline.py --dataset semantickitti \
      --root data/semantickitti --out /tmp/eval-kitti [--sequences 00] [--sensor-height 1.723]
"""

import argparse
import json
import math
import pathlib
import sys
import tomllib

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[2]
MAPS = {
    "semantickitti": "semantic-kitti.toml",
    "kitti": "semantic-kitti.toml",
    "rellis3d": "rellis3d.toml",
    "rellis": "rellis3d.toml",
    "semanticusl": "semanticusl.toml",
}
LAYOUTS = {"velodyne": "labels", "os1_cloud_node_kitti_bin": "os1_cloud_node_semantickitti_label_id"}


def label_map(dataset):
    name = MAPS.get(dataset.lower().replace("-", "").replace("_", ""))
    if name is None:
        sys.exit(f"unknown dataset {dataset!r} (known: {', '.join(sorted(MAPS))})")
    table = tomllib.loads((ROOT / "data" / "labels" / name).read_text())["labels"]
    lut = np.full(65536, -1, np.int8)  # -1 ignored, 1 traversable, 0 not
    for k, v in table.items():
        lut[int(k)] = {"traversable": 1, "not_traversable": 0}.get(v["class"], -1)
    return lut


def same_sequence(a, b):
    return a == b or (a.isdigit() and b.isdigit() and int(a) == int(b))


def scans(root, sequences):
    out = []
    for scan in sorted(root.rglob("*.bin")):
        if any(p.startswith(".") or p.startswith("target") for p in scan.relative_to(root).parts[:-1]):
            continue
        d = scan.parent
        if d.name in LAYOUTS:
            seq = d.parent.name
            labels = d.parent / LAYOUTS[d.name] / (scan.stem + ".label")
        else:
            seq = d.resolve().name
            labels = scan.with_suffix(".label")
        if sequences and not any(same_sequence(s, seq) for s in sequences):
            continue
        out.append((seq, scan.stem, scan, labels if labels.is_file() else None))
    return out


def confusion(t, p):
    return {
        "tp": int(((t == 1) & (p == 1)).sum()),
        "fp": int(((t == 0) & (p == 1)).sum()),
        "tn": int(((t == 0) & (p == 0)).sum()),
        "fn": int(((t == 1) & (p == 0)).sum()),
    }


def metrics(c):
    r = lambda a, b: a / b if b else 0.0
    tp, fp, tn, fn = c["tp"], c["fp"], c["tn"], c["fn"]
    it, inn = r(tp, tp + fp + fn), r(tn, tn + fp + fn)
    return {
        "precision": r(tp, tp + fp),
        "recall": r(tp, tp + fn),
        "f1": r(2 * tp, 2 * tp + fp + fn),
        "accuracy": r(tp + tn, tp + fp + tn + fn),
        "iou_traversable": it,
        "iou_not_traversable": inn,
        "mean_iou": 0.5 * (it + inn),
    }


def main():
    ap = argparse.ArgumentParser(description="Patchwork++ baseline for trav eval")
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--root", required=True, type=pathlib.Path)
    ap.add_argument("--out", required=True, type=pathlib.Path)
    ap.add_argument("--sequences", default="", help="comma-separated, default all")
    ap.add_argument("--max-scans", type=int)
    ap.add_argument("--range", type=float, default=45.0, help="metrics range, metres")
    ap.add_argument("--sensor-height", type=float, help="Patchwork++ sensor_height (default: its own, 1.723 m for KITTI)")
    a = ap.parse_args()

    import pypatchworkpp

    lut = label_map(a.dataset)
    params = pypatchworkpp.Parameters()
    params.verbose = False
    if a.sensor_height is not None:
        params.sensor_height = a.sensor_height
    pw = pypatchworkpp.patchworkpp(params)
    seqs = [s.strip() for s in a.sequences.split(",") if s.strip()]
    todo = scans(a.root, seqs)
    if a.max_scans is not None:
        todo = todo[: a.max_scans]
    if not todo:
        sys.exit(f"no scans under {a.root}")
    pred_dir = a.out / "patchwork"
    pred_dir.mkdir(parents=True, exist_ok=True)
    entries, per_scan, pooled = [], [], {"tp": 0, "fp": 0, "tn": 0, "fn": 0}
    for i, (seq, frame, scan, labels) in enumerate(todo):
        cloud = np.fromfile(scan, dtype=np.float32).reshape(-1, 4).astype(np.float64)
        pw.estimateGround(cloud)
        pred = np.full(len(cloud), np.nan, np.float32)
        pred[np.asarray(pw.getNongroundIndices(), dtype=np.int64)] = 0.0
        pred[np.asarray(pw.getGroundIndices(), dtype=np.int64)] = 1.0
        name = f"{seq}_{frame}.npy"
        np.save(pred_dir / name, pred)
        e = {"sequence": seq, "frame": frame, "scan": str(scan), "predictions": f"patchwork/{name}",
             "points": len(cloud), "time_s": float(pw.getTimeTaken()) / 1e6 if hasattr(pw, "getTimeTaken") else None}
        if labels is not None:
            raw = np.fromfile(labels, dtype=np.uint32) & 0xFFFF
            t = lut[raw]
            d = np.linalg.norm(cloud[:, :3], axis=1)
            keep = (t >= 0) & np.isfinite(d) & (d < a.range) & ~np.isnan(pred)
            c = confusion(t[keep], pred[keep].astype(np.int8))
            e["confusion"], e["metrics"] = c, metrics(c)
            if sum(c.values()):
                per_scan.append(e["metrics"])
            for k in pooled:
                pooled[k] += c[k]
        entries.append(e)
        print(f"\r{i + 1}/{len(todo)} scans", end="", file=sys.stderr, flush=True)
    print(file=sys.stderr)
    mean = {k: float(np.mean([m[k] for m in per_scan])) for k in per_scan[0]} if per_scan else None
    index = {
        "method": "Patchwork++",
        "pypatchworkpp_version": getattr(pypatchworkpp, "__version__", None),
        "ground_is": "traversable",
        "dataset": a.dataset,
        "range_m": a.range,
        "parameters": {k: getattr(params, k) for k in dir(params) if not k.startswith("_") and isinstance(getattr(params, k), (int, float, bool))},
        "per_scan_mean": mean,
        "pooled": metrics(pooled),
        "pooled_confusion": pooled,
        "scans": entries,
    }
    path = a.out / "patchwork_baseline.json"
    path.write_text(json.dumps(index, indent=1, default=lambda x: None if isinstance(x, float) and math.isnan(x) else x) + "\n")
    if mean:
        print(f"Patchwork++ over {len(per_scan)} scans: per-scan mean F1 {mean['f1']:.4f} acc {mean['accuracy']:.4f} "
              f"IoU(trav) {mean['iou_traversable']:.4f}; pooled F1 {index['pooled']['f1']:.4f}")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
