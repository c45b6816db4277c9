#!/usr/bin/env bash
# Two trav binaries side by side: `trav infer`'s pipeline time (the ms of its summary line)
# on the bundled KITTI 00/000000, base and new interleaved run by run (so a shared machine's
# drift hits both alike), at 1 and 2 threads, RUNS runs each per voxel size. Prints medians,
# every run, and new/base speed-ups for docs/BENCHMARKS.md. Build the base first, e.g.
#   git stash && cargo build --release -p trav-host --bin trav && cp target/release/trav /tmp/trav-base && git stash pop
# Usage: bash tools/bench_ab.sh BASE_BIN NEW_BIN [RUNS] [VOXELS...]   (default: 7 0.2 0.5)
set -euo pipefail
cd "$(dirname "$0")/.."
BASE=$1; NEW=$2; shift 2
RUNS=${1:-7}; shift || true
if [ $# -gt 0 ]; then VOXELS=("$@"); else VOXELS=(0.2 0.5); fi
SCAN=data/semantickitti/sequences/00/velodyne/000000.bin
tmp=$(mktemp -d); trap 'rm -rf "$tmp"' EXIT
echo "CPU: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs), $(nproc) cores; base $BASE, new $NEW"
for v in "${VOXELS[@]}"; do
  for i in $(seq 1 "$RUNS"); do
    for t in 1 2; do
      for which in base new; do
        bin=$BASE; [ "$which" = new ] && bin=$NEW
        "$bin" infer "$SCAN" --out "$tmp/o" --threads "$t" --voxel "$v" \
          | grep -o '[0-9]* ms (int8' | cut -d' ' -f1 >> "$tmp/${v}_${t}_$which"
      done
    done
  done
  for t in 1 2; do
    med() { sort -n "$1" | sed -n "$(( (RUNS + 1) / 2 ))p"; }
    b=$(med "$tmp/${v}_${t}_base"); n=$(med "$tmp/${v}_${t}_new")
    echo "$v m, $t thread(s): base $b ms ($(sort -n "$tmp/${v}_${t}_base" | tr '\n' ' ')), new $n ms ($(sort -n "$tmp/${v}_${t}_new" | tr '\n' ' ')), new is $(awk -v b="$b" -v n="$n" 'BEGIN{printf "%.3fx", b/n}')"
  done
done
