"""Read and validate plan.json for the viewer (format: README "Formats", plan.json).

Only what the viewer draws is parsed; unknown fields (``attempts``, ``info``, ...) are ignored.
Invalid input raises :class:`HarvestError` naming the file and the field.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from harvest.errors import HarvestError
from harvest.io.frame import bunch_from_json, primitives_from_json, read_json, rigid_transform
from harvest.types import CameraIntrinsics, CutPose, Detection, PlanStatus, Primitive, Trajectory

PLAN_VERSION = 1
REQUIRED = ("version", "status", "urdf", "joint_names", "flange_frame", "T_world_base", "T_base_camera",
            "q_start", "trajectory", "cut", "detections", "obstacles")


@dataclass(frozen=True)
class PlanFile:
    """A plan.json as the viewer needs it. Poses are (4, 4) in the robot base frame."""

    path: Path
    status: PlanStatus
    reason: str
    robot: str
    urdf: str
    """Relative to example-robot-data's robots/ folder, inside the project, or absolute."""
    joint_names: tuple[str, ...]
    locked_joints: Mapping[str, float]
    """URDF joint -> fixed value [rad or m]."""
    flange_frame: str
    T_flange_tcp: np.ndarray
    T_world_base: np.ndarray
    T_base_camera: np.ndarray
    q_start: np.ndarray
    """(n,) [rad], ordered as joint_names."""
    trajectory: Trajectory | None
    cut: CutPose | None
    detections: tuple[Detection, ...]
    """Camera frame, as in detections.json."""
    target_index: int | None
    """Index into detections of the chosen bunch."""
    obstacles: tuple[Primitive, ...]
    tcp_geometry: tuple[Primitive, ...] = ()
    """Cutter primitives; their T_base_prim is T_flange_prim."""
    frame_dir: str | None = None
    cameras: tuple[tuple[str | None, np.ndarray], ...] = ()
    """(frame_dir, T_base_camera) of every frame planned from (multi-view plans)."""
    timings_ms: Mapping[str, float] = field(default_factory=dict)
    look_camera: tuple[np.ndarray, CameraIntrinsics] | None = None
    """A look plan's wrist camera: T_base_camera at look.q and its intrinsics."""
    look_target: tuple[np.ndarray, np.ndarray] | None = None
    """A look plan's predicted P3, P4 (base frame)."""


class _Reader:
    def __init__(self, path: Path):
        self.src = str(path)

    def fail(self, fld: str, msg: str) -> HarvestError:
        return HarvestError(msg, source=self.src, field=fld)

    def number(self, v: Any, fld: str) -> float:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise self.fail(fld, f"must be a finite number, got {v!r}")
        return float(v)

    def array(self, v: Any, fld: str, shape: tuple[int | None, ...]) -> np.ndarray:
        try:
            a = np.asarray(v, dtype=float)
        except (TypeError, ValueError):
            raise self.fail(fld, f"must be a numeric array of shape {_fmt(shape)}") from None
        if a.ndim != len(shape) or any(s is not None and s != n for s, n in zip(shape, a.shape)):
            raise self.fail(fld, f"must have shape {_fmt(shape)}, got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise self.fail(fld, "must be finite (no NaN or inf)")
        return a

    def string(self, v: Any, fld: str) -> str:
        if not isinstance(v, str) or not v:
            raise self.fail(fld, f"must be a non-empty string, got {v!r}")
        return v

    def primitives(self, v: Any, fld: str) -> tuple[Primitive, ...]:
        # the frame codec's parser; plan primitives may carry any part name (the cutter's 'tool')
        return primitives_from_json(v, self.src, fld, parts=None, default_name=fld)

    def trajectory(self, v: Any, names: tuple[str, ...]) -> Trajectory | None:
        if v is None:
            return None
        if not isinstance(v, Mapping):
            raise self.fail("trajectory", "must be null or an object with dt, t, q, qd, qdd")
        n = len(names)
        dt = self.number(v.get("dt"), "trajectory.dt")
        if dt <= 0:
            raise self.fail("trajectory.dt", f"must be > 0, got {dt}")
        t = self.array(v.get("t"), "trajectory.t", (None,))
        if len(t) == 0 or np.any(np.diff(t) <= 0):
            raise self.fail("trajectory.t", "must be a non-empty, strictly increasing list of times [s]")
        arrays = {k: self.array(v.get(k), f"trajectory.{k}", (len(t), n)) for k in ("q", "qd", "qdd")}
        return Trajectory(names, dt, t, arrays["q"], arrays["qd"], arrays["qdd"])

    def cut(self, v: Any) -> CutPose | None:
        if v is None:
            return None
        if not isinstance(v, Mapping):
            raise self.fail("cut", "must be null or an object with point, T_base_tcp, T_base_precut, approach")
        tcp = rigid_transform(v.get("T_base_tcp"), self.src, "cut.T_base_tcp")
        pre = v.get("T_base_precut")
        return CutPose(
            point=self.array(v.get("point"), "cut.point", (3,)),
            T_base_tcp=tcp,
            T_base_precut=tcp if pre is None else rigid_transform(pre, self.src, "cut.T_base_precut"),
            approach=self.array(v.get("approach", tcp[:3, 2].tolist()), "cut.approach", (3,)),
        )


def _fmt(shape: tuple[int | None, ...]) -> str:
    return "(" + ", ".join("N" if s is None else str(s) for s in shape) + ")"


def read_plan(path: str | Path) -> PlanFile:
    """Read and validate ``plan.json``."""
    path = Path(path)
    data = read_json(path)
    r = _Reader(path)
    if not isinstance(data, Mapping):
        raise r.fail("", "must be a JSON object (a plan written by `harvest plan`)")
    for key in REQUIRED:
        if key not in data:
            raise r.fail(key, f"missing (required: {', '.join(REQUIRED)})")
    if data["version"] != PLAN_VERSION:
        raise r.fail("version", f"unsupported version {data['version']!r} (this viewer reads {PLAN_VERSION})")
    valid = [s.value for s in PlanStatus]
    if data["status"] not in valid:
        raise r.fail("status", f"{data['status']!r} is not valid (valid: {', '.join(valid)})")
    names = data["joint_names"]
    if not isinstance(names, list) or not names or not all(isinstance(n, str) for n in names):
        raise r.fail("joint_names", "must be a non-empty list of URDF joint names")
    names_t = tuple(names)
    locked = data.get("locked_joints") or {}
    if not isinstance(locked, Mapping):
        raise r.fail("locked_joints", "must be an object mapping joint name -> value")
    dets = data["detections"]
    if not isinstance(dets, list):
        raise r.fail("detections", "must be a list of detections (camera frame)")
    detections = tuple(bunch_from_json(d, r.src, f"detections[{i}]", detection=True) for i, d in enumerate(dets))
    target_index = None
    target = data.get("target")
    if target is not None:
        if not isinstance(target, Mapping):
            raise r.fail("target", "must be null or a detection object with 'index'")
        idx = target.get("index")
        if isinstance(idx, bool) or not isinstance(idx, int) or not 0 <= idx < len(detections):
            raise r.fail("target.index", f"must be an index into detections (0..{len(detections) - 1}), got {idx!r}")
        target_index = idx
    timings = data.get("timings_ms") or {}
    if not isinstance(timings, Mapping):
        raise r.fail("timings_ms", "must be an object mapping stage -> [ms]")
    frame_dir = data.get("frame_dir")
    if frame_dir is not None and not isinstance(frame_dir, str):
        raise r.fail("frame_dir", f"must be null or a path string, got {frame_dir!r}")
    cams = data.get("cameras") or []
    if not isinstance(cams, list):
        raise r.fail("cameras", "must be a list of {frame_dir, T_base_camera}")
    cameras = []
    for i, c in enumerate(cams):
        if not isinstance(c, Mapping) or "T_base_camera" not in c:
            raise r.fail(f"cameras[{i}]", "must be an object with T_base_camera (and frame_dir)")
        fd = c.get("frame_dir")
        if fd is not None and not isinstance(fd, str):
            raise r.fail(f"cameras[{i}].frame_dir", f"must be null or a path string, got {fd!r}")
        cameras.append((fd, rigid_transform(c["T_base_camera"], r.src, f"cameras[{i}].T_base_camera")))
    look_camera = look_target = None
    lk = data.get("look")
    if lk is not None:
        if not isinstance(lk, Mapping) or not isinstance(lk.get("camera"), Mapping) or not isinstance(lk.get("target"), Mapping):
            raise r.fail("look", "must be null or an object with T_base_camera, camera and target")
        c = lk["camera"]
        cam = CameraIntrinsics(int(r.number(c.get("width"), "look.camera.width")), int(r.number(c.get("height"), "look.camera.height")),
                               r.number(c.get("fx"), "look.camera.fx"), r.number(c.get("fy"), "look.camera.fy"),
                               r.number(c.get("cx"), "look.camera.cx"), r.number(c.get("cy"), "look.camera.cy"))
        look_camera = (rigid_transform(lk.get("T_base_camera"), r.src, "look.T_base_camera"), cam)
        look_target = (r.array(lk["target"].get("P3"), "look.target.P3", (3,)), r.array(lk["target"].get("P4"), "look.target.P4", (3,)))
    return PlanFile(
        path=path,
        status=PlanStatus(data["status"]),
        reason=str(data.get("reason", "")),
        robot=str(data.get("robot", "")),
        urdf=r.string(data["urdf"], "urdf"),
        joint_names=names_t,
        locked_joints={r.string(k, "locked_joints"): r.number(v, f"locked_joints.{k}") for k, v in locked.items()},
        flange_frame=r.string(data["flange_frame"], "flange_frame"),
        T_flange_tcp=rigid_transform(data.get("T_flange_tcp", np.eye(4).tolist()), r.src, "T_flange_tcp"),
        T_world_base=rigid_transform(data["T_world_base"], r.src, "T_world_base"),
        T_base_camera=rigid_transform(data["T_base_camera"], r.src, "T_base_camera"),
        q_start=r.array(data["q_start"], "q_start", (len(names_t),)),
        trajectory=r.trajectory(data["trajectory"], names_t),
        cut=r.cut(data["cut"]),
        detections=detections,  # type: ignore[arg-type]
        target_index=target_index,
        obstacles=r.primitives(data["obstacles"], "obstacles"),
        tcp_geometry=r.primitives(data.get("tcp_geometry") or [], "tcp_geometry"),
        frame_dir=frame_dir,
        cameras=tuple(cameras),
        timings_ms={str(k): r.number(v, f"timings_ms.{k}") for k, v in timings.items()},
        look_camera=look_camera,
        look_target=look_target,
    )
