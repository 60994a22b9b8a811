"""Where the time of one pick goes: per pipeline stage and per call family.

    python benchmarks/profile_pick.py [--seeds 200000 200001 ...] [--robot ur5] [--split heldout] [--use-labels]

Runs ``plan_pick`` on generator frames under cProfile (after one warm-up pick, so loading the
robot, its collision model and the ONNX session is not counted) and prints:
- the pipeline's own stage timings (``PickPlan.timings_ms``), median and p95 over the picks;
- the profile grouped into call families: collision checks (pinocchio/coal), FK/IK (pinocchio
  kinematics and harvest.motion.ik), OMPL, Ruckig, ONNX inference, perception numpy, and the
  rest (Python overhead), as total seconds and share.
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import time

import numpy as np

FAMILIES = (
    ("onnxruntime", ("onnxruntime", "InferenceSession")),
    ("collision (coal/pinocchio)", ("computeCollision", "coal", "collision.py", "broadphase", "BroadPhase")),
    ("FK/IK", ("forwardKinematics", "framesForwardKinematics", "computeFrameJacobian", "ik.py", "log6", "Jlog6")),
    ("OMPL", ("ompl", "planning.py")),
    ("Ruckig", ("ruckig", "timing.py")),
    ("perception (numpy)", ("perception/",)),
    ("scene build / cloud", ("pipeline.py", "collision_shapes.py")),
    ("numpy / scipy kernels", ("numpy", "scipy", "ndarray", "ufunc", "einsum", "argsort", "linalg")),
)


def family_of(key: tuple[str, int, str]) -> str:
    name = f"{key[0]}:{key[2]}"
    for fam, needles in FAMILIES:
        if any(n in name for n in needles):
            return fam
    return "other (Python overhead)"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=list(range(200000, 200010)))
    ap.add_argument("--robot", default="ur5")
    ap.add_argument("--split", default="heldout")
    ap.add_argument("--use-labels", action="store_true")
    a = ap.parse_args()
    import harvest
    from harvest.scene.dataset import make_scene

    robot = harvest.load_robot(a.robot)
    frames = [make_scene(s, split=a.split)[1].frame for s in a.seeds]
    harvest.plan_pick(frames[0], robot, use_labels=a.use_labels)  # warm-up: caches, sessions
    prof = cProfile.Profile()
    stages: dict[str, list[float]] = {}
    statuses, walls = [], []
    for f in frames:
        t0 = time.perf_counter()
        prof.enable()
        plan = harvest.plan_pick(f, robot, use_labels=a.use_labels)
        prof.disable()
        walls.append((time.perf_counter() - t0) * 1e3)
        statuses.append(plan.status.value)
        for k, v in plan.timings_ms.items():
            stages.setdefault(k, []).append(float(v))
    print(f"{len(frames)} picks ({a.robot}, {'labels' if a.use_labels else 'frames'}, split {a.split}): "
          f"{ {s: statuses.count(s) for s in set(statuses)} }")
    print(f"wall per pick: median {np.median(walls):.1f} ms, p95 {np.percentile(walls, 95):.1f} ms "
          "(goal: <= 50 ms median for a successful pick, <= 200 ms for a failing frame)\n")
    print("| stage | median ms | p95 ms |\n|---|---|---|")
    for k, v in sorted(stages.items(), key=lambda kv: -np.median(kv[1])):
        print(f"| {k} | {np.median(v):.1f} | {np.percentile(v, 95):.1f} |")
    st = pstats.Stats(prof)
    fam: dict[str, float] = {}
    for key, (_cc, _nc, tt, _ct, _callers) in st.stats.items():  # type: ignore[attr-defined]
        fam[family_of(key)] = fam.get(family_of(key), 0.0) + tt
    total = sum(fam.values())
    print("\n| call family (own time) | s | share |\n|---|---|---|")
    for k, v in sorted(fam.items(), key=lambda kv: -kv[1]):
        print(f"| {k} | {v:.2f} | {100 * v / total:.0f} % |")
    print("\ntop 12 functions by own time:")
    st.sort_stats("tottime").print_stats(12)


if __name__ == "__main__":
    main()
