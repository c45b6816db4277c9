"""Train a MinkUNet traversability model by the paper's recipe and export it for trav.

Recipe (REFERENCE.md section 4): per-point binary cross-entropy after slicing the voxel
outputs back to points, SGD with learning rate 0.01, batch 4, the F1-optimal threshold per
validation scan averaged over scans, model selection on validation F1 (the paper; the code
used mean precision). Augmentations: rotation about z, mirroring, scaling, point dropout,
jitter (data.py). Backends: `torch` (pure PyTorch sparse conv, sparse_torch.py, runs
anywhere) and `me` (MinkowskiEngine, when installed).

Outputs in --out: `last.pt` (resumable: model, optimiser, epoch, RNG, history), `best.pt`,
and on --export: `<name>.safetensors` (MinkowskiEngine key names, f16 storage) plus
`<name>.json`, the model card trav reads.

  python tools/train/train.py --train-root data/semantickitti:semantickitti \
      --train-root data/rellis3d:rellis3d --val-scan data/semantickitti/sequences/00/velodyne/000002.bin \
      --voxel 0.2 --epochs 100 --out runs/v0.2 --export models/minkunet34c_v0.2
"""

import argparse
import hashlib
import json
import os
import sys
import time

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import data  # noqa: E402
import sparse_torch as st  # noqa: E402

ARCHS = {
    "MinkUNet34C": ((2, 3, 4, 6, 2, 2, 2, 2), (32, 64, 128, 256, 256, 128, 96, 96), 32),
    "MinkUNet18A": ((2,) * 8, (32, 64, 128, 256, 128, 128, 96, 96), 32),
    "MinkUNet14A": ((1,) * 8, (32, 64, 128, 256, 128, 128, 96, 96), 32),
}


def pr_curve(prob, target):
    """Precision, recall at every distinct threshold (descending), as sklearn's
    precision_recall_curve: a point is positive when prob >= threshold."""
    order = np.argsort(-prob, kind="stable")
    p, t = prob[order], target[order].astype(np.int64)
    distinct = np.r_[np.nonzero(np.diff(p))[0], p.size - 1]
    tp = np.cumsum(t)[distinct]
    fp = (distinct + 1) - tp
    precision = tp / np.maximum(tp + fp, 1)
    recall = tp / max(int(t.sum()), 1)
    return precision, recall, p[distinct]


def best_threshold(prob, target):
    precision, recall, thr = pr_curve(prob, target)
    f1 = 2 * precision * recall / np.maximum(precision + recall, 1e-12)
    i = int(np.argmax(f1))
    return float(thr[i]), float(f1[i])


def metrics(prob, target, thr):
    pred = prob > thr
    t = target.astype(bool)
    tp = int(np.sum(pred & t)); fp = int(np.sum(pred & ~t))
    fn = int(np.sum(~pred & t)); tn = int(np.sum(~pred & ~t))
    prec = tp / max(tp + fp, 1); rec = tp / max(tp + fn, 1)
    f1 = 2 * prec * rec / max(prec + rec, 1e-12)
    return {"precision": prec, "recall": rec, "f1": f1,
            "accuracy": (tp + tn) / max(tp + tn + fp + fn, 1),
            "iou_traversable": tp / max(tp + fp + fn, 1),
            "miou": 0.5 * (tp / max(tp + fp + fn, 1) + tn / max(tn + fn + fp, 1)),
            "tp": tp, "fp": fp, "fn": fn, "tn": tn}


class Model:
    """The network and its input pipeline for one backend."""

    def __init__(self, arch, backend, voxel):
        layers, planes, init = ARCHS[arch]
        self.backend, self.voxel = backend, voxel
        if backend == "torch":
            self.net = st.MinkUNet(2, 1, layers, planes, init)
        else:
            sys.path.insert(0, os.path.join(data.REPO, "tools", "reference"))
            import minkunet
            self.net = minkunet.MinkUNet(2, 1, layers, planes, init)

    def point_logits(self, samples):
        """samples: list of (xyz float64 (N,3), feats (N,2)); returns per-point logits, concatenated."""
        if self.backend == "torch":
            bs, cs, fs, invs, m0 = [], [], [], [], 0
            for b, (xyz, f) in enumerate(samples):
                bi, c, inv = st.quantize(xyz, self.voxel, torch.full((xyz.shape[0],), b))
                bs.append(bi); cs.append(c); fs.append(st.average(f, inv, c.shape[0]))
                invs.append(inv + m0); m0 += c.shape[0]
            logits = self.net(torch.cat(bs), torch.cat(cs), torch.cat(fs))
            return logits[torch.cat(invs), 0]
        import MinkowskiEngine as ME
        coords = [np.asarray(x, dtype=np.float64) / self.voxel for x, _ in samples]
        bc, bf = ME.utils.sparse_collate(coords, [np.asarray(f, np.float32) for _, f in samples])
        field = ME.TensorField(bf.float(), coordinates=bc,
                               quantization_mode=ME.SparseTensorQuantizationMode.UNWEIGHTED_AVERAGE,
                               minkowski_algorithm=ME.MinkowskiAlgorithm.SPEED_OPTIMIZED)
        return self.net(field.sparse()).slice(field).F[:, 0]


def evaluate(model, scans):
    model.net.eval()
    per, thrs = [], []
    with torch.no_grad():
        for s in scans:
            prob = torch.sigmoid(model.point_logits([(s.xyz, s.feats)])).numpy()
            valid = s.target >= 0
            thr, _ = best_threshold(prob[valid], s.target[valid])
            thrs.append(thr)
            per.append((prob[valid], s.target[valid]))
    thr = float(np.mean(thrs))
    ms = [metrics(p, t, thr) for p, t in per]
    mean = mean_metrics(ms)
    groups = {}
    for s, m in zip(scans, ms):
        groups.setdefault(getattr(s, "group", s.dataset), []).append(m)
    mean["per_sequence"] = {g: {**mean_metrics(v), "scans": len(v)} for g, v in sorted(groups.items())}
    mean["per_scan"] = {s.name: {k: round(m[k], 6) for k in ("precision", "recall", "f1")} for s, m in zip(scans, ms)}
    return thr, mean, thrs


METRIC_KEYS = ("precision", "recall", "f1", "accuracy", "iou_traversable", "miou")


def mean_metrics(ms):
    return {k: float(np.mean([m[k] for m in ms])) for k in METRIC_KEYS}


def sha256_file(path):
    with open(path, "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


def load_weights(net, path):
    """Weights from an exported .safetensors (MinkowskiEngine keys, any float dtype) or a
    .pt written by this tool (best.pt / last.pt). Every parameter and buffer of the network
    but BatchNorm's num_batches_tracked must be present, with its shape."""
    if path.endswith(".safetensors"):
        from safetensors.torch import load_file
        sd = load_file(path)
    else:
        sd = torch.load(path, weights_only=False)["model"]
    own = net.state_dict()
    missing = [k for k in own if k not in sd and not k.endswith("num_batches_tracked")]
    extra = [k for k in sd if k not in own]
    if missing or extra:
        sys.exit(f"{path}: weights do not match the architecture (missing {missing[:5]}, unexpected {extra[:5]})")
    net.load_state_dict({k: (sd[k].to(own[k].dtype) if k in sd else own[k]) for k in own})


def snapshot(net):
    """A detached copy of the network's state dict (one entry of the averaging window)."""
    return {k: v.detach().clone() for k, v in net.state_dict().items()}


def mean_weights(window, like):
    """The mean of the window's state dicts, in `like`'s dtypes (integer buffers, such as
    BatchNorm's num_batches_tracked, are taken from `like`)."""
    return {k: (torch.stack([w[k].float() for w in window]).mean(0).to(v.dtype) if v.is_floating_point() else v)
            for k, v in like.items()}


def export(model, path_base, card):
    from safetensors.torch import save_file
    sd = {k: v.detach().to(torch.float16).contiguous() for k, v in model.net.state_dict().items()
          if not k.endswith("num_batches_tracked")}
    save_file(sd, path_base + ".safetensors", metadata={"format": "pt", "architecture": card["architecture"]})
    with open(path_base + ".safetensors", "rb") as f:
        card["sha256"] = hashlib.sha256(f.read()).hexdigest()
    card["weights"] = os.path.basename(path_base) + ".safetensors"
    with open(path_base + ".json", "w") as f:
        json.dump(card, f, indent=2)
        f.write("\n")


def cpu_name():
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return None


def parse_class_weights(specs, datasets):
    """`NAME=W` strings -> {name: weight}; every name must be a class of one of `datasets`'
    label maps and every weight finite and positive, or the run stops with the reason."""
    known = set().union(*(data.class_names(ds) for ds in datasets)) if datasets else set()
    out = {}
    for spec in specs:
        name, sep, w = spec.partition("=")
        try:
            weight = float(w)
        except ValueError:
            weight = float("nan")
        if not sep or name not in known or not (np.isfinite(weight) and weight > 0):
            sys.exit(f"--class-weight {spec!r}: want NAME=W with W > 0 and NAME one of "
                     f"{sorted(known)}")
        out[name] = weight
    return out


def point_loss(logits, target, weight=None):
    """Mean binary cross-entropy with logits over the points with a label (target >= 0);
    with `weight`, the weighted mean (sum of w * loss over the sum of w)."""
    valid = target >= 0
    if weight is None:
        return torch.nn.functional.binary_cross_entropy_with_logits(logits[valid], target[valid])
    per_point = torch.nn.functional.binary_cross_entropy_with_logits(
        logits[valid], target[valid], reduction="none")
    w = weight[valid]
    return (per_point * w).sum() / w.sum()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--train-root", action="append", default=[], help="ROOT:DATASET (SemanticKITTI layout)")
    ap.add_argument("--val-scan", action="append", default=[], help="scan .bin held out for validation")
    ap.add_argument("--sequences", default=None, help="comma-separated sequence filter")
    ap.add_argument("--val-sequences", default=None,
                    help="comma-separated sequences held out whole for validation (every scan of them)")
    ap.add_argument("--init", default=None,
                    help="start from these weights (.safetensors or a .pt of this tool) when --out has no last.pt")
    ap.add_argument("--arch", default="MinkUNet34C", choices=sorted(ARCHS))
    ap.add_argument("--backend", default="torch", choices=["torch", "me"])
    ap.add_argument("--voxel", type=float, default=0.2)
    ap.add_argument("--epochs", type=int, default=100)
    ap.add_argument("--iters-per-epoch", type=int, default=0, help="0 = one pass over the training scans")
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--lr", type=float, default=0.01)
    ap.add_argument("--momentum", type=float, default=0.9)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--max-points", type=int, default=0, help="subsample training scans (0 = all)")
    ap.add_argument("--box", type=float, default=0.0, help="train on random BOX x BOX m windows (0 = whole scans)")
    ap.add_argument("--out", required=True)
    ap.add_argument("--export", default=None, help="path base of the exported model")
    ap.add_argument("--time-budget", type=float, default=0, help="stop after this many seconds (0 = none)")
    ap.add_argument("--scale", default="0.95,1.05", help="LO,HI of the uniform scaling augmentation")
    ap.add_argument("--z-range", type=float, default=0.0,
                    help="Z feature gain/offset augmentation (data.augment; 0 = off)")
    ap.add_argument("--far-boxes", type=float, default=0.0,
                    help="share of --box windows centred uniformly over area, not over points")
    ap.add_argument("--cosine", action="store_true",
                    help="cosine learning-rate decay from --lr to 0 over --epochs")
    ap.add_argument("--average", type=int, default=0,
                    help="also evaluate the mean of the last K epochs' weights (checkpoint averaging)")
    ap.add_argument("--class-weight", action="append", default=[], metavar="NAME=W",
                    help="weight the loss of the points of a class (the label maps' names, e.g. "
                         "sidewalk=2; repeatable); every other class weighs 1")
    ap.add_argument("--select", default="best", choices=["best", "last"],
                    help="best: keep the checkpoint with the best validation F1 (the validation scans "
                         "choose it); last: keep the last epoch's weights (the mean of the last "
                         "--average epochs when K > 1), fixed in advance, and evaluate the validation "
                         "scans once at the end, so they choose nothing (per-fold cross-validation)")
    a = ap.parse_args(argv)
    scale = tuple(float(x) for x in a.scale.split(","))
    torch.set_num_threads(a.threads)
    torch.manual_seed(a.seed)
    rng = np.random.default_rng(a.seed)
    os.makedirs(a.out, exist_ok=True)

    val_paths = {os.path.abspath(p) for p in a.val_scan}
    seqs = set(a.sequences.split(",")) if a.sequences else None
    val_seqs = set(a.val_sequences.split(",")) if a.val_sequences else set()
    if seqs is not None:
        seqs |= val_seqs
    train_entries, val_entries = [], []
    for spec in a.train_root:
        root, ds = spec.rsplit(":", 1)
        for e in data.find_scans(root, ds, seqs):
            held = os.path.abspath(e[0]) in val_paths or data.sequence_of(e[0]) in val_seqs
            (val_entries if held else train_entries).append(e)
    # --select last may train on every labelled scan (the shipped model, trained by a recipe
    # the per-fold study cross-validated): nothing is left to score it on, so nothing is.
    if not train_entries or (not val_entries and a.select != "last"):
        sys.exit(f"need training and validation scans (train {len(train_entries)}, val {len(val_entries)})")
    train = [data.Scan(*e) for e in train_entries]
    val = [data.Scan(*e) for e in val_entries]
    cw = parse_class_weights(a.class_weight, {s.dataset for s in train})
    if cw:
        luts = {ds: data.class_weights(ds, cw) for ds in {s.dataset for s in train}}
        for s in train:
            s.weight = luts[s.dataset][s.semantic]
    print(f"train: {[s.name for s in train]}\nval: {[s.name for s in val]}", flush=True)

    model = Model(a.arch, a.backend, a.voxel)
    opt = torch.optim.SGD(model.net.parameters(), lr=a.lr, momentum=a.momentum)
    state = {"epoch": 0, "history": [], "best_f1": -1.0, "elapsed": 0.0}
    last = os.path.join(a.out, "last.pt")
    window = []  # the last --average epochs' weights, for checkpoint averaging
    if os.path.exists(last):
        ck = torch.load(last, weights_only=False)
        model.net.load_state_dict(ck["model"]); opt.load_state_dict(ck["opt"])
        state = ck["state"]; rng = ck["rng"]; window = ck.get("window", [])
        print(f"resumed at epoch {state['epoch']}", flush=True)
    elif a.init:
        load_weights(model.net, a.init)
        state["init"] = {"path": os.path.relpath(a.init, data.REPO) if os.path.isabs(a.init) else a.init,
                         "sha256": sha256_file(a.init)}
        thr0, m0, _ = evaluate(model, val)
        state["init"]["val"] = {k: m0[k] for k in (*METRIC_KEYS, "per_sequence")}
        state["init"]["threshold"] = thr0
        print(f"initialised from {a.init}: val F1 {m0['f1']:.4f} P {m0['precision']:.4f} "
              f"R {m0['recall']:.4f} thr {thr0:.3f}", flush=True)

    from tqdm import tqdm
    iters = a.iters_per_epoch or max(1, len(train) // a.batch + (len(train) % a.batch > 0))
    t_start = time.time() - state["elapsed"]
    for epoch in range(state["epoch"], a.epochs):
        if a.cosine:
            for g in opt.param_groups:
                g["lr"] = a.lr * 0.5 * (1 + np.cos(np.pi * epoch / a.epochs))
        model.net.train()
        bar = tqdm(range(iters), desc=f"epoch {epoch + 1}/{a.epochs}", unit="it", file=sys.stdout)
        t_epoch = time.time()
        for _ in bar:
            t_it = time.time()
            batch = []
            for i in rng.integers(0, len(train), a.batch):
                s = train[int(i)]
                # With class weights the weight rides with the target through the window and
                # the dropout (the same draws of `rng` either way).
                t = np.column_stack([s.target, s.weight]) if cw else s.target
                xyz, f, t = data.augment(s.xyz, s.feats, t, rng, box=a.box, scale=scale,
                                         z_range=a.z_range, far_boxes=a.far_boxes)
                if a.max_points and xyz.shape[0] > a.max_points:
                    sel = rng.choice(xyz.shape[0], a.max_points, replace=False)
                    xyz, f, t = xyz[sel], f[sel], t[sel]
                batch.append((xyz, f, t))
            logits = model.point_logits([(x, f) for x, f, _ in batch])
            t = np.concatenate([t for *_, t in batch]).astype(np.float32)
            target = torch.from_numpy(np.ascontiguousarray(t[:, 0] if cw else t))
            weight = torch.from_numpy(np.ascontiguousarray(t[:, 1])) if cw else None
            loss = point_loss(logits, target, weight)
            opt.zero_grad(); loss.backward(); opt.step()
            dt = time.time() - t_it
            state["history"].append({"epoch": epoch, "loss": float(loss), "iter_s": dt})
            bar.set_postfix(loss=f"{float(loss):.4f}", it_s=f"{dt:.1f}")
        state["epoch"] = epoch + 1
        if a.select == "last":
            state["elapsed"] = time.time() - t_start
            ep_s = time.time() - t_epoch
            window = (window + [snapshot(model.net)])[-max(a.average, 1):]
            losses = [h["loss"] for h in state["history"] if h.get("epoch") == epoch and "loss" in h]
            print(f"epoch {epoch + 1}: mean loss {np.mean(losses):.4f} ({ep_s:.0f} s/epoch, "
                  f"~{(a.epochs - epoch - 1) * ep_s / 60:.0f} min left)", flush=True)
            state["history"].append({"epoch": epoch, "epoch_s": ep_s, "lr": opt.param_groups[0]["lr"]})
            torch.save({"model": model.net.state_dict(), "opt": opt.state_dict(), "state": state, "rng": rng,
                        "window": window}, last)
            if a.time_budget and time.time() - t_start > a.time_budget:
                print("time budget reached", flush=True)
                break
            continue
        thr, m, thrs = evaluate(model, val)
        state["elapsed"] = time.time() - t_start
        ep_s = time.time() - t_epoch
        left = (a.epochs - epoch - 1) * ep_s
        seq = " ".join(f"{g} {v['f1']:.4f}" for g, v in m["per_sequence"].items())
        print(f"epoch {epoch + 1}: val F1 {m['f1']:.4f} P {m['precision']:.4f} R {m['recall']:.4f} "
              f"thr {thr:.3f} [{seq}] ({ep_s:.0f} s/epoch, ~{left / 60:.0f} min left)", flush=True)
        state["history"].append({"epoch": epoch, "val": m, "threshold": thr, "epoch_s": ep_s,
                                 "lr": opt.param_groups[0]["lr"]})
        if m["f1"] > state["best_f1"]:
            state["best_f1"] = m["f1"]
            state["best"] = {"epoch": epoch + 1, "threshold": thr, "per_scan_thresholds": thrs, "val": m}
            torch.save({"model": model.net.state_dict(), "state": state}, os.path.join(a.out, "best.pt"))
        if a.average > 1:
            window = (window + [snapshot(model.net)])[-a.average:]
            if len(window) == a.average:
                live = {k: v.clone() for k, v in model.net.state_dict().items()}
                mean_sd = mean_weights(window, live)
                model.net.load_state_dict(mean_sd)
                athr, am, athrs = evaluate(model, val)
                print(f"epoch {epoch + 1}: mean of epochs {epoch + 2 - a.average}-{epoch + 1}: "
                      f"val F1 {am['f1']:.4f} P {am['precision']:.4f} R {am['recall']:.4f} thr {athr:.3f}",
                      flush=True)
                state["history"].append({"epoch": epoch, "averaged": a.average, "val": am, "threshold": athr})
                if am["f1"] > state["best_f1"]:
                    state["best_f1"] = am["f1"]
                    state["best"] = {"epoch": epoch + 1, "averaged_epochs": [epoch + 2 - a.average, epoch + 1],
                                     "threshold": athr, "per_scan_thresholds": athrs, "val": am}
                    torch.save({"model": mean_sd, "state": state}, os.path.join(a.out, "best.pt"))
                model.net.load_state_dict(live)
        torch.save({"model": model.net.state_dict(), "opt": opt.state_dict(), "state": state, "rng": rng}, last)
        if a.time_budget and time.time() - t_start > a.time_budget:
            print("time budget reached", flush=True)
            break

    if a.select == "last" and state["epoch"] >= a.epochs:
        # The recipe fixed in advance: the last epoch, or the mean of the last K. The
        # validation scans are scored once, for the record; the threshold the card ships is
        # the untuned 0.5 (trav eval --folds chooses its own on the other sequences).
        if a.average > 1 and len(window) < a.average:
            print(f"warning: only {len(window)} epochs' weights to average (a resumed run keeps its window "
                  f"in last.pt)", flush=True)
        sd = model.net.state_dict()
        chosen = mean_weights(window, sd) if len(window) > 1 else sd
        model.net.load_state_dict(chosen)
        if val:
            thr, m, thrs = evaluate(model, val)
            print(f"final ({len(window)} epochs averaged): held-out F1 {m['f1']:.4f} P {m['precision']:.4f} "
                  f"R {m['recall']:.4f} at their own mean optimal thr {thr:.3f} (reported, chose nothing)",
                  flush=True)
        else:
            thr, m, thrs = None, None, []
            print(f"final ({len(window)} epochs averaged): trained on every scan, none held out", flush=True)
        state["best"] = {"epoch": state["epoch"], "threshold": 0.5, "per_scan_thresholds": thrs, "val": m,
                         "held_out_threshold": thr, "selection": "last",
                         "averaged_epochs": [state["epoch"] - len(window) + 1, state["epoch"]]
                         if len(window) > 1 else None}
        state["best_f1"] = m["f1"] if m else -1.0
        torch.save({"model": chosen, "state": state}, os.path.join(a.out, "best.pt"))
    elif a.select == "last":
        sys.exit(f"--select last: {state['epoch']} of {a.epochs} epochs done; run again to finish")

    if a.export:
        best = torch.load(os.path.join(a.out, "best.pt"), weights_only=False)
        model.net.load_state_dict(best["model"])
        b = best["state"]["best"]
        layers, planes, init = ARCHS[a.arch]
        its = [h["iter_s"] for h in state["history"] if "iter_s" in h]
        card = {
            "architecture": a.arch, "layers": list(layers), "planes": list(planes), "init_dim": init,
            "in_channels": 2, "out_channels": 1,
            "voxel_size": a.voxel, "threshold": round(b["threshold"], 6),
            "preprocessing": {"crop_radius_m": 45.0, "cell_size_m": 0.03, "normal_radius_m": 0.15,
                              "normal_max_nn": 40, "features": ["n_z", "Z"]},
            "training_data": [s.name for s in train],
            "validation_data": [s.name for s in val],
            "validation_sequences": sorted(val_seqs),
            "validation_paths": [s.path for s in val],
            **({"validation": {**b["val"], "epoch": b["epoch"], "per_scan_thresholds": b["per_scan_thresholds"],
                               "protocol": "per-scan metrics averaged over validation scans at the mean of the per-scan F1-optimal thresholds"}}
               if a.select == "best" else
               {"selection": "last epoch or the mean of the last --average epochs, fixed before training; "
                             "the held-out scans chose nothing (threshold 0.5 untuned)",
                "held_out": {**b["val"], "epoch": b["epoch"], "per_scan_thresholds": b["per_scan_thresholds"],
                             "threshold": b["held_out_threshold"],
                             "protocol": "scored once after training, at the mean of their own per-scan "
                                         "F1-optimal thresholds (an optimistic figure: trav eval --folds "
                                         "chooses the threshold on the other sequences)"}
                if b["val"] else None,
                **({"cross_validation_fold": sorted(val_seqs)[0]} if len(val_seqs) == 1 else {})}),
            "training": {"backend": a.backend, "optimizer": "SGD", "lr": a.lr, "momentum": a.momentum,
                         "batch": a.batch, "epochs_run": state["epoch"], "iters_per_epoch": iters,
                         "seed": a.seed, "threads": a.threads, "max_points": a.max_points, "box_m": a.box,
                         "median_iter_s": float(np.median(its)) if its else None,
                         "iterations_run": len(its), "best_iteration": b["epoch"] * iters,
                         "wall_time_s": round(state["elapsed"], 1),
                         "init": state.get("init"), "cpu": cpu_name(),
                         "augmentations": ["rotation_z", "mirror_xy", f"scale_{scale[0]}_{scale[1]}", "dropout_0.1",
                                           "jitter_0.01m"] + ([f"z_range_{a.z_range}"] if a.z_range else [])
                                          + ([f"far_boxes_{a.far_boxes}"] if a.far_boxes else []),
                         "lr_schedule": "cosine" if a.cosine else "constant",
                         "checkpoint_average": b.get("averaged_epochs"),
                         "loss": "BCEWithLogits per point after slicing"
                                 + (", weighted per class" if cw else ""),
                         **({"class_weights": cw} if cw else {})},
            "storage": "float16 safetensors, MinkowskiEngine state-dict keys",
        }
        export(model, a.export, card)
        print(f"exported {a.export}.safetensors and {a.export}.json"
              + (f" (val F1 {b['val']['f1']:.4f})" if b["val"] else " (no scans held out)"))


if __name__ == "__main__":
    main()
