#!/usr/bin/env bash
# A fuzz campaign over the cargo-fuzz targets (fuzz/): `cargo fuzz build -O` (address
# sanitizer) once, then each target's binary for SECONDS (libFuzzer), one after the other, from its committed corpus, new inputs into the
# git-ignored fuzz/work/<target>/. Per target it keeps fuzz/work/<target>.log (libFuzzer's
# output) and fuzz/work/<target>.cov.tsv (seconds, executions, edges, features, corpus: one
# row a minute, the coverage curve for docs/FUZZING.md), prints one detail line (coverage and
# corpus at the start and the end), and prints last, one line per target:
#   TARGET: N executions, E exec/s, C crashes
# (C counts the crash, leak, timeout and out-of-memory inputs the run left in
# fuzz/artifacts/<target>/; inputs slower than 10 s are counted apart, as slow units). Needs the nightly toolchain and cargo-fuzz
# (`cargo install cargo-fuzz --locked`). Not part of CI (stable only); CI replays the
# committed corpora (tests/tests/suite/fuzz_replay.rs).
# Usage: bash tools/fuzz_campaign.sh [SECONDS] [TARGETS...]
#   (default: 300 s each; every target of fuzz/Cargo.toml)
set -euo pipefail
cd "$(dirname "$0")/../fuzz"
SECONDS_EACH=${1:-300}; shift || true
if [ $# -gt 0 ]; then TARGETS=("$@"); else
  TARGETS=(core_geometry engine_geometry differential engine_run core_pipeline scan_parsers
           checkpoint_parsers); fi
# The fast targets (tiny MinkUNet) are built without libFuzzer's comparison tracing, which
# took half their time under the address sanitizer and finds no magic values in point clouds;
# the parsers and the shipped-model targets keep it. TRAV_FUZZ_SKIP_BUILD=1 runs the binaries
# as they are (a campaign while other work changes the sources).
FAST=" core_geometry engine_geometry differential "
triple=$(rustc +nightly -vV | sed -n 's/^host: //p')
want_fast=0; want_slow=0
for t in "${TARGETS[@]}"; do
  if [[ "$FAST" == *" $t "* ]]; then want_fast=1; else want_slow=1; fi
done
if [ "${TRAV_FUZZ_SKIP_BUILD:-0}" != 1 ]; then
  [ $want_slow = 1 ] && cargo +nightly fuzz build -O >/dev/null
  [ $want_fast = 1 ] && cargo +nightly fuzz build -O --no-trace-compares \
    --target-dir target/fast >/dev/null
fi
bin_of() {
  if [[ "$FAST" == *" $1 "* ]]; then echo "target/fast/$triple/release/$1"
  else echo "target/$triple/release/$1"; fi
}
cpu() { grep -m1 "^$1" /proc/cpuinfo | cut -d: -f2 | xargs; }
echo "CPU: $(cpu 'model name') (family $(cpu 'cpu family') model $(cpu 'model[[:space:]]')), $(nproc) cores, $(date -u +%F)"

# libFuzzer's statistics of a progress line: "EXECS EDGES FEATURES CORPUS".
stats_of() {
  sed -E -n 's/^#([0-9]+).*cov: ([0-9]+) ft: ([0-9]+) corp: ([0-9]+).*/\1 \2 \3 \4/p' <<<"$1"
}

summary=()
for t in "${TARGETS[@]}"; do
  mkdir -p "work/$t" "artifacts/$t"
  log="work/$t.log"; tsv="work/$t.cov.tsv"
  findings() { find "artifacts/$t" -type f \( -name 'crash-*' -o -name 'leak-*' \
    -o -name 'timeout-*' -o -name 'oom-*' \) | wc -l; }
  slow() { find "artifacts/$t" -type f -name 'slow-unit-*' | wc -l; }
  before=$(findings); slow_before=$(slow)
  # The geometry and differential inputs: a 64-byte header and up to a few hundred points.
  extra=()
  case "$t" in core_geometry|engine_geometry|differential) extra=(-max_len=4096) ;; esac
  status=ok
  start=$(date +%s)
  # The binary the build above made (`cargo fuzz run` would rebuild it whenever a source
  # changed during the campaign).
  "$(bin_of "$t")" -artifact_prefix="artifacts/$t/" "work/$t" "corpus/$t" \
    -max_total_time="$SECONDS_EACH" -print_final_stats=1 -rss_limit_mb=4096 \
    "${extra[@]}" >"$log" 2>&1 &
  pid=$!
  printf 'seconds\texecutions\tedges\tfeatures\tcorpus\n' >"$tsv"
  while kill -0 "$pid" 2>/dev/null; do
    sleep 60
    row=$(stats_of "$(grep -E '^#[0-9]+' "$log" | tail -n 1)" || true)
    [ -n "$row" ] && printf '%s\t%s\n' "$(( $(date +%s) - start ))" "${row// /$'\t'}" >>"$tsv"
  done
  wait "$pid" || status="FAILED (see fuzz/$log and fuzz/artifacts/$t/)"
  elapsed=$(( $(date +%s) - start ))
  execs=$(sed -n 's/^stat::number_of_executed_units: *//p' "$log" | tail -n 1)
  rate=$(sed -n 's/^stat::average_exec_per_sec: *//p' "$log" | tail -n 1)
  first=$(stats_of "$(grep -E '^#[0-9]+[[:space:]]+INITED' "$log" | head -n 1)" || true)
  last=$(stats_of "$(grep -E '^#[0-9]+' "$log" | tail -n 1)" || true)
  read -r _ e0 f0 c0 <<<"${first:-? ? ? ?}"
  read -r _ e1 f1 c1 <<<"${last:-? ? ? ?}"
  crashes=$(( $(findings) - before ))
  slow_units=$(( $(slow) - slow_before ))
  echo "$t: ${elapsed} s, edges $e0 -> $e1, features $f0 -> $f1, corpus $c0 -> $c1," \
    "$slow_units slow units (over 10 s: fuzz/artifacts/$t/slow-unit-*): $status"
  summary+=("$t: ${execs:-?} executions, ${rate:-?} exec/s, $crashes crashes")
done
printf '%s\n' "${summary[@]}"
