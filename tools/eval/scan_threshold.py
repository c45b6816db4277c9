#!/usr/bin/env python3
"""Does a threshold chosen per scan without labels beat the card's fixed one? A study over
the leave-one-sequence-out folds (docs/TRAINING.md, "A threshold per scan").

Each fold's checkpoint scores its held-out KITTI sequence (scans that trained and chose
nothing for it) and the RELLIS-3D scan (which trained every fold: a training figure, kept
apart) with `trav infer --engine float`; then every rule below picks a threshold from the
scan's own probabilities, labels unseen, and the per-scan F1 is computed against the labels
(the label maps of data/labels, as `trav eval`: ignored classes and cropped points left out):

- `fixed`: the fold's threshold (chosen on its training sequences, `folds.json`);
- `otsu`: Otsu's threshold of the scan's 256-bin probability histogram (the u8 output's
  resolution), the split that maximises the between-class variance;
- `mid`: the mean of `fixed` and `otsu`.

    .venv-ref/bin/python tools/eval/scan_threshold.py runs/folds-e20 --out runs/folds-e20/scan-threshold

Writes OUT/scan_threshold.json (per scan and per rule) and prints the means. Probabilities
are cached in OUT/probs/. Every figure is the float engine's.
"""

import argparse
import json
import pathlib
import statistics
import subprocess
import sys

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "train"))
import data  # noqa: E402

BINS = 256


def otsu(p):
    """Otsu's threshold of probabilities `p` (1-D, finite, in [0, 1]) over BINS bins: the bin
    edge t maximising w0 w1 (m0 - m1)^2 with class 0 the bins below t. Ties go to the lowest
    edge; a scan whose probabilities all fall in one bin returns that bin's upper edge."""
    h = np.bincount(np.clip((p * BINS).astype(np.int64), 0, BINS - 1), minlength=BINS)
    h = h.astype(np.float64)
    centres = (np.arange(BINS) + 0.5) / BINS
    w0 = np.cumsum(h)[:-1]
    s0 = np.cumsum(h * centres)[:-1]
    n, s = h.sum(), (h * centres).sum()
    w1 = n - w0
    with np.errstate(divide="ignore", invalid="ignore"):
        between = w0 * w1 * (s0 / w0 - (s - s0) / w1) ** 2
    between = np.where((w0 > 0) & (w1 > 0), between, -1.0)
    k = int(np.argmax(between))
    if between[k] < 0:
        k = int(np.argmax(h))
    return (k + 1) / BINS


def f1(p, y, t):
    pred, pos = p >= t, y == 1
    tp = int(np.sum(pred & pos))
    fp = int(np.sum(pred & ~pos))
    fn = int(np.sum(~pred & pos))
    return 2 * tp / (2 * tp + fp + fn) if tp + fp + fn else 1.0


RULES = {
    "fixed": lambda p, t: t,
    "otsu": lambda p, t: otsu(p),
    "mid": lambda p, t: 0.5 * (t + otsu(p)),
}


def scan_rows(trav, card, scan, threshold, cache):
    """One scan under one card: (F1, threshold) per rule."""
    cache.parent.mkdir(parents=True, exist_ok=True)
    if not cache.is_file():
        subprocess.run([trav, "infer", "--engine", "float", "--model", str(card), scan,
                        "--out", str(cache)], check=True, stdout=subprocess.DEVNULL)
    p = np.load(cache)
    raw = np.fromfile(data.label_path(scan), dtype=np.uint32) & 0xFFFF
    y = data.label_map(data.dataset_of(scan))[raw]
    keep = (y >= 0) & np.isfinite(p)
    p, y = p[keep], y[keep]
    out = {}
    for name, rule in RULES.items():
        t = float(rule(p, threshold))
        out[name] = {"threshold": t, "f1": f1(p, y, t)}
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("study", help="a folds.sh OUT with cards/ and eval-NN/folds.json")
    ap.add_argument("--kitti", default="../shared/data/semantickitti")
    ap.add_argument("--rellis", default="../shared/data/rellis3d/00000/os1_cloud_node_kitti_bin/000104.bin")
    ap.add_argument("--trav", default=str(pathlib.Path(data.REPO) / "target" / "release" / "trav"))
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    study, out = pathlib.Path(a.study), pathlib.Path(a.out)
    rows = []
    for ev in sorted(study.glob("eval-*/folds.json")):
        fold = json.loads(ev.read_text())[0]["folds"][0]
        s, t = fold["sequence"], fold["threshold"]
        card = study / "cards" / f"minkunet34c_v0.2-fold{s}.json"
        scans = sorted((pathlib.Path(a.kitti) / "sequences" / s / "velodyne").glob("*.bin"))
        for scan in [str(x) for x in scans] + [a.rellis]:
            held = scan != a.rellis
            name = pathlib.Path(scan).stem
            cache = out / "probs" / f"fold{s}-{'kitti' if held else 'rellis'}-{name}.npy"
            r = scan_rows(a.trav, card, scan, t, cache)
            rows.append({"fold": s, "scan": scan, "held_out": held, "rules": r})
    out.mkdir(parents=True, exist_ok=True)
    summary = {}
    for held, what in ((True, "kitti_held_out"), (False, "rellis_trained")):
        sel = [r for r in rows if r["held_out"] == held]
        if not sel:
            continue
        summary[what] = {}
        for name in RULES:
            per_fold = {}
            for r in sel:
                per_fold.setdefault(r["fold"], []).append(r["rules"][name]["f1"])
            means = [statistics.mean(v) for v in per_fold.values()]
            summary[what][name] = {
                "mean_f1_over_folds": statistics.mean(means),
                "sd_over_folds": statistics.pstdev(means),
                "per_fold": {k: statistics.mean(v) for k, v in per_fold.items()},
                "thresholds": [r["rules"][name]["threshold"] for r in sel],
            }
            print(f"{what:15s} {name:6s} mean F1 {statistics.mean(means):.4f} "
                  f"+- {statistics.pstdev(means):.4f} over {len(means)} folds; thresholds "
                  f"{min(summary[what][name]['thresholds']):.3f}-{max(summary[what][name]['thresholds']):.3f}")
    (out / "scan_threshold.json").write_text(json.dumps({"rows": rows, "summary": summary}, indent=1))


if __name__ == "__main__":
    main()
