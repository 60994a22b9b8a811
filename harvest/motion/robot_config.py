"""The robot YAML (robots/<name>.yaml) as a typed, validated frozen dataclass.

Everything IK, planning and timing need lives in one file per robot: URDF/SRDF inside
example-robot-data, joint names and locked joints, flange and TCP frames, the cutter's
collision geometry, the home configuration and the joint limits.
"""

from __future__ import annotations

import importlib.metadata
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from harvest.config import ROBOTS_DIR, load_config
from harvest.errors import ConfigError

CUTTER_KINDS: dict[str, int] = {"sphere": 1, "capsule": 2, "cylinder": 2, "box": 3}
"""Cutter primitive kind -> number of ``size`` entries (as in harvest.types.Primitive)."""


@dataclass(frozen=True)
class PoseConfig:
    """A rigid transform as translation + roll/pitch/yaw (extrinsic x-y-z, as URDF)."""

    xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """[m]"""
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """[rad]"""

    def matrix(self) -> np.ndarray:
        """(4, 4) homogeneous matrix."""
        r, p, y = self.rpy
        cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
        T = np.eye(4)
        T[:3, :3] = [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
        T[:3, 3] = self.xyz
        return T


@dataclass(frozen=True)
class CutterPrimitive:
    """One collision primitive of the cutter, rigidly attached to the flange.

    Its pose is given in the TCP frame (x along the peduncle at the cut, y across the open
    jaws, z along the approach), which is how cutters are drawn.
    """

    name: str
    kind: str
    """'sphere' (r), 'capsule' (r, length), 'cylinder' (r, length) along z, or 'box' (x, y, z)."""
    size: tuple[float, ...]
    """[m] full box sides; capsule/cylinder length is the straight part."""
    pose: PoseConfig = field(default_factory=PoseConfig)
    """T_tcp_primitive."""

    def validate(self) -> None:
        if self.kind not in CUTTER_KINDS:
            raise ConfigError(f"unknown kind {self.kind!r} (valid: {', '.join(CUTTER_KINDS)})", field="cutter.kind")
        n = CUTTER_KINDS[self.kind]
        if len(self.size) != n or any(s <= 0 for s in self.size):
            raise ConfigError(f"a {self.kind} needs {n} positive size entries, got {list(self.size)}", field="cutter.size")


@dataclass(frozen=True)
class CameraMountConfig:
    """Where a camera is bolted to the robot (hand-eye calibration result)."""

    frame: str
    """Model frame the camera is fixed to: e.g. ``tool0`` (eye in hand) or ``base_link`` (static)."""
    pose: PoseConfig = field(default_factory=PoseConfig)
    """T_frame_camera, camera axes as OpenCV's (x right, y down, z forward)."""


@dataclass(frozen=True)
class WristCameraConfig:
    """The wrist camera that takes the close look (harvest.pick.look): mount, model, noise, body.

    Intrinsics follow camera.json's convention (pixel centres at integer + 0.5, see the README's
    Conventions); depth is ``depth.png`` * ``depth_scale`` [m], valid in [min_depth, max_depth]."""

    mount: PoseConfig
    """T_flange_camera: the optical frame (OpenCV axes: x right, y down, z forward) on the flange."""
    model: str = "d405"
    width: int = 640
    height: int = 480
    fx: float = 385.0
    fy: float = 385.0
    cx: float = 320.0
    cy: float = 240.0
    depth_scale: float = 0.0001
    """[m per depth.png unit]: 0.1 mm, as a D405 at short range."""
    min_depth: float = 0.07
    """[m]"""
    max_depth: float = 0.5
    """[m] the close look's useful range (D405: ~7-50 cm)."""
    baseline: float = 0.018
    """[m] stereo baseline of the depth noise model (D405: 18 mm)."""
    stereo_focal: float = 385.0
    """[px] IR focal length of the noise model."""
    disparity_noise: tuple[float, float] = (0.03, 0.12)
    """[px] std range of the disparity noise (depth noise = z^2 / (f b) * this)."""
    body_size: tuple[float, float, float] = (0.042, 0.042, 0.023)
    """[m] the camera housing as a box (x, y, z in the camera frame), a collision object."""
    body_pose: PoseConfig = field(default_factory=lambda: PoseConfig((0.0, 0.0, -0.0115)))
    """T_camera_body: the box centre behind the optical centre."""

    def validate(self) -> None:
        if self.width < 1 or self.height < 1 or self.fx <= 0 or self.fy <= 0:
            raise ConfigError("needs width, height >= 1 and fx, fy > 0", field="wrist_camera")
        if not 0 < self.min_depth < self.max_depth:
            raise ConfigError(f"needs 0 < min_depth < max_depth, got {self.min_depth}, {self.max_depth}",
                              field="wrist_camera.min_depth")
        if self.depth_scale <= 0 or self.baseline <= 0 or self.stereo_focal <= 0:
            raise ConfigError("depth_scale, baseline and stereo_focal must be > 0", field="wrist_camera")
        if any(s <= 0 for s in self.body_size):
            raise ConfigError(f"must be 3 positive sides, got {list(self.body_size)}", field="wrist_camera.body_size")

    def camera_json(self) -> dict:
        """The model as camera.json's fields (plan.json's ``look.camera``)."""
        return {"model": self.model, "width": self.width, "height": self.height, "fx": self.fx, "fy": self.fy,
                "cx": self.cx, "cy": self.cy, "depth_scale": self.depth_scale, "min_depth": self.min_depth,
                "max_depth": self.max_depth}


@dataclass(frozen=True)
class LimitsConfig:
    """Per-joint limits, in the order of ``joint_names``."""

    lower: tuple[float, ...]
    """[rad]"""
    upper: tuple[float, ...]
    """[rad]"""
    velocity: tuple[float, ...]
    """[rad/s]"""
    acceleration: tuple[float, ...]
    """[rad/s^2]"""
    jerk: tuple[float, ...]
    """[rad/s^3]"""


@dataclass(frozen=True)
class RobotConfig:
    """Contents of robots/<name>.yaml."""

    name: str
    urdf: str
    """URDF path relative to example-robot-data's ``robots/`` folder."""
    srdf: str
    """SRDF path (same root); its disabled pairs remove adjacent self-collision pairs."""
    joint_names: tuple[str, ...]
    """The actuated joints, in the model's order; q vectors follow it."""
    flange_frame: str
    """Frame the cutter is bolted to."""
    tcp: PoseConfig
    """T_flange_tcp: the cutter's closing point; z = approach, x = peduncle, y = across the jaws."""
    q_home: tuple[float, ...]
    """[rad] collision-free home configuration."""
    limits: LimitsConfig
    mount: PoseConfig = field(default_factory=PoseConfig)
    """T_world_base: where the robot base sits in the world (cart/rail) frame."""
    locked_joints: dict[str, float] = field(default_factory=dict)
    """Joints removed from the model at a fixed value [rad or m] (e.g. Panda's fingers)."""
    tool_geometries: tuple[str, ...] = ()
    """URDF collision objects that belong to the end effector (gripper fingers); together with
    ``cutter`` they form the tool, the only part allowed to touch the target peduncle."""
    cutter: tuple[CutterPrimitive, ...] = ()
    """Collision primitives of the cutter, added to the flange."""
    jaws: tuple[str, ...] = ()
    """The cutter primitives that close on the peduncle (the blades). Only they must never touch
    the target's own fruit stalks; the rest of the tool (its back) may brush thin ones (the
    pedicel rule, ``MotionConfig.pedicel_brush_diameter``). Empty: the whole tool counts as jaws."""
    cutter_link: str = ""
    """Link whose SRDF self-collision exclusions the cutter inherits; empty = ``flange_frame``."""
    camera: CameraMountConfig | None = None
    """Camera mount; gives T_base_camera by forward kinematics (``harvest import --robot R --q Q``);
    without it, the wrist camera's mount on the flange is used."""
    wrist_camera: WristCameraConfig | None = None
    """The wrist camera of the close look (look, then cut); its body is a collision object."""
    analytic_ik: str = ""
    """A closed-form IK solver of ``ur-analytic-ik`` (``ur5``, ``ur10e``, ...) for this arm; its
    kinematics are checked against the URDF at load. Empty: damped least squares from seeds."""

    def validate(self) -> None:
        n = len(self.joint_names)
        if n == 0:
            raise ConfigError("needs at least one joint", field="joint_names")
        if len(set(self.joint_names)) != n:
            raise ConfigError(f"duplicate joint names {list(self.joint_names)}", field="joint_names")
        lim = self.limits
        for key in ("lower", "upper", "velocity", "acceleration", "jerk"):
            if len(getattr(lim, key)) != n:
                raise ConfigError(f"needs {n} entries (one per joint), got {len(getattr(lim, key))}", field=f"limits.{key}")
        for key in ("velocity", "acceleration", "jerk"):
            if any(v <= 0 for v in getattr(lim, key)):
                raise ConfigError(f"must all be > 0, got {list(getattr(lim, key))}", field=f"limits.{key}")
        if any(lo >= hi for lo, hi in zip(lim.lower, lim.upper)):
            raise ConfigError(f"lower must be < upper, got {list(lim.lower)} / {list(lim.upper)}", field="limits.lower")
        if len(self.q_home) != n:
            raise ConfigError(f"needs {n} entries, got {len(self.q_home)}", field="q_home")
        bad = [j for j, (q, lo, hi) in enumerate(zip(self.q_home, lim.lower, lim.upper)) if not lo <= q <= hi]
        if bad:
            raise ConfigError(f"joints {[self.joint_names[j] for j in bad]} are outside limits", field="q_home")
        overlap = set(self.locked_joints) & set(self.joint_names)
        if overlap:
            raise ConfigError(f"{sorted(overlap)} are both locked and actuated", field="locked_joints")
        if self.wrist_camera is not None:
            self.wrist_camera.validate()
        names = [c.name for c in self.cutter]
        if len(set(names)) != len(names):
            raise ConfigError(f"duplicate cutter primitive names {names}", field="cutter")
        unknown = sorted(set(self.jaws) - set(names))
        if unknown:
            raise ConfigError(f"{unknown} are not cutter primitives (valid: {', '.join(names) or 'none'})", field="jaws")


def robot_names() -> tuple[str, ...]:
    return tuple(sorted(p.stem for p in ROBOTS_DIR.glob("*.yaml")))


def load_robot_config(name_or_path: str) -> tuple[RobotConfig, str]:
    """'ur5' | 'panda' | path to a YAML -> (config, source path)."""
    path = Path(name_or_path)
    if path.suffix not in (".yaml", ".yml"):
        path = ROBOTS_DIR / f"{name_or_path}.yaml"
        if not path.is_file():
            raise ConfigError(f"unknown robot {name_or_path!r} (valid: {', '.join(robot_names())} or a YAML path)")
    return load_config(path, RobotConfig), str(path)


def erd_share() -> Path:
    """example-robot-data's ``share`` folder (its robots are under ``example-robot-data/robots``)."""
    root = Path(str(importlib.metadata.distribution("example-robot-data").locate_file("")))
    return root / "cmeel.prefix" / "share"


def erd_robots() -> Path:
    return erd_share() / "example-robot-data" / "robots"
