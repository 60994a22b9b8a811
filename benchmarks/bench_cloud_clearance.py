"""The cloud's clearance (``points_dilation``): planning-scene build time and collision-check
time per rule, beside the whole-voxel growth (``voxel``, the rule before the ninth session).

    python benchmarks/bench_cloud_clearance.py [--scenes 20] [--robots ur5 panda] [--seed 200000]

Each scene is the labels path of ``harvest plan --use-labels`` on the generator's held-out frame
``seed``: the first-ranked ripe target, its skeletons and the frame's cloud. Per robot and rule it
prints the median and p95 of the scene build [ms] and of one collision check [us] (1,000 random
configurations about q_home per scene), and the share of those configurations in collision.
The modes alternate per scene, so machine load affects them alike.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from bench_cut_pose import labels_targets, pct  # the same labels-path scenes

from harvest.motion.motion import load_motion_config, planning_scene
from harvest.motion.motion_config import POINTS_DILATIONS
from harvest.motion.robot import load_robot


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenes", type=int, default=20)
    ap.add_argument("--seed", type=int, default=200000)
    ap.add_argument("--robots", nargs="+", default=["ur5", "panda"])
    ap.add_argument("--checks", type=int, default=1000)
    a = ap.parse_args()
    cfg = load_motion_config()
    for name in a.robots:
        robot = load_robot(name)
        jobs = labels_targets(robot, range(a.seed, a.seed + a.scenes))
        qs = robot.q_home + np.random.default_rng(0).normal(0.0, 0.4, (a.checks, len(robot.q_home)))
        build = {m: [] for m in POINTS_DILATIONS}
        check = {m: [] for m in POINTS_DILATIONS}
        hits = {m: 0 for m in POINTS_DILATIONS}
        for sks, ti, extra, points in jobs:
            for mode in POINTS_DILATIONS:
                c = cfg.with_(points_dilation=mode)
                t0 = time.perf_counter()
                scene, _ = planning_scene(robot, sks, ti, c, extra, points)
                build[mode].append((time.perf_counter() - t0) * 1e3)
                t0 = time.perf_counter()
                hits[mode] += sum(scene.collides(q) for q in qs)
                check[mode].append((time.perf_counter() - t0) / len(qs) * 1e6)
        print(f"{name}: {len(jobs)} labelled held-out scenes, {a.checks} configurations each")
        print(f"  {'rule':<9} {'build median / p95 ms':>22} {'check median / p95 us':>22} {'in collision':>13}")
        for mode in POINTS_DILATIONS:
            tag = " (baseline)" if mode == "voxel" else ""
            print(f"  {mode:<9} {pct(build[mode], 50):10.1f} / {pct(build[mode], 95):6.1f}   "
                  f"{pct(check[mode], 50):10.1f} / {pct(check[mode], 95):6.1f}   "
                  f"{hits[mode] / max(1, len(jobs) * len(qs)):12.1%}{tag}")


if __name__ == "__main__":
    main()
