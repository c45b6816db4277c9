#!/usr/bin/env bash
# The README's test command: the whole Rust test suite.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo test --workspace --release
