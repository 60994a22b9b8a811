#!/usr/bin/env bash
# The package as a user installs it: build the wheel, install it into a clean venv (dependencies
# from the package index), and run render, detect, plan and view from a temporary folder, far
# from the checkout. Then the same with a non-editable `pip install .`.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD
PY=${PYTHON:-python3}
TMP=$(mktemp -d)
trap 'rm -rf "$TMP"' EXIT
unset PYTHONPATH

# build from a copy of the project's files (tracked and new, not ignored), so no stale build/ or
# local leftovers reach the wheel
mkdir "$TMP/src"
git ls-files -co --exclude-standard -z | xargs -0 cp --parents -t "$TMP/src"
"$PY" -m venv "$TMP/venv"
V="$TMP/venv/bin"
"$V/python" -m pip install -q --upgrade pip 2>/dev/null
quiet() {  # run quietly; show the output only when it fails
  "$@" >"$TMP/log" 2>&1 || { cat "$TMP/log"; echo "check_wheel: failed: $*"; exit 1; }
}
quiet "$V/python" -m pip wheel --no-deps -w "$TMP/dist" "$TMP/src"
WHEEL=$(ls "$TMP"/dist/harvest-*.whl)
"$V/python" - "$WHEEL" <<'PY'
import sys, zipfile
names = set(zipfile.ZipFile(sys.argv[1]).namelist())
need = ["harvest/_resources/configs/pipeline.yaml", "harvest/_resources/robots/ur5.yaml", "harvest/models/tpmv2_rpn.onnx"]
missing = [n for n in need if n not in names]
sys.exit(f"check_wheel: not in the wheel: {missing}" if missing else 0)
PY

run_commands() {  # $1: label
  local work
  work=$(mktemp -d -p "$TMP")
  (
    cd "$work"
    "$V/python" -c "import harvest, sys; p = harvest.__file__; sys.exit(0 if p.startswith('$TMP/venv/') else f'harvest imported from {p}')"
    "$V/harvest" render --seed 1 --count 1 --out x
    # exit 1 is "no bunch" / "no plan", with its reason (a result, not a failure of the install)
    "$V/harvest" detect x/frame_000001 --out d.json || [ $? -eq 1 ]
    "$V/harvest" plan x/frame_000001 --robot ur5 --use-labels --out p.json || [ $? -eq 1 ]
    "$V/harvest" view p.json --html p.html
    test -s d.json && test -s p.json && test -s p.html
  )
  echo "check_wheel: $1: render, detect, plan and view ran from $work"
}

quiet "$V/python" -m pip install "$WHEEL"
run_commands "wheel $(basename "$WHEEL")"

quiet "$V/python" -m pip uninstall -y harvest
cd "$TMP/src"
quiet "$V/python" -m pip install .
cd "$ROOT"
run_commands "pip install ."
echo "check_wheel: ok"
