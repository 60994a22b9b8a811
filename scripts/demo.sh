#!/usr/bin/env bash
# Demo pick on a built-in synthetic scene, look then cut: render the far frame, plan; while the
# planner answers "look" (exit 3), render the wrist camera's frame at the look (what a robot
# would capture there) and plan again from the look configuration. For comparison, also plan
# from the far frame's ground-truth labels. Writes demo/plan.json (the last answer),
# demo/plan_look<N>.json (each look), demo/plan_labels.json and a viewer page for each.
set -euo pipefail
cd "$(dirname "$0")/.."
H=.venv/bin/harvest
SEED=${SEED:-200021}
SPLIT=${SPLIT:-heldout}
ROBOT=${ROBOT:-ur5}
FRAME="demo/frame_$(printf %06d "$SEED")"
$H render --seed "$SEED" --count 1 --split "$SPLIT" --out demo --preview
frames=("$FRAME")
qstart=()
rc=0
for look in 1 2 3; do
  rc=0
  $H plan "${frames[@]}" --robot "$ROBOT" "${qstart[@]}" --out demo/plan.json || rc=$?
  [ "$rc" -eq 3 ] || break                       # 0: a cut, 1: no plan (reason printed), 3: look first
  cp demo/plan.json "demo/plan_look$look.json"
  $H render --seed "$SEED" --split "$SPLIT" --look "demo/plan_look$look.json" --out demo
  frames+=("demo/frame_$(printf %06d "$SEED")_look$look")
  q=$(.venv/bin/python -c "import json,sys; print(','.join(repr(x) for x in json.load(open(sys.argv[1]))['look']['q']))" "demo/plan_look$look.json")
  qstart=(--q-start "$q")
  $H view "demo/plan_look$look.json" --html "demo/plan_look$look.html"
done
[ "$rc" -le 1 ] || exit "$rc"
$H plan "$FRAME" --robot "$ROBOT" --use-labels --out demo/plan_labels.json || [ $? -eq 1 ]
$H view demo/plan.json --html demo/plan.html
$H view demo/plan_labels.json --html demo/plan_labels.html
echo "open demo/plan.html (and demo/plan_look*.html, demo/plan_labels.html) in a browser (or: $H view demo/plan.json for live meshcat)"
