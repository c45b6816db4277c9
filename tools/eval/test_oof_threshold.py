"""Tests of oof_threshold on hand-written curves: `.venv-ref/bin/python -m pytest tools/eval`."""

import oof_threshold as oof

T = [0.0, 0.25, 0.5, 0.75]


def curve(f1, scans=1):
    return (scans, T, f1, [1.0] * len(f1), [1.0] * len(f1))


def test_each_fold_is_chosen_on_the_others_only():
    folds = {"a": curve([0.1, 0.9, 0.2, 0.1]), "b": curve([0.1, 0.8, 0.3, 0.1]),
             "c": curve([0.1, 0.2, 0.3, 0.99], scans=5)}
    res = oof.out_of_fold(folds)
    by = {x["sequence"]: x for x in res["folds"]}
    # c alone chooses for a and b (its 5 scans outweigh the other one), a and b for c.
    assert by["a"]["threshold"] == 0.75 and by["a"]["f1"] == 0.1
    assert by["b"]["threshold"] == 0.75
    assert by["c"]["threshold"] == 0.25 and by["c"]["f1"] == 0.2
    assert by["c"]["own_optimum"] == 0.75 and by["c"]["own_optimum_f1"] == 0.99


def test_ties_keep_the_lowest_threshold_and_scans_weigh():
    folds = {"a": curve([0.5, 0.5, 0.5, 0.5]), "b": curve([0.2, 0.6, 0.6, 0.1], scans=3)}
    k, v = oof.best(folds, ["a", "b"])
    assert k == 1 and abs(v - (0.5 + 3 * 0.6) / 4) < 1e-12
