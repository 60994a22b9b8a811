"""One simulated pick: generate a plant, render it, plan from the frame exactly as `harvest plan`
does, and verify against the exact ground truth. Never raises: a crash becomes an 'error' row.
"""

from __future__ import annotations

import os
import time
import traceback
from dataclasses import replace
from typing import Any

import numpy as np

from harvest.geometry import closest_on_segment
from harvest.types import SceneGeometry

FAILURES = ("no_detection", "wrong_target", "ik", "planner", "collision", "limits", "missed_cut", "error")
"""The failure taxonomy of a simulated pick (``none`` when it succeeded)."""

_STATUS_FAILURE = {
    "no_detection": "no_detection",
    "no_cut_pose": "ik",
    "ik_failed": "ik",
    "start_invalid": "planner",
    "planner_failed": "planner",
    "timing_failed": "planner",
    "validation_failed": "collision",
}
SOFT_PARTS = ("leaf",)
"""Parts the arm may push aside: contact is recorded (``leaf_contact``) but is no failure."""
CUT_CAPTURE = 0.010
"""The cutter closes on the true peduncle when its TCP at the cut is within this of the true
P3-P4 segment: the open jaws (30 mm apart, 40 mm deep) capture a 4 mm peduncle that far off
centre. From frames, perception error decides this; from labels the planner's 5 mm holds [m]."""
WRONG_TARGET_DIST = 0.04
"""A chosen detection whose P3 is farther than this from every true P3 names no real bunch [m]."""


def error_row(seed: int, robot: str, reason: str, **extra: Any) -> dict[str, Any]:
    """The row of a scene that crashed, or whose worker died: failure 'error' with the reason."""
    return {"seed": seed, "robot": robot, "status": "error", "failure": "error", "reason": reason, **extra}


def run_scene(seed: int, robot_name: str, use_labels: bool = False, method: str | None = None,
              split: str = "all", views: int = 1, attempt: int = 1) -> dict[str, Any]:
    """One simulated pick on the generator's scene ``seed`` of ``split``; ``views`` 2 takes a
    second, closer look with a wrist camera first (harvest.sim.second_look). Never raises: a
    crash becomes an 'error' row.

    ``row["worker"]`` says where it ran: the process id and the attempt (1, or 2 for a scene
    rerun alone after its worker died). Like ``timings_ms`` it is run metadata, not a result:
    the same seed gives the same row apart from these two."""
    try:
        row = _run_scene(seed, robot_name, use_labels, method, split, views)
    except Exception as e:  # a scene that raises must not stop the batch
        row = error_row(seed, robot_name, f"{type(e).__name__}: {e}", traceback=traceback.format_exc(limit=4))
    row["worker"] = {"pid": os.getpid(), "attempt": attempt}
    return row


def _second_look(robot, plant, frame, plan, cfg, seed: int):
    """(LookPose, second frame) for ``plan``'s target, or the reason there is none."""
    from harvest.motion.collision_shapes import skeleton_primitives
    from harvest.motion.motion import load_motion_config, planning_scene
    from harvest.pick.pipeline import cloud_points, is_complete, rank_targets, skeleton_of
    from harvest.scene.render import render_frame
    from harvest.scene.render_config import load_render_config
    from harvest.sim.second_look import plan_look, wrist_intrinsics, wrist_render_config

    mcfg = load_motion_config()
    dets = plan.detections
    sks = [skeleton_of(d, frame.T_base_camera, cfg) for d in dets]
    complete = [i for i, sk in enumerate(sks) if is_complete(sk)]
    order = rank_targets(dets, sks, cfg)
    target = plan.target if plan.target in complete else next((i for i in order if i in complete), None)
    if target is None:
        return "no complete target skeleton to look at"
    csk = [sks[i] for i in complete]
    t = complete.index(target)
    pts = cloud_points(frame, sks, cfg, robot, robot.q_home, [dict(d.sigma3d) for d in dets]) if cfg.use_cloud else None
    scene, _ = planning_scene(robot, csk, t, mcfg, (), pts)
    prims = [p for b, s in enumerate(csk) for p in skeleton_primitives(s, b, 0.0, mcfg.stem_extension)]
    occluders = [p for p in prims if not (p.bunch == t and p.part == "peduncle")]
    look = plan_look(robot, scene, robot.q_home, csk[t].keypoints["P3"], csk[t].keypoints["P4"], occluders, mcfg)
    if isinstance(look, str):
        return look
    f2 = render_frame(plant, look.T_base_camera, wrist_intrinsics(), wrist_render_config(load_render_config()),
                      seed * 7 + 1).frame
    return look, f2


def _cut_zone_mm(plan, frame, labels) -> float | None:
    from harvest.eval.metrics import cut_zone_error

    if plan.target is None or not labels:
        return None
    det = plan.detections[plan.target]
    if "P3" not in det.kpts3d:
        return None
    d = [np.linalg.norm(b.kpts3d["P3"] - det.kpts3d["P3"]) if "P3" in b.kpts3d else np.inf for b in labels]
    return round(float(cut_zone_error(labels[int(np.argmin(d))], det)), 3)


def _run_scene(seed: int, robot_name: str, use_labels: bool, method: str | None, split: str = "all",
               views: int = 1) -> dict[str, Any]:
    from harvest.motion.robot import load_robot
    from harvest.motion.verify import verify_trajectory
    from harvest.pick.pipeline import load_pipeline_config, plan_pick
    from harvest.scene.dataset import make_scene
    from harvest.types import PlanStatus

    robot = load_robot(robot_name)
    cfg = load_pipeline_config()
    if method:
        cfg = replace(cfg, method=method)
    t0 = time.perf_counter()
    plant, rendered = make_scene(seed, split=split)
    render_ms = (time.perf_counter() - t0) * 1e3
    frame = rendered.frame
    plan = plan_pick(frame, robot, None, cfg, use_labels=use_labels)
    labels = frame.labels.bunches if frame.labels else ()
    look_row: dict[str, Any] = {}
    look_traj = None
    if views == 2 and plan.detections:
        look_row["cut_zone_mm_view1"] = _cut_zone_mm(plan, frame, labels)
        look = _second_look(robot, plant, frame, plan, cfg, seed)
        if isinstance(look, str):
            look_row["look"] = look
        else:
            lp, f2 = look
            look_traj = lp.trajectory
            look_row.update(look_visibility=round(lp.visibility, 3), look_q=[round(float(x), 5) for x in lp.q],
                            look_T_base_camera=np.round(lp.T_base_camera, 6).tolist(),
                            look_duration_s=round(look_traj.duration, 4))
            plan = plan_pick([frame, f2], robot, lp.q, cfg, use_labels=use_labels)
            look_row["cut_zone_mm_view2"] = _cut_zone_mm(plan, frame, labels)
    row: dict[str, Any] = {
        "seed": seed,
        "robot": robot_name,
        "use_labels": use_labels,
        "n_bunches": len(labels),
        "n_detections": len(plan.detections),
        "status": plan.status.value,
        "reason": plan.reason,
        "target": plan.target,
        "timings_ms": {"render": round(render_ms, 3), **{k: round(float(v), 3) for k, v in plan.timings_ms.items()}},
        "views": views,
        **look_row,
    }
    # Which true bunch did we aim at? Match the chosen detection's P3 (camera frame).
    true_idx = None
    if plan.target is not None and labels:
        p3 = plan.detections[plan.target].kpts3d.get("P3")
        if p3 is not None:
            d = [np.linalg.norm(b.kpts3d["P3"] - p3) if "P3" in b.kpts3d else np.inf for b in labels]
            true_idx = int(np.argmin(d))
            row["target_p3_error_mm"] = round(float(d[true_idx]) * 1e3, 3)
            if d[true_idx] > WRONG_TARGET_DIST:
                true_idx = None
    row["true_target"] = true_idx
    if true_idx is not None:
        b = labels[true_idx]
        row["pose_class"] = plant.bunches[true_idx].pose_class
        row["occlusion"] = round(sum(v != "visible" for v in b.visibility.values()) / max(1, len(b.visibility)), 4)
    if plan.status != PlanStatus.OK:
        row["failure"] = "wrong_target" if plan.target is not None and true_idx is None else _STATUS_FAILURE.get(plan.status.value, "planner")
        return row
    assert plan.motion is not None and plan.motion.trajectory is not None and plan.motion.cut is not None
    traj = plan.motion.trajectory
    # Leaves are pushed aside, not avoided at all costs: touching one is recorded, not a failure.
    rigid = SceneGeometry(tuple(p for p in plant.scene.primitives if p.part not in SOFT_PARTS))
    if true_idx is None:
        # aimed at no true bunch: the robot would still execute it, so it must touch nothing rigid
        # (a contact is a collision, worse than a wrong target)
        rep = verify_trajectory(robot, traj, rigid, -10**6, None, q_start=plan.q_start)
        row["wrong_target"] = True
        row["collisions"] = list(rep.collisions)
        row["failure"] = "collision" if "collision" in rep.failures or "self_collision" in rep.failures else "wrong_target"
        return row
    truth = plant.bunches[true_idx].keypoints
    cut_true = closest_on_segment(plan.motion.cut.point, truth["P3"], truth["P4"])
    leaves = SceneGeometry(tuple(p for p in plant.scene.primitives if p.part in SOFT_PARTS))
    rep = verify_trajectory(robot, traj, rigid, true_idx, cut_true, q_start=plan.q_start)
    if look_traj is not None:  # the whole executed motion: the look move touches nothing at all
        look_rep = verify_trajectory(robot, look_traj, rigid, -10**6, None, q_start=robot.q_home)
        row["look_verify_failures"] = list(look_rep.failures)
        if not look_rep.ok:
            rep = replace(rep, ok=False, failures=tuple(rep.failures) + tuple(look_rep.failures),
                          collisions=tuple(rep.collisions) + tuple(look_rep.collisions))
    leaf = verify_trajectory(robot, traj, leaves, true_idx, None) if leaves.primitives else None
    row["leaf_contact"] = bool(leaf is not None and "collision" in leaf.failures)
    row.update(
        duration_s=round(traj.duration, 4),
        path_length_rad=round(float(np.abs(np.diff(traj.q, axis=0)).sum()), 4),
        cut_error_mm=round(float(rep.cut_error) * 1e3, 3),
        min_distance_mm=round(float(rep.min_distance) * 1e3, 3),
    )
    failures = [f for f in rep.failures if f != "missed_cut"]
    if rep.cut_error > CUT_CAPTURE:
        failures.append("missed_cut")
    row["verify_failures"] = failures
    row["collisions"] = list(rep.collisions)
    if not failures:
        row["failure"] = "none"
    else:
        order = ("collision", "self_collision", "limits", "velocity", "acceleration", "missed_cut")
        first = next((f for f in order if f in failures), failures[0])
        row["failure"] = {"self_collision": "collision", "velocity": "limits", "acceleration": "limits"}.get(first, first)
    return row
