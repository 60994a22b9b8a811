"""Frozen data passed between pipeline stages.

Conventions (see README "Conventions"):
- meters, radians, seconds;
- camera axes are OpenCV's: x right, y down, z forward;
- ``T_a_b`` is a 4x4 homogeneous transform mapping b-coordinates to a-coordinates;
- pixel (u, v): u is the column, v the row; pixel centres are at integer + 0.5 when ray casting,
  and keypoint coordinates are continuous image coordinates in the same system.
"""

from __future__ import annotations

import enum
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

KEYPOINT_NAMES: tuple[str, ...] = ("S1", "S2", "P3", "P4", "P5", "OA", "OB", "OC", "OD", "OE", "OF")
"""The 11 TPMv2 keypoints: stem S1 (top) and S2 (above the junction), peduncle P3 (at the
stem), P4 (knee), P5 (end of the rachis), and fruits OA..OF ordered from the stem outwards."""
STRUCTURE_NAMES: tuple[str, ...] = KEYPOINT_NAMES[:5]
FRUIT_NAMES: tuple[str, ...] = KEYPOINT_NAMES[5:]
VISIBILITIES: tuple[str, ...] = ("visible", "occluded", "out_of_view", "no_depth")


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics of an aligned RGB-D pair."""

    width: int
    """Image width [px]."""
    height: int
    """Image height [px]."""
    fx: float
    """Focal length along u [px]."""
    fy: float
    """Focal length along v [px]."""
    cx: float
    """Principal point u [px]."""
    cy: float
    """Principal point v [px]."""
    depth_scale: float = 0.001
    """Meters per depth.png unit."""

    @property
    def K(self) -> np.ndarray:
        """3x3 camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def project(self, p_camera: np.ndarray) -> np.ndarray:
        """(..., 3) camera-frame points [m] -> (..., 2) pixels (u, v)."""
        p = np.asarray(p_camera, dtype=float)
        z = p[..., 2]
        return np.stack([self.fx * p[..., 0] / z + self.cx, self.fy * p[..., 1] / z + self.cy], -1)

    def deproject(self, uv: np.ndarray, z: np.ndarray | float) -> np.ndarray:
        """(..., 2) pixels and (...) depths [m] -> (..., 3) camera-frame points [m]."""
        uv = np.asarray(uv, dtype=float)
        z = np.asarray(z, dtype=float)
        x = (uv[..., 0] - self.cx) / self.fx * z
        y = (uv[..., 1] - self.cy) / self.fy * z
        return np.stack([x, y, z], -1)


D435I = CameraIntrinsics(width=640, height=480, fx=615.0, fy=615.0, cx=320.0, cy=240.0)
"""Nominal RealSense D435i colour intrinsics at 640x480."""


@dataclass(frozen=True)
class Bunch:
    """One tomato bunch in the paper's label format, in camera coordinates.

    Fruits are lettered OA, OB, ... from the stem outwards, packed (a bunch with three fruits has
    OA-OC); a detection may still miss some, which are then absent from the dicts.
    """

    bbox2d: np.ndarray
    """(4,) (cu, cv, w, h) [px]: centre and size of the box enclosing kpts2d."""
    bbox3d: np.ndarray
    """(6,) (cx, cy, cz, w, h, l) [m]: centre and x/y/z extents of the box enclosing kpts3d."""
    kpts2d: Mapping[str, np.ndarray]
    """name -> (2,) (u, v) [px]."""
    kpts3d: Mapping[str, np.ndarray]
    """name -> (3,) camera-frame point [m]."""
    visibility: Mapping[str, str]
    """name -> one of VISIBILITIES."""
    fruit_radius: Mapping[str, float] = field(default_factory=dict)
    """fruit name -> radius [m]; optional, may be empty."""
    ripeness: float | None = None
    """Truss ripeness, 0 (green) .. 1 (red); labels: the truth (optional in labels.json),
    detections: from fruit colour (harvest.perception.ripeness); None if unknown."""
    fruit_ripeness: Mapping[str, float] = field(default_factory=dict)
    """fruit name -> ripeness 0..1; optional, may be empty."""


@dataclass(frozen=True)
class Detection(Bunch):
    """A detected bunch: the label fields plus scores and provenance."""

    score: float = 0.0
    """Bunch confidence in [0, 1]."""
    source: str = "geometric"
    """'tpmv2', 'geometric', or 'labels' (ground truth, for debugging motion)."""
    confidence: Mapping[str, float] = field(default_factory=dict)
    """name -> keypoint confidence in [0, 1]."""
    method3d: Mapping[str, str] = field(default_factory=dict)
    """name -> how its 3D point was obtained: 'dp' (deprojected depth), 'dp_search' (nearest
    valid depth within 10 px), 'dc' (network regression), 'sphere' (RANSAC fit), 'model'
    (inferred from the fitted geometry)."""
    ripeness_sigma: float | None = None
    """1-sigma uncertainty of ``ripeness``; None if unknown."""
    fruit_axis: Mapping[str, np.ndarray] = field(default_factory=dict)
    """fruit name -> (3,) unit vector from the fruit centre towards its calyx (TPD's fruit pose
    axis), camera frame; optional (empty when the method does not estimate it)."""
    sigma3d: Mapping[str, float] = field(default_factory=dict)
    """name -> 1-sigma 3D uncertainty [m] of kpts3d (harvest.perception.refine); the planner
    sizes its margins from it. Empty: unknown (the planner then assumes a fixed margin)."""


@dataclass(frozen=True)
class Labels:
    """Ground truth of one frame (labels.json)."""

    bunches: tuple[Bunch, ...]


@dataclass(frozen=True)
class Primitive:
    """One exact piece of scene geometry, in the robot base frame.

    kinds and their ``size``:
      - 'sphere':    (r,)
      - 'capsule':   (r, length)  cylinder part along local z, centred at the origin (coal's)
      - 'cylinder':  (r, length)  along local z, centred
      - 'ellipsoid': (a, b, c)    semi-axes along local x, y, z
      - 'box':       (x, y, z)    full side lengths, centred
    """

    name: str
    kind: str
    T_base_prim: np.ndarray
    """(4, 4) pose of the primitive in the base frame."""
    size: tuple[float, ...]
    """[m], see the class docstring."""
    part: str
    """'stem', 'peduncle', 'subpeduncle', 'fruit', 'calyx', 'leaf', 'wire', 'background'."""
    bunch: int = -1
    """Index into Labels.bunches, or -1 for plant structure not owned by a bunch."""
    plant: int = 0
    """0 for the target plant, >0 for neighbours and the row behind."""


PRIMITIVE_KINDS: tuple[str, ...] = ("sphere", "capsule", "cylinder", "ellipsoid", "box")


@dataclass(frozen=True)
class SceneGeometry:
    """The exact geometry of a synthetic scene (scene.json), in the base frame."""

    primitives: tuple[Primitive, ...]


@dataclass(frozen=True)
class Frame:
    """One aligned RGB-D capture."""

    rgb: np.ndarray
    """(H, W, 3) uint8 RGB."""
    depth: np.ndarray
    """(H, W) float32 depth along camera z [m]; 0 means no data."""
    camera: CameraIntrinsics
    T_base_camera: np.ndarray
    """(4, 4) camera pose in the robot base frame."""
    labels: Labels | None = None
    scene: SceneGeometry | None = None
    path: Path | None = None
    """Folder it was read from, if any."""


class DetectStatus(enum.StrEnum):
    OK = "ok"
    NO_BUNCH = "no_bunch"
    BAD_FRAME = "bad_frame"


@dataclass(frozen=True)
class DetectionResult:
    """What perception returns for one frame."""

    status: DetectStatus
    reason: str
    detections: tuple[Detection, ...]
    timings_ms: Mapping[str, float] = field(default_factory=dict)
    warnings: tuple[str, ...] = ()


@dataclass(frozen=True)
class BunchSkeleton:
    """A bunch skeleton in the robot base frame, the input of the motion stage."""

    keypoints: Mapping[str, np.ndarray]
    """name -> (3,) base-frame point [m]; fruits may be missing."""
    fruit_radius: Mapping[str, float]
    """fruit name -> radius [m]."""
    stem_radius: float = 0.006
    """[m]"""
    peduncle_radius: float = 0.004
    """[m]"""
    stem_extension: tuple[float, float] | None = None
    """[m] (above S1, below P3): the most the stem capsule may continue past the keypoints
    here, at most the motion config's ``stem_extension``; None: that value both ways. A stem
    extension is a guess; where it would run through space known to be empty (the robot's body
    where it stands) it ends before it (``harvest.pick.pipeline``)."""


class PlanStatus(enum.StrEnum):
    OK = "ok"
    LOOK = "look"
    """Not a cut yet: move to the look pose, capture a frame, plan again (harvest.pick.look)."""
    NO_DETECTION = "no_detection"
    NO_RIPE_TARGET = "no_ripe_target"
    NO_CUT_POSE = "no_cut_pose"
    IK_FAILED = "ik_failed"
    OUT_OF_REACH = "out_of_reach"
    """No free cut pose is reachable from this base; ``motion.info['rail_shift']`` [m] is the
    shortest platform move along the rail after which one is (absent: none within range)."""
    START_INVALID = "start_invalid"
    PLANNER_FAILED = "planner_failed"
    TIMING_FAILED = "timing_failed"
    VALIDATION_FAILED = "validation_failed"


@dataclass(frozen=True)
class Trajectory:
    """A time-parameterised joint trajectory sampled at a fixed dt."""

    joint_names: tuple[str, ...]
    dt: float
    """[s]"""
    t: np.ndarray
    """(N,) [s]"""
    q: np.ndarray
    """(N, n) [rad]"""
    qd: np.ndarray
    """(N, n) [rad/s]"""
    qdd: np.ndarray
    """(N, n) [rad/s^2]"""

    @property
    def duration(self) -> float:
        return float(self.t[-1]) if len(self.t) else 0.0


@dataclass(frozen=True)
class CutPose:
    """Where and how the cutter closes on the peduncle."""

    point: np.ndarray
    """(3,) cut point on the peduncle, base frame [m]."""
    T_base_tcp: np.ndarray
    """(4, 4) TCP pose at the cut."""
    T_base_precut: np.ndarray
    """(4, 4) TCP pose backed off along the approach."""
    approach: np.ndarray
    """(3,) unit approach direction (TCP z), base frame."""


@dataclass(frozen=True)
class MotionResult:
    """What the motion stage returns. ``trajectory`` is set only when status is OK, and then it
    has passed the dense final validation."""

    status: PlanStatus
    reason: str
    trajectory: Trajectory | None = None
    cut: CutPose | None = None
    timings_ms: Mapping[str, float] = field(default_factory=dict)
    """stage -> wall time [ms]: 'scene', 'cut_pose', 'ik', 'plan', 'simplify', 'time', 'validate'."""
    info: Mapping[str, float | int | str] = field(default_factory=dict)
    """Diagnostics: path length [rad], number of IK solutions, planner name, repairs, ..."""


@dataclass(frozen=True)
class PickPlan:
    """Everything `harvest plan` knows about one pick."""

    status: PlanStatus
    reason: str
    robot: str
    q_start: np.ndarray
    """(n,) [rad] in robot.joint_names order."""
    T_base_camera: np.ndarray
    detections: tuple[Detection, ...]
    """Camera frame."""
    target: int | None = None
    """Index into detections of the bunch planned for."""
    motion: MotionResult | None = None
    obstacles: tuple[Primitive, ...] = ()
    """The collision primitives planned against (base frame, margins included), for the viewer;
    the frame's point cloud obstacles are not listed."""
    timings_ms: dict[str, float] = field(default_factory=dict)
    attempts: tuple[dict[str, Any], ...] = ()
    """One entry per target tried: index, status, reason."""
    frame_dir: Path | None = None
    frame_dirs: tuple[Path | None, ...] = ()
    """Every frame planned from (the first is ``frame_dir``, the reference for detections)."""
    camera_poses: tuple[np.ndarray, ...] = ()
    """(4, 4) T_base_camera of each frame in ``frame_dirs``."""
    look: Any = None
    """With status ``look``: the :class:`harvest.pick.look.Look` to take before the cut (its
    move is ``motion.trajectory``)."""
