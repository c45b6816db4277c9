"""Compares a candidate recipe's cross-validation folds with the shipped recipe's and applies
the decision rule written before the candidate's folds were scored.

A candidate recipe (more iterations, a class-weighted loss, ...) is trained fold by fold by
`tools/train/folds.sh` into its own OUT and each fold is scored by `trav eval --folds` into
`OUT/eval-NN/folds.json` (`tools/train/folds_eval.sh`). This tool lines its folds up, sequence
by sequence, with the incumbent's (the shipped card's `cross_validation`, written by
`cv_card.py`, or the incumbent's own folds.json files) and with the baseline both were
compared with (Patchwork++), and prints the table docs/TRAINING.md keeps.

The rule (docs/TRAINING.md, "At 500 iterations"): the candidate replaces the incumbent only
if, over **every** fold the incumbent has, its mean F1 is above the incumbent's mean and it
is ahead of the baseline on at least `--ahead` folds. A partial set of folds decides
nothing: the verdict is then `incomplete`, with what the missing folds would have to score,
which is arithmetic for planning, not evidence.

The off-road check (docs/TRAINING.md, "What 500 iterations cost off-road"): with
`--offroad`, the candidate must also score the RELLIS-3D scan, trained on KITTI alone
(`tools/train/offroad.sh`'s `offroad.json`), no more than `--offroad-margin` below the
incumbent's (`--offroad-incumbent`: an offroad.json, or a card with an `offroad` record).
Without its offroad.json the verdict is `incomplete`.

  python3 tools/train/cv_compare.py --incumbent models/minkunet34c_v0.2.json \\
      --ahead 8 runs/folds-e20/eval-*/folds.json [--json OUT.json]

Standard library only; it chooses nothing (no threshold, no checkpoint): it reads scores.
"""

import argparse
import json
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from cv_card import load_folds  # noqa: E402


def incumbent_folds(path, engine):
    """The incumbent's folds: a card's `cross_validation` or a folds.json."""
    data = json.load(open(path))
    if isinstance(data, dict):
        cv = data.get("cross_validation")
        if not cv or cv.get("engine") != engine:
            sys.exit(f"{path}: no cross_validation for engine {engine}")
        if cv.get("folds_not_run"):
            sys.exit(f"{path}: folds not run: {cv['folds_not_run']}")
        return sorted(cv["folds"], key=lambda f: f["sequence"]), cv.get("baseline")
    return load_folds([path], engine)


def compare(candidate, incumbent, ahead_needed):
    """The per-fold rows and the verdict. `candidate` and `incumbent` are lists of folds
    (`sequence`, `f1`, `baseline_f1`, ...); every fold must have a baseline F1."""
    inc = {f["sequence"]: f for f in incumbent}
    extra = [f["sequence"] for f in candidate if f["sequence"] not in inc]
    if extra:
        sys.exit(f"candidate folds {extra} are not among the incumbent's {sorted(inc)}")
    rows = []
    for f in candidate:
        i = inc[f["sequence"]]
        if f.get("baseline_f1") is None or i.get("baseline_f1") is None:
            sys.exit(f"fold {f['sequence']}: no baseline F1")
        if abs(f["baseline_f1"] - i["baseline_f1"]) > 1e-9:
            sys.exit(f"fold {f['sequence']}: the baseline scored {f['baseline_f1']} for the candidate "
                     f"and {i['baseline_f1']} for the incumbent: not the same scans")
        rows.append({
            "sequence": f["sequence"],
            "threshold": f["threshold"],
            "f1": f["f1"],
            "precision": f.get("precision"),
            "recall": f.get("recall"),
            "incumbent_f1": i["f1"],
            "baseline_f1": f["baseline_f1"],
            "delta": f["f1"] - i["f1"],
            "ahead_of_baseline": f["f1"] > f["baseline_f1"],
        })
    n_all = len(incumbent)
    inc_mean = statistics.fmean(f["f1"] for f in incumbent)
    ahead = sum(r["ahead_of_baseline"] for r in rows)
    out = {
        "folds_in": len(rows),
        "folds_needed": n_all,
        "missing": sorted(set(inc) - {r["sequence"] for r in rows}),
        "incumbent_f1_mean_all": inc_mean,
        "ahead_of_baseline": ahead,
        "ahead_needed": ahead_needed,
        "better_than_incumbent": sum(r["delta"] > 0 for r in rows),
        "rows": rows,
    }
    if rows:
        out["f1_mean"] = statistics.fmean(r["f1"] for r in rows)
        out["incumbent_f1_mean_same_folds"] = statistics.fmean(r["incumbent_f1"] for r in rows)
        out["delta_mean"] = statistics.fmean(r["delta"] for r in rows)
    if len(rows) < n_all:
        left = n_all - len(rows)
        out["verdict"] = "incomplete"
        # What the missing folds would have to average (F1) for the mean to pass, and how
        # many of them would have to be ahead of the baseline: planning arithmetic only.
        out["missing_must_average_above"] = (inc_mean * n_all - sum(r["f1"] for r in rows)) / left
        out["missing_must_be_ahead"] = max(0, ahead_needed - ahead)
        out["still_possible"] = out["missing_must_be_ahead"] <= left
    else:
        mean_ok = out["f1_mean"] > inc_mean
        ahead_ok = ahead >= ahead_needed
        out["mean_above_incumbent"] = mean_ok
        out["verdict"] = "replaces" if mean_ok and ahead_ok else "does not replace"
    return out


def offroad(res, candidate, incumbent, margin):
    """`res` (compare's result) with the off-road check applied: `candidate` and `incumbent`
    are offroad.json records (`candidate` None: not run yet). A failed check turns
    `replaces` into `does not replace`; a missing one turns it into `incomplete`."""
    res = dict(res)
    if candidate is None:
        res["offroad"] = {"incumbent_f1": incumbent["f1"], "margin": margin, "passes": None}
        if res["verdict"] != "does not replace":
            res["verdict"] = "incomplete"
        return res
    ok = candidate["f1"] >= incumbent["f1"] - margin
    res["offroad"] = {"f1": candidate["f1"], "incumbent_f1": incumbent["f1"], "margin": margin,
                      "baseline_f1": candidate.get("baseline_f1"), "passes": ok}
    if res["verdict"] == "replaces" and not ok:
        res["verdict"] = "does not replace"
    return res


def incumbent_offroad(path):
    """An offroad.json record, or a card's `offroad` record."""
    data = json.load(open(path))
    rec = data.get("offroad", data) if "cross_validation" in data else data
    if "f1" not in rec:
        sys.exit(f"{path}: no off-road record")
    return rec


def markdown(res, candidate_name, incumbent_name):
    lines = [f"| fold | threshold | {candidate_name} F1 (P / R) | {incumbent_name} | delta | Patchwork++ |",
             "|---|---:|---|---:|---:|---:|"]
    for r in res["rows"]:
        pr = (f" ({r['precision']:.3f} / {r['recall']:.3f})"
              if r["precision"] is not None and r["recall"] is not None else "")
        lines.append(f"| {r['sequence']} | {r['threshold']:.4f} | {r['f1']:.4f}{pr} | {r['incumbent_f1']:.4f} "
                     f"| {r['delta']:+.4f} | {r['baseline_f1']:.4f} |")
    if res["rows"]:
        lines.append(f"| **{res['folds_in']} folds** | | {res['f1_mean']:.4f} | "
                     f"{res['incumbent_f1_mean_same_folds']:.4f} | {res['delta_mean']:+.4f} | |")
    lines.append("")
    lines.append(f"Ahead of Patchwork++ on {res['ahead_of_baseline']} of {res['folds_in']} folds "
                 f"(the rule needs {res['ahead_needed']} of {res['folds_needed']}); better than "
                 f"{incumbent_name} on {res['better_than_incumbent']}; {incumbent_name}'s mean over all "
                 f"{res['folds_needed']} folds {res['incumbent_f1_mean_all']:.4f}.")
    if res["verdict"] == "incomplete":
        lines.append(f"Verdict: **incomplete** ({res['folds_in']} of {res['folds_needed']} folds; missing "
                     f"{', '.join(res['missing'])}): decides nothing. To pass, the missing folds would have "
                     f"to average above {res['missing_must_average_above']:.4f} with "
                     f"{res['missing_must_be_ahead']} of them ahead of Patchwork++"
                     f"{'' if res['still_possible'] else ' (no longer possible)'}.")
    else:
        lines.append(f"Verdict: **{res['verdict']}** (mean {res['f1_mean']:.4f} against "
                     f"{res['incumbent_f1_mean_all']:.4f}; ahead of Patchwork++ on {res['ahead_of_baseline']}).")
    o = res.get("offroad")
    if o is not None:
        if o["passes"] is None:
            lines.append(f"Off-road check: not run yet (the incumbent's RELLIS-3D F1, trained on KITTI "
                         f"alone: {o['incumbent_f1']:.4f}; the candidate may be {o['margin']} below it).")
        else:
            lines.append(f"Off-road check: RELLIS-3D F1 {o['f1']:.4f} trained on KITTI alone, against the "
                         f"incumbent's {o['incumbent_f1']:.4f} (margin {o['margin']}): "
                         f"{'passes' if o['passes'] else 'fails'}.")
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("folds_json", nargs="+", help="the candidate's trav eval --folds outputs")
    ap.add_argument("--incumbent", required=True,
                    help="the shipped card (its cross_validation) or the incumbent's folds.json")
    ap.add_argument("--ahead", type=int, required=True,
                    help="folds the candidate must be ahead of the baseline on (of all the incumbent's)")
    ap.add_argument("--engine", default="float")
    ap.add_argument("--name", default="candidate", help="the candidate's column name")
    ap.add_argument("--incumbent-name", default="shipped")
    ap.add_argument("--json", help="also write the comparison here")
    ap.add_argument("--offroad", help="the candidate's offroad.json (tools/train/offroad.sh); "
                    "a path that does not exist yet: the check is pending")
    ap.add_argument("--offroad-incumbent",
                    help="the incumbent's offroad.json or a card with an `offroad` record")
    ap.add_argument("--offroad-margin", type=float, default=0.005)
    a = ap.parse_args(argv)
    if (a.offroad is None) != (a.offroad_incumbent is None):
        ap.error("--offroad and --offroad-incumbent go together")
    cand, cand_base = load_folds(a.folds_json, a.engine)
    inc, inc_base = incumbent_folds(a.incumbent, a.engine)
    if cand_base != inc_base:
        sys.exit(f"the candidate was compared with {cand_base}, the incumbent with {inc_base}")
    res = compare(cand, inc, a.ahead)
    if a.offroad:
        mine = json.load(open(a.offroad)) if Path(a.offroad).is_file() else None
        res = offroad(res, mine, incumbent_offroad(a.offroad_incumbent), a.offroad_margin)
    print(markdown(res, a.name, a.incumbent_name))
    if a.json:
        with open(a.json, "w") as f:
            json.dump(res, f, indent=2)
            f.write("\n")


if __name__ == "__main__":
    main()
