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
# Usage: [TRAV_FUZZ_WORKERS=N] bash tools/fuzz_campaign.sh [SECONDS] [TARGETS...]
#   (default: 300 s each; every target of fuzz/Cargo.toml; one worker). With N workers each
#   target runs as N libFuzzer processes side by side on the one work/<target>/ corpus (each
#   reloads what the others found, libFuzzer's -reload); the summary line sums their
#   executions and rates, the coverage curve sums executions and takes the best edges.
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

WORKERS=${TRAV_FUZZ_WORKERS:-1}
[[ "$WORKERS" =~ ^[1-9][0-9]*$ ]] || { echo "TRAV_FUZZ_WORKERS must be >= 1" >&2; exit 2; }
running() { local p; for p in "$@"; do kill -0 "$p" 2>/dev/null && return 0; done; return 1; }
# The minute's row over the workers' logs: executions summed; edges, features and corpus the
# largest any worker reports (they share one corpus).
summed_row() {
  local l r n=0 e=0 f=0 c=0 x1 x2 x3 x4
  for l in "$@"; do
    r=$(stats_of "$(grep -E '^#[0-9]+' "$l" | tail -n 1)" || true)
    [ -n "$r" ] || continue
    read -r x1 x2 x3 x4 <<<"$r"
    n=$((n + x1)); ((x2 > e)) && e=$x2; ((x3 > f)) && f=$x3; ((x4 > c)) && c=$x4
  done
  ((n > 0)) && printf '%s\t%s\t%s\t%s' "$n" "$e" "$f" "$c"
}
# A final statistic (stat::NAME) summed over the workers' logs; "?" if one lacks it.
final_stat() {
  local name=$1 l v sum=0; shift
  for l in "$@"; do
    v=$(sed -n "s/^stat::$name: *//p" "$l" | tail -n 1)
    [ -n "$v" ] || { echo "?"; return; }
    sum=$((sum + v))
  done
  echo "$sum"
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
  # changed during the campaign). Worker 1 logs to work/<target>.log, worker k to
  # work/<target>.w<k>.log.
  logs=(); pids=()
  for ((k = 1; k <= WORKERS; k++)); do
    if [ "$k" = 1 ]; then wlog=$log; else wlog="work/$t.w$k.log"; fi
    logs+=("$wlog")
    "$(bin_of "$t")" -artifact_prefix="artifacts/$t/" "work/$t" "corpus/$t" \
      -max_total_time="$SECONDS_EACH" -print_final_stats=1 -rss_limit_mb=4096 \
      "${extra[@]}" >"$wlog" 2>&1 &
    pids+=($!)
  done
  printf 'seconds\texecutions\tedges\tfeatures\tcorpus\n' >"$tsv"
  next=$((start + 60))
  while running "${pids[@]}"; do
    sleep 2
    (( $(date +%s) < next )) && continue
    next=$((next + 60))
    row=$(summed_row "${logs[@]}" || true)
    [ -n "$row" ] && printf '%s\t%s\n' "$(( $(date +%s) - start ))" "$row" >>"$tsv"
  done
  for p in "${pids[@]}"; do
    wait "$p" || status="FAILED (see fuzz/work/$t*.log and fuzz/artifacts/$t/)"
  done
  elapsed=$(( $(date +%s) - start ))
  execs=$(final_stat number_of_executed_units "${logs[@]}")
  rate=$(final_stat average_exec_per_sec "${logs[@]}")
  first=$(stats_of "$(grep -E '^#[0-9]+[[:space:]]+INITED' "$log" | head -n 1)" || true)
  last=$(summed_row "${logs[@]}" || true)
  read -r _ e0 f0 c0 <<<"${first:-? ? ? ?}"
  read -r _ e1 f1 c1 <<<"${last:-? ? ? ?}"
  crashes=$(( $(findings) - before ))
  slow_units=$(( $(slow) - slow_before ))
  echo "$t: ${elapsed} s, edges $e0 -> $e1, features $f0 -> $f1, corpus $c0 -> $c1," \
    "$slow_units slow units (over 10 s: fuzz/artifacts/$t/slow-unit-*): $status"
  summary+=("$t: ${execs:-?} executions, ${rate:-?} exec/s, $crashes crashes")
done
printf '%s\n' "${summary[@]}"
