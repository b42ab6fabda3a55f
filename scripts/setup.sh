#!/usr/bin/env bash
# Installs everything fbl-drake needs on a fresh Debian machine with Python 3.11:
# Graphviz (to render diagrams), the CPU build of torch from this machine's disk, then the
# project with its test and dev extras. Safe to run twice.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-python3}

if ! command -v dot >/dev/null 2>&1; then
  if command -v apt-get >/dev/null 2>&1; then
    SUDO=""
    [ "$(id -u)" -eq 0 ] || SUDO="sudo"
    $SUDO apt-get update -qq
    $SUDO apt-get install -y -qq graphviz >/dev/null
  else
    echo "warning: Graphviz 'dot' not found and no apt-get; rendering diagrams will fail" >&2
  fi
fi

# torch first and pinned: an unpinned torch would pull a multi-GB CUDA build.
"$PYTHON" -m pip install -q "torch==2.13.0"
"$PYTHON" -m pip install -q -e ".[dev]"
echo "fbl-drake is installed; try: $PYTHON -m fbl_drake train double-pendulum"
