#!/usr/bin/env bash
# The Python package's CI step: `pip install ./python` (maturin from PyPI builds the abi3
# wheel from this tree, as on a fresh machine) into a venv under the target dir, then its
# pytest suite, which compares the package's outputs with the `trav` CLI's bit for bit
# (and trav-batch's, on Ray, with `trav infer` / `trav eval`'s).
#
# The wheel's cargo build shares CARGO_TARGET_DIR with the workspace (python/Cargo.toml
# copies its profiles), so after `cargo test --workspace --release` only pyo3, numpy and the
# crates whose features differ are compiled again.
#
# Usage: scripts/python-check.sh   Honours CARGO_TARGET_DIR (default: target).
set -euo pipefail
cd "$(dirname "$0")/.."
TARGET=${CARGO_TARGET_DIR:-$PWD/target}
mkdir -p "$TARGET"
TARGET=$(cd "$TARGET" && pwd)
VENV=$TARGET/py-venv
[ -x "$VENV/bin/python" ] || python3 -m venv "$VENV"
# Ray: python/tests/test_batch.py runs trav-batch on a local cluster of 2 workers.
"$VENV/bin/python" -m pip install -q --disable-pip-version-check numpy pytest 'ray>=2,<3'
# --force-reinstall --no-deps: always the wheel of this tree, even when the version is unchanged.
CARGO_TARGET_DIR=$TARGET "$VENV/bin/python" -m pip install -q --disable-pip-version-check \
    --force-reinstall --no-deps ./python
cargo build -q --release -p trav-host --bin trav
cd python
TRAV_BIN=$TARGET/release/trav "$VENV/bin/python" -m pytest tests -q -p no:cacheprovider
