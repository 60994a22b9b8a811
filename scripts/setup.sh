#!/usr/bin/env bash
# Fresh machine -> .venv with harvest and everything its tests need. Idempotent.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
# open3d needs libusb; the viewer test renders HTML in headless Chromium.
need=()
for pkg in libusb-1.0-0 chromium; do
  dpkg -s "$pkg" >/dev/null 2>&1 || need+=("$pkg")
done
if [ ${#need[@]} -gt 0 ]; then
  if [ "$(id -u)" = 0 ]; then SUDO=""; else SUDO="sudo"; fi
  export DEBIAN_FRONTEND=noninteractive
  $SUDO apt-get update -qq >/dev/null || true
  $SUDO apt-get install -y -qq "${need[@]}" >/dev/null
fi
[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip 2>/dev/null
.venv/bin/python -m pip install -q -e ".[dev,ray,train]" 2>&1 | grep -v "^WARNING: Location" || true
# check the ahead-of-time kernels (setup.py; jitted instead if they did not build: ~10 s once)
.venv/bin/python -c "from harvest.perception.geometric import compile_kernels; compile_kernels()"
.venv/bin/python -c "import harvest, pinocchio, ompl, ruckig, open3d, onnxruntime, meshcat" \
  && echo "setup ok: $(.venv/bin/python --version), harvest $(.venv/bin/python -c 'import harvest; print(harvest.__version__)')"
