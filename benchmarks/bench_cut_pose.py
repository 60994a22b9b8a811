"""Cut-pose search benchmark (issue 27): latency of ``cut_candidates`` on the planning scenes
of held-out labelled frames, the current search beside the previous one (cee5edb's
configs/motion.yaml: 16 approach angles, tilts 0/20/40 deg, 7 cut points) and the current one
without its local refinement (``refine_seeds: 0``), warm, one process.

    python benchmarks/bench_cut_pose.py [--scenes 40] [--robots ur5 panda] [--seed 200000]

Each scene is the labels path of ``harvest plan --use-labels`` on the generator's held-out
frame ``seed``: the first-ranked ripe target, its scene with the frame's cloud. Prints, per
robot and search, the median and p95 [ms] on scenes where the search finds a free cut pose and
on those where it finds none, and how many scenes have one. Goal: <= 15 ms median and <= 60 ms
p95 on successes, <= 150 ms median on failures.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from harvest.motion import cut_pose
from harvest.motion.motion import load_motion_config, planning_scene
from harvest.motion.robot import load_robot
from harvest.pick import pipeline as pp
from harvest.scene.dataset import make_scene

PREVIOUS = dict(cut_fraction_range=(0.15, 0.85), cut_distance_offsets=(0.0, -0.008, 0.008, -0.016, 0.016, -0.024, 0.024),
                approach_angles=16, approach_tilts_deg=(0.0, 20.0, 40.0), max_cut_candidates=8, pedicel_brush_diameter=0.0,
                cut_separation_deg=0.0, refine_seeds=0)
GOAL = {"ok_median": 15.0, "ok_p95": 60.0, "fail_median": 150.0}


def pct(x, q):
    return float(np.percentile(x, q)) if len(x) else float("nan")


def search(robot, cfg, job) -> tuple[float, int]:
    sk, ti, prims = job
    t0 = time.perf_counter()
    cands, _ = cut_pose.cut_candidates(robot, sk, ti, prims, cfg.cut_pose, cfg.pedicel_brush_diameter)
    return (time.perf_counter() - t0) * 1e3, len(cands)


def labels_targets(robot, seeds):
    """Per held-out frame ``seed`` with a ripe target, the labels path of ``harvest plan
    --use-labels``: (complete skeletons, the first-ranked target's index among them, the extra
    obstacles, the frame's cloud)."""
    pcfg = pp.load_pipeline_config()
    out = []
    for seed in seeds:
        frame = make_scene(seed, split="heldout")[1].frame
        sc = pp._scene([frame], pp.labels_as_detections(frame).detections, pcfg, robot, robot.q_home)
        order = pp.rank_targets(sc.dets, sc.skeletons, pcfg)
        if order:
            out.append(([sc.skeletons[i] for i in sc.complete], sc.complete.index(order[0]), sc.extra, sc.points))
    return out


def jobs_for(robot, seeds, cfg):
    out = []
    for sks, ti, extra, points in labels_targets(robot, seeds):
        scene, _ = planning_scene(robot, sks, ti, cfg, extra, points)
        out.append((sks[ti], ti, scene.primitives))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenes", type=int, default=40)
    ap.add_argument("--seed", type=int, default=200000)
    ap.add_argument("--robots", nargs="+", default=["ur5", "panda"])
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args()
    now = load_motion_config()
    before = now.with_(**PREVIOUS)
    for name in a.robots:
        robot = load_robot(name)
        jobs = jobs_for(robot, range(a.seed, a.seed + a.scenes), now)
        print(f"{name}: {len(jobs)} scenes with a ripe target (labels)")
        for label, cfg in (("previous (cee5edb)", before), ("current, no refinement", now.with_(refine_seeds=0)),
                           ("current", now)):
            ok, fail, found = [], [], 0
            search(robot, cfg, jobs[0])  # warm
            for job in jobs:
                t = min(search(robot, cfg, job)[0] for _ in range(a.repeats))
                n = search(robot, cfg, job)[1]
                (ok if n else fail).append(t)
                found += bool(n)
            print(f"  {label:<22} free cut pose in {found:2d}/{len(jobs)}   "
                  f"success median {pct(ok, 50):6.1f} ms p95 {pct(ok, 95):6.1f} ms   "
                  f"failure median {pct(fail, 50):6.1f} ms p95 {pct(fail, 95):6.1f} ms")
        print(f"  goal: success median <= {GOAL['ok_median']} ms, p95 <= {GOAL['ok_p95']} ms; "
              f"failure median <= {GOAL['fail_median']} ms")


if __name__ == "__main__":
    main()
