#!/usr/bin/env bash
# Ships a candidate recipe as the default model, once its per-fold study has won by the
# written rule (tools/train/folds_eval.sh OUT wrote OUT/compare.json with verdict
# `replaces`). Every step is the one docs/TRAINING.md ("The shipped default model") lists:
#
#   1. the recipe on every labelled scan (tools/train/folds.sh all -> OUT/shipped/);
#   2. its card and weights into models/, checked by the training tool (verify_export.py,
#      which re-writes the float-path fixture tests/fixtures/model/*_prob.npy);
#   3. the folds' figures and median threshold into the card (cv_card.py);
#   4. int8 calibration, min-max over KITTI 00-07 and the Ouster scan (the method chosen for
#      this architecture, not searched again), and the A16 calibration and card from it;
#   5. the engine-bits fixture re-blessed (TRAV_BLESS_ENGINE_BITS=1), since the compiled-in
#      weights changed;
#   6. int8 and A16 against float (`trav compare`) on the scans that did not calibrate them
#      (KITTI 09, 10 and the RELLIS-3D scan), logs in OUT/ship/.
#
#   EPOCHS=20 AVERAGE=3 bash tools/train/ship.sh OUT
#
# Environment: EPOCHS, AVERAGE, EXTRA (the candidate's recipe, as given to folds.sh: they are
# recorded as the card's training command), PY (default .venv-ref/bin/python), KITTI, RELLIS
# (as folds.sh). It stops unless OUT/compare.json says `replaces` and OUT/offroad.json (the
# off-road check, tools/train/offroad.sh) exists; that record goes into the card as
# `offroad`, the figure the next candidate is held to. README and docs are edited by hand
# afterwards.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
cd "$ROOT"
OUT="${1:?usage: ship.sh OUT}"
EPOCHS="${EPOCHS:?set EPOCHS to the recipe epochs}"
AVERAGE="${AVERAGE:-3}"
PY="${PY:-.venv-ref/bin/python}"
KITTI="${KITTI:-../shared/data/semantickitti}"
RELLIS_SCAN="${RELLIS_SCAN:-../shared/data/rellis3d/00000/os1_cloud_node_kitti_bin/000104.bin}"
NAME=minkunet34c_v0.2
S="$KITTI/sequences"

verdict="$(python3 -c "import json, sys; print(json.load(open(sys.argv[1]))['verdict'])" "$OUT/compare.json")"
if [ "$verdict" != replaces ]; then
  echo "[ship] $OUT/compare.json: verdict '$verdict', not 'replaces': nothing shipped" >&2
  exit 1
fi
if [ ! -f "$OUT/offroad.json" ]; then
  echo "[ship] $OUT/offroad.json missing: run tools/train/offroad.sh $OUT first" >&2
  exit 1
fi
mkdir -p "$OUT/ship"
env_prefix="EPOCHS=$EPOCHS AVERAGE=$AVERAGE"
if [ -n "${EXTRA:-}" ]; then env_prefix="EXTRA=\"$EXTRA\" $env_prefix"; fi
training_command="$env_prefix OUT=$OUT bash tools/train/folds.sh all"

echo "[ship] 1/6 training: $training_command"
EPOCHS="$EPOCHS" AVERAGE="$AVERAGE" OUT="$OUT" bash tools/train/folds.sh all

echo "[ship] 2/6 models/$NAME.{json,safetensors}, verify_export"
cp "$OUT/shipped/$NAME.json" "$OUT/shipped/$NAME.safetensors" models/
"$PY" tools/train/verify_export.py "models/$NAME" --backend me

echo "[ship] 3/6 cross-validation into the card"
eval_command="bash tools/train/folds_eval.sh $OUT   (per fold: trav eval --folds with the fold's card; $OUT/eval-NN/)"
"$PY" tools/train/cv_card.py "models/$NAME.json" "$OUT"/eval-*/folds.json \
  --command "$eval_command" --training-command "$training_command" --offroad "$OUT/offroad.json"

echo "[ship] 4/6 calibration (int8 min-max, then A16)"
cargo build --release -q -p trav-host --bin trav
target/release/trav calibrate --model "models/$NAME.safetensors" --voxel 0.2 \
  --percentile 100 "$S"/0[0-7]/velodyne/*.bin data/ouster/os1-64_frame0.bin \
  > "$OUT/ship/calibrate.log" 2>&1
python3 - "$NAME" <<'PY'
import json, sys
name = sys.argv[1]
c = json.load(open(f"models/{name}.calib.json"))
c["activations"] = {"bits": 16, "range_scale": 4.0}
c["rationale"] += ("; activations at 16 bits over these ranges widened 4x "
                   '(docs/QUANTISATION.md, "16-bit activations")')
json.dump(c, open(f"models/{name}-a16.calib.json", "w"), indent=2)
card = json.load(open(f"models/{name}.json"))
old = json.load(open(f"models/{name}-a16.json"))
card["calibration"] = f"{name}-a16.calib.json"
card["activations"] = old["activations"]
json.dump(card, open(f"models/{name}-a16.json", "w"), indent=2)
open(f"models/{name}-a16.json", "a").write("\n")
PY

echo "[ship] 5/6 engine bits re-blessed"
TRAV_BLESS_ENGINE_BITS=1 cargo test -q --release -p trav-tests --test suite engine_bits_fixture \
  > "$OUT/ship/bless.log" 2>&1

echo "[ship] 6/6 int8 and A16 against float on 09, 10 and RELLIS-3D"
unseen=("$S"/09/velodyne/*.bin "$S"/10/velodyne/*.bin "$RELLIS_SCAN")
target/release/trav compare "${unseen[@]}" > "$OUT/ship/compare-int8.txt" 2>&1
target/release/trav compare --model "models/$NAME-a16.json" "${unseen[@]}" \
  > "$OUT/ship/compare-a16.txt" 2>&1
tail -n 4 "$OUT/ship/compare-int8.txt" "$OUT/ship/compare-a16.txt"
git status --short models tests/fixtures
