"""What the planner's obstacle model misses of the real stems, with and without the hidden-stem
continuations through unseen space (``harvest.pick.unseen``), and what computing it costs.

    python benchmarks/bench_unseen.py [--seeds 200000 200040] [--split heldout] [--use-labels]
                                      [--plot docs/unseen.png --plot-seed 200021]

For each generated frame (perception ``auto``, or the frame's labels) the pick scene is built
as ``plan_pick`` builds it; every true stem and support-twine axis point within 1 m of the
robot base counts as *modelled* when an obstacle holds it: a skeleton or fitted capsule or
sphere (grown by 5 mm), or a cloud voxel of the octree (the 2 cm voxel dilated by one). The
points are split by whether they lie in the far camera's picture. Printed side by side with the
baseline (``hidden_stems: false``): unmodelled points per group, and the time of the unseen
cells plus the continuations per frame (median and p95). ``--plot`` draws one frame's side
view instead: a slice along the row through the first target's cut zone.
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
    pts = np.concatenate([P._axis_samples(p) for p in plant.scene.primitives if p.part == "stem"])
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


def plot(path: str, seed: int, split: str, use_labels: bool) -> None:
    """Side view (base x right, z up) of a 8 cm thick slice along the row through the first
    stem continued through unseen space (else the first ranked target's P3): the unseen cells (in a picture, outside every picture), the far camera's
    view bounds and the aisle, the cloud, the true stems and the modelled ones."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from harvest.motion.collision import points_in_robot
    from harvest.pick.unseen import unseen_cells

    robot = load_robot("ur5")
    mcfg = load_motion_config()
    cfg = load_pipeline_config()
    plant, rf = make_scene(seed, split=split)
    frame = rf.frame
    res = P._detect(frame, "auto", None, use_labels)
    sc = P._scene([frame], res.detections, cfg, robot, robot.q_home, stem_extension=mcfg.stem_extension,
                  scene_cfg=mcfg.scene)
    order = P.rank_targets(sc.dets, sc.skeletons, cfg)
    hidden = [q for q in sc.extra if q.name.startswith("hidden")]
    if hidden:  # through a stem continued through unseen space, else the first target's cut zone
        y0 = float(hidden[0].T_base_prim[1, 3])
    else:
        y0 = float(sc.skeletons[order[0]].keypoints["P3"][1]) if order else 0.0
    s = mcfg.scene
    aisle = P._aisle_depth(frame, cfg, robot, robot.q_home)
    u = unseen_cells([frame], s.unseen_voxel, s.workspace_radius, (s.floor_z, cfg.stem_z_range[1]), cfg.cloud_min_range,
                     lambda c, r: points_in_robot(robot, robot.q_home, c, r), aisle_depth=aisle)
    half = s.unseen_voxel / 2
    fig = Figure(figsize=(8.0, 6.4), dpi=110)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    sl = np.abs(u.cells[:, 1] - y0) <= half
    for view, colour, label in ((True, "#9a9a9a", "unseen, behind what the camera saw"),
                                (False, "#dcdcdc", "unseen, outside the picture")):
        c = u.cells[sl & (u.in_view == view)]
        ax.scatter(c[:, 0], c[:, 2], marker="s", s=22, c=colour, linewidths=0, label=label)
    T = np.asarray(frame.T_base_camera, float)
    cam = frame.camera
    o = T[:3, 3]
    for v in (0.0, cam.height):  # the picture's top and bottom rays in this plane
        d = T[:3, :3] @ np.array([0.0, (v - cam.cy) / cam.fy, 1.0])
        ax.plot([o[0], o[0] + 1.4 * d[0]], [o[2], o[2] + 1.4 * d[2]], color="#4477aa", lw=1)
    n = np.array([T[0, 2], T[2, 2]]) / max(float(np.hypot(T[0, 2], T[2, 2])), 1e-9)  # the optical axis in this plane
    a0 = np.array([o[0], o[2]]) + aisle * n
    along = np.array([-n[1], n[0]])
    ends = np.stack([a0 - 2.0 * along, a0 + 2.0 * along])
    ax.plot(ends[:, 0], ends[:, 1], "--", color="#4477aa", lw=1, label="the aisle ends: the nearest surface measured")
    ax.plot(o[0], o[2], "^", color="#4477aa", ms=9, label="far camera")
    if sc.points is not None:
        p = sc.points[np.abs(sc.points[:, 1] - y0) <= 0.04]
        ax.scatter(p[:, 0], p[:, 2], s=6, c="k", label="cloud (2 cm voxels)")
    first = {"true": True, "hidden": True, "fit": True}
    for q in plant.scene.primitives:
        if q.part == "stem":
            a = P._axis_samples(q)
            m = np.abs(a[:, 1] - y0) <= 0.04
            if m.any():
                ax.plot(a[m, 0], a[m, 2], color="#228833", lw=2.5, label="true stem" if first["true"] else None)
                first["true"] = False
    for q in sc.extra:
        if q.part == "stem" and q.kind == "capsule":
            a = P._axis_samples(q)
            if (np.abs(a[:, 1] - y0) <= 0.04).any():
                key = "hidden" if q.name.startswith("hidden") else "fit"
                colour = "#ee7733" if key == "hidden" else "#66ccee"
                label = {"hidden": "hidden stem (continued through unseen space)", "fit": "stem followed (fit_stems)"}[key]
                ax.plot(a[:, 0], a[:, 2], color=colour, lw=5, alpha=0.6, solid_capstyle="round",
                        label=label if first[key] else None)
                first[key] = False
    ax.set_xlim(-0.3, 1.3)
    ax.set_ylim(s.floor_z, cfg.stem_z_range[1])
    ax.set_aspect("equal")
    ax.set_xlabel("base x [m] (towards the plants)")
    ax.set_ylabel("base z [m]")
    ax.set_title(f"held-out {seed}: a slice along the row ({'labels' if use_labels else 'auto'}, y = {y0:+.2f} m)")
    ax.legend(loc="upper left", fontsize=7, framealpha=0.9)
    fig.tight_layout()
    fig.savefig(path)
    print(f"wrote {path}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, nargs=2, default=(200000, 200040), metavar=("FIRST", "END"))
    ap.add_argument("--split", default="heldout")
    ap.add_argument("--use-labels", action="store_true")
    ap.add_argument("--plot", metavar="PNG", help="draw one frame's side view instead")
    ap.add_argument("--plot-seed", type=int, default=200021)
    args = ap.parse_args()
    warnings.filterwarnings("ignore")
    if args.plot:
        plot(args.plot, args.plot_seed, args.split, args.use_labels)
        return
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
