"""What the planner's obstacle model misses of the real stems, with and without the hidden-stem
continuations through unseen space (``harvest.pick.unseen``), and what computing it costs.

    python benchmarks/bench_unseen.py [--seeds 200000 200040] [--split heldout] [--use-labels]

For each generated frame (perception ``auto``, or the frame's labels) the pick scene is built
as ``plan_pick`` builds it; every true stem and support-twine axis point within 1 m of the
robot base counts as *modelled* when an obstacle holds it: a skeleton or fitted capsule or
sphere (grown by 5 mm), or a cloud voxel of the octree (the 2 cm voxel dilated by one). The
points are split by whether they lie in the far camera's picture. Printed side by side with the
baseline (``hidden_stems: false``): unmodelled points per group, and the time of the unseen
cells plus the continuations per frame (median and p95).
"""

from __future__ import annotations

import argparse
import time
import warnings
from dataclasses import replace

import numpy as np

from harvest.geometry import segment_distance
from harvest.motion.collision import skeleton_primitives
from harvest.motion.motion_config import load_motion_config
from harvest.motion.robot import load_robot
from harvest.pick import pipeline as P
from harvest.pick.pipeline_config import load_pipeline_config
from harvest.scene.dataset import make_scene

REACH = 1.0
"""[m] true stem points farther from the base are out of the arm's way."""


def _stem_points(plant) -> np.ndarray:
    out = []
    for p in plant.scene.primitives:
        if p.part != "stem":
            continue
        T, half = p.T_base_prim, p.size[1] / 2
        n = max(2, int(np.ceil(2 * half / 0.01)) + 1)
        out.append(T[:3, 3] + np.linspace(-half, half, n)[:, None] * T[:3, 2])
    pts = np.concatenate(out)
    return pts[(np.linalg.norm(pts, axis=1) < REACH) & (pts[:, 2] > -0.05)]


def _modelled(pts: np.ndarray, sc, mcfg) -> np.ndarray:
    prims = [q for i in sc.complete for q in skeleton_primitives(sc.skeletons[i], i, 0.0, mcfg.stem_extension)]
    prims += list(sc.extra)
    cov = np.zeros(len(pts), bool)
    for q in prims:
        T = q.T_base_prim
        if q.kind == "capsule":
            h = q.size[1] / 2
            cov |= segment_distance(pts, T[:3, 3] - h * T[:3, 2], T[:3, 3] + h * T[:3, 2]) <= q.size[0] + 0.005
        elif q.kind == "sphere":
            cov |= np.linalg.norm(pts - T[:3, 3], axis=1) <= q.size[0] + 0.005
    if sc.points is not None and len(sc.points):
        v = mcfg.points_voxel
        keys = {tuple(k) for k in np.floor(sc.points / v).astype(int)}
        near = [(a, b, c) for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1)]
        for i, k in enumerate(np.floor(pts / v).astype(int)):
            if not cov[i]:
                cov[i] = any((k[0] + a, k[1] + b, k[2] + c) in keys for a, b, c in near)
    return cov


def _in_view(pts: np.ndarray, frame) -> np.ndarray:
    T, cam = np.asarray(frame.T_base_camera, float), frame.camera
    pc = (pts - T[:3, 3]) @ T[:3, :3]
    z = np.where(pc[:, 2] > 1e-6, pc[:, 2], np.nan)
    u, v = cam.fx * pc[:, 0] / z + cam.cx, cam.fy * pc[:, 1] / z + cam.cy
    return (pc[:, 2] > 0) & (u >= 0) & (u < cam.width) & (v >= 0) & (v < cam.height)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, nargs=2, default=(200000, 200040), metavar=("FIRST", "END"))
    ap.add_argument("--split", default="heldout")
    ap.add_argument("--use-labels", action="store_true")
    args = ap.parse_args()
    warnings.filterwarnings("ignore")
    robot = load_robot("ur5")
    mcfg = load_motion_config()
    configs = {"baseline (hidden_stems off)": replace(load_pipeline_config(), hidden_stems=False),
               "hidden stems": replace(load_pipeline_config(), hidden_stems=True)}
    totals = {k: {"in view": [0, 0], "outside the view": [0, 0]} for k in configs}
    ms: dict[str, list[float]] = {k: [] for k in configs}
    for seed in range(*args.seeds):
        plant, rf = make_scene(seed, split=args.split)
        frame = rf.frame
        pts = _stem_points(plant)
        view = _in_view(pts, frame)
        res = P._detect(frame, "auto", None, args.use_labels)
        if not res.detections:
            continue
        for name, cfg in configs.items():
            t = time.perf_counter()
            sc = P._scene([frame], res.detections, cfg, robot, robot.q_home, stem_extension=mcfg.stem_extension,
                          scene_cfg=mcfg.scene)
            ms[name].append((time.perf_counter() - t) * 1e3)
            cov = _modelled(pts, sc, mcfg)
            for group, m in (("in view", view), ("outside the view", ~view)):
                totals[name][group][0] += int((m & ~cov).sum())
                totals[name][group][1] += int(m.sum())
    src = "labels" if args.use_labels else "auto"
    print(f"true stem points within {REACH} m in no obstacle, seeds {args.seeds[0]}-{args.seeds[1] - 1} "
          f"({args.split}, {src}):\n")
    print("| model | in view | outside the view | scene build median / p95 ms |")
    print("|---|---|---|---|")
    for name in configs:
        cells = [f"{u} of {n} ({100 * u / max(n, 1):.1f} %)" for u, n in totals[name].values()]
        t = np.asarray(ms[name])
        print(f"| {name} | {cells[0]} | {cells[1]} | {np.median(t):.1f} / {np.percentile(t, 95):.1f} |")


if __name__ == "__main__":
    main()
