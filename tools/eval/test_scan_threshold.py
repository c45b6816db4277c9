"""Tests of scan_threshold's label-free rules: `.venv-ref/bin/python -m pytest tools/eval`."""

import numpy as np

import scan_threshold as st


def test_otsu_splits_two_modes_between_them():
    rng = np.random.default_rng(0)
    p = np.concatenate([rng.uniform(0.05, 0.15, 3000), rng.uniform(0.70, 0.80, 1000)])
    t = st.otsu(p)
    assert 0.15 < t <= 0.70, t
    assert st.f1(p, (p > 0.5).astype(np.int8), t) == 1.0


def test_otsu_moves_with_the_modes():
    lo = np.concatenate([np.full(500, 0.02), np.full(500, 0.30)])
    hi = np.concatenate([np.full(500, 0.60), np.full(500, 0.98)])
    assert st.otsu(lo) < 0.31 and st.otsu(hi) > 0.60


def test_one_bin_and_edges_do_not_fail():
    assert st.otsu(np.full(10, 0.5)) == (int(0.5 * st.BINS) + 1) / st.BINS
    assert 0.0 < st.otsu(np.array([0.0, 1.0])) <= 1.0


def test_f1_counts():
    p = np.array([0.9, 0.8, 0.2, 0.1])
    y = np.array([1, 0, 1, 0], dtype=np.int8)
    assert st.f1(p, y, 0.5) == 0.5  # tp 1, fp 1, fn 1
    assert st.f1(p, np.zeros(4, np.int8), 0.95) == 1.0  # nothing to find, nothing called
