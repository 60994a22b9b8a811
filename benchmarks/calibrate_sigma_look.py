"""Cut-zone and fruit-centre error on the wrist camera's look frames, by method and by range.

    python benchmarks/calibrate_sigma_look.py [--seeds 100000 100040] [--robot ur5] [--method auto]

For each held-out validation seed: the look pose planned from the far frame's labels
(``--look always``, any truss ripe or not), the look frame rendered at FK(look.q) @ T_flange_camera, perception on it,
and the target's detection (nearest P3 to the truth, within 4 cm). Prints the cut-zone error
(mean of the P3 and P4 errors) per ``method3d`` of P3 and range, with the 68th percentile (a
1-sigma), next to today's sigma3d; then the same for the target's fruit centres measured in
depth (each matched one-to-one to the nearest true fruit, as the pipeline matches them to the
far frame's; ``refine.SIGMA_LOOK_FRUIT`` comes from it). The range-dependent ``sigma3d`` of
``harvest.perception.refine.SIGMA_CLOSE`` comes from this table (validation seeds, never the
evaluation ones).
"""

from __future__ import annotations

import argparse
import warnings

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs=2, default=(100000, 100080))
    ap.add_argument("--robot", default="ur5")
    ap.add_argument("--method", default="auto")
    a = ap.parse_args()
    from dataclasses import replace

    from harvest.motion.robot import load_robot
    from harvest.perception import detect
    from harvest.pick.pipeline import load_pipeline_config, plan_pick
    from harvest.scene.dataset import make_scene
    from harvest.sim.look_frame import render_look_frame
    from harvest.types import PlanStatus

    robot = load_robot(a.robot)
    cfg = replace(load_pipeline_config(), ripe_min=0.0, ripe_fruit_min=0.0)  # any truss: a look is a look
    from harvest.geometry import min_cost_assignment
    from harvest.pick.pipeline import MEASURED_3D
    from harvest.types import FRUIT_NAMES

    rows, fruit_rows = [], []
    found = looks = 0
    for seed in range(*a.seeds):
        plant, rf = make_scene(seed, split="heldout")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            plan = plan_pick(rf.frame, robot, None, cfg, use_labels=True, look="always")
            if plan.status != PlanStatus.LOOK:
                continue
            looks += 1
            f2 = render_look_frame(plant, robot, plan.look.q, seed * 7 + 1).frame
            res = detect(f2, a.method)
        T = np.linalg.inv(f2.T_base_camera)
        p3 = T[:3, :3] @ plan.look.target["P3"] + T[:3, 3]
        truth = min(f2.labels.bunches, key=lambda b: np.linalg.norm(b.kpts3d["P3"] - p3))
        best = min(res.detections, key=lambda d: np.linalg.norm(d.kpts3d.get("P3", d.bbox3d[:3]) - truth.kpts3d["P3"]),
                   default=None)
        if best is None or "P3" not in best.kpts3d or np.linalg.norm(best.kpts3d["P3"] - truth.kpts3d["P3"]) > 0.04:
            continue
        found += 1
        e = [float(np.linalg.norm(best.kpts3d[k] - truth.kpts3d[k])) for k in ("P3", "P4") if k in best.kpts3d]
        rows.append((best.method3d.get("P3", "?"), float(truth.kpts3d["P3"][2]), float(np.mean(e)),
                     float(max(best.sigma3d.get("P3", np.nan), best.sigma3d.get("P4", np.nan)))))
        fk = [k for k in best.kpts3d if k in FRUIT_NAMES and best.method3d.get(k) in MEASURED_3D]
        tk = [k for k in truth.kpts3d if k in FRUIT_NAMES]
        if fk and tk:
            d = np.linalg.norm(np.array([best.kpts3d[k] for k in fk])[:, None] - np.array([truth.kpts3d[k] for k in tk])[None], axis=2)
            for i, j in zip(*min_cost_assignment(d), strict=True):
                fruit_rows.append((best.method3d[fk[i]], float(best.kpts3d[fk[i]][2]), float(d[i, j]),
                                   float(best.sigma3d.get(fk[i], np.nan))))
    print(f"{looks} look frames, target found (P3 within 4 cm) in {found}")
    for what, table in (("P3", rows), ("fruit", fruit_rows)):
        print(f"\n| {what} by | range m | n | median mm | p68 mm | p90 mm | sigma3d today mm |\n|---|---|---|---|---|---|---|")
        for m in sorted({r[0] for r in table}):
            for lo, hi in ((0.0, 0.3), (0.3, 0.5), (0.0, 0.5)):
                v = [r for r in table if r[0] == m and lo <= r[1] < hi]
                if v:
                    err = np.array([r[2] for r in v]) * 1e3
                    print(f"| {m} | {lo:.1f}-{hi:.1f} | {len(v)} | {np.median(err):.1f} | {np.percentile(err, 68):.1f} | "
                          f"{np.percentile(err, 90):.1f} | {1e3 * np.nanmedian([r[3] for r in v]):.1f} |")


if __name__ == "__main__":
    main()
