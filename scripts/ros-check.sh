#!/usr/bin/env bash
# The ROS 2 node's CI step: the ROS 2 wheels (rclpy with Fast DDS, the message packages) and
# `pip install ./python ./ros` into the Python package's venv (scripts/python-check.sh's,
# under the target dir), then the node's tests against the real middleware: the node runs as
# its own process, the test publishes clouds to it and reads its outputs. Discovery stays on
# this machine (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, set by the tests, on a domain id of
# their own); nothing leaves the loopback.
#
# Usage: scripts/ros-check.sh   Honours CARGO_TARGET_DIR (default: target).
set -euo pipefail
cd "$(dirname "$0")/.."
TARGET=${CARGO_TARGET_DIR:-$PWD/target}
mkdir -p "$TARGET"
TARGET=$(cd "$TARGET" && pwd)
VENV=$TARGET/py-venv
[ -x "$VENV/bin/python" ] || python3 -m venv "$VENV"
PIP=("$VENV/bin/python" -m pip install -q --disable-pip-version-check)
"${PIP[@]}" numpy pytest mcap ros-rclpy ros-rmw-fastrtps-cpp ros-sensor-msgs ros-nav-msgs \
    ros-diagnostic-msgs ros-geometry-msgs ros-std-msgs
# --force-reinstall --no-deps: the wheels of this tree (the Rust build is cached in TARGET).
CARGO_TARGET_DIR=$TARGET "${PIP[@]}" --force-reinstall --no-deps ./python ./ros
cargo build -q --release -p trav-host --bin trav
cd ros
TRAV_BIN=$TARGET/release/trav RMW_IMPLEMENTATION=rmw_fastrtps_cpp \
    timeout 600 "$VENV/bin/python" -m pytest tests -q -p no:cacheprovider
