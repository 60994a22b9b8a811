#!/usr/bin/env bash
# Demo pick on a built-in synthetic scene: render one frame, plan a cut with the UR5,
# write demo/plan.json and a self-contained viewer demo/plan.html.
set -euo pipefail
cd "$(dirname "$0")/.."
H=.venv/bin/harvest
SEED=${SEED:-7}
$H render --seed "$SEED" --count 1 --out demo --preview
$H plan "demo/frame_$(printf %06d "$SEED")" --robot "${ROBOT:-ur5}" --out demo/plan.json
$H view demo/plan.json --html demo/plan.html
echo "open demo/plan.html in a browser (or: $H view demo/plan.json for live meshcat)"
