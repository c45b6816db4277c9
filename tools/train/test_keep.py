"""The kept records of a study (docs/studies/NAME): folds_eval.sh copies each fold's
folds.json and offroad.json there and back, folds.sh skips a fold whose score is kept, and
offroad.sh restores a kept record instead of training again. Shell plumbing only: no
training, no `trav` (no fold card is present, so nothing is scored).
`.venv-ref/bin/python -m pytest tools/train`."""

import json
import os
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def folds_json(seq, f1, base):
    return [{"engine": "float", "baseline": "patchwork++",
             "folds": [{"sequence": seq, "threshold": 0.5, "f1": f1, "precision": 0.9,
                        "recall": 0.9, "baseline_f1": base, "chosen": f"m-fold{seq}",
                        "trained_on_fold": False}]}]


def run(script, out, keep, *args, **env):
    e = dict(os.environ, KEEP=str(keep), **env)
    return subprocess.run(["bash", str(ROOT / "tools/train" / script), *args], cwd=ROOT, env=e,
                          capture_output=True, text=True)


def test_scores_are_kept_and_restored_and_kept_folds_are_not_trained(tmp_path):
    out, keep = tmp_path / "runs" / "study", tmp_path / "kept"
    # Fold 00 was scored on an earlier machine (kept, OUT lost); fold 01 scored here.
    (keep / "eval-00").mkdir(parents=True)
    (keep / "eval-00" / "folds.json").write_text(json.dumps(folds_json("00", 0.96, 0.95)))
    (out / "eval-01").mkdir(parents=True)
    (out / "eval-01" / "folds.json").write_text(json.dumps(folds_json("01", 0.95, 0.93)))
    inc = tmp_path / "inc.json"
    inc.write_text(json.dumps({"cross_validation": {
        "engine": "float", "baseline": "patchwork++", "folds_not_run": [],
        "folds": [{"sequence": s, "threshold": 0.5, "f1": f, "precision": None, "recall": None,
                   "baseline_f1": b} for s, f, b in [("00", 0.955, 0.95), ("01", 0.94, 0.93)]]}}))
    r = run("folds_eval.sh", out, keep, str(out), INCUMBENT=str(inc), BASELINE=str(tmp_path), AHEAD="2")
    assert r.returncode == 0, r.stderr
    assert json.loads((out / "eval-00" / "folds.json").read_text()) == folds_json("00", 0.96, 0.95)
    assert json.loads((keep / "eval-01" / "folds.json").read_text()) == folds_json("01", 0.95, 0.93)
    assert json.loads((out / "compare.json").read_text())["verdict"] == "replaces"

    # folds.sh skips both kept folds without starting a training (PY would fail if it did).
    r = run("folds.sh", out, keep, "00,01", OUT=str(out), PY="false")
    assert r.returncode == 0, r.stderr
    assert r.stdout.count("kept in") == 2


def test_offroad_restores_a_kept_record_instead_of_training(tmp_path):
    out, keep = tmp_path / "runs" / "study", tmp_path / "kept"
    keep.mkdir(parents=True)
    rec = {"f1": 0.93, "threshold": 0.5}
    (keep / "offroad.json").write_text(json.dumps(rec))
    r = run("offroad.sh", out, keep, str(out), EPOCHS="1", PY="false")
    assert r.returncode == 0, r.stderr
    assert json.loads((out / "offroad.json").read_text()) == rec
    assert not (out / "offroad").exists()  # no training started
