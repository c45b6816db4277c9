"""Checks an exported model the way trav will use it, and writes the fixture the Rust test
compares against.

Loads `<base>.safetensors` (f16 storage) into the training network, runs it on the
validation scans with the features `trav features` computes, recomputes the validation
metrics of the *shipped* (f16-rounded) weights into the card (`validation_f16`), and
writes per-point probabilities of every 8th kept point of the first validation scan to
tests/fixtures/model/<name>_<scan>.npz-like pair of .npy files (indices, probabilities),
so `tests/tests/suite/default_model.rs` can check the Rust float path against the training tool.

  .venv-ref/bin/python tools/train/verify_export.py models/minkunet34c_v0.2 --backend me
"""

import argparse
import json
import os
import sys

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import data  # noqa: E402
import train  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("base")
    ap.add_argument("--backend", default="me", choices=["me", "torch"])
    ap.add_argument("--every", type=int, default=8)
    ap.add_argument("--fixture-scan", default="data/semantickitti/sequences/00/velodyne/000002.bin",
                    help="bundled scan (in data/, so CI has it) for the Rust float-path fixture")
    a = ap.parse_args()
    card_path = a.base + ".json"
    card = json.load(open(card_path))
    from safetensors.torch import load_file
    sd = {k: v.float() for k, v in load_file(a.base + ".safetensors").items()}
    m = train.Model(card["architecture"], a.backend, card["voxel_size"])
    missing, unexpected = m.net.load_state_dict(sd, strict=False)
    assert all(k.endswith("num_batches_tracked") for k in missing) and not unexpected, (missing, unexpected)
    scans = []
    for rel in card.get("validation_paths", card["validation_data"]):
        path = os.path.join(data.REPO, rel)
        scans.append(data.Scan(path, data.label_path(path), data.dataset_of(rel)))
    if scans:  # a model trained on every scan (train.py --select last) has none to score
        thr, mean, thrs = train.evaluate(m, scans)
        fixed = [train.metrics(*_probs_targets(m, s), card["threshold"]) for s in scans]
        card["validation_f16"] = {
            "at_card_threshold": train.mean_metrics(fixed),
            "f1_optimal_threshold": thr,
            "note": "metrics of the shipped float16 weights (the card's `validation` was measured in float32 during training)",
        }
        json.dump(card, open(card_path, "w"), indent=2)
        open(card_path, "a").write("\n")
        print(json.dumps(card["validation_f16"], indent=2))
    fx = os.path.join(data.REPO, a.fixture_scan)
    s = data.Scan(fx, data.label_path(fx), "semantickitti")
    m.net.eval()
    with torch.no_grad():
        prob = torch.sigmoid(m.point_logits([(s.xyz, s.feats)])).numpy().astype(np.float32)
    feats = data.features(fx)
    kept = np.nonzero(~np.isnan(feats[:, 0]))[0]
    sel = np.arange(0, kept.shape[0], a.every)
    out = os.path.join(data.REPO, "tests", "fixtures", "model")
    os.makedirs(out, exist_ok=True)
    stem = os.path.basename(a.base) + "_" + a.fixture_scan.replace("/", "_").replace(".bin", "")
    np.save(os.path.join(out, stem + "_index.npy"), kept[sel].astype(np.int32))
    np.save(os.path.join(out, stem + "_prob.npy"), prob[sel])
    print(f"wrote {stem}_index.npy / _prob.npy ({sel.shape[0]} points)")


def _probs_targets(m, s):
    m.net.eval()
    with torch.no_grad():
        prob = torch.sigmoid(m.point_logits([(s.xyz, s.feats)])).numpy()
    v = s.target >= 0
    return prob[v], s.target[v]


if __name__ == "__main__":
    main()
