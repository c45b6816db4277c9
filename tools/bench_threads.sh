#!/usr/bin/env bash
# trav infer's pipeline time (the ms of its summary line) at 1 and 2 threads, interleaved,
# RUNS runs each per voxel size, on the bundled KITTI 00/000000: the medians (and every run)
# for docs/BENCHMARKS.md. Interleaving keeps the shared machine's drift out of the ratio.
# Usage: bash tools/bench_threads.sh [RUNS] [VOXELS...]   (default: 7 0.2 0.5)
set -euo pipefail
cd "$(dirname "$0")/.."
RUNS=${1:-7}; shift || true
if [ $# -gt 0 ]; then VOXELS=("$@"); else VOXELS=(0.2 0.5); fi
cargo build --release -q -p trav-host --bin trav
SCAN=data/semantickitti/sequences/00/velodyne/000000.bin
tmp=$(mktemp -d); trap 'rm -rf "$tmp"' EXIT
echo "CPU: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs), $(nproc) cores"
for v in "${VOXELS[@]}"; do
  for i in $(seq 1 "$RUNS"); do
    for t in 1 2; do
      ./target/release/trav infer "$SCAN" --out "$tmp/o" --threads "$t" --voxel "$v" \
        | grep -o '[0-9]* ms (int8' | cut -d' ' -f1 >> "$tmp/${v}_$t"
    done
  done
  for t in 1 2; do
    sorted=$(sort -n "$tmp/${v}_$t" | tr '\n' ' ')
    med=$(sort -n "$tmp/${v}_$t" | sed -n "$(( (RUNS + 1) / 2 ))p")
    echo "$v m, $t thread(s): median $med ms (runs: $sorted)"
  done
done
