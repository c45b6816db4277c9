#!/usr/bin/env python3
"""Is the threshold chosen on a fold's training scans biased? A check of the cross-validation
protocol: the threshold chosen instead on *out-of-fold* predictions.

`trav eval --folds` chooses each fold's threshold on the sequences its checkpoint trained
on: scans that checkpoint fits. A checkpoint is more confident on its training scans than on
new ones, so that choice could sit systematically too low or too high for a new place. Here
each fold's threshold is chosen instead on the other folds' held-out predictions (each of
those sequences scored by the checkpoint that never saw it: out-of-sample for every
prediction used), and scored on the fold's own sequence, whose labels chose nothing. If the
two protocols agree, the in-fold choice is not biased; the spread of each sequence's own
optimum says how much a per-place threshold would be worth (an oracle: its labels choose).

Input: the per-fold evaluations of `tools/eval/fold_errors.py --out DIR` (DIR/<seq>/, each
the fold's checkpoint on its held-out sequence alone: `pr_mean_float.csv`, the mean
per-scan precision / recall / F1 on the 1/512 grid, and `per_scan.csv`).

    python3 tools/eval/oof_threshold.py runs/folds-e10/errors [--json OUT]

Standard library only; it runs nothing.
"""

import argparse
import json
import pathlib
import statistics

from fold_errors import read_csv


def read_fold(d):
    """(scans, thresholds, mean F1, mean precision, mean recall) of one fold's evaluation."""
    rows = read_csv(d / "pr_mean_float.csv")
    scans = sum(1 for r in read_csv(d / "per_scan.csv") if r["engine"] == "float")
    col = lambda k: [float(r[k]) for r in rows]  # noqa: E731
    return scans, col("threshold"), col("mean_f1"), col("mean_precision"), col("mean_recall")


def best(folds, seqs):
    """(grid index, mean per-scan F1) maximising the mean per-scan F1 over the scans of
    `seqs` (each fold's curve weighted by its scans); ties keep the lowest threshold, as
    `trav eval --folds` does."""
    total = sum(folds[s][0] for s in seqs)
    bins = min(len(folds[s][2]) for s in seqs)
    vals = [sum(folds[s][0] * folds[s][2][k] for s in seqs) / total for k in range(bins)]
    k = max(range(bins), key=lambda k: (vals[k], -k))
    return k, vals[k]


def out_of_fold(folds):
    rows = []
    for s in sorted(folds):
        k, sel = best(folds, [q for q in folds if q != s])
        n, t, f, p, r = folds[s]
        own, _ = best(folds, [s])
        rows.append({"sequence": s, "scans": n, "threshold": t[k], "selection_f1": sel, "f1": f[k],
                     "precision": p[k], "recall": r[k], "own_optimum": t[own], "own_optimum_f1": f[own]})
    k, v = best(folds, sorted(folds))
    return {"folds": rows,
            "f1_mean": statistics.fmean(x["f1"] for x in rows),
            "f1_std": statistics.pstdev(x["f1"] for x in rows),
            "oracle_f1_mean": statistics.fmean(x["own_optimum_f1"] for x in rows),
            "pooled_threshold": folds[sorted(folds)[0]][1][k], "pooled_f1": v}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("errors", help="a fold_errors.py --out folder")
    ap.add_argument("--json")
    a = ap.parse_args(argv)
    root = pathlib.Path(a.errors)
    folds = {d.name: read_fold(d) for d in sorted(root.iterdir()) if (d / "pr_mean_float.csv").is_file()}
    res = out_of_fold(folds)
    print("| fold | out-of-fold threshold | F1 (P / R) | own optimum (oracle) |")
    print("|---|---:|---|---|")
    for x in res["folds"]:
        print(f"| {x['sequence']} | {x['threshold']:.4f} | {x['f1']:.4f} ({x['precision']:.3f} / "
              f"{x['recall']:.3f}) | {x['own_optimum_f1']:.4f} at {x['own_optimum']:.4f} |")
    print(f"\nmean {res['f1_mean']:.4f} +- {res['f1_std']:.4f} (oracle {res['oracle_f1_mean']:.4f}); "
          f"pooled out-of-fold optimum {res['pooled_threshold']:.4f} (mean per-scan F1 {res['pooled_f1']:.4f})")
    if a.json:
        pathlib.Path(a.json).write_text(json.dumps(res, indent=2) + "\n")


if __name__ == "__main__":
    main()
