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

FAILURES = ("no_detection", "no_ripe_target", "wrong_target", "unripe_cut", "ik", "planner", "collision", "limits",
            "missed_cut", "error")
"""The failure taxonomy of a simulated pick (``none`` when it succeeded)."""

_STATUS_FAILURE = {
    "no_detection": "no_detection",
    "no_ripe_target": "no_ripe_target",
    "no_cut_pose": "ik",
    "ik_failed": "ik",
    "out_of_reach": "ik",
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
RIPE = 0.5
"""A truss this ripe or riper (half-way from green to red) may be cut; cutting a greener one is
the failure 'unripe_cut', however clean the motion (the scorer's rule, stricter than none)."""
WRONG_TARGET_DIST = 0.04
"""A chosen detection whose P3 is farther than this from every true P3 names no real bunch [m]."""


def _in_view(b) -> bool:
    """A truss a pick could be asked for: its cut zone and at least 6 keypoints in view."""
    return b.visibility.get("P3") != "out_of_view" and sum(v != "out_of_view" for v in b.visibility.values()) >= 6


def error_row(seed: int, robot: str, reason: str, **extra: Any) -> dict[str, Any]:
    """The row of a scene that crashed, or whose worker died: failure 'error' with the reason."""
    return {"seed": seed, "robot": robot, "status": "error", "failure": "error", "reason": reason, **extra}


# 9 parameters: the public entry point of one simulated pick: one argument per `harvest simulate` option
def run_scene(seed: int, robot_name: str, use_labels: bool = False, method: str | None = None,
              split: str = "all", looks: int = 2, attempt: int = 1, look_mode: str = "auto",
              rail: bool = False) -> dict[str, Any]:
    """One simulated pick on the generator's scene ``seed`` of ``split``, run through the look,
    then cut protocol with at most ``looks`` looks (0: plan from the far frame alone; ``look_mode``
    auto | always as ``harvest plan --look``). With ``rail``, a pick that answers ``out_of_reach``
    with a rail shift moves the platform by it (the plant moves by minus the shift, the far
    camera rides along), renders the far frame again and picks once more, up to ``RAIL_MOVES``
    moves (``rail_moves``, their sum ``rail_moved``); the row keeps the fixed-base answer in
    ``fixed_base``. Never raises: a crash becomes an 'error' row.

    ``row["worker"]`` says where it ran: the process id and the attempt (1, or 2 for a scene
    rerun alone after its worker died). Like ``timings_ms`` it is run metadata, not a result:
    the same seed gives the same row apart from these two."""
    try:
        row = _run_scene(seed, robot_name, use_labels, method, split, looks, look_mode, rail)
    except Exception as e:  # a scene that raises must not stop the batch
        row = error_row(seed, robot_name, f"{type(e).__name__}: {e}", traceback=traceback.format_exc(limit=4))
    row["worker"] = {"pid": os.getpid(), "attempt": attempt}
    return row


def _cut_zone_mm(plan, frame, labels) -> float | None:
    from harvest.eval.metrics import cut_zone_error

    if plan.target is None or not labels:
        return None
    det = plan.detections[plan.target]
    if "P3" not in det.kpts3d:
        return None
    d = [float(np.linalg.norm(b.kpts3d["P3"] - det.kpts3d["P3"])) if "P3" in b.kpts3d else np.inf for b in labels]
    return round(float(cut_zone_error(labels[int(np.argmin(d))], det)), 3)


def _sim_config(method: str | None, looks: int, look_mode: str):
    from harvest.pick.pipeline import load_pipeline_config

    cfg = load_pipeline_config()
    if method:
        cfg = replace(cfg, method=method)
    return replace(cfg, look=replace(cfg.look, max_looks=looks, mode=look_mode if looks else "never"))


RAIL_MOVES = 3
"""Platform moves along the rail at most per simulated pick (``--rail``)."""


# 8 parameters: run_scene's arguments, resolved
def _run_scene(seed: int, robot_name: str, use_labels: bool, method: str | None, split: str = "all",
               looks: int = 2, look_mode: str = "auto", rail: bool = False) -> dict[str, Any]:
    from harvest.motion.motion_config import load_motion_config
    from harvest.motion.robot import load_robot
    from harvest.scene.dataset import scene_camera
    from harvest.scene.plant import shift_plant
    from harvest.scene.render import render_frame

    robot = load_robot(robot_name)
    cfg = _sim_config(method, looks, look_mode)
    t0 = time.perf_counter()
    plant, T, camera, rc = scene_camera(seed, split)
    rendered = render_frame(plant, T, camera, rc, seed)  # what make_scene renders
    render_ms = (time.perf_counter() - t0) * 1e3
    row, _ = _pick(seed, robot, cfg, use_labels, plant, rendered.frame, render_ms, seed * 7)
    first = row
    axis = np.asarray(load_motion_config().rail_axis, float)
    axis = axis / np.linalg.norm(axis)
    moves: list[float] = []
    # the platform follows each out-of-reach answer's shift, as a cell would (a pick planned
    # after a move can ask for one more: its look saw the cut zone from nearer)
    while rail and len(moves) < RAIL_MOVES and row.get("status") == "out_of_reach" and row.get("rail_shift") is not None:
        moves.append(float(row["rail_shift"]))
        plant = shift_plant(plant, -moves[-1] * axis)
        t0 = time.perf_counter()
        again = render_frame(plant, T, camera, rc, seed)
        row, _ = _pick(seed, robot, cfg, use_labels, plant, again.frame, (time.perf_counter() - t0) * 1e3, seed * 7)
    if moves:
        row["rail_moved"] = round(sum(moves), 4)
        row["rail_moves"] = moves
        row["fixed_base"] = {k: first.get(k) for k in ("status", "reason", "failure")}
    return row


# 9 parameters: one simulated pick's state, shared by run_scene and the harvest cycle
def _pick(seed: int, robot, cfg, use_labels: bool, plant, frame, render_ms: float, look_seed: int,
          picked: tuple = ()) -> tuple[dict[str, Any], int | None]:  # one scene's state, shared by a pick and a cycle
    """One pick through the protocol on ``frame`` of ``plant``, verified: (row, the true bunch
    cut or None)."""
    from harvest.motion.verify import verify_trajectory
    from harvest.pick.pipeline import plan_pick
    from harvest.sim.look_frame import render_look_frame
    from harvest.types import PlanStatus

    looks, look_mode = cfg.look.max_looks, cfg.look.mode
    robot_name = robot.name
    labels = frame.labels.bunches if frame.labels else ()
    # the protocol, exactly as `harvest plan` answers it: look -> capture at FK(look.q) -> plan again
    frames = [frame]
    q = robot.q_home
    plan = plan_pick(frames, robot, q, cfg, use_labels=use_labels, picked=picked)
    look_rows: list[dict[str, Any]] = []
    look_trajs = []
    plan_ms = [float(plan.timings_ms.get("total", 0.0))]
    while plan.status == PlanStatus.LOOK:
        lk = plan.look
        look_trajs.append((lk.trajectory, q))
        t1 = time.perf_counter()
        f2 = render_look_frame(plant, robot, lk.q, look_seed + len(frames)).frame
        render_ms += (time.perf_counter() - t1) * 1e3
        look_rows.append({"cut_zone_mm_before": _cut_zone_mm(plan, frame, labels), "visibility": round(lk.visibility, 3),
                          "distance": lk.distance, "duration_s": round(lk.trajectory.duration, 4),
                          "q": [round(float(x), 5) for x in lk.q]})
        frames.append(f2)
        q = lk.q
        plan = plan_pick(frames, robot, q, cfg, use_labels=use_labels, look_frame=True, picked=picked)
        plan_ms.append(float(plan.timings_ms.get("total", 0.0)))
    look_row: dict[str, Any] = {"looks": len(look_rows), "look_moves": look_rows,
                                "cut_zone_mm": _cut_zone_mm(plan, frame, labels)}
    # wall-clock (run metadata, in timings_ms): each look answer's planning time and the last call's
    call_ms = {f"look_call_{i + 1}": round(x, 3) for i, x in enumerate(plan_ms[:-1])} | {"final_call": round(plan_ms[-1], 3)}
    row: dict[str, Any] = {
        "seed": seed,
        "robot": robot_name,
        "use_labels": use_labels,
        "n_bunches": len(labels),
        "n_detections": len(plan.detections),
        "status": plan.status.value,
        "reason": plan.reason,
        "target": plan.target,
        "timings_ms": {"render": round(render_ms, 3), **{k: round(float(v), 3) for k, v in plan.timings_ms.items()},
                       **call_ms},
        "max_looks": looks,
        "look_mode": look_mode,
        "rail_shift": None if plan.motion is None else plan.motion.info.get("rail_shift"),
        "ripeness_true": [None if b.ripeness is None else round(float(b.ripeness), 4) for b in labels],
        "n_ripe": sum(1 for b in labels if b.ripeness is not None and b.ripeness >= RIPE and _in_view(b)),
        **look_row,
    }
    # Which true bunch did we aim at? Match the chosen detection's P3 (camera frame).
    true_idx = None
    if plan.target is not None and labels:
        p3 = plan.detections[plan.target].kpts3d.get("P3")
        if p3 is not None:
            d = [float(np.linalg.norm(b.kpts3d["P3"] - p3)) if "P3" in b.kpts3d else np.inf for b in labels]
            true_idx = int(np.argmin(d))
            row["target_p3_error_mm"] = round(float(d[true_idx]) * 1e3, 3)
            if d[true_idx] > WRONG_TARGET_DIST:
                true_idx = None
    row["true_target"] = true_idx
    if plan.target is not None:
        r = plan.detections[plan.target].ripeness
        row["target_ripeness_est"] = None if r is None else round(float(r), 4)
    if true_idx is not None:
        b = labels[true_idx]
        row["target_ripeness"] = round(float(plant.bunches[true_idx].ripeness), 4)
        row["pose_class"] = plant.bunches[true_idx].pose_class
        row["occlusion"] = round(sum(v != "visible" for v in b.visibility.values()) / max(1, len(b.visibility)), 4)
    # a look move was executed whatever came after it: it must touch nothing rigid
    rigid = SceneGeometry(tuple(p for p in plant.scene.primitives if p.part not in SOFT_PARTS))
    look_bad: list[str] = []
    for lt, q_from in look_trajs:
        look_rep = verify_trajectory(robot, lt, rigid, -10**6, None, q_start=q_from, distance_samples=0)  # contacts only
        if "collision" in look_rep.failures or "self_collision" in look_rep.failures:
            look_bad.extend(f"look:{c}" for c in look_rep.collisions)
    row["look_collisions"] = look_bad
    if plan.status != PlanStatus.OK and look_bad:
        row["failure"] = "collision"
        row["collisions"] = look_bad
        return row, None
    if plan.status != PlanStatus.OK:
        row["failure"] = "wrong_target" if plan.target is not None and true_idx is None else _STATUS_FAILURE.get(plan.status.value, "planner")
        return row, None
    assert plan.motion is not None and plan.motion.trajectory is not None and plan.motion.cut is not None
    traj = plan.motion.trajectory
    # Leaves are pushed aside, not avoided at all costs: touching one is recorded, not a failure.
    if true_idx is None:
        # aimed at no true bunch: the robot would still execute it, so it must touch nothing rigid
        # (a contact is a collision, worse than a wrong target)
        rep = verify_trajectory(robot, traj, rigid, -10**6, None, q_start=plan.q_start, distance_samples=0)
        row["wrong_target"] = True
        row["collisions"] = list(rep.collisions) + look_bad
        if look_bad:
            rep = replace(rep, failures=tuple(rep.failures) + ("collision",))
        row["failure"] = "collision" if "collision" in rep.failures or "self_collision" in rep.failures else "wrong_target"
        return row, None
    truth = plant.bunches[true_idx].keypoints
    cut_true = closest_on_segment(plan.motion.cut.point, truth["P3"], truth["P4"])
    leaves = SceneGeometry(tuple(p for p in plant.scene.primitives if p.part in SOFT_PARTS))
    from harvest.motion.motion_config import load_motion_config

    brush = load_motion_config().pedicel_brush_diameter
    rep = verify_trajectory(robot, traj, rigid, true_idx, cut_true, q_start=plan.q_start, brush_diameter=brush)
    if look_bad:  # the whole executed motion: the look moves touch nothing at all
        rep = replace(rep, ok=False, failures=tuple(rep.failures) + ("collision",), collisions=tuple(rep.collisions) + tuple(look_bad))
    leaf = verify_trajectory(robot, traj, leaves, true_idx, None, distance_samples=0) if leaves.primitives else None
    row["leaf_contact"] = bool(leaf is not None and "collision" in leaf.failures)
    # the pedicel rule: the tool's back may brush the target's thin stalks (recorded, no failure)
    stalks = SceneGeometry(tuple(p for p in rigid.primitives if p.bunch == true_idx and p.part == "subpeduncle"))
    brushed = verify_trajectory(robot, traj, stalks, true_idx, None, distance_samples=0) if brush > 0 and stalks.primitives else None
    row["pedicel_brush"] = bool(brushed is not None and "collision" in brushed.failures)
    row.update(
        duration_s=round(traj.duration, 4),
        cycle_s=round(traj.duration + sum(lt.duration for lt, _ in look_trajs), 4),
        path_length_rad=round(float(np.abs(np.diff(traj.q, axis=0)).sum()), 4),
        cut_error_mm=round(float(rep.cut_error) * 1e3, 3),
        min_distance_mm=round(float(rep.min_distance) * 1e3, 3),
    )
    failures = [f for f in rep.failures if f != "missed_cut"]
    if rep.cut_error > CUT_CAPTURE:
        failures.append("missed_cut")
    row["verify_failures"] = failures
    row["collisions"] = list(rep.collisions)
    if not failures and plant.bunches[true_idx].ripeness < RIPE:
        row["failure"] = "unripe_cut"
    elif not failures:
        row["failure"] = "none"
    else:
        order = ("collision", "self_collision", "limits", "velocity", "acceleration", "missed_cut")
        first = next((f for f in order if f in failures), failures[0])
        row["failure"] = {"self_collision": "collision", "velocity": "limits", "acceleration": "limits"}.get(first, first)
    return row, (true_idx if row["failure"] in ("none", "unripe_cut") else None)


# 8 parameters: the public entry point of a harvest cycle: one argument per `harvest simulate --cycle` option
def run_cycle(seed: int, robot_name: str, use_labels: bool = False, method: str | None = None,
              split: str = "all", looks: int = 2, look_mode: str = "auto", max_picks: int = 12) -> dict[str, Any]:
    """A harvest cycle on scene ``seed``: pick every ripe truss in turn, each from a new frame of
    the plant as it is now (cut trusses removed, same camera), with the cycle's memory of what
    was cut; stop at the first answer that is not a cut. Never raises (an 'error' row)."""
    try:
        return _run_cycle(seed, robot_name, use_labels, method, split, looks, look_mode, max_picks)
    except Exception as e:  # a scene that raises must not stop the batch
        return error_row(seed, robot_name, f"{type(e).__name__}: {e}", traceback=traceback.format_exc(limit=4), cycle=True)


# 8 parameters: run_cycle's arguments, resolved
def _run_cycle(seed: int, robot_name: str, use_labels: bool, method: str | None, split: str, looks: int,
               look_mode: str, max_picks: int) -> dict[str, Any]:
    from harvest.motion.robot import load_robot
    from harvest.scene.dataset import scene_camera
    from harvest.scene.plant import remove_bunch
    from harvest.scene.render import render_frame

    robot = load_robot(robot_name)
    cfg = _sim_config(method, looks, look_mode)
    plant, T, camera, rc = scene_camera(seed, split)
    ripe0 = [b.ripeness >= RIPE for b in plant.bunches]
    t0 = time.perf_counter()
    first = render_frame(plant, T, camera, rc, seed).frame
    render_ms = (time.perf_counter() - t0) * 1e3
    in_view = [_in_view(b) for b in (first.labels.bunches if first.labels is not None else ())]
    reach = [float(np.linalg.norm(b.keypoints["P3"])) <= cfg.reach for b in plant.bunches]
    alive = list(range(len(plant.bunches)))  # current bunch index -> original index
    picked: list[np.ndarray] = []
    steps, cut_orig = [], []
    frame = first
    for k in range(max_picks):
        row, cut = _pick(seed, robot, cfg, use_labels, plant, frame, render_ms, seed * 7 + 100 * k, tuple(picked))
        steps.append(row)
        if cut is None:
            break
        cut_orig.append(alive[cut])
        picked.append(plant.bunches[cut].keypoints["P3"].copy())
        plant = remove_bunch(plant, cut)
        alive.pop(cut)
        t0 = time.perf_counter()
        frame = render_frame(plant, T, camera, rc, seed + 7919 * (k + 1)).frame
        render_ms = (time.perf_counter() - t0) * 1e3
    ripe_present = [i for i, r in enumerate(ripe0) if r and in_view[i] and reach[i]]
    contacts = sum(1 for r in steps if r.get("failure") == "collision")
    unripe = sum(1 for i in cut_orig if not ripe0[i])
    complete = all(i in cut_orig for i in ripe_present)
    return {
        "seed": seed, "robot": robot_name, "cycle": True, "use_labels": use_labels,
        "ripe_present": len(ripe_present),
        "ripe_picked": sum(1 for i in cut_orig if i in ripe_present),
        "unripe_cut": unripe,
        "cut": cut_orig,
        "contacts": contacts,
        "cycle_s": round(sum(r.get("cycle_s", 0.0) for r in steps), 4),
        "end": {"status": steps[-1]["status"], "failure": steps[-1].get("failure"), "reason": steps[-1]["reason"]},
        "steps": steps,
        # a cycle succeeds when every ripe truss within reach was cut, nothing unripe, no contact
        "failure": "none" if complete and not unripe and not contacts else steps[-1].get("failure", "error"),
        "status": steps[-1]["status"],
        "reason": steps[-1]["reason"],
    }
