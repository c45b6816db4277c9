#!/usr/bin/env python3
"""Expected scikit-learn metrics for the fixed arrays of `tests/fixtures/eval/`.

`arrays.json` holds a few cases of binary targets (1 = traversable) and float32 scores; it
is generated once from a fixed seed (`--regenerate`) and committed. For every case this
script writes, into `expected_sklearn.json`, what scikit-learn computes at threshold 0.5
(`score >= 0.5` is positive):

  precision_score, recall_score, f1_score, accuracy_score, jaccard_score (binary: the
  authors' "MIOU", the IoU of the traversable class), jaccard_score(average="macro",
  labels=[0, 1]) (the true mean IoU of both classes), precision_recall_curve (all
  thresholds), average_precision_score, and the F1-optimal threshold of the curve
  (np.argmax of F1 over the points that have a threshold).

`zero_division=0` is passed explicitly: the value scikit-learn's default gives, without
the warning. `tests/tests/suite/eval.rs` checks `trav_host::eval` against these numbers.

Usage: /work/main/.venv-ref/bin/python tools/eval/sklearn_reference.py [--regenerate]
(the venv: `python3 -m venv .venv-ref && .venv-ref/bin/pip install scikit-learn`).
"""

import argparse
import json
import pathlib

import numpy as np
import sklearn
from sklearn import metrics

ROOT = pathlib.Path(__file__).resolve().parents[2]
FIX = ROOT / "tests" / "fixtures" / "eval"
THRESHOLD = 0.5


def make_arrays():
    rng = np.random.default_rng(20240607)
    cases = {}
    # Scores correlated with the targets, rounded to create ties.
    t = rng.random(300) < 0.4
    s = np.clip(0.35 * t + rng.random(300) * 0.65, 0, 1)
    cases["correlated_ties"] = (t, np.round(s, 2).astype(np.float32))
    # Continuous scores, few positives.
    t = rng.random(257) < 0.1
    s = rng.random(257).astype(np.float32)
    cases["rare_positives"] = (t, s)
    # No positive target at all.
    cases["no_positives"] = (np.zeros(20, bool), rng.random(20).astype(np.float32))
    # Perfectly separated, with scores exactly at the threshold.
    cases["separated"] = (
        np.array([0, 0, 0, 1, 1, 1, 0, 1], bool),
        np.array([0.1, 0.2, 0.49, 0.5, 0.9, 1.0, 0.0, 0.75], np.float32),
    )
    # Everything predicted negative.
    cases["all_predicted_negative"] = (
        np.array([1, 0, 1, 0, 1], bool),
        np.array([0.1, 0.2, 0.3, 0.4, 0.05], np.float32),
    )
    return {
        name: {"targets": [int(v) for v in t], "scores": [float(v) for v in s]}
        for name, (t, s) in cases.items()
    }


def expected(case):
    y = np.array(case["targets"], dtype=np.int64)
    s = np.array(case["scores"], dtype=np.float32)
    pred = (s >= np.float32(THRESHOLD)).astype(np.int64)
    z = dict(zero_division=0)
    p, r, thr = metrics.precision_recall_curve(y, s)
    f1c = np.divide(2 * p[:-1] * r[:-1], p[:-1] + r[:-1], out=np.zeros(len(thr)), where=(p[:-1] + r[:-1]) > 0)
    best = int(np.argmax(f1c)) if len(thr) else None
    out = {
        "threshold": THRESHOLD,
        "tp": int(((y == 1) & (pred == 1)).sum()),
        "fp": int(((y == 0) & (pred == 1)).sum()),
        "tn": int(((y == 0) & (pred == 0)).sum()),
        "fn": int(((y == 1) & (pred == 0)).sum()),
        "precision": float(metrics.precision_score(y, pred, **z)),
        "recall": float(metrics.recall_score(y, pred, **z)),
        "f1": float(metrics.f1_score(y, pred, **z)),
        "accuracy": float(metrics.accuracy_score(y, pred)),
        "iou_traversable": float(metrics.jaccard_score(y, pred, **z)),
        "mean_iou": float(metrics.jaccard_score(y, pred, average="macro", labels=[0, 1], **z)),
        "pr_precision": [float(v) for v in p],
        "pr_recall": [float(v) for v in r],
        "pr_thresholds": [float(v) for v in thr],
        "best_threshold": None if best is None else float(thr[best]),
        "best_f1": None if best is None else float(f1c[best]),
    }
    if y.any():
        out["average_precision"] = float(metrics.average_precision_score(y, s))
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--regenerate", action="store_true", help="rewrite arrays.json from the seed")
    a = ap.parse_args()
    FIX.mkdir(parents=True, exist_ok=True)
    arrays_path = FIX / "arrays.json"
    if a.regenerate or not arrays_path.exists():
        arrays_path.write_text(json.dumps(make_arrays(), indent=1) + "\n")
    arrays = json.loads(arrays_path.read_text())
    exp = {
        "sklearn_version": sklearn.__version__,
        "numpy_version": np.__version__,
        "cases": {name: expected(c) for name, c in arrays.items()},
    }
    (FIX / "expected_sklearn.json").write_text(json.dumps(exp, indent=1) + "\n")
    print(f"wrote {FIX / 'expected_sklearn.json'} ({len(arrays)} cases, scikit-learn {sklearn.__version__})")


if __name__ == "__main__":
    main()
