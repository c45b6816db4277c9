# The kept records of a study (docs/studies/README.md), sourced by folds.sh, folds_eval.sh
# and offroad.sh once OUT is set. KEEP (default docs/studies/$(basename OUT); empty: off)
# is the committed copy of OUT's small records: eval-NN/folds.json and offroad.json.
# Defines KEEP, kept_save REL (OUT/REL into KEEP) and kept_restore (KEEP's records into OUT
# where OUT lacks them). It runs nothing else.
KEEP="${KEEP-docs/studies/$(basename "$OUT")}"

kept_save() {
  if [ -n "$KEEP" ] && [ -f "$OUT/$1" ] && ! cmp -s "$OUT/$1" "$KEEP/$1"; then
    mkdir -p "$(dirname "$KEEP/$1")"
    cp "$OUT/$1" "$KEEP/$1"
    echo "[kept] $KEEP/$1 (commit it)"
  fi
}

kept_restore() {
  [ -n "$KEEP" ] && [ -d "$KEEP" ] || return 0
  local k rel
  for k in "$KEEP"/eval-*/folds.json "$KEEP"/offroad.json; do
    [ -f "$k" ] || continue
    rel="${k#"$KEEP"/}"
    if [ ! -f "$OUT/$rel" ]; then
      mkdir -p "$(dirname "$OUT/$rel")"
      cp "$k" "$OUT/$rel"
      echo "[kept] restored $OUT/$rel from $KEEP"
    fi
  done
}
