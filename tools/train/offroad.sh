#!/usr/bin/env bash
# The off-road check of a candidate recipe (docs/TRAINING.md, "What 500 iterations cost
# off-road"): the recipe trained on the KITTI scans alone (folds.sh all with RELLIS empty,
# into OUT/offroad/), its threshold chosen on those KITTI scans (the 1/512 grid value with
# the best per-scan mean F1, ties to the lowest), then scored on the RELLIS-3D scan, which
# trained and chose nothing for it (another sensor, another kind of place). Patchwork++ on
# the same scan beside it. Writes OUT/offroad.json, which tools/train/cv_compare.py
# (--offroad) holds against the incumbent's.
#
#   EPOCHS=20 AVERAGE=3 [EXTRA="..."] bash tools/train/offroad.sh OUT
#
# Environment: EPOCHS, AVERAGE, EXTRA (the candidate's recipe, as for folds.sh), PY (default
# .venv-ref/bin/python), TRAV (default target/release/trav), KITTI, RELLIS_ROOT (default
# ../shared/data/rellis3d), KEEP (as folds_eval.sh: default docs/studies/$(basename OUT),
# the committed copy of OUT/offroad.json; a kept record is restored, not measured again).
# Resumable: the training is folds.sh's (skipped once its card exists); the scoring takes
# about a minute.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
cd "$ROOT"
OUT="${1:?usage: offroad.sh OUT}"
EPOCHS="${EPOCHS:?set EPOCHS to the recipe epochs}"
AVERAGE="${AVERAGE:-3}"
PY="${PY:-.venv-ref/bin/python}"
TRAV="${TRAV:-target/release/trav}"
KITTI="${KITTI:-../shared/data/semantickitti}"
RELLIS_ROOT="${RELLIS_ROOT:-../shared/data/rellis3d}"
card="$OUT/offroad/shipped/minkunet34c_v0.2.json"
source tools/train/kept.sh
kept_restore
if [ -f "$OUT/offroad.json" ]; then
  echo "[offroad] $OUT/offroad.json exists (delete it, and its kept copy, to measure again)"
  exit 0
fi

RELLIS= EPOCHS="$EPOCHS" AVERAGE="$AVERAGE" OUT="$OUT/offroad" bash tools/train/folds.sh all
[ -x "$TRAV" ] || cargo build --release -q -p trav-host --bin trav
pw="$OUT/offroad/patchwork-rellis"
[ -f "$pw/patchwork_baseline.json" ] || \
  "$PY" tools/eval/patchwork_baseline.py --dataset rellis3d --root "$RELLIS_ROOT" --out "$pw"
common=(--engine float --rotation-step 0 --ply-scans 0 --bev-scans 0 --no-progress)
"$TRAV" eval --dataset semantickitti --root "$KITTI" --model "$card" "${common[@]}" \
  --out "$OUT/offroad/eval-kitti" > "$OUT/offroad/eval-kitti.log" 2>&1
threshold="$(python3 tools/train/offroad_score.py threshold "$OUT/offroad/eval-kitti")"
"$TRAV" eval --dataset rellis3d --root "$RELLIS_ROOT" --model "$card" --threshold "$threshold" \
  --baseline "$pw/patchwork_baseline.json" "${common[@]}" \
  --out "$OUT/offroad/eval-rellis" > "$OUT/offroad/eval-rellis.log" 2>&1
cmd="EPOCHS=$EPOCHS AVERAGE=$AVERAGE${EXTRA:+ EXTRA=\"$EXTRA\"} bash tools/train/offroad.sh $OUT"
python3 tools/train/offroad_score.py record "$OUT/offroad/eval-kitti" "$OUT/offroad/eval-rellis" \
  --command "$cmd" --out "$OUT/offroad.json"
kept_save offroad.json
