#!/usr/bin/env bash
# Leave-one-sequence-out training: one checkpoint per KITTI sequence, trained from scratch
# on the other sequences (plus the RELLIS-3D scan) by one recipe fixed in advance
# (train.py --select last), so the held-out sequence chooses nothing: not the checkpoint,
# not the epoch, not the threshold. `trav eval --folds` then scores each fold with its own
# checkpoint (the card's `cross_validation_fold`), the threshold chosen on the other
# sequences. docs/TRAINING.md, "Per-fold training".
#
#   bash tools/train/folds.sh [SEQUENCES]        (default: every sequence under the root)
#   bash tools/train/folds.sh all                (the shipped model: the same recipe on every
#                                                 scan, none held out: $OUT/shipped/)
#
# Environment: JOBS (parallel trainings; default 1: on this 2-vCPU machine two trainings
# run at half speed each), THREADS (per training, default 1), EPOCHS (default 10, of 25
# iterations of batch 4: the shipped recipe; the first study ran 4), AVERAGE (epochs
# averaged at the end, default 3; the first study 2), OUT (default runs/folds-e$EPOCHS),
# PY (default .venv-ref/bin/python),
# KITTI (default ../shared/data/semantickitti), RELLIS (default ../shared/data/rellis3d;
# empty: KITTI only), RELLIS_REPEAT (default 5), EXTRA (more train.py arguments for a
# candidate recipe, e.g. EXTRA="--class-weight sidewalk=2"; give it its own OUT).
# Resumable: a fold whose card exists is skipped, and so is one whose score folds_eval.sh
# kept (KEEP, default docs/studies/$(basename OUT): committed, so it outlives the machine);
# a fold stopped mid-way resumes from its last.pt.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
cd "$ROOT"
JOBS="${JOBS:-1}"
THREADS="${THREADS:-1}"
EPOCHS="${EPOCHS:-10}"
AVERAGE="${AVERAGE:-3}"
OUT="${OUT:-runs/folds-e$EPOCHS}"
PY="${PY:-.venv-ref/bin/python}"
KITTI="${KITTI:-../shared/data/semantickitti}"
RELLIS="${RELLIS-../shared/data/rellis3d}"
RELLIS_REPEAT="${RELLIS_REPEAT:-5}"
source tools/train/kept.sh
read -r -a more <<< "${EXTRA:-}"
SEQS="${1:-$(ls "$KITTI/sequences" | paste -sd, -)}"
mkdir -p "$OUT/cards"

extra=()
if [ -n "$RELLIS" ]; then
  for _ in $(seq "$RELLIS_REPEAT"); do extra+=(--train-root "$RELLIS:rellis3d"); done
fi

# One training by the recipe: fold `s` holds out sequence `s`; `all` holds out nothing and
# exports under the name the model ships with (tools/train/cv_card.py then writes the folds'
# figures and threshold into its card).
fold() {
  local s="$1" card="$OUT/cards/minkunet34c_v0.2-fold$1" held=(--val-sequences "$1")
  if [ "$s" = all ]; then card="$OUT/shipped/minkunet34c_v0.2"; held=(); mkdir -p "$OUT/shipped"; fi
  if [ -f "$card.json" ]; then echo "[folds] $s: $card.json exists, skipped"; return 0; fi
  if [ "$s" != all ] && [ -n "$KEEP" ] && [ -f "$KEEP/eval-$s/folds.json" ]; then
    echo "[folds] $s: scored and kept in $KEEP/eval-$s/folds.json, skipped (its checkpoint is not kept)"
    return 0
  fi
  echo "[folds] $s: training (log $OUT/$s.log)"
  "$PY" tools/train/train.py --backend me \
    --train-root "$KITTI:semantickitti" "${extra[@]}" "${held[@]}" \
    --arch MinkUNet34C --voxel 0.2 --epochs "$EPOCHS" --iters-per-epoch 25 --batch 4 --box 24 \
    --scale 0.9,1.1 --z-range 0.3 --far-boxes 0.5 --cosine --average "$AVERAGE" --select last \
    --seed 0 --threads "$THREADS" "${more[@]}" --out "$OUT/$s" --export "$card" > "$OUT/$s.log" 2>&1
  grep -E '^final' "$OUT/$s.log" | sed "s/^/[folds] $s: /"
}

pids=()
for s in ${SEQS//,/ }; do
  while [ "$(jobs -rp | wc -l)" -ge "$JOBS" ]; do wait -n || true; done
  fold "$s" &
  pids+=($!)
done
fail=0
for p in "${pids[@]}"; do wait "$p" || fail=1; done
# What exists now (for `all`, the shipped card; the folds' cards otherwise); a missing
# listing is not a failure (offroad.sh runs this under set -e).
ls "$OUT"/cards/*.json "$OUT"/shipped/*.json 2>/dev/null || true
exit $fail
