"""Tests of the training tool (run: .venv-ref/bin/python -m pytest tools/train -q).

Not part of the Rust CI: they need PyTorch. They check that the pure-PyTorch sparse
backend has MinkowskiEngine's semantics (against the committed MinkowskiEngine golden
fixtures, which the Rust float path is checked against too), that a few training
iterations on a tiny real subset make the loss fall, and that the exported model loads
with MinkowskiEngine's keys.
"""

import json
import os
import sys
import tempfile

import numpy as np
import pytest
import torch

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import data  # noqa: E402
import sparse_torch as st  # noqa: E402
import train  # noqa: E402

FIX = os.path.join(data.REPO, "tests", "fixtures", "minkowski")


def _load_state(fixture):
    """Full state dict of a golden fixture: model.pth, or BN + bias and PRNG kernels."""
    d = os.path.join(FIX, fixture)
    meta = json.load(open(os.path.join(d, "meta.json")))
    if os.path.exists(os.path.join(d, "model.pth")):
        return meta, torch.load(os.path.join(d, "model.pth"), weights_only=True)
    sys.path.insert(0, os.path.join(data.REPO, "tools", "reference"))
    import synthetic_weights as sw
    from safetensors.torch import load_file
    sd = dict(load_file(os.path.join(d, "bn_and_bias.safetensors")))
    net = st.MinkUNet(2, 1, meta["layers"], meta["planes"], meta["init_dim"])
    for k, v in net.state_dict().items():
        if k.endswith(".kernel"):
            sd[k] = torch.from_numpy(sw.kernel(k, tuple(v.shape), meta.get("gain", sw.GAIN)))
    return meta, sd


def _check_fixture(fixture):
    meta, sd = _load_state(fixture)
    d = os.path.join(FIX, fixture)
    net = st.MinkUNet(2, 1, meta["layers"], meta["planes"], meta["init_dim"])
    missing, unexpected = net.load_state_dict(sd, strict=False)
    assert not missing and all(k.endswith("num_batches_tracked") for k in unexpected)
    net.eval()
    coords = torch.from_numpy(np.load(os.path.join(d, "voxel_coords.npy")).astype(np.int64))
    feats = torch.from_numpy(np.load(os.path.join(d, "voxel_features.npy")))
    with torch.no_grad():
        logits = net(torch.zeros(coords.shape[0], dtype=torch.int64), coords, feats)[:, 0].numpy()
    ref = np.load(os.path.join(d, "voxel_logits.npy")).reshape(-1)
    err = np.abs(torch.sigmoid(torch.from_numpy(logits)).numpy() - 1 / (1 + np.exp(-ref)))
    assert err.max() < 1e-4, (fixture, err.max())


def test_pure_torch_backend_matches_minkowski_narrow():
    _check_fixture("narrow_os1_64_v0.2")


def test_pure_torch_backend_matches_minkowski_34c():
    _check_fixture("minkunet34c_kitti_crop_v0.2")


def test_quantize_matches_minkowski_voxels():
    d = os.path.join(FIX, "narrow_os1_64_v0.05")
    meta = json.load(open(os.path.join(d, "meta.json")))
    pts = np.load(os.path.join(d, "points.npy"))
    _, c, inv = st.quantize(pts, meta["voxel_size"])
    ref = np.load(os.path.join(d, "voxel_coords.npy"))
    assert sorted(map(tuple, c.numpy().tolist())) == sorted(map(tuple, ref.tolist()))
    f = st.average(np.load(os.path.join(d, "features.npy")), inv, c.shape[0]).numpy()
    ref_f = np.load(os.path.join(d, "voxel_features.npy"))
    order = {tuple(v): i for i, v in enumerate(ref.tolist())}
    idx = np.array([order[tuple(v)] for v in c.numpy().tolist()])
    assert np.abs(f - ref_f[idx]).max() < 1e-6


def _tiny_scan():
    """A real labelled KITTI crop with the Open3D golden features (no Rust build needed)."""
    raw = np.fromfile(os.path.join(data.REPO, "data/semantickitti/sequences/00/velodyne/000000.bin"), "<f4").reshape(-1, 4)
    lab = np.fromfile(os.path.join(data.REPO, "data/semantickitti/sequences/00/labels/000000.label"), "<u4") & 0xFFFF
    f = np.load(os.path.join(data.REPO, "tests/fixtures/open3d/kitti00_000000/features.npy"))
    keep = ~np.isnan(f[:, 0]) & (np.abs(raw[:, 0]) < 8) & (np.abs(raw[:, 1]) < 8)
    s = data.Scan.__new__(data.Scan)
    s.name, s.dataset = "kitti00_000000_crop", "semantickitti"
    s.xyz, s.feats = raw[keep, :3], f[keep]
    s.target = data.label_map("semantickitti")[lab[keep]]
    return s


def test_a_few_iterations_make_the_loss_fall():
    torch.manual_seed(0)
    s = _tiny_scan()
    m = train.Model("MinkUNet14A", "torch", 0.2)
    opt = torch.optim.SGD(m.net.parameters(), lr=0.01, momentum=0.9)
    lossf = torch.nn.BCEWithLogitsLoss()
    valid = torch.from_numpy(s.target >= 0)
    t = torch.from_numpy(s.target.astype(np.float32))[valid]
    losses = []
    for _ in range(8):
        m.net.train()
        loss = lossf(m.point_logits([(s.xyz.astype(np.float64), s.feats)])[valid], t)
        opt.zero_grad(); loss.backward(); opt.step()
        losses.append(float(loss))
    assert losses[-1] < 0.7 * losses[0], losses


def test_export_writes_minkowski_keys_and_a_card():
    m = train.Model("MinkUNet14A", "torch", 0.2)
    with tempfile.TemporaryDirectory() as tmp:
        base = os.path.join(tmp, "m")
        train.export(m, base, {"architecture": "MinkUNet14A", "threshold": 0.5})
        from safetensors.torch import load_file
        sd = load_file(base + ".safetensors")
        assert "conv0p1s1.kernel" in sd and "block1.0.norm1.bn.running_var" in sd and "final.bias" in sd
        assert sd["conv0p1s1.kernel"].dtype == torch.float16
        assert tuple(sd["conv0p1s1.kernel"].shape) == (125, 2, 32)
        card = json.load(open(base + ".json"))
        assert len(card["sha256"]) == 64


def test_pr_curve_and_threshold():
    prob = np.array([0.9, 0.8, 0.7, 0.6, 0.2, 0.1])
    target = np.array([1, 1, 0, 1, 0, 0])
    p, r, thr = train.pr_curve(prob, target)
    assert np.allclose(p, [1, 1, 2 / 3, 3 / 4, 3 / 5, 1 / 2]) and np.allclose(r, [1 / 3, 2 / 3, 2 / 3, 1, 1, 1])
    t, f1 = train.best_threshold(prob, target)
    assert t == 0.6 and abs(f1 - 2 * 0.75 / 1.75) < 1e-12


def test_select_last_keeps_the_last_epochs_and_lets_the_held_out_scan_choose_nothing():
    """--select last (per-fold training): no per-epoch validation, the mean of the last
    --average epochs is kept, and the card ships the untuned threshold with the held-out
    figures recorded apart from any `validation` (which would mean they chose it)."""
    seq = os.path.join(data.REPO, "data/semantickitti/sequences/00/velodyne")
    with tempfile.TemporaryDirectory() as tmp:
        base = os.path.join(tmp, "m")
        args = ["--train-root", os.path.join(data.REPO, "data/semantickitti") + ":semantickitti",
                "--val-scan", os.path.join(seq, "000002.bin"), "--arch", "MinkUNet14A",
                "--backend", "torch", "--epochs", "2", "--iters-per-epoch", "1", "--batch", "1",
                "--box", "6", "--max-points", "3000", "--average", "2", "--select", "last",
                "--threads", "2", "--out", os.path.join(tmp, "run"), "--export", base]
        train.main(args)
        card = json.load(open(base + ".json"))
        assert card["threshold"] == 0.5 and "validation" not in card
        assert card["held_out"]["epoch"] == 2 and 0.0 <= card["held_out"]["f1"] <= 1.0
        assert card["training"]["checkpoint_average"] == [1, 2]
        assert "semantickitti/00/000002" not in card["training_data"]
        best = torch.load(os.path.join(tmp, "run", "best.pt"), weights_only=False)
        last = torch.load(os.path.join(tmp, "run", "last.pt"), weights_only=False)
        k = "conv0p1s1.kernel"
        mean = (last["window"][0][k] + last["window"][1][k]) / 2
        assert torch.allclose(best["model"][k], mean) and not torch.equal(best["model"][k], last["model"][k])
        # Nothing left to run: a second call keeps the same weights and card.
        train.main(args)
        again = torch.load(os.path.join(tmp, "run", "best.pt"), weights_only=False)
        assert torch.equal(again["model"][k], best["model"][k])


def test_select_last_may_train_on_every_scan_and_then_claims_no_held_out_figure():
    """The shipped model is trained by the cross-validated recipe on every labelled scan:
    --select last without held-out scans runs, and its card records no held-out figure
    rather than scoring it on scans it trained on; a best-selection run still refuses."""
    with tempfile.TemporaryDirectory() as tmp:
        base = os.path.join(tmp, "m")
        args = ["--train-root", os.path.join(data.REPO, "data/semantickitti") + ":semantickitti",
                "--arch", "MinkUNet14A", "--backend", "torch", "--epochs", "1", "--iters-per-epoch", "1",
                "--batch", "1", "--box", "6", "--max-points", "3000", "--threads", "2",
                "--out", os.path.join(tmp, "run"), "--export", base]
        with pytest.raises(SystemExit):
            train.main(args)
        train.main(args + ["--select", "last"])
        card = json.load(open(base + ".json"))
        assert card["held_out"] is None and card["validation_data"] == [] and "validation" not in card
        assert card["threshold"] == 0.5 and "cross_validation_fold" not in card
        assert len(card["training_data"]) >= 2


def test_cv_card_ships_the_median_fold_threshold_and_refuses_shared_checkpoints():
    """cv_card.py: the shipped card's threshold is the median of the thresholds the folds
    chose without their own scans, and a fold scored by a shared checkpoint is refused."""
    import cv_card

    def fold(seq, thr, f1, chosen=None, trained=False):
        return {"sequence": seq, "scans": 5, "chosen": chosen or f"m-fold{seq}.json (float)", "threshold": thr,
                "f1": f1, "precision": f1, "recall": f1, "baseline_f1": 0.95, "trained_on_fold": trained}

    with tempfile.TemporaryDirectory() as tmp:
        card, folds = os.path.join(tmp, "m.json"), os.path.join(tmp, "folds.json")
        json.dump({"threshold": 0.5}, open(card, "w"))
        report = {"engine": "float", "baseline": "patchwork++",
                  "folds": [fold("00", 0.4, 0.96), fold("01", 0.5, 0.94), fold("02", 0.46, 0.97)]}
        json.dump([report], open(folds, "w"))
        cv_card.main([card, folds, "--command", "trav eval --folds"])
        c = json.load(open(card))
        assert c["threshold"] == 0.46 and c["cross_validation"]["folds_ahead_of_baseline"] == 2
        assert abs(c["cross_validation"]["f1_mean"] - 0.9566666) < 1e-6
        report["folds"][1] = fold("01", 0.5, 0.99, chosen="m.safetensors (float)", trained=True)
        json.dump([report], open(folds, "w"))
        with pytest.raises(SystemExit):
            cv_card.main([card, folds, "--command", "x"])


def test_point_loss_without_weights_is_the_recipes_loss_and_weights_reweigh_classes():
    g = torch.Generator().manual_seed(0)
    logits = torch.randn(64, generator=g)
    target = torch.randint(-1, 2, (64,), generator=g).float()
    valid = target >= 0
    # Bit for bit the loss every shipped recipe trained with (BCEWithLogitsLoss, mean).
    assert torch.equal(train.point_loss(logits, target),
                       torch.nn.BCEWithLogitsLoss()(logits[valid], target[valid]))
    ones = torch.ones(64)
    assert torch.allclose(train.point_loss(logits, target, ones), train.point_loss(logits, target))
    # Weight 3 on the traversable points: the mean over a set where each counts three times.
    w = torch.where(target == 1, 3.0, 1.0)
    per = torch.nn.functional.binary_cross_entropy_with_logits(logits, target, reduction="none")
    want = (per[valid] * w[valid]).sum() / w[valid].sum()
    assert torch.allclose(train.point_loss(logits, target, w), want)
    assert not torch.allclose(want, train.point_loss(logits, target))


def test_class_weights_map_names_to_the_label_maps_ids_and_bad_specs_stop_the_run():
    lut = data.class_weights("semantickitti", {"sidewalk": 2.0, "parking": 3.0})
    assert lut[48] == 2.0 and lut[44] == 3.0 and lut[40] == 1.0 and lut[0] == 1.0
    assert train.parse_class_weights(["sidewalk=2", "parking=3"], {"semantickitti"}) == \
        {"sidewalk": 2.0, "parking": 3.0}
    for bad in ("sidewalk", "sidewalk=0", "sidewalk=nan", "sidewalk=x", "no-such-class=2"):
        with pytest.raises(SystemExit):
            train.parse_class_weights([bad], {"semantickitti"})


def test_a_class_weighted_run_trains_and_its_card_says_so():
    with tempfile.TemporaryDirectory() as tmp:
        base = os.path.join(tmp, "m")
        args = ["--train-root", os.path.join(data.REPO, "data/semantickitti") + ":semantickitti",
                "--arch", "MinkUNet14A", "--backend", "torch", "--epochs", "1", "--iters-per-epoch", "2",
                "--batch", "1", "--box", "6", "--max-points", "3000", "--threads", "2",
                "--class-weight", "sidewalk=2", "--class-weight", "terrain=1.5", "--select", "last",
                "--out", os.path.join(tmp, "run"), "--export", base]
        train.main(args)
        card = json.load(open(base + ".json"))
        assert card["training"]["class_weights"] == {"sidewalk": 2.0, "terrain": 1.5}
        assert "weighted per class" in card["training"]["loss"]
        last = torch.load(os.path.join(tmp, "run", "last.pt"), weights_only=False)
        losses = [h["loss"] for h in last["state"]["history"] if "loss" in h]
        assert len(losses) == 2 and all(np.isfinite(losses))
