"""Frame -> pick plan: detect, choose the target, build the scene, plan the motion.

``plan_pick`` is the one entry point. It never raises for expected failures (no bunch, IK,
planner): those come back as a :class:`PickPlan` with a ``status`` and a ``reason``.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from harvest.config import CONFIG_DIR, load_config
from harvest.errors import HarvestError
from harvest.types import (
    FRUIT_NAMES,
    STRUCTURE_NAMES,
    BunchSkeleton,
    Detection,
    DetectionResult,
    DetectStatus,
    Frame,
    MotionResult,
    PlanStatus,
    Primitive,
)


@dataclass(frozen=True)
class PipelineConfig:
    """configs/pipeline.yaml"""

    method: str = "auto"
    """Perception method: auto | tpmv2 | geometric."""
    max_targets: int = 3
    """How many candidate bunches to try, best first, before giving up."""
    min_score: float = 0.3
    """Detections below this score are obstacles only, never targets."""
    reach: float = 1.0
    """Distance from the base origin beyond which a bunch counts as unreachable [m]."""
    comfort: float = 0.75
    """Bunches farther than this from the base origin rank lower, by w_reach per meter [m]."""
    w_reach: float = 2.0
    w_ripeness: float = 1.0
    w_visibility: float = 0.5
    w_score: float = 0.5
    w_facing: float = 0.5
    """Weight of how much the peduncle points towards the robot (front poses are easier to reach)."""
    cloud_voxel: float = 0.02
    """Voxel size of the frame point cloud added as obstacles [m]."""
    cloud_max_range: float = 1.2
    """Depth beyond which points are ignored (background rows, walls) [m]."""
    cloud_skeleton_clearance: float = 0.05
    """Cloud points this close to a detected skeleton are dropped: the skeleton's own capsules
    and spheres already model them, and their noise would block the cut [m]."""
    use_cloud: bool = True
    perception_margin: float = 0.01
    """Added to the motion margins (target fruits included) when the skeleton comes from
    perception rather than labels: detected keypoints are 1-3 cm off, and the cutter must
    not hit the fruit it was told is elsewhere [m]."""
    stem_radius: float = 0.007
    """Radius assumed for detected stems [m]."""
    peduncle_radius: float = 0.004
    """Radius assumed for detected peduncles [m]."""
    default_fruit_radius: float = 0.025
    """Used when a detection carries no fruit radius [m]."""

    def validate(self) -> None:
        from harvest.perception import METHODS

        if self.method not in METHODS:
            raise ValueError(f"method '{self.method}' is not valid (valid: {', '.join(METHODS)})")
        if self.max_targets < 1:
            raise ValueError("max_targets must be >= 1")
        for name in ("reach", "cloud_voxel", "cloud_max_range", "stem_radius", "peduncle_radius", "default_fruit_radius"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be > 0")


def load_pipeline_config(path: str | Path | None = None) -> PipelineConfig:
    return load_config(path or CONFIG_DIR / "pipeline.yaml", PipelineConfig)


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


def labels_as_detections(frame: Frame) -> DetectionResult:
    """The frame's ground-truth labels dressed as detections (``--use-labels``)."""
    if frame.labels is None:
        src = f"{frame.path}/labels.json" if frame.path else "labels.json"
        raise HarvestError("--use-labels needs a labels.json in the frame folder", source=src)
    dets = tuple(
        Detection(
            bbox2d=b.bbox2d,
            bbox3d=b.bbox3d,
            kpts2d=b.kpts2d,
            kpts3d=b.kpts3d,
            visibility=b.visibility,
            fruit_radius=b.fruit_radius,
            score=1.0,
            source="labels",
            confidence={k: 1.0 for k in b.kpts3d},
            method3d={k: "labels" for k in b.kpts3d},
        )
        for b in frame.labels.bunches
    )
    if not dets:
        return DetectionResult(DetectStatus.NO_BUNCH, "labels.json lists no bunch", ())
    return DetectionResult(DetectStatus.OK, "", dets)


def to_base(T_base_camera: np.ndarray, p: np.ndarray) -> np.ndarray:
    return T_base_camera[:3, :3] @ np.asarray(p, dtype=float) + T_base_camera[:3, 3]


def skeleton_of(det: Detection, T_base_camera: np.ndarray, cfg: PipelineConfig) -> BunchSkeleton:
    kp = {k: to_base(T_base_camera, v) for k, v in det.kpts3d.items()}
    radius = {k: float(det.fruit_radius.get(k, cfg.default_fruit_radius)) for k in kp if k in FRUIT_NAMES}
    return BunchSkeleton(kp, radius, stem_radius=cfg.stem_radius, peduncle_radius=cfg.peduncle_radius)


def is_complete(sk: BunchSkeleton) -> bool:
    return all(k in sk.keypoints for k in STRUCTURE_NAMES)


def partial_primitives(sk: BunchSkeleton, index: int) -> list[Primitive]:
    """Obstacles for a detection whose structure is incomplete: fruit spheres and a capsule
    between each pair of consecutive structure keypoints that were found."""
    from harvest.geometry import capsule_between, sphere_at

    out = [
        sphere_at(f"det{index}_{k}", sk.keypoints[k], sk.fruit_radius[k], "fruit", index)
        for k in FRUIT_NAMES
        if k in sk.keypoints
    ]
    chain = [k for k in STRUCTURE_NAMES if k in sk.keypoints]
    for a, b in zip(chain, chain[1:]):
        if np.allclose(sk.keypoints[a], sk.keypoints[b]):
            continue  # a zero-length capsule adds nothing the neighbours do not cover
        r = sk.stem_radius if a.startswith("S") and b.startswith("S") else sk.peduncle_radius
        out.append(capsule_between(f"det{index}_{a}{b}", sk.keypoints[a], sk.keypoints[b], r, "peduncle", index))
    return out


def rank_targets(dets: tuple[Detection, ...], skeletons: list[BunchSkeleton], cfg: PipelineConfig) -> list[int]:
    """Candidate targets, best first: ripe, well seen, confident, and within reach."""
    scored = []
    for i, (d, sk) in enumerate(zip(dets, skeletons)):
        if d.score < cfg.min_score or not is_complete(sk):
            continue
        if np.linalg.norm(sk.keypoints["P3"]) > cfg.reach:
            continue
        n_vis = sum(1 for v in d.visibility.values() if v == "visible")
        visibility = n_vis / max(1, len(d.visibility))
        ripeness = 0.5 if d.ripeness is None else d.ripeness
        out = sk.keypoints["P4"] - sk.keypoints["P3"]
        to_robot = -sk.keypoints["P3"]
        out[2] = to_robot[2] = 0.0
        facing = float(out @ to_robot / max(np.linalg.norm(out) * np.linalg.norm(to_robot), 1e-9))
        value = (
            cfg.w_ripeness * ripeness
            + cfg.w_visibility * visibility
            + cfg.w_score * d.score
            + cfg.w_facing * facing
            - cfg.w_reach * max(0.0, float(np.linalg.norm(sk.keypoints["P3"])) - cfg.comfort)
        )
        scored.append((-value, i))
    return [i for _, i in sorted(scored)]


def cloud_points(frame: Frame, skeletons: list[BunchSkeleton], cfg: PipelineConfig) -> np.ndarray:
    """Frame depth as base-frame obstacle points, minus the parts the skeletons already model."""
    from harvest.geometry import segment_distance, voxel_downsample

    d = np.nan_to_num(frame.depth, nan=0.0, posinf=0.0, neginf=0.0)
    # every 2nd pixel: at 0.5 m that is a 1.6 mm grid, far finer than the voxel
    d = d[::2, ::2]
    v, u = np.nonzero((d > 0.1) & (d < cfg.cloud_max_range))
    u, v = 2 * u, 2 * v
    if len(u) == 0:
        return np.zeros((0, 3))
    p_cam = frame.camera.deproject(np.stack([u + 0.5, v + 0.5], -1), d[v // 2, u // 2])
    pts = voxel_downsample(p_cam @ frame.T_base_camera[:3, :3].T + frame.T_base_camera[:3, 3], cfg.cloud_voxel)
    keep = np.ones(len(pts), dtype=bool)
    for sk in skeletons:
        for k, c in sk.keypoints.items():
            r = sk.fruit_radius.get(k, 0.0) + cfg.cloud_skeleton_clearance
            keep &= np.linalg.norm(pts - c, axis=1) > r
        chain = [k for k in STRUCTURE_NAMES if k in sk.keypoints]
        for a, b in zip(chain, chain[1:]):
            keep &= segment_distance(pts, sk.keypoints[a], sk.keypoints[b]) > cfg.cloud_skeleton_clearance
    return pts[keep]


def _detect_views(frames: Sequence[Frame], method: str, model, use_labels: bool) -> DetectionResult:
    """Detections of several frames of one plant, fused into the first frame's camera frame."""
    from harvest.perception import detect
    from harvest.perception.fuse import fuse_detections

    results = [labels_as_detections(f) if use_labels else detect(f, method, model) for f in frames]
    views = [(r.detections, f.T_base_camera) for r, f in zip(results, frames) if r.status == DetectStatus.OK]
    warns = tuple(w for r in results for w in r.warnings)
    if not views:
        return DetectionResult(DetectStatus.NO_BUNCH, "; ".join(r.reason for r in results), (), {}, warns)
    fused = fuse_detections(views, frames[0].camera)
    return DetectionResult(DetectStatus.OK, f"{len(fused)} bunch(es) fused from {len(views)} of {len(frames)} frames",
                           fused, {}, warns)


def plan_pick(
    frame: Frame | Sequence[Frame],
    robot: Any,
    q_start: np.ndarray | None = None,
    config: PipelineConfig | None = None,
    motion_config: Any = None,
    *,
    use_labels: bool = False,
    model: str | Path | None = None,
) -> PickPlan:
    """Plan a cut of the best bunch in ``frame`` with ``robot`` (a :class:`harvest.motion.robot.Robot`).

    ``model`` is the TPMv2 model for perception (see :func:`harvest.perception.detect`; ``None``:
    the shipped one); it is unused with ``use_labels``.

    ``frame`` may be several frames of the same plant (each with its own ``T_base_camera``):
    their detections are fused in the base frame (``harvest.perception.fuse``) and expressed in
    the first frame's camera coordinates, and the obstacle cloud is the union of their clouds.
    """
    frames = [frame] if isinstance(frame, Frame) else list(frame)
    if not frames:
        raise HarvestError("needs at least one frame", field="frames")
    frame = frames[0]
    from harvest.motion.motion import load_motion_config, plan_motion
    from harvest.perception import detect

    cfg = config or load_pipeline_config()
    mcfg = motion_config or load_motion_config()
    if not use_labels and cfg.perception_margin > 0:
        pm = cfg.perception_margin
        mcfg = replace(mcfg, margin=mcfg.margin + pm, target_fruit_margin=mcfg.target_fruit_margin + pm)
    q0 = np.asarray(robot.q_home if q_start is None else q_start, dtype=float)
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    if len(frames) > 1:
        res = _detect_views(frames, cfg.method, model, use_labels)
    else:
        res = labels_as_detections(frame) if use_labels else detect(frame, cfg.method, model)
    timings["detect"] = (time.perf_counter() - t0) * 1e3
    base = dict(robot=robot.name, q_start=q0, T_base_camera=frame.T_base_camera, frame_dir=frame.path,
                frame_dirs=tuple(f.path for f in frames),
                camera_poses=tuple(np.asarray(f.T_base_camera, float) for f in frames))
    if res.status != DetectStatus.OK or not res.detections:
        timings["total"] = timings["detect"]
        return PickPlan(PlanStatus.NO_DETECTION, res.reason or "no bunch detected", detections=(), timings_ms=timings, **base)
    dets = res.detections
    t1 = time.perf_counter()
    skeletons = [skeleton_of(d, frame.T_base_camera, cfg) for d in dets]
    complete = [i for i, sk in enumerate(skeletons) if is_complete(sk)]
    extra: list[Primitive] = []
    shown: list[Primitive] = []
    for i, sk in enumerate(skeletons):
        if i not in complete:
            extra.extend(partial_primitives(sk, i))
    points = np.vstack([cloud_points(f, skeletons, cfg) for f in frames]) if cfg.use_cloud else None
    order = rank_targets(dets, skeletons, cfg)
    timings["scene_build"] = (time.perf_counter() - t1) * 1e3
    if not order:
        timings["total"] = (time.perf_counter() - t0) * 1e3
        return PickPlan(
            PlanStatus.NO_DETECTION,
            f"{len(dets)} bunch(es) detected but none is a confident, complete, reachable target",
            detections=dets,
            obstacles=tuple(extra),
            timings_ms=timings,
            **base,
        )
    from harvest.motion.collision import skeleton_primitives

    for i in complete:
        shown.extend(skeleton_primitives(skeletons[i], i, mcfg.margin, mcfg.stem_extension))
    attempts = []
    motion = None
    target = None
    for target in order[: cfg.max_targets]:
        sks = [skeletons[i] for i in complete]
        motion = plan_motion(robot, sks, complete.index(target), q0, mcfg, obstacles=extra, points=points)
        attempts.append({"index": target, "status": motion.status.value, "reason": motion.reason})
        for k, v in motion.timings_ms.items():
            timings[k] = timings.get(k, 0.0) + float(v)
        if motion.status == PlanStatus.OK or motion.status == PlanStatus.START_INVALID:
            break
    timings["total"] = (time.perf_counter() - t0) * 1e3
    assert motion is not None
    reason = motion.reason
    if motion.status != PlanStatus.OK and len(attempts) > 1:
        reason = f"{motion.reason} (tried {len(attempts)} bunches)"
    return PickPlan(
        motion.status,
        reason,
        detections=dets,
        target=target,
        motion=motion,
        obstacles=tuple(shown + extra),
        timings_ms=timings,
        attempts=tuple(attempts),
        **base,
    )

