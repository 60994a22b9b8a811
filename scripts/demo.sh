#!/usr/bin/env bash
# Demo pick on a built-in synthetic scene: render one frame, plan a cut from the camera frame
# (perception -> motion) and, for comparison, from the frame's ground-truth labels; write
# demo/plan.json, demo/plan_labels.json and a self-contained viewer page for each.
set -euo pipefail
cd "$(dirname "$0")/.."
H=.venv/bin/harvest
# seed 200021 of the held-out split: one of the few frames (3 in 100 there) that today's
# perception turns into a verified pick; other seeds mostly end in "no plan" with the reason
SEED=${SEED:-200021}
SPLIT=${SPLIT:-heldout}
ROBOT=${ROBOT:-ur5}
FRAME="demo/frame_$(printf %06d "$SEED")"
$H render --seed "$SEED" --count 1 --split "$SPLIT" --out demo --preview
# exit 1 means "no plan" (the reason is printed); the viewer still shows the scene and the reason
$H plan "$FRAME" --robot "$ROBOT" --out demo/plan.json || [ $? -eq 1 ]
$H plan "$FRAME" --robot "$ROBOT" --use-labels --out demo/plan_labels.json || [ $? -eq 1 ]
$H view demo/plan.json --html demo/plan.html
$H view demo/plan_labels.json --html demo/plan_labels.html
echo "open demo/plan.html and demo/plan_labels.html in a browser (or: $H view demo/plan.json for live meshcat)"
