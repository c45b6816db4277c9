"""Tests of tools/eval/fold_errors.py's pooling (run: .venv-ref/bin/python -m pytest tools/eval -q).

Not part of the Rust CI (the evaluation tools are Python). Two folds' `trav eval` outputs,
written by hand, pooled: counts add up, recall and error shares come from the sums, a
band's pooled F1 from the summed confusion and its per-scan mean is weighted by scans.
"""

import os
import pathlib
import sys

import pytest

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import fold_errors  # noqa: E402

CLASS_HEAD = "engine,label,name,traversable,points,correct,recall,share_of_errors\n"
BAND_HEAD = ("engine,lo_m,hi_m,aggregation,scans,precision,recall,f1,accuracy,iou_traversable,"
             "iou_not_traversable,mean_iou,tp,fp,tn,fn\n")


def fold_dir(root, name, classes, pooled, mean_f1, scans):
    d = pathlib.Path(root) / name
    d.mkdir()
    (d / "per_class.csv").write_text(CLASS_HEAD + "".join(
        f"float,{lab},{n},{side},{pts},{ok},0,0\n" for lab, n, side, pts, ok in classes))
    tp, fp, tn, fn = pooled
    (d / "distance_bands.csv").write_text(
        BAND_HEAD
        + f"float,0,10,per_scan_mean,{scans},0,0,{mean_f1},0,0,0,0,,,,\n"
        + f"float,0,10,pooled,{scans},0,0,0,0,0,0,0,{tp},{fp},{tn},{fn}\n")
    return d


def test_pooling_sums_the_folds_counts(tmp_path):
    a = fold_dir(tmp_path, "a", [(40, "road", "true", 100, 90), (70, "vegetation", "false", 50, 40)],
                 (90, 10, 40, 10), 0.9, 5)
    b = fold_dir(tmp_path, "b", [(40, "road", "true", 100, 100), (70, "vegetation", "false", 0, 0)],
                 (100, 0, 0, 0), 0.6, 15)
    classes, bands, errors = fold_errors.pool([a, b])
    assert errors == {"float": 20}
    road = next(r for r in classes if r["name"] == "road")
    assert (road["points"], road["correct"]) == (200, 190)
    assert road["recall"] == pytest.approx(0.95)
    assert road["share_of_errors"] == pytest.approx(0.5)
    veg = next(r for r in classes if r["name"] == "vegetation")
    assert veg["recall"] == pytest.approx(0.8)
    (band,) = bands
    # tp 190, fp 10, tn 40, fn 10: precision 0.95, recall 0.95.
    assert band["points"] == 250
    assert band["precision"] == pytest.approx(0.95)
    assert band["recall"] == pytest.approx(0.95)
    assert band["f1_pooled"] == pytest.approx(0.95)
    assert band["recall_not_traversable"] == pytest.approx(0.8)
    # Per-scan means weighted by scans: (0.9 * 5 + 0.6 * 15) / 20.
    assert band["f1_per_scan_mean"] == pytest.approx(0.675)
    assert band["scans"] == 20


def test_a_class_absent_from_every_fold_is_left_out(tmp_path):
    a = fold_dir(tmp_path, "a", [(40, "road", "true", 10, 10), (99, "unseen", "false", 0, 0)],
                 (10, 0, 0, 0), 1.0, 1)
    classes, _, errors = fold_errors.pool([a])
    assert [r["name"] for r in classes] == ["road"]
    assert errors == {"float": 0}
    assert classes[0]["share_of_errors"] == 0.0
