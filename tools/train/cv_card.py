"""Writes a recipe's cross-validation into the card of the model trained by it on every scan.

The shipped model is trained on every labelled scan (`train.py --select last` with no
held-out sequence), so no scan is left to choose its threshold or to score it. What can be
said about it is what the per-fold study (`tools/train/folds.sh`, then `trav eval --folds`
over the per-fold cards) says about its recipe: each fold's checkpoint trained without one
sequence, its threshold chosen on the other sequences, scored on the held-out one. This tool
reads that `folds.json` and writes into the card:

- `threshold`: the median of the folds' chosen thresholds (each chosen without the fold it
  scores, by a checkpoint of the same recipe), so no scan that trained the shipped weights
  chose it;
- `cross_validation`: every fold's threshold, F1, precision, recall and the baseline's F1,
  their means and spreads, and the command that measured them.

  .venv-ref/bin/python tools/train/cv_card.py models/minkunet34c_v0.2.json DIR/folds.json \\
      --command "trav eval ... --folds --out DIR"   (or one folds.json per fold)

It refuses a folds.json whose folds were not each scored by their own per-fold checkpoint
(the card's `cross_validation_fold`): a shared checkpoint's fold figures are training
figures of the folds it trained on.
"""

import argparse
import json
import statistics
import sys


def load_folds(paths, engine):
    """The folds of `trav eval --folds` outputs (one over every per-fold card, or one per
    fold) for one engine, sorted by sequence, and the baseline they were compared with.
    Stops on a repeated sequence or on outputs compared with different baselines."""
    folds, baselines = [], set()
    for path in paths:
        reports = [r for r in json.load(open(path)) if r["engine"] == engine]
        if len(reports) != 1:
            sys.exit(f"{path}: {len(reports)} reports for engine {engine}")
        folds += reports[0]["folds"]
        baselines.add(reports[0].get("baseline"))
    seqs = [f["sequence"] for f in folds]
    if len(set(seqs)) != len(seqs) or len(baselines) != 1:
        sys.exit(f"folds {seqs} repeat a sequence, or baselines {baselines} differ")
    folds.sort(key=lambda f: f["sequence"])
    return folds, baselines.pop()


def summarise(folds, baseline, engine):
    chosen = [f["chosen"] for f in folds]
    bad = [f["sequence"] for f in folds if f"fold{f['sequence']}" not in f["chosen"] or f["trained_on_fold"]]
    if bad:
        sys.exit(f"folds {bad} were not scored by their own per-fold checkpoint: {chosen}")
    f1 = [f["f1"] for f in folds]
    base = [f["baseline_f1"] for f in folds if f.get("baseline_f1") is not None]
    thresholds = [f["threshold"] for f in folds]
    return {
        "engine": engine,
        "protocol": "leave-one-sequence-out over the KITTI sequences: per fold, a checkpoint trained "
                    "by this card's recipe without that sequence, its threshold chosen on the other "
                    "sequences (mean per-scan F1 on the 1/512 grid), scored on the held-out one "
                    "(per-scan means within 45 m)",
        "folds": [{k: f.get(k) for k in ("sequence", "scans", "threshold", "f1", "precision", "recall",
                                          "baseline_f1")} for f in folds],
        "f1_mean": statistics.fmean(f1),
        "f1_std": statistics.pstdev(f1),
        "f1_min": min(f1),
        "baseline": baseline,
        "baseline_f1_mean": statistics.fmean(base) if base else None,
        "baseline_f1_std": statistics.pstdev(base) if base else None,
        "folds_ahead_of_baseline": sum(1 for f in folds
                                       if f.get("baseline_f1") is not None and f["f1"] > f["baseline_f1"]),
        "threshold_median": statistics.median(thresholds),
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("card")
    ap.add_argument("folds_json", nargs="+",
                    help="trav eval --folds output(s): one over every per-fold card, or one per fold")
    ap.add_argument("--engine", default="float")
    ap.add_argument("--command", required=True, help="the command that wrote folds_json (recorded)")
    ap.add_argument("--training-command", default=None,
                    help="the command that trained the card's weights (recorded as training.command)")
    ap.add_argument("--offroad", default=None,
                    help="the recipe's off-road record (tools/train/offroad.sh's offroad.json), "
                         "written into the card as `offroad`")
    a = ap.parse_args(argv)
    card = json.load(open(a.card))
    folds, baseline = load_folds(a.folds_json, a.engine)
    seqs = [f["sequence"] for f in folds]
    cv = summarise(folds, baseline, a.engine)
    cv["command"] = a.command
    trained = sorted({n.split("/")[1] for n in card.get("training_data", []) if n.startswith("semantickitti/")})
    cv["folds_not_run"] = [q for q in trained if q not in seqs]
    card["threshold"] = round(cv["threshold_median"], 6)
    card["selection"] = ("the last epoch or the mean of the last --average epochs, fixed before training "
                         "(train.py --select last); no scan held out, none chose anything")
    card["threshold_selection"] = ("median of the thresholds the cross-validation folds chose, each on "
                                   "the sequences its checkpoint trained on, none on a scan it scored")
    card["cross_validation"] = cv
    if a.training_command:
        card.setdefault("training", {})["command"] = a.training_command
    if a.offroad:
        with open(a.offroad) as f:
            card["offroad"] = json.load(f)
    with open(a.card, "w") as f:
        json.dump(card, f, indent=2)
        f.write("\n")
    print(f"{a.card}: threshold {card['threshold']}, cross-validated F1 {cv['f1_mean']:.4f} +- "
          f"{cv['f1_std']:.4f} over {len(cv['folds'])} folds (baseline {cv['baseline_f1_mean']}), "
          f"ahead on {cv['folds_ahead_of_baseline']}")


if __name__ == "__main__":
    main()
