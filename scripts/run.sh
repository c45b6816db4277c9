#!/usr/bin/env bash
# The README's main job: traversability of a bundled real SemanticKITTI scan with the
# shipped default model (models/minkunet34c_v0.2.*), then the same scan through the float
# reference for comparison. Writes, under out/:
#   kitti00_000000.npy   per-point traversability probability, float32, input order, NaN = dropped
#   kitti00_000000.ply   the scan coloured by label (green traversable, purple not, grey dropped)
#   kitti00_000000_map.pgm / .yaml   the planner's occupancy grid (0.2 m, 92 m x 92 m), ROS map_server format
# Usage: bash scripts/run.sh [SCAN] [extra trav infer options]
set -euo pipefail
cd "$(dirname "$0")/.."
SCAN=${1:-data/semantickitti/sequences/00/velodyne/000000.bin}
shift || true
mkdir -p out
cargo build --release -q -p trav-host --bin trav
name=$(basename "$SCAN" .bin)
case "$SCAN" in *sequences/00/*) name="kitti00_$name" ;; esac
./target/release/trav infer "$SCAN" --out "out/$name" --grid "out/${name}_map" "$@"
echo "outputs: out/$name.npy out/$name.ply out/${name}_map.pgm out/${name}_map.yaml"
echo
echo "int8 core vs float reference on the same scan (F1 against the SemanticKITTI labels):"
./target/release/trav compare "$SCAN"
