#!/usr/bin/env bash
# Scores every per-fold card of tools/train/folds.sh that has no score yet: `trav eval
# --folds` with the fold's card as --model (so only its own fold is scored: its held-out
# sequence, at the threshold chosen on the sequences its checkpoint trained on), Patchwork++
# on the same scans, into $OUT/eval-NN/folds.json. Then tools/train/cv_compare.py lines the
# folds up with the shipped recipe's and applies the written rule. docs/TRAINING.md.
#
#   bash tools/train/folds_eval.sh OUT             (e.g. runs/folds-e20)
#
# Environment: ENGINE (default float), KITTI (default ../shared/data/semantickitti), TRAV
# (default target/release/trav), JOBS (evaluation threads, default 1: a training may run
# beside it), BASELINE (a Patchwork++ output folder of tools/eval/patchwork_baseline.py;
# default: made under $OUT/patchwork-src, 2 s), INCUMBENT (default
# models/minkunet34c_v0.2.json), AHEAD (the rule's folds ahead of Patchwork++, default 8).
# When the incumbent card has an `offroad` record, the off-road check joins the rule: the
# candidate's `$OUT/offroad.json` (tools/train/offroad.sh; pending until it exists) against
# it, OFFROAD_MARGIN (default 0.005) below it at most.
# KEEP (default docs/studies/$(basename OUT); empty: off) is the committed copy of the
# study's small records: every fold's folds.json and offroad.json are copied there once
# made, and copied back into OUT when OUT lacks them (runs/ does not outlive a machine;
# a fold scored and kept is not trained again by folds.sh). Commit KEEP as folds come in.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
cd "$ROOT"
OUT="${1:?usage: folds_eval.sh OUT}"
ENGINE="${ENGINE:-float}"
KITTI="${KITTI:-../shared/data/semantickitti}"
TRAV="${TRAV:-target/release/trav}"
JOBS="${JOBS:-1}"
INCUMBENT="${INCUMBENT:-models/minkunet34c_v0.2.json}"
AHEAD="${AHEAD:-8}"
source tools/train/kept.sh
kept_restore

if [ -z "${BASELINE:-}" ]; then
  BASELINE="$OUT/patchwork-src"
  if [ ! -f "$BASELINE/patchwork_baseline.json" ]; then
    .venv-ref/bin/python tools/eval/patchwork_baseline.py --dataset semantickitti \
      --root "$KITTI" --out "$BASELINE"
  fi
fi

shopt -s nullglob
for card in "$OUT"/cards/*-fold*.json; do
  s="${card##*-fold}"; s="${s%.json}"
  dir="$OUT/eval-$s"
  if [ -f "$dir/folds.json" ]; then continue; fi
  echo "[folds_eval] $s: scoring $card"
  mkdir -p "$dir"
  "$TRAV" eval --dataset semantickitti --root "$KITTI" --model "$card" --engine "$ENGINE" \
    --folds --baseline "$BASELINE/patchwork_baseline.json" --rotation-step 0 --ply-scans 0 \
    --bev-scans 0 --jobs "$JOBS" --no-progress --out "$dir" > "$dir/eval.log" 2>&1
done
for f in "$OUT"/eval-*/folds.json; do kept_save "${f#"$OUT"/}"; done
kept_save offroad.json

scores=("$OUT"/eval-*/folds.json)
if [ "${#scores[@]}" -eq 0 ]; then echo "[folds_eval] no fold scored yet"; exit 0; fi
off=()
if python3 -c 'import json, sys; d = json.load(open(sys.argv[1])); sys.exit(0 if isinstance(d, dict) and "offroad" in d else 1)' "$INCUMBENT"; then
  off=(--offroad "$OUT/offroad.json" --offroad-incumbent "$INCUMBENT" --offroad-margin "${OFFROAD_MARGIN:-0.005}")
fi
python3 tools/train/cv_compare.py --incumbent "$INCUMBENT" --ahead "$AHEAD" --engine "$ENGINE" \
  --json "$OUT/compare.json" "${off[@]}" "${scores[@]}"
