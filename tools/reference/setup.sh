#!/usr/bin/env bash
# Creates /work/main/.venv-ref (the repo's .venv-ref) with the reference tools:
#   stage open3d : numpy + open3d-cpu                       (Task A, seconds)
#   stage torch  : torch, ninja, wheel, safetensors          (about 3 GB, ~90 s)
#   stage me     : MinkowskiEngine 0.5.4 CPU-only from sdist (~5-10 min on 2 cores)
#   stage spconv : spconv 2.3.8 (CPU wheel, seconds; bench_spconv.py, the engine peer)
# Usage: bash tools/reference/setup.sh [open3d|torch|me|spconv|all]   (default: all = me)
# Idempotent: every stage checks whether it is already done. Needs root (or sudo) for
# apt-get on a fresh Debian machine. MAX_JOBS (default 2) bounds the ME compile.
set -euo pipefail
STAGE="${1:-all}"
HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
ROOT="$(cd "$HERE/../.." && pwd)"
VENV="$ROOT/.venv-ref"
PY="$VENV/bin/python"
REQ="$HERE/requirements.txt"
ME_VERSION=0.5.4
ME_SHA256=b1879c00d0b0b1d30ba622cce239886a7e3c78ee9da1064cdfe2f64c2ab15f94
export MAX_JOBS="${MAX_JOBS:-2}"

SUDO=""
if [ "$(id -u)" != 0 ]; then SUDO="sudo"; fi

apt_deps() {
  # libusb/libgomp: needed by open3d's shared library; build-essential + openblas: ME.
  local pkgs="python3-venv python3-dev build-essential libopenblas-dev libusb-1.0-0 libgomp1 curl"
  local missing=""
  for p in $pkgs; do dpkg -s "$p" >/dev/null 2>&1 || missing="$missing $p"; done
  if [ -n "$missing" ]; then
    echo "[setup] apt-get install$missing"
    $SUDO apt-get update
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y $missing
  fi
}

venv() {
  if [ ! -x "$PY" ]; then
    echo "[setup] creating $VENV"
    python3 -m venv "$VENV"
  fi
}

req_lines() {  # the requirement lines between "# Stage \"$1\"" and the next stage header
  awk -v s="# Stage \"$1\"" 'index($0,s)==1{on=1;next} /^# Stage "/{on=0} on && $0 !~ /^#/ && NF' "$REQ"
}

stage_open3d() {
  apt_deps; venv
  if "$PY" -c "import numpy, open3d" 2>/dev/null; then echo "[setup] open3d: already installed"; return; fi
  "$VENV/bin/pip" install $(req_lines open3d)
  "$PY" -c "import open3d, numpy; print('[setup] open3d', open3d.__version__, 'numpy', numpy.__version__)"
}

stage_torch() {
  stage_open3d
  if "$PY" -c "import torch, ninja, wheel, safetensors" 2>/dev/null; then echo "[setup] torch: already installed"; return; fi
  "$VENV/bin/pip" install $(req_lines torch)
  "$PY" -c "import torch; print('[setup] torch', torch.__version__)"
}

stage_me() {
  stage_torch
  if "$PY" -c "import MinkowskiEngine" 2>/dev/null; then echo "[setup] MinkowskiEngine: already installed"; return; fi
  local work; work="$(mktemp -d /tmp/me-build.XXXXXX)"
  trap "rm -rf '$work'" EXIT  # also on failure (expanded now: $work is local)
  cd "$work"
  # pip cannot download the sdist (its metadata step imports torch and probes BLAS and
  # fails), but with -vvv it prints the archive's address before failing.
  "$VENV/bin/pip" download -vvv --no-deps "MinkowskiEngine==$ME_VERSION" -d dl > dl.log 2>&1 || true
  local tgz="dl/MinkowskiEngine-$ME_VERSION.tar.gz"
  if [ ! -f "$tgz" ]; then
    local url
    url="$(grep -o "https\?://[^ #'\"]*MinkowskiEngine-$ME_VERSION.tar.gz" dl.log | head -1)"
    [ -n "$url" ] || { echo "[setup] could not find the sdist address"; tail -20 dl.log; exit 1; }
    echo "[setup] fetching $url"
    mkdir -p dl
    "$PY" -c "import sys, urllib.request; urllib.request.urlretrieve(sys.argv[1], sys.argv[2])" "$url" "$tgz"
  fi
  echo "$ME_SHA256  $tgz" | sha256sum -c -
  tar xzf "$tgz"
  cd "MinkowskiEngine-$ME_VERSION"
  # Python >= 3.10: Sequence lives in collections.abc (a plain sed is not enough:
  # MinkowskiKernelGenerator.py imports "Sequence, namedtuple" on one line).
  "$PY" "$HERE/patch_me_collections.py" MinkowskiEngine
  echo "[setup] building MinkowskiEngine (MAX_JOBS=$MAX_JOBS)"
  MAX_JOBS="$MAX_JOBS" "$PY" setup.py install --cpu_only --blas=openblas > "$work/build.log" 2>&1 || { tail -60 "$work/build.log"; exit 1; }
  cd "$ROOT"
  # setup.py install copies the sources as they were; patch the installed copy too.
  "$PY" "$HERE/patch_me_collections.py" "$("$PY" -c "import sysconfig; print(sysconfig.get_paths()['purelib'])")/MinkowskiEngine"
  "$PY" -W ignore -c "import MinkowskiEngine as ME; print('[setup] MinkowskiEngine', ME.__version__)"
  "$VENV/bin/pip" cache purge >/dev/null 2>&1 || true
}

stage_spconv() {
  stage_torch
  if "$PY" -c "import spconv.pytorch" 2>/dev/null; then echo "[setup] spconv: already installed"; return; fi
  "$VENV/bin/pip" install $(req_lines spconv)
  "$PY" -c "import spconv; print('[setup] spconv', spconv.__version__)"
}

case "$STAGE" in
  open3d) stage_open3d ;;
  torch) stage_torch ;;
  me|all) stage_me ;;
  spconv) stage_spconv ;;
  *) echo "usage: $0 [open3d|torch|me|spconv|all]"; exit 2 ;;
esac
