"""The installed wheel is self-contained: without the repository's `models/` folder (here:
TRAV_MODEL_DIR naming a folder that does not exist, in a process started outside the clone)
`trav.Model()` runs the int8 model compiled into the extension, bit for bit as the CLI does;
only the float engine and other cards need weight files."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]
KITTI = REPO / "data/semantickitti/sequences/00/velodyne/000000.bin"

SCRIPT = r"""
import sys, numpy as np, trav
pts = np.fromfile(sys.argv[1], dtype="<f4").reshape(-1, 4)[:15000].copy()
m = trav.Model()
probs, labels = m.infer(pts)
np.save(sys.argv[2], probs)
print(m.voxel, m.threshold)
try:
    trav.Model(engine="float")
except RuntimeError as e:
    print("float:", e)
"""


def test_model_runs_without_the_models_folder(tmp_path):
    env = dict(os.environ, TRAV_MODEL_DIR=str(tmp_path / "no-models-here"))
    out = tmp_path / "wheel.npy"
    r = subprocess.run([sys.executable, "-c", SCRIPT, str(KITTI), str(out)], cwd=tmp_path,
                       env=env, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    voxel, threshold = r.stdout.splitlines()[0].split()
    card = json.loads((REPO / "models/minkunet34c_v0.2.json").read_text())
    assert float(voxel) == 0.2 and abs(float(threshold) - card["threshold"]) < 1e-6
    assert "float engine needs the model's weights file" in r.stdout
    # The same package with the repository's model files (equal to the CLI: test_trav.py).
    import trav

    pts = np.fromfile(KITTI, dtype="<f4").reshape(-1, 4)[:15000].copy()
    ref, _ = trav.Model().infer(pts)
    got = np.load(out)
    assert got.tobytes() == ref.tobytes()
