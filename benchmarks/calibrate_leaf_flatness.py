"""Which cloud points the leaf fallback may push aside: flatness by true part.

``harvest.pick.cloud.leaf_mask`` lets a cloud point go as a leaf when its 5 cm neighbourhood is
a flat sheet (smallest over middle covariance eigenvalue below ``LEAF_FLATNESS``). This prints,
per true part (leaf, fruit, stem, ...), how many of the pipeline's cloud points are flat at 0.1
and 0.2 and the quantiles of the ratio, on the far frame and, where the plan looks, the look
frame of each scene (points labelled by the nearest ground-truth primitive within 1.5 cm):

    python benchmarks/calibrate_leaf_flatness.py --robot panda --seeds 100028 100001 100005 200004 200009
"""

from __future__ import annotations

import argparse
import warnings
from collections import defaultdict

import numpy as np


def _surface_distance(prim, x: np.ndarray) -> float:
    c = prim.T_base_prim[:3, 3]
    if prim.kind in ("capsule", "cylinder"):
        a = prim.T_base_prim[:3, 2]
        t = np.clip((x - c) @ a, -prim.size[1] / 2, prim.size[1] / 2)
        return float(np.linalg.norm(x - c - t * a)) - prim.size[0]
    return float(np.linalg.norm(x - c)) - max(prim.size)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", default="panda")
    ap.add_argument("--seeds", type=int, nargs="+", default=[100028, 100001, 100005, 200004, 200009])
    ap.add_argument("--split", default="heldout")
    args = ap.parse_args()
    warnings.simplefilter("ignore")
    import harvest.pick.pipeline as P
    from harvest.geometry import LEAF_FLATNESS, shape_eigenvalues
    from harvest.motion.robot import load_robot
    from harvest.scene.dataset import make_scene
    from harvest.sim.look_frame import render_look_frame

    robot = load_robot(args.robot)
    cfg = P.load_pipeline_config()
    ratios: dict[str, list[float]] = defaultdict(list)
    for seed in args.seeds:
        plant, rf = make_scene(seed, split=args.split)
        views = [(rf.frame, robot.q_home)]
        plan = P.plan_pick([rf.frame], robot)
        if plan.status.value == "look":
            views.append((render_look_frame(plant, robot, plan.look.q, seed * 7 + 1).frame, plan.look.q))
        res = P._detect(rf.frame, cfg.method, None, False)
        sks = [P.skeleton_of(d, rf.frame.T_base_camera, cfg) for d in res.detections]
        pts = np.vstack([P.cloud_points(f, sks, cfg, robot, q) for f, q in views])
        prims = [p for p in plant.scene.primitives if p.part not in ("background",)]
        ev = shape_eigenvalues(pts, 0.05, 5)
        for x, e in zip(pts, ev):
            d = [(_surface_distance(p, x), p.part) for p in prims]
            dist, part = min(d)
            if dist <= 0.015 and np.isfinite(e[0]):
                ratios[part].append(float(e[0] / max(e[1], 1e-12)))
    print(f"leaf_mask flatness (l3 / l2 of 5 cm neighbourhoods), {len(args.seeds)} scenes, {args.robot}; "
          f"LEAF_FLATNESS = {LEAF_FLATNESS}")
    print("| part | points | flat < 0.1 | flat < 0.2 | q10 / q25 / q50 / q75 / q90 |")
    print("|---|---|---|---|---|")
    for part, r in sorted(ratios.items(), key=lambda kv: -len(kv[1])):
        a = np.array(r)
        q = " / ".join(f"{v:.3f}" for v in np.quantile(a, [0.1, 0.25, 0.5, 0.75, 0.9]))
        print(f"| {part} | {len(a)} | {np.mean(a < 0.1):.0%} | {np.mean(a < 0.2):.0%} | {q} |")


if __name__ == "__main__":
    main()
