#!/usr/bin/env bash
# The whole test suite: every Rust test, then the Python package built from this checkout
# (maturin, into a virtual environment) and its pytest tests. Needs the Rust toolchain and
# Python 3.9+ with pip: the first run makes target/venv with maturin, pytest, numpy and
# gymnasium (set UWDT_PYTHON to a virtual environment's python that has them instead).
# The build goes where cargo puts it (CARGO_TARGET_DIR or the workspace's target/).
set -euo pipefail
cd "$(dirname "$0")/.."

target="$(cargo metadata --format-version 1 --no-deps |
  python3 -c 'import json, sys; print(json.load(sys.stdin)["target_directory"])')"
if [ -z "${UWDT_PYTHON:-}" ]; then
  if [ ! -x "$target/venv/bin/python" ]; then
    python3 -m venv "$target/venv"
  fi
  "$target/venv/bin/python" -m pip install --quiet --disable-pip-version-check maturin pytest numpy gymnasium
  UWDT_PYTHON="$target/venv/bin/python"
fi
# absolute, and exported: the Rust tests read the npz export with its numpy
case "$UWDT_PYTHON" in
  */*) UWDT_PYTHON="$(cd "$(dirname "$UWDT_PYTHON")" && pwd)/$(basename "$UWDT_PYTHON")" ;;
  *) UWDT_PYTHON="$(command -v "$UWDT_PYTHON")" ;;
esac
export UWDT_PYTHON
prefix="$("$UWDT_PYTHON" -c 'import sys; print(sys.prefix if sys.prefix != sys.base_prefix else "")')"
if [ -z "$prefix" ]; then
  echo "error: UWDT_PYTHON=$UWDT_PYTHON is not a virtual environment's python (maturin installs into one)" >&2
  exit 2
fi

cargo test --workspace

# the debug profile shares the build with `cargo test` above: only the module is compiled
VIRTUAL_ENV="$prefix" "$UWDT_PYTHON" -m maturin develop --quiet
UWDT_BIN="$target/debug/uwdt" "$UWDT_PYTHON" -m pytest -q python/tests
