"""The off-road check's arithmetic (tools/train/offroad.sh): the threshold a KITTI-only
training chooses on its own KITTI scans, and the record of its score on the RELLIS-3D scan.

    python3 tools/train/offroad_score.py threshold EVAL_KITTI
    python3 tools/train/offroad_score.py record EVAL_KITTI EVAL_RELLIS --command CMD --out OUT.json

EVAL_* are `trav eval --out` folders. Standard library only; it runs nothing.
"""

import argparse
import csv
import json


def read_csv(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def best_threshold(rows):
    """(threshold string, mean F1) of the PR rows with the best per-scan mean F1; ties go to
    the lowest threshold (the rows run from low to high, as `trav eval` writes them)."""
    k = max(range(len(rows)), key=lambda j: (float(rows[j]["mean_f1"]), -j))
    return rows[k]["threshold"], float(rows[k]["mean_f1"])


def summary_row(rows, engine):
    for r in rows:
        if r["engine"] == engine and r["aggregation"] == "per_scan_mean":
            return r
    raise SystemExit(f"no per-scan-mean row of {engine}")


def record(kitti, rellis, command):
    t, kitti_f1 = best_threshold(read_csv(f"{kitti}/pr_mean_float.csv"))
    s = read_csv(f"{rellis}/summary.csv")
    f = summary_row(s, "float")
    if abs(float(f["threshold"]) - float(t)) > 1e-6:
        raise SystemExit(f"{rellis} was scored at {f['threshold']}, not the KITTI choice {t}")
    oracle_t, oracle_f1 = best_threshold(read_csv(f"{rellis}/pr_mean_float.csv"))
    base = summary_row(s, "patchwork++")
    return {
        "check": "trained on the KITTI scans alone; threshold chosen on them; scored on the "
                 "RELLIS-3D scan (which chose nothing)",
        "command": command,
        "threshold": float(t),
        "kitti_training_f1": kitti_f1,
        "scans": int(f["scans"]),
        "f1": float(f["f1"]),
        "precision": float(f["precision"]),
        "recall": float(f["recall"]),
        "oracle_threshold": float(oracle_t),
        "oracle_f1": oracle_f1,
        "baseline": "patchwork++",
        "baseline_f1": float(base["f1"]),
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="what", required=True)
    t = sub.add_parser("threshold")
    t.add_argument("kitti")
    r = sub.add_parser("record")
    r.add_argument("kitti")
    r.add_argument("rellis")
    r.add_argument("--command", required=True)
    r.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    if a.what == "threshold":
        print(best_threshold(read_csv(f"{a.kitti}/pr_mean_float.csv"))[0])
        return
    res = record(a.kitti, a.rellis, a.command)
    with open(a.out, "w") as f:
        json.dump(res, f, indent=2)
        f.write("\n")
    print(f"[offroad] RELLIS-3D F1 {res['f1']:.4f} (P {res['precision']:.3f} / R {res['recall']:.3f}) "
          f"at {res['threshold']:.4f} from KITTI; oracle {res['oracle_f1']:.4f} at "
          f"{res['oracle_threshold']:.3f}; Patchwork++ {res['baseline_f1']:.4f}")


if __name__ == "__main__":
    main()
