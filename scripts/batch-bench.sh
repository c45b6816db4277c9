#!/usr/bin/env bash
# Throughput of `trav-batch infer` with 1 and 2 workers (one engine thread each) on the
# same scans, side by side, alternating, REPEATS times; prints each run's scans per second
# (the tasks' phase, as trav-batch reports it, and the whole command with Ray's start) and
# the medians' ratio; then the machine's own ceiling: the same scans through `trav infer
# --threads 1` in one process and split over two. A benchmark, not a test: results go in
# docs/BENCHMARKS.md.
#
# Usage: scripts/batch-bench.sh [SCANS_DIR] [N] [REPEATS]
#   SCANS_DIR  a folder of .bin scans (default: /work/shared/data/semantickitti, else data/)
#   N          scans per run (default 24; the first N in path order)
# Needs trav-batch installed (scripts/batch-check.sh puts it in the target dir's venv).
set -euo pipefail
cd "$(dirname "$0")/.."
TARGET=$(cd "${CARGO_TARGET_DIR:-$PWD/target}" && pwd)
PY=${PY:-$TARGET/py-venv/bin/python}
SRC=${1:-/work/shared/data/semantickitti}
[ -d "$SRC" ] || SRC=data/semantickitti
N=${2:-24}
REPEATS=${3:-3}
WORK=$(mktemp -d)
trap 'rm -rf "$WORK"' EXIT
mkdir -p "$WORK/in"
find "$SRC" -path '*velodyne*' -name '*.bin' | sort | head -n "$N" | while read -r f; do
    ln -s "$(realpath "$f")" "$WORK/in/$(echo "$f" | tr / _)"
done
n=$(ls "$WORK/in" | wc -l)
grep -m1 'model name' /proc/cpuinfo
echo "$n scans from $SRC, $REPEATS repeats, nproc $(nproc)"
for r in $(seq "$REPEATS"); do
    for w in 1 2; do
        rm -rf "$WORK/out"
        t0=$(date +%s.%N)
        line=$("$(dirname "$PY")/trav-batch" infer "$WORK/in" --out "$WORK/out" --workers "$w" \
            --threads-per-worker 1 --no-progress | tail -1)
        t1=$(date +%s.%N)
        tasks=$(echo "$line" | sed -n 's/.*(\([0-9.]*\) items\/s.*/\1/p')
        whole=$("$PY" -c "print(f'{$n / ($t1 - $t0):.3f} {$t1 - $t0:.1f}')")
        echo "run $r workers $w: $tasks scans/s (tasks), ${whole% *} scans/s (whole command, ${whole#* } s)"
        echo "$w $tasks ${whole% *}" >> "$WORK/rates"
    done
done
# The machine's own ceiling, side by side: the same scans through `trav infer --threads 1`,
# one process after the other, and split between two processes at once.
TRAV=$TARGET/release/trav
[ -x "$TRAV" ] || cargo build -q --release -p trav-host --bin trav
mapfile -t scans < <(find "$WORK/in" -name '*.bin' | sort)
half=$(( ${#scans[@]} / 2 ))
serial() { for f in "$@"; do "$TRAV" infer "$f" --threads 1 --out "$WORK/raw_$BASHPID" > /dev/null; done; }
for r in $(seq "$REPEATS"); do
    t0=$(date +%s.%N); serial "${scans[@]}"; t1=$(date +%s.%N)
    serial "${scans[@]:0:$half}" & serial "${scans[@]:$half}"; wait; t2=$(date +%s.%N)
    "$PY" -c "a=$t1-$t0; b=$t2-$t1; n=${#scans[@]}; print(f'run $r trav infer: one process {n/a:.3f} scans/s, two processes {n/b:.3f} scans/s, ratio {a/b:.2f}x')"
done
"$PY" - "$WORK/rates" <<'EOF'
import statistics, sys
rows = [l.split() for l in open(sys.argv[1])]
for k, name in ((1, "tasks"), (2, "whole command")):
    m = {w: statistics.median(float(r[k]) for r in rows if r[0] == w) for w in ("1", "2")}
    print(f"median {name}: 1 worker {m['1']:.3f} scans/s, 2 workers {m['2']:.3f} scans/s, "
          f"ratio {m['2'] / m['1']:.2f}x")
EOF
