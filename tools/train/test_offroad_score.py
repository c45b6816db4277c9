"""Tests of offroad_score on hand-written `trav eval` outputs: `.venv-ref/bin/python -m pytest tools/train`."""

import csv

import pytest

import offroad_score


def write(path, rows):
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def pr(thresholds, f1s):
    return [{"threshold": t, "mean_f1": f} for t, f in zip(thresholds, f1s)]


def summary(t, f1):
    return [{"engine": "float", "aggregation": "per_scan_mean", "scans": 1, "threshold": t,
             "precision": 0.9, "recall": 0.8, "f1": f1},
            {"engine": "float", "aggregation": "pooled", "scans": 1, "threshold": t,
             "precision": 0.0, "recall": 0.0, "f1": 0.0},
            {"engine": "patchwork++", "aggregation": "per_scan_mean", "scans": 1, "threshold": 0.5,
             "precision": 0.88, "recall": 0.97, "f1": 0.92}]


def test_the_threshold_is_the_best_and_ties_go_low():
    assert offroad_score.best_threshold(pr(["0.25", "0.5", "0.75"], [0.9, 0.95, 0.95])) == ("0.5", 0.95)


def test_the_record_is_the_rellis_score_at_the_kitti_choice(tmp_path):
    k, r = tmp_path / "k", tmp_path / "r"
    k.mkdir(), r.mkdir()
    write(k / "pr_mean_float.csv", pr(["0.25", "0.5", "0.75"], [0.9, 0.97, 0.95]))
    write(r / "pr_mean_float.csv", pr(["0.25", "0.5", "0.75"], [0.96, 0.93, 0.90]))
    write(r / "summary.csv", summary("0.5", 0.93))
    rec = offroad_score.record(k, r, "cmd")
    assert rec["threshold"] == 0.5 and rec["f1"] == 0.93 and rec["kitti_training_f1"] == 0.97
    assert (rec["oracle_threshold"], rec["oracle_f1"]) == (0.25, 0.96)
    assert rec["baseline_f1"] == 0.92
    write(r / "summary.csv", summary("0.75", 0.90))  # scored at another threshold: refused
    with pytest.raises(SystemExit):
        offroad_score.record(k, r, "cmd")
