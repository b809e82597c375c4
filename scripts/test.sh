#!/usr/bin/env bash
# Set up if needed, then run the whole test suite in the chosen environment.
#   ./scripts/test.sh                      default: CPython 3.11 + bpy 5.0.x in .venv
#   PYTHON=3.13 BPY=5.3 VENV=.venv-53 ./scripts/test.sh
# Extra arguments go to pytest (e.g. ./scripts/test.sh -k kalman).
set -euo pipefail
cd "$(dirname "$0")/.."
./scripts/setup.sh
VENV="${VENV:-.venv}"
exec "$VENV/bin/python" -m pytest "$@"
