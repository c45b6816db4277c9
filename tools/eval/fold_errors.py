#!/usr/bin/env python3
"""Where the cross-validated model errs: per-class and per-distance recall pooled over the
leave-one-sequence-out folds, each fold's scans scored by its own checkpoint at the threshold
chosen on the other sequences, Patchwork++ on the same scans beside it.

For every `folds.json` given (one per fold, written by `trav eval --folds` with the fold's
card as `--model`; docs/TRAINING.md, "Per-fold training"), this runs

    trav eval --model CARD --sequences S --threshold T --engine float ...

on the held-out sequence S alone at the fold's chosen threshold T, then sums the per-class
points / correct counts (`per_class.csv`) and the per-band confusion counts
(`distance_bands.csv`, pooled rows) over the folds, and averages the per-scan-mean bands
weighted by scans. Every number it prints is measured on scans that trained nothing and
chose nothing for the checkpoint that scored them.

    python3 tools/eval/fold_errors.py --cards runs/folds-e10/cards \
        --baseline /tmp/ev/e10 --out runs/folds-e10/errors runs/folds-e10/eval-*/folds.json

Writes OUT/<fold>/ (each fold's evaluation), OUT/per_class.csv, OUT/distance_bands.csv and
OUT/fold_errors.json.
"""

import argparse
import csv
import json
import pathlib
import subprocess
import sys
from collections import defaultdict


def fold_rows(paths):
    """(sequence, threshold, chosen card name) of every fold of every folds.json."""
    rows = []
    for p in paths:
        reports = json.loads(pathlib.Path(p).read_text())
        for r in reports if isinstance(reports, list) else [reports]:
            for f in r["folds"]:
                rows.append((f["sequence"], f["threshold"], f["chosen"], f["f1"]))
    return rows


def run_fold(args, seq, threshold, out):
    card = pathlib.Path(args.cards) / f"{args.prefix}{seq}.json"
    if not card.is_file():
        sys.exit(f"fold {seq}: no card {card}")
    out.mkdir(parents=True, exist_ok=True)
    cmd = [args.trav, "eval", "--dataset", "semantickitti", "--root", args.root,
           "--model", str(card), "--sequences", seq, "--threshold", repr(threshold),
           "--baseline", str(pathlib.Path(args.baseline) / "patchwork_baseline.json"),
           "--engine", "float", "--rotation-step", "0", "--ply-scans", "0",
           "--bev-scans", "0", "--no-progress", "--out", str(out)]
    if args.jobs:
        cmd += ["--jobs", str(args.jobs)]
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)


def read_csv(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def pool(dirs):
    """Per-class and per-band rows summed over the fold evaluations in `dirs` (each a
    `trav eval --out` folder): (per-class rows, per-band rows, errors per engine). Recall of
    a class is the share of its points called its side; a band's pooled metrics come from the
    summed confusion, its per-scan-mean F1 from the folds' means weighted by their scans."""
    classes = defaultdict(lambda: [0, 0])  # (engine, label, name, side) -> [points, correct]
    bands = defaultdict(lambda: [0, 0, 0, 0])  # (engine, lo, hi) -> tp fp tn fn
    band_means = defaultdict(lambda: [0.0, 0])  # (engine, lo, hi) -> [sum f1 * scans, scans]
    for d in dirs:
        for r in read_csv(d / "per_class.csv"):
            k = (r["engine"], int(r["label"]), r["name"], r["traversable"])
            classes[k][0] += int(r["points"])
            classes[k][1] += int(r["correct"])
        for r in read_csv(d / "distance_bands.csv"):
            k = (r["engine"], float(r["lo_m"]), float(r["hi_m"]))
            if r["aggregation"] == "pooled":
                for i, c in enumerate(("tp", "fp", "tn", "fn")):
                    bands[k][i] += int(r[c])
            elif r["f1"]:
                band_means[k][0] += float(r["f1"]) * int(r["scans"])
                band_means[k][1] += int(r["scans"])
    errors = defaultdict(int)
    for (engine, *_), (points, correct) in classes.items():
        errors[engine] += points - correct
    class_rows = []
    for (engine, label, name, side), (points, correct) in sorted(classes.items()):
        if points == 0:
            continue
        class_rows.append({
            "engine": engine, "label": label, "name": name, "traversable": side,
            "points": points, "correct": correct, "recall": correct / points,
            "share_of_errors": (points - correct) / max(errors[engine], 1)})
    band_rows = []
    for (engine, lo, hi), (tp, fp, tn, fn) in sorted(bands.items()):
        p = tp / max(tp + fp, 1)
        r = tp / max(tp + fn, 1)
        s, n = band_means[(engine, lo, hi)]
        band_rows.append({
            "engine": engine, "lo_m": lo, "hi_m": hi, "points": tp + fp + tn + fn,
            "precision": p, "recall": r, "f1_pooled": 2 * p * r / max(p + r, 1e-12),
            "recall_not_traversable": tn / max(tn + fp, 1),
            "f1_per_scan_mean": s / n if n else None, "scans": n})
    return class_rows, band_rows, dict(errors)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("folds", nargs="+", help="folds.json of each fold")
    ap.add_argument("--cards", default="runs/folds-e10/cards")
    ap.add_argument("--prefix", default="minkunet34c_v0.2-fold")
    ap.add_argument("--baseline", required=True,
                    help="folder with patchwork/ and patchwork_baseline.json")
    ap.add_argument("--root", default="../shared/data/semantickitti")
    ap.add_argument("--trav", default="target/release/trav")
    ap.add_argument("--jobs", type=int, default=0)
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    out = pathlib.Path(args.out)

    folds, dirs = [], []
    for seq, threshold, chosen, f1 in sorted(fold_rows(args.folds)):
        d = out / seq
        run_fold(args, seq, threshold, d)
        mine = [float(r["f1"]) for r in read_csv(d / "per_scan.csv") if r["engine"] == "float"]
        rerun = sum(mine) / len(mine)
        # The threshold is a grid point, so the rerun must give the fold's F1 again.
        if abs(rerun - f1) > 1e-6:
            sys.exit(f"fold {seq}: rerun F1 {rerun:.6f} != folds.json {f1:.6f}")
        folds.append({"sequence": seq, "threshold": threshold, "chosen": chosen, "f1": f1})
        dirs.append(d)
    class_rows, band_rows, errors = pool(dirs)

    for name, rows in (("per_class.csv", class_rows), ("distance_bands.csv", band_rows)):
        with open(out / name, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(rows[0].keys()))
            w.writeheader()
            w.writerows(rows)
    (out / "fold_errors.json").write_text(json.dumps(
        {"folds": folds, "per_class": class_rows, "distance_bands": band_rows}, indent=1))

    print(f"{len(folds)} folds, each at its own checkpoint and chosen threshold")
    for engine in sorted(errors):
        print(f"{engine}: {errors[engine]} errors")
        top = sorted((r for r in class_rows if r["engine"] == engine),
                     key=lambda r: -r["share_of_errors"])[:6]
        for r in top:
            side = "traversable" if r["traversable"] == "true" else "not traversable"
            print(f"  {r['name']:<14} ({side}): recall {r['recall']:.4f} over "
                  f"{r['points']} points, {100 * r['share_of_errors']:.1f} % of the errors")
        for r in (r for r in band_rows if r["engine"] == engine):
            print(f"  {r['lo_m']:>4.0f}-{r['hi_m']:<3.0f} m: F1 {r['f1_per_scan_mean']:.4f} per-scan "
                  f"mean, {r['f1_pooled']:.4f} pooled; recall {r['recall']:.4f} / "
                  f"{r['recall_not_traversable']:.4f} (traversable / not)")


if __name__ == "__main__":
    main()
