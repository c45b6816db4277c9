#!/usr/bin/env bash
# A fuzz campaign over every cargo-fuzz target (fuzz/): each runs for SECONDS (libFuzzer,
# -O, address sanitizer) from its committed corpus, new inputs into the git-ignored
# fuzz/work/<target>/, and the final statistics (executions, coverage, corpus) are printed
# one line per target for docs/FUZZING.md. Needs the nightly toolchain and cargo-fuzz
# (`cargo install cargo-fuzz --locked`). Not part of CI (stable only); CI replays the
# committed corpora (tests/tests/suite/fuzz_replay.rs).
# Usage: bash tools/fuzz_campaign.sh [SECONDS] [TARGETS...]
#   (default: 300 s each; engine_run core_pipeline scan_parsers checkpoint_parsers)
set -euo pipefail
cd "$(dirname "$0")/../fuzz"
SECONDS_EACH=${1:-300}; shift || true
if [ $# -gt 0 ]; then TARGETS=("$@"); else
  TARGETS=(engine_run core_pipeline scan_parsers checkpoint_parsers); fi
cargo +nightly fuzz build -O
echo "CPU: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs), $(date -u +%F)"
for t in "${TARGETS[@]}"; do
  mkdir -p "work/$t"
  log="work/$t.log"
  status=ok
  cargo +nightly fuzz run -O "$t" "work/$t" "corpus/$t" -- \
    -max_total_time="$SECONDS_EACH" -print_final_stats=1 -rss_limit_mb=4096 >"$log" 2>&1 \
    || status="FAILED (see fuzz/$log and fuzz/artifacts/$t/)"
  execs=$(sed -n 's/^stat::number_of_executed_units: *//p' "$log" | tail -n 1)
  last=$(grep -E '^#[0-9]+' "$log" | tail -n 1 | grep -o 'cov: [0-9]* ft: [0-9]* corp: [0-9]*/[0-9]*[a-zA-Z]*' || true)
  echo "$t: ${SECONDS_EACH} s, ${execs:-?} executions, ${last:-no stats}: $status"
done
