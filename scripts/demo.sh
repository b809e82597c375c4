#!/usr/bin/env bash
# The README's first command: convert the bundled walking take and show where the results are.
#   ./scripts/demo.sh                 (CPython 3.11 + bpy 5.0 in .venv, set up if needed)
#   VENV=.venv-42 PYTHON=3.11 BPY=4.2 ./scripts/demo.sh
# Writes demo_out/: walk.blend, walk.bvh, walk_knee_error.png, report.json/.csv, walk_preview.png.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV="${VENV:-.venv}"
OUT="${OUT:-demo_out}"
TAKE=samples/walk.csv          # its reference samples/walk.bvh is found beside it by name

VENV="$VENV" ./scripts/setup.sh
PY="$VENV/bin/python"
if [ ! -f "$TAKE" ]; then
  echo "demo.sh: $TAKE is missing; regenerating the sample" >&2
  "$PY" scripts/make_sample.py
fi

"$PY" scripts/convert.py "$TAKE" --out "$OUT" --format bvh --report --plots
"$PY" scripts/render_preview.py "$TAKE" --reference samples/walk.bvh --out "$OUT/walk_preview.png"

echo
echo "Outputs in $(cd "$OUT" && pwd):"
for f in walk.blend walk.bvh walk_knee_error.png walk_preview.png report.json report.csv; do
  if [ -e "$OUT/$f" ]; then echo "  $OUT/$f"; fi
done
echo "Open $OUT/walk.blend in Blender (press Space to play), or drag $TAKE into Blender with the add-on enabled."
