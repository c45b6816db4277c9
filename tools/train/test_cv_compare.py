"""Tests of cv_compare's rule on hand-written folds: `.venv-ref/bin/python -m pytest tools/train`."""

import json

import pytest

import cv_compare


def fold(seq, f1, base, thr=0.5):
    return {"sequence": seq, "threshold": thr, "f1": f1, "precision": None, "recall": None,
            "baseline_f1": base}


# An incumbent over four folds: mean 0.95, ahead of the baseline on 00, 01, 02.
INC = [fold("00", 0.96, 0.95), fold("01", 0.94, 0.93), fold("02", 0.97, 0.96), fold("03", 0.93, 0.95)]


def test_a_partial_set_decides_nothing_and_says_what_is_left():
    res = cv_compare.compare([fold("00", 0.97, 0.95), fold("01", 0.92, 0.93)], INC, ahead_needed=3)
    assert res["verdict"] == "incomplete"
    assert res["missing"] == ["02", "03"]
    # 4 * 0.95 - (0.97 + 0.92) = 1.91 over the two missing folds.
    assert res["missing_must_average_above"] == pytest.approx(0.955)
    assert res["missing_must_be_ahead"] == 2 and res["still_possible"]
    assert res["delta_mean"] == pytest.approx(-0.005)  # (+0.01 - 0.02) / 2


def test_a_full_set_that_beats_the_mean_and_the_baseline_replaces():
    cand = [fold("00", 0.97, 0.95), fold("01", 0.95, 0.93), fold("02", 0.96, 0.96), fold("03", 0.96, 0.95)]
    res = cv_compare.compare(cand, INC, ahead_needed=3)
    assert res["verdict"] == "replaces"
    assert res["ahead_of_baseline"] == 3  # 02 ties the baseline: a tie is not ahead


def test_a_higher_mean_is_not_enough_without_the_folds_ahead():
    cand = [fold("00", 0.99, 0.95), fold("01", 0.99, 0.93), fold("02", 0.95, 0.96), fold("03", 0.94, 0.95)]
    res = cv_compare.compare(cand, INC, ahead_needed=3)
    assert res["f1_mean"] > res["incumbent_f1_mean_all"]
    assert res["verdict"] == "does not replace"


def test_an_equal_mean_does_not_replace():
    res = cv_compare.compare(list(INC), INC, ahead_needed=3)
    assert res["verdict"] == "does not replace" and not res["mean_above_incumbent"]


def test_folds_scored_on_other_scans_are_refused():
    with pytest.raises(SystemExit):
        cv_compare.compare([fold("00", 0.97, 0.90)], INC, ahead_needed=3)
    with pytest.raises(SystemExit):
        cv_compare.compare([fold("08", 0.97, 0.95)], INC, ahead_needed=3)


def test_the_incumbent_card_must_have_every_fold(tmp_path):
    card = tmp_path / "card.json"
    card.write_text(json.dumps({"cross_validation": {"engine": "float", "folds": INC, "baseline": "p",
                                                     "folds_not_run": ["04"]}}))
    with pytest.raises(SystemExit):
        cv_compare.incumbent_folds(card, "float")
    card.write_text(json.dumps({"cross_validation": {"engine": "float", "folds": INC, "baseline": "p",
                                                     "folds_not_run": []}}))
    folds, base = cv_compare.incumbent_folds(card, "float")
    assert [f["sequence"] for f in folds] == ["00", "01", "02", "03"] and base == "p"


FULL = [fold("00", 0.97, 0.95), fold("01", 0.95, 0.93), fold("02", 0.96, 0.96), fold("03", 0.96, 0.95)]


def test_the_offroad_check_can_only_take_a_replacement_away():
    res = cv_compare.compare(FULL, INC, ahead_needed=3)
    inc = {"f1": 0.938}
    assert cv_compare.offroad(res, {"f1": 0.934}, inc, 0.005)["verdict"] == "replaces"
    failed = cv_compare.offroad(res, {"f1": 0.932}, inc, 0.005)
    assert failed["verdict"] == "does not replace" and failed["offroad"]["passes"] is False
    assert cv_compare.offroad(res, None, inc, 0.005)["verdict"] == "incomplete"
    # It never turns a failing candidate into a replacement.
    worse = cv_compare.compare([fold(f["sequence"], 0.90, f["baseline_f1"]) for f in INC], INC, 3)
    assert cv_compare.offroad(worse, {"f1": 0.99}, inc, 0.005)["verdict"] == "does not replace"
    assert cv_compare.offroad(worse, None, inc, 0.005)["verdict"] == "does not replace"
    assert res["verdict"] == "replaces"  # the input is left as it was


def test_the_incumbent_record_comes_from_a_card_or_a_file(tmp_path):
    card = tmp_path / "card.json"
    card.write_text(json.dumps({"cross_validation": {}, "offroad": {"f1": 0.938}}))
    rec = tmp_path / "offroad.json"
    rec.write_text(json.dumps({"f1": 0.941}))
    assert cv_compare.incumbent_offroad(card)["f1"] == 0.938
    assert cv_compare.incumbent_offroad(rec)["f1"] == 0.941
