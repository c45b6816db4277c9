#!/usr/bin/env bash
# The voxel size, cross-validated: every per-fold checkpoint of tools/train/folds.sh run at
# several voxel sizes, and `trav eval --table --folds` choosing, for each held-out sequence,
# the voxel size and threshold that score best on the *other* sequences (the ones its own
# checkpoint trained on), scored on the held-out one. docs/TRAINING.md, "The voxel size,
# cross-validated".
#
#   bash tools/train/folds_voxels.sh [VOXELS]     (default 0.2,0.35,0.5)
#
# Environment: CARDS (the per-fold cards, default runs/folds-e10/cards), OUT (default
# runs/folds-e10/voxels), ENGINE (default float), KITTI (default
# ../shared/data/semantickitti), TRAV (default target/release/trav), PY (default python3),
# JOBS (evaluation threads, default: all cores),
# BASELINE (a Patchwork++ output folder of tools/eval/patchwork_baseline.py, given to
# `trav eval --baseline`; default: made under $OUT/patchwork-src, 2 s).
#
# Writes $OUT/table/ (one card per fold and voxel size, weights linked, nothing else
# changed: `voxel_size` and the name) and the evaluation under $OUT/eval/ (folds.json,
# folds.csv, table1.csv).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
cd "$ROOT"
VOXELS="${1:-0.2,0.35,0.5}"
CARDS="${CARDS:-runs/folds-e10/cards}"
OUT="${OUT:-runs/folds-e10/voxels}"
ENGINE="${ENGINE:-float}"
KITTI="${KITTI:-../shared/data/semantickitti}"
TRAV="${TRAV:-target/release/trav}"
PY="${PY:-python3}"
jobs=()
if [ -n "${JOBS:-}" ]; then jobs=(--jobs "$JOBS"); fi
mkdir -p "$OUT/table" "$OUT/eval"

"$PY" - "$CARDS" "$OUT/table" "$VOXELS" <<'EOF'
import json, os, pathlib, sys
cards, table, voxels = pathlib.Path(sys.argv[1]), pathlib.Path(sys.argv[2]), sys.argv[3].split(",")
n = 0
for card in sorted(cards.glob("*-fold*.json")):
    c = json.loads(card.read_text())
    if "cross_validation_fold" not in c:
        continue
    weights = (card.parent / c["weights"]).resolve()
    link = table / weights.name
    if not link.exists():
        os.symlink(weights, link)
    for v in voxels:
        c["voxel_size"] = float(v)
        (table / f"{card.stem}-v{v}.json").write_text(json.dumps(c, indent=1))
        n += 1
print(f"[folds_voxels] {n} cards under {table}")
EOF

if [ -z "${BASELINE:-}" ]; then
  BASELINE="$OUT/patchwork-src"
  if [ ! -f "$BASELINE/patchwork_baseline.json" ]; then
    .venv-ref/bin/python tools/eval/patchwork_baseline.py --dataset semantickitti \
      --root "$KITTI" --out "$BASELINE"
  fi
fi

# The main --model is one of the table's cards (it is not evaluated twice).
first="$(ls "$OUT"/table/*.json | head -1)"
"$TRAV" eval --dataset semantickitti --root "$KITTI" --model "$first" --engine "$ENGINE" \
  --table --table-dir "$OUT/table" --folds --baseline "$BASELINE/patchwork_baseline.json" \
  --rotation-step 0 --ply-scans 0 --bev-scans 0 \
  --no-progress "${jobs[@]}" --out "$OUT/eval"
