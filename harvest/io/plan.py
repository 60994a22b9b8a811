"""plan.json: the serialised PickPlan (format in README "Formats")."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from harvest.io.frame import bunch_to_json, scene_to_json, write_json
from harvest.types import PickPlan, Primitive, SceneGeometry

PLAN_VERSION = 1


def _r(x: Any, nd: int = 9) -> Any:
    """Round floats so that plan.json is byte-stable across platforms' last-bit noise."""
    return np.round(np.asarray(x, dtype=float), nd).tolist()


def tool_primitives(robot: Any) -> tuple[Primitive, ...]:
    """The cutter's collision primitives and the wrist camera's housing, in the flange frame."""
    out = [Primitive(c.name, c.kind, robot.T_flange_tcp @ c.pose.matrix(), tuple(c.size), "tool")
           for c in robot.config.cutter]
    cam = robot.config.wrist_camera
    if cam is not None:
        out.append(Primitive("wrist_camera", "box", cam.mount.matrix() @ cam.body_pose.matrix(), tuple(cam.body_size),
                             "camera"))
    return tuple(out)


def plan_to_json(plan: PickPlan, robot: Any) -> dict[str, Any]:
    m = plan.motion
    traj = m.trajectory if m is not None else None
    cut = m.cut if m is not None else None
    out: dict[str, Any] = {
        "version": PLAN_VERSION,
        "status": plan.status.value,
        "reason": plan.reason,
        "robot": robot.name,
        "urdf": robot.urdf_relpath,
        "srdf": robot.config.srdf,
        "joint_names": list(robot.joint_names),
        "locked_joints": {k: float(v) for k, v in robot.locked_joints.items()},
        "flange_frame": robot.flange_frame,
        "T_flange_tcp": _r(robot.T_flange_tcp),
        "tcp_geometry": scene_to_json(SceneGeometry(tool_primitives(robot)))["primitives"],
        "T_world_base": _r(robot.T_world_base),
        "T_base_camera": _r(plan.T_base_camera),
        "frame_dir": None if plan.frame_dir is None else str(plan.frame_dir),
        "frames": [None if d is None else str(d) for d in (plan.frame_dirs or (plan.frame_dir,))],
        "cameras": [{"frame_dir": None if d is None else str(d), "T_base_camera": _r(T)}
                    for d, T in zip(plan.frame_dirs, plan.camera_poses)],
        "q_start": _r(plan.q_start),
        "trajectory": None
        if traj is None
        else {
            "dt": float(traj.dt),
            "t": _r(traj.t),
            "q": _r(traj.q),
            "qd": _r(traj.qd),
            "qdd": _r(traj.qdd),
        },
        "cut": None
        if cut is None
        else {
            "point": _r(cut.point),
            "T_base_tcp": _r(cut.T_base_tcp),
            "T_base_precut": _r(cut.T_base_precut),
            "approach": _r(cut.approach),
        },
        "target": None
        if plan.target is None
        else {"index": plan.target, **bunch_to_json(plan.detections[plan.target])},
        "detections": [bunch_to_json(d) for d in plan.detections],
        "obstacles": scene_to_json(SceneGeometry(plan.obstacles))["primitives"],
        "attempts": list(plan.attempts),
        "timings_ms": {k: round(float(v), 3) for k, v in plan.timings_ms.items()},
        "info": {} if m is None else {k: v for k, v in m.info.items()},
        "look": None if plan.look is None else look_to_json(plan.look),
    }
    return out


def look_to_json(look: Any) -> dict[str, Any]:
    """plan.json ``look`` (status ``look``): where to capture the close frame from."""
    return {
        "index": int(look.index),
        "q": _r(look.q),
        "T_flange_camera": _r(look.T_flange_camera),
        "T_base_camera": _r(look.T_base_camera),
        "camera": {k: (float(v) if isinstance(v, float) else v) for k, v in look.camera.items()},
        "target": {k: _r(v) for k, v in look.target.items()},
        "visibility": round(float(look.visibility), 4),
        "distance": round(float(look.distance), 4),
        "duration_s": round(float(look.trajectory.duration), 4),
    }


def write_plan(path: str | Path, plan: PickPlan, robot: Any, *, timings: bool = True) -> Path:
    """Write plan.json atomically. ``timings=False`` drops wall-clock fields (byte-stable output)."""
    data = plan_to_json(plan, robot)
    if not timings:
        data["timings_ms"] = {}
        data["info"] = {k: v for k, v in data["info"].items() if not k.endswith("_ms")}
    write_json(Path(path), data)
    return Path(path)
