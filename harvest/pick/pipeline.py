"""Frame -> pick plan: detect, choose the target, build the scene, plan the motion.

``plan_pick`` is the one entry point. It never raises for expected failures (no bunch, IK,
planner): those come back as a :class:`PickPlan` with a ``status`` and a ``reason``.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from harvest.errors import HarvestError
from harvest.pick.pipeline_config import PipelineConfig, load_pipeline_config
from harvest.types import (
    FRUIT_NAMES,
    STRUCTURE_NAMES,
    BunchSkeleton,
    Detection,
    DetectionResult,
    DetectStatus,
    Frame,
    MotionResult,
    PickPlan,
    PlanStatus,
    Primitive,
)


def labels_as_detections(frame: Frame) -> DetectionResult:
    """The frame's ground-truth labels dressed as detections (``--use-labels``). Labels without
    ``ripeness`` get it measured from the frame's colour at the labelled fruits, as perception
    does (harvest.perception.ripeness)."""
    from harvest.perception.ripeness import foliage_colour, foliage_gains, robust_ripeness

    if frame.labels is None:
        src = f"{frame.path}/labels.json" if frame.path else "labels.json"
        raise HarvestError("--use-labels needs a labels.json in the frame folder", source=src)
    dets = [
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
            ripeness=b.ripeness,
            ripeness_sigma=None if b.ripeness is None else 0.0,
            fruit_ripeness=dict(b.fruit_ripeness),
        )
        for b in frame.labels.bunches
    ]
    gains = foliage_gains(foliage_colour(frame, dets)) if any(d.ripeness is None for d in dets) else None
    for i, d in enumerate(dets):
        if d.ripeness is None:
            r = robust_ripeness(frame, d, gains)
            dets[i] = replace(d, ripeness=r.truss, ripeness_sigma=r.sigma, fruit_ripeness=r.fruits)
    if not dets:
        return DetectionResult(DetectStatus.NO_BUNCH, "labels.json lists no bunch", ())
    return DetectionResult(DetectStatus.OK, "", tuple(dets))


def is_ripe(det: Detection, cfg: PipelineConfig) -> bool:
    """The harvest rule (PipelineConfig.ripe_min, ripe_k, ripe_fruit_min); unknown is not ripe."""
    if det.ripeness is None:
        return False
    sigma = float(det.ripeness_sigma or 0.0)
    if det.ripeness - cfg.ripe_k * sigma < cfg.ripe_min:
        return False
    return all(v >= cfg.ripe_fruit_min for v in det.fruit_ripeness.values())


def maybe_ripe(det: Detection, cfg: PipelineConfig) -> bool:
    """Not ripe by the harvest rule, but not green for sure either: no reading at all, or one
    whose upper bound (ripeness + ripe_k * sigma) reaches ripe_min. A close look decides it."""
    if is_ripe(det, cfg):
        return False
    if det.ripeness is None:
        return True
    return det.ripeness + cfg.ripe_k * float(det.ripeness_sigma or 0.0) >= cfg.ripe_min


_LOOK_PAST = (PlanStatus.IK_FAILED,)
"""Probe answers (no way in where the far frame's model puts the target) that a look may
overturn: the close view moves the cut zone and the target's fruits by centimetres. Out of
reach is not among them: no view moves the truss."""


def _ripeness_text(det: Detection) -> str:
    """A detection's ripeness reading for a reason: '0.61 +- 0.05', or '?' without one."""
    if det.ripeness is None:
        return "?"
    return f"{det.ripeness:.2f} +- {float(det.ripeness_sigma or 0.0):.2f}"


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
    between each pair of consecutive structure keypoints that were found. Their ``bunch`` is
    -1 (no planning skeleton; ``index`` names them): a planning scene's bunch numbers index its
    complete skeletons, and a partial one numbered like the target would pass as the target's
    own peduncle or fruit."""
    from harvest.geometry import capsule_between, sphere_at

    out = [
        sphere_at(f"det{index}_{k}", sk.keypoints[k], sk.fruit_radius[k], "fruit", -1)
        for k in FRUIT_NAMES
        if k in sk.keypoints
    ]
    chain = [k for k in STRUCTURE_NAMES if k in sk.keypoints]
    for a, b in zip(chain, chain[1:]):
        if np.allclose(sk.keypoints[a], sk.keypoints[b]):
            continue  # a zero-length capsule adds nothing the neighbours do not cover
        r = sk.stem_radius if a.startswith("S") and b.startswith("S") else sk.peduncle_radius
        out.append(capsule_between(f"det{index}_{a}{b}", sk.keypoints[a], sk.keypoints[b], r, "peduncle", -1))
    return out


def rank_targets(dets: tuple[Detection, ...], skeletons: list[BunchSkeleton], cfg: PipelineConfig,
                 ripe_only: bool = True, rail: tuple[np.ndarray, float] | None = None) -> list[int]:
    """Candidate targets, best first: ripe by the harvest rule (``ripe_only``), well seen,
    confident, and within reach. With ``rail`` (unit axis in the base frame, range [m]): only
    those beyond reach that a platform move along the rail by at most the range brings within it."""
    scored = []
    for i, (d, sk) in enumerate(zip(dets, skeletons)):
        if d.score < cfg.min_score or not is_complete(sk):
            continue
        p3 = np.asarray(sk.keypoints["P3"], float)
        if rail is None and np.linalg.norm(p3) > cfg.reach:
            continue
        if rail is not None:
            along = float(np.clip(p3 @ rail[0], -rail[1], rail[1]))  # the move that brings it nearest
            if np.linalg.norm(p3) <= cfg.reach or np.linalg.norm(p3 - along * rail[0]) > cfg.reach:
                continue
        if ripe_only and not is_ripe(d, cfg):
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


def cloud_points(frame: Frame, skeletons: list[BunchSkeleton], cfg: PipelineConfig, robot: Any = None,
                 q_start: np.ndarray | None = None, sigmas: list[dict[str, float]] | None = None) -> np.ndarray:
    """Frame depth as base-frame obstacle points (see :mod:`harvest.pick.cloud`): valid range,
    speckle removal, the robot self-filter at ``q_start`` (with ``robot``), minus the points the
    skeletons' fruits and peduncles explain (their radius + k * sigma3d); stem points stay."""
    return _unexplained(observed_points(frame, cfg, robot, q_start), skeletons, cfg, sigmas)


def observed_points(frame: Frame, cfg: PipelineConfig, robot: Any = None, q_start: np.ndarray | None = None) -> np.ndarray:
    """The frame's depth as base-frame points, one per ``cloud_voxel``: valid range, speckle
    removal, and (with ``robot``) the robot self-filter at ``q_start``: all a frame measured
    but the robot itself."""
    from harvest.motion.collision import points_in_robot
    from harvest.pick.cloud import depth_points

    pts = depth_points(frame, cfg.cloud_voxel, cfg.cloud_min_range, cfg.cloud_max_range, cfg.cloud_min_support)
    if robot is not None and len(pts):
        q = robot.q_home if q_start is None else q_start
        pts = pts[~points_in_robot(robot, q, pts, cfg.self_filter_pad)]
    return pts


def _unexplained(pts: np.ndarray, skeletons: list[BunchSkeleton], cfg: PipelineConfig,
                 sigmas: list[dict[str, float]] | None = None) -> np.ndarray:
    """``pts`` minus those the skeletons' fruits and peduncles explain (``cloud.explained``)."""
    from harvest.pick.cloud import explained

    sg = sigmas if sigmas is not None else [{} for _ in skeletons]
    return pts[~explained(pts, skeletons, sg, cfg.cloud_explain_k, cfg.cloud_explain_floor, cfg.cloud_explain_max)]


def _margins(det: Detection, others: Sequence[Detection], cfg: PipelineConfig, looked: bool = False) -> tuple[float, float]:
    """(extra margin, extra target-fruit margin) [m] for planning to ``det`` from perception:
    sized from sigma3d (see PipelineConfig.margin_k), else the fixed perception_margin.

    After a look (``looked``) the scene gets no extra margin (the motion config's margin
    stays), and the target's own fruits, measured in the close view, keep theirs from their own
    sigma. The cut zone's sigma is not a position error of any obstacle: the robot places the
    tool exactly where it plans it, so the clearance to an obstacle depends on how well that
    obstacle is known, and the cut zone's error only decides whether the open jaws (16 mm) still
    hold the peduncle, which the look's sigma (6 mm) was chosen for. Grown by it anyway (5 + 6 mm
    around everything), the corridors the look had just measured were closed again: on 40
    held-out scenes UR5 and Panda picks went 2 -> 3 without it, validation UR5 0 -> 2, with no
    contact (and with only flat sheets pushable as leaves, ``_through_leaves``)."""
    if not det.sigma3d:
        return cfg.perception_margin, cfg.perception_margin
    cut = max(float(det.sigma3d.get(k, 0.0)) for k in ("P3", "P4"))
    rest = [] if looked else [float(v) for d in others for v in d.sigma3d.values()]
    sigma = max(cut, float(np.median(rest)) if rest else 0.0)
    fr = [float(v) for k, v in det.sigma3d.items() if k in FRUIT_NAMES]
    m = 0.0 if looked else float(np.clip(cfg.margin_k * sigma, cfg.margin_lo, cfg.margin_hi))
    mf = float(np.clip(cfg.margin_k * (np.median(fr) if fr else sigma), cfg.margin_lo, cfg.fruit_margin_hi))
    return m, mf


def _detect(frame: Frame, method: str, model, use_labels: bool) -> DetectionResult:
    from harvest.perception import detect

    return labels_as_detections(frame) if use_labels else detect(frame, method, model)


def _fuse(results: Sequence[DetectionResult], frames: Sequence[Frame]) -> DetectionResult:
    """Detections of several frames of one plant, fused into the first frame's camera frame."""
    from harvest.perception.fuse import fuse_detections

    views = [(r.detections, f.T_base_camera) for r, f in zip(results, frames) if r.status == DetectStatus.OK]
    warns = tuple(w for r in results for w in r.warnings)
    if not views:
        return DetectionResult(DetectStatus.NO_BUNCH, "; ".join(r.reason for r in results), (), {}, warns)
    fused = fuse_detections(views, frames[0].camera)
    return DetectionResult(DetectStatus.OK, f"{len(fused)} bunch(es) fused from {len(views)} of {len(frames)} frames",
                           fused, {}, warns)


def _in_reference(det: Detection, T_base_view: np.ndarray, ref: Frame) -> Detection:
    """``det`` (camera coordinates of a view at ``T_base_view``) in ``ref``'s camera coordinates."""
    from harvest.geometry import inv_T
    from harvest.perception.fuse import _to_reference

    return _to_reference(det, inv_T(np.asarray(ref.T_base_camera, float)) @ np.asarray(T_base_view, float), ref.camera)


def _proposed_in_look(far: Detection, ref: Frame, look: Frame, model) -> Detection | None:
    """The keypoint head's detection in ``look`` at the box where the far detection ``far``
    (``ref``'s camera coordinates) projects; None where it projects out of view or the model
    cannot run."""
    from harvest.errors import ModelError
    from harvest.perception.common import boxes_from_keypoints
    from harvest.perception.tpmv2 import detect_at

    moved = _in_reference(far, ref.T_base_camera, look)
    pts = {k: p for k, p in moved.kpts3d.items() if np.asarray(p, float)[2] > 0.05}
    if len(pts) < 3:
        return None
    bbox2d, bbox3d = boxes_from_keypoints({k: look.camera.project(p) for k, p in pts.items()}, pts)
    if not (0 <= bbox2d[0] < look.camera.width and 0 <= bbox2d[1] < look.camera.height):
        return None
    try:
        return detect_at(look, bbox2d, bbox3d, model)
    except ModelError:
        return None


MEASURED_3D = ("dp", "dp_search", "sphere", "cut_fit")
"""method3d of keypoints that stand on depth (not regressed, not a prior)."""


def _close_fruits(close: Detection, T_base_ref: np.ndarray, bunch: int, cfg: PipelineConfig,
                  skip: Sequence[str] = ()) -> list[Primitive]:
    """The fruits ``close`` (reference camera coordinates) measured in depth, as spheres of
    bunch ``bunch`` in the base frame; ``skip``: fruit letters already in the target's model."""
    from harvest.geometry import sphere_at

    return [sphere_at(f"look_b{bunch}_{k}", to_base(T_base_ref, p), float(close.fruit_radius.get(k, cfg.default_fruit_radius)),
                      "fruit", bunch)
            for k, p in close.kpts3d.items()
            if k in FRUIT_NAMES and k not in skip and close.method3d.get(k) in MEASURED_3D]


FRUIT_MATCH = 0.6
"""A close-view fruit takes a far fruit's place when their centres lie within this fraction of
the sum of their radii: fruits of a truss touch (centres ~ r1 + r2 apart), so a far fruit
1-2 cm off still matches itself and not its neighbour."""


def _close_fruit_matches(far: Detection, close: Detection, cfg: PipelineConfig) -> dict[str, str]:
    """far fruit letter -> close fruit letter for the close view's depth-measured fruits that
    are the far detection's (one-to-one, nearest centres, gated by FRUIT_MATCH); both in the
    same (reference) camera coordinates. Their letters differ: each view orders its own."""
    from harvest.geometry import min_cost_assignment

    fk = [k for k in far.kpts3d if k in FRUIT_NAMES]
    ck = [k for k in close.kpts3d if k in FRUIT_NAMES and close.method3d.get(k) in MEASURED_3D]
    if not fk or not ck:
        return {}
    a = np.array([far.kpts3d[k] for k in fk], float)
    b = np.array([close.kpts3d[k] for k in ck], float)
    d = np.linalg.norm(a[:, None] - b[None], axis=2)
    ra = np.array([far.fruit_radius.get(k, cfg.default_fruit_radius) for k in fk], float)
    rb = np.array([close.fruit_radius.get(k, cfg.default_fruit_radius) for k in ck], float)
    gate = FRUIT_MATCH * (ra[:, None] + rb[None])
    rows, cols = min_cost_assignment(np.where(d < gate, d, 1e3))
    return {fk[i]: ck[j] for i, j in zip(rows, cols, strict=True) if d[i, j] < gate[i, j]}


def _fruit_surface(look: Frame, sk: BunchSkeleton, extra: Sequence[Primitive], bunch: int,
                   cfg: PipelineConfig) -> list[Primitive]:
    """The look frame's depth points (``look.surface_voxel`` grid) within
    ``look.surface_reach`` of the target's cut zone P3-P4 and within ``look.surface_pad`` of one
    of its fruits' surfaces (the skeleton's and the close view's spheres), but not on the
    peduncle (``look.surface_peduncle`` of P3-P4): small hard spheres of bunch ``bunch``."""
    from harvest.geometry import segment_distance, sphere_at
    from harvest.pick.cloud import depth_points

    lc = cfg.look
    if lc.surface_voxel <= 0:
        return []
    pts = depth_points(look, lc.surface_voxel, cfg.cloud_min_range, cfg.cloud_max_range, 2)
    if not len(pts):
        return []
    d_ped = segment_distance(pts, sk.keypoints["P3"], sk.keypoints["P4"])
    centres = [(sk.keypoints[k], sk.fruit_radius.get(k, cfg.default_fruit_radius)) for k in sk.keypoints if k in FRUIT_NAMES]
    centres += [(p.T_base_prim[:3, 3], p.size[0]) for p in extra if p.bunch == bunch and p.part == "fruit"]
    if not centres:
        return []
    c = np.stack([q for q, _ in centres])
    r = np.array([rr for _, rr in centres])
    near_fruit = (np.linalg.norm(pts[:, None] - c[None], axis=2) < r[None] + lc.surface_pad).any(axis=1)
    keep = (d_ped < lc.surface_reach) & (d_ped > lc.surface_peduncle) & near_fruit
    return [sphere_at(f"look_surface_{i}", q, lc.surface_voxel / 2, "fruit", bunch) for i, q in enumerate(pts[keep])]


def _with_cut_zone(far: Detection, close: Detection, fruits: Mapping[str, str] | None = None) -> Detection:
    """The far detection (the whole truss, its stem and fruits) with the close view's cut zone:
    P3 and P4 with their 2D points, method and sigma; a close view sees the cut zone, seldom
    the whole truss. ``fruits`` (far letter -> close letter, :func:`_close_fruit_matches`):
    those fruits too take the close view's centre, radius and sigma, so the target's model
    (its fruits and their stalk covers) stands where the close view measured it, not 1-2 cm
    off beside a second copy."""
    k3, k2 = dict(far.kpts3d), dict(far.kpts2d)
    meth, sig, conf = dict(far.method3d), dict(far.sigma3d), dict(far.confidence)
    radius = dict(far.fruit_radius)
    pairs = [(k, k) for k in ("P3", "P4")] + list((fruits or {}).items())
    for k, c in pairs:
        if c in close.kpts3d:
            k3[k] = np.asarray(close.kpts3d[c], float)
            if c in close.kpts2d:  # close is in the far camera's coordinates: its 2D points too
                k2[k] = np.asarray(close.kpts2d[c], float)
            meth[k] = "look:" + close.method3d.get(c, "?")
            if c in close.sigma3d:
                sig[k] = float(close.sigma3d[c])
            if c in close.confidence:
                conf[k] = float(close.confidence[c])
            if c in close.fruit_radius:
                radius[k] = float(close.fruit_radius[c])
    return replace(far, kpts3d=k3, kpts2d=k2, method3d=meth, sigma3d=sig, confidence=conf, fruit_radius=radius)


@dataclass
class _Scene:
    """What the motion stage plans against, built from the detections of every frame."""

    dets: tuple[Detection, ...]
    skeletons: list[BunchSkeleton]
    complete: list[int]
    extra: list[Primitive]
    points: np.ndarray | None
    unseen: np.ndarray | None = None
    """(N, 3) base-frame centres of the cells no frame carved (``harvest.pick.unseen``)."""


def _on_truss(points: np.ndarray, sk: BunchSkeleton, pad: float) -> np.ndarray:
    """(n,) points on the target truss as its model has it: within ``pad`` of a fruit's surface,
    of the rachis P3 -> P4 -> P5, or of a fruit's stalk (fruit centre -> nearest rachis point).
    A look frame resolves the target's stalks and calyxes the far frame misses; the skeleton
    already models them, so as cloud points they would only close the corridor twice."""
    from harvest.geometry import closest_on_segment, segment_distance

    if not len(points):
        return np.zeros(0, bool)
    k = sk.keypoints
    rachis = [(k["P3"], k["P4"]), (k["P4"], k["P5"])]
    segs = list(rachis)
    out = np.zeros(len(points), bool)
    for name, r in sk.fruit_radius.items():
        c = k.get(name)
        if c is None:
            continue
        out |= np.linalg.norm(points - c, axis=1) < r + pad
        near = min((closest_on_segment(c, a, b) for a, b in rachis), key=lambda q: float(np.linalg.norm(q - c)))
        segs.append((c, near))
    for a, b in segs:
        out |= segment_distance(points, a, b) < sk.peduncle_radius + pad
    return out


FREE_STEP = 0.01
"""[m] spacing of the samples along a guessed stem that are tested against known free space."""

FreeSpace = Callable[[np.ndarray, np.ndarray | float], np.ndarray]
"""(n, 3) base-frame centres, radii -> (n,) True where a stem of that radius there would run
through space known to be empty."""


def _free_space(robot: Any, q0: np.ndarray) -> FreeSpace:
    """Known free space: the robot's body at ``q0`` (the robot stands there)."""
    from harvest.motion.collision import points_in_robot

    def free(c: np.ndarray, radius: np.ndarray | float) -> np.ndarray:
        return points_in_robot(robot, q0, c, radius)

    return free


def _bounded_extensions(sks: Sequence[BunchSkeleton], extension: float, free: FreeSpace) -> list[BunchSkeleton]:
    """``sks`` with their stem extensions (up from S1, down from P3, ``extension`` [m] at most)
    ending before the first sample that ``free`` marks, all tested in one call: a stem continued
    along a guessed lean that would run through the robot is not there (on held-out frames a
    mis-leaning detection's 0.6 m extension ran through the robot's upper arm at home)."""
    if extension <= 0:
        return list(sks)
    s = np.minimum(np.arange(1, int(np.ceil(extension / FREE_STEP)) + 1) * FREE_STEP, extension)
    stops = np.concatenate([[0.0], s])  # the extension that ends before sample i
    rays: list[tuple[int, int, np.ndarray]] = []  # (skeleton, 0 up / 1 down, samples)
    for b, sk in enumerate(sks):
        k = sk.keypoints
        if "S1" in k and "P3" in k:
            s1, p3 = np.asarray(k["S1"], float), np.asarray(k["P3"], float)
            up = (s1 - p3) / max(float(np.linalg.norm(s1 - p3)), 1e-9)
            rays += [(b, 0, s1 + s[:, None] * up), (b, 1, p3 - s[:, None] * up)]
    if not rays:
        return list(sks)
    radii = np.repeat([sks[b].stem_radius for b, _, _ in rays], len(s))
    hit = free(np.vstack([c for _, _, c in rays]), radii).reshape(len(rays), len(s))
    ends = {b: [extension, extension] for b, _, _ in rays}
    for (b, side, _), h in zip(rays, hit):
        first = np.flatnonzero(h)
        if len(first):
            ends[b][side] = float(stops[first[0]])
    return [replace(sk, stem_extension=(ends[b][0], ends[b][1])) if b in ends and ends[b] != [extension, extension]
            else sk for b, sk in enumerate(sks)]


def _axis_samples(p: Primitive, step: float = 0.01) -> np.ndarray:
    """(K, 3) points every ``step`` [m] along a capsule's axis."""
    T, half = p.T_base_prim, p.size[1] / 2
    n = max(2, int(np.ceil(2 * half / step)) + 1)
    return T[:3, 3] + np.linspace(-half, half, n)[:, None] * T[:3, 2]


def _stem_axis(sk: BunchSkeleton, extension: float, step: float = 0.01) -> np.ndarray:
    """(K, 3) points every ``step`` [m] along the stem the skeleton models: S1 -> P3 continued
    as its capsules continue (``extension`` [m], shortened by the skeleton's own limits)."""
    from harvest.motion.collision_shapes import stem_extensions

    k = sk.keypoints
    s1, p3 = np.asarray(k["S1"], float), np.asarray(k["P3"], float)
    up = (s1 - p3) / max(float(np.linalg.norm(s1 - p3)), 1e-9)
    ext_up, ext_down = stem_extensions(sk, extension)
    a, b = p3 - up * ext_down, s1 + up * ext_up
    n = max(2, int(np.ceil(float(np.linalg.norm(b - a)) / step)) + 1)
    return np.linspace(a, b, n)


def _aisle_depth(frame: Frame, cfg: PipelineConfig, robot: Any, q0: np.ndarray,
                 observed: np.ndarray | None = None) -> float:
    """[m] how far from ``frame``'s image plane the nearest surface it measured lies, the robot
    itself left out (its self-filter): the aisle, where nothing of the plant row is.
    ``observed``: the frame's :func:`observed_points` when they are already at hand."""
    pts = observed_points(frame, cfg, robot, q0) if observed is None else observed
    if not len(pts):
        return 0.0
    T = np.asarray(frame.T_base_camera, float)
    return max(float(((pts - T[:3, 3]) @ T[:3, 2]).min()), 0.0)


# 8 parameters: the views, their detections, the configs, and the robot where it stands
def _scene(frames: Sequence[Frame], dets: tuple[Detection, ...], cfg: PipelineConfig, robot: Any,
           q0: np.ndarray, near_cut: int | None = None, stem_extension: float = 0.0,
           scene_cfg: Any = None) -> _Scene:
    """``near_cut``: the index (into ``dets``) of a target seen in the look frames: their cloud
    points within ``cfg.look.cloud_clear`` of its cut zone are dropped (the far frame's stay).
    ``stem_extension`` [m]: the motion config's; each skeleton's extensions end before the
    robot's body at ``q0`` (known free space). ``scene_cfg`` (the motion config's scene
    section) turns on the unseen-space steps (``harvest.pick.unseen``): with
    ``cfg.hidden_stems`` the cloud's stems continue through what no frame carved, with
    ``cfg.unseen_space`` those cells are obstacles too; None skips both."""
    frame = frames[0]
    skeletons = [skeleton_of(d, frame.T_base_camera, cfg) for d in dets]
    free = _free_space(robot, q0) if robot is not None else None
    if free is not None:
        skeletons = _bounded_extensions(skeletons, stem_extension, free)
    complete = [i for i, sk in enumerate(skeletons) if is_complete(sk)]
    extra: list[Primitive] = []
    for i, sk in enumerate(skeletons):
        if i not in complete:
            extra.extend(partial_primitives(sk, i))
    sigmas = [{k: float(v) for k, v in d.sigma3d.items()} for d in dets]
    # several views: the union of their clouds (each filtered the same way)
    observed = [observed_points(f, cfg, robot, q0) for f in frames] if cfg.use_cloud else []
    clouds = [_unexplained(o, skeletons, cfg, sigmas) for o in observed]
    if near_cut is not None and cfg.look.cloud_clear > 0 and len(clouds) > 1:
        clouds[1:] = [c[~_on_truss(c, skeletons[near_cut], cfg.look.cloud_clear)] for c in clouds[1:]]
    points = np.vstack(clouds) if cfg.use_cloud else None
    if cfg.use_cloud and cfg.fit_stems and points is not None:
        from harvest.pick.cloud import fit_stems

        extra.extend(fit_stems(points, [skeletons[i] for i in complete], cfg.stem_z_range, free=free))
    if cfg.use_cloud and cfg.keep_verticals and points is not None:
        from harvest.pick.cloud import thin_verticals

        cut_zones = [skeletons[i].keypoints["P3"] for i in complete]
        stems = []
        for i in complete:
            k = skeletons[i].keypoints
            up = (k["S1"] - k["P3"]) / max(float(np.linalg.norm(k["S1"] - k["P3"])), 1e-9)
            stems.append((k["P3"] - up * cfg.keep_verticals_reach, k["S1"], skeletons[i].stem_radius + cfg.cloud_explain_floor))
        extra.extend(thin_verticals(points, cut_zones, cfg.keep_verticals_reach, cfg.cloud_voxel, stems))
    unseen = None
    if (cfg.unseen_space or cfg.hidden_stems) and scene_cfg is not None and robot is not None:
        from harvest.pick import unseen as us

        size = scene_cfg.unseen_voxel
        # only if a stem goes on, from the far frame's points where the cloud measured them
        aisle = functools.cache(lambda: _aisle_depth(frame, cfg, robot, q0, observed[0] if observed else None))

        def hidden(p: np.ndarray) -> np.ndarray:
            return us.classify(frames, us.cell_centres(p, size), size, cfg.cloud_min_range, free, aisle())[0]

        if cfg.hidden_stems and points is not None:
            known = [_axis_samples(p) for p in extra if p.part == "stem" and p.kind == "capsule"] + [
                _stem_axis(skeletons[i], stem_extension) for i in complete]
            extra.extend(us.hidden_stems(points, hidden, cfg.cloud_voxel, cfg.stem_radius, cfg.stem_z_range, known))
        if cfg.unseen_space:
            floor = scene_cfg.floor_z if scene_cfg.floor_z is not None else cfg.stem_z_range[0]
            carved = us.unseen_cells(frames, size, scene_cfg.workspace_radius, (floor, cfg.stem_z_range[1]),
                                     cfg.cloud_min_range, free, aisle_depth=aisle())
            unseen = carved.cells if cfg.unseen_outside_view else carved.cells[carved.in_view]
    return _Scene(dets, skeletons, complete, extra, points, unseen)


def _no_target(sc: _Scene, cfg: PipelineConfig) -> tuple[PlanStatus, str]:
    unripe = rank_targets(sc.dets, sc.skeletons, cfg, ripe_only=False)
    if unripe:
        seen = ", ".join("?" if sc.dets[i].ripeness is None else f"{sc.dets[i].ripeness:.2f}" for i in unripe)
        return PlanStatus.NO_RIPE_TARGET, (
            f"{len(unripe)} reachable bunch(es) detected but none is ripe (ripeness {seen}; the rule: "
            f"ripeness - {cfg.ripe_k:g} sigma >= {cfg.ripe_min:g}, every fruit >= {cfg.ripe_fruit_min:g})")
    return PlanStatus.NO_DETECTION, f"{len(sc.dets)} bunch(es) detected but none is a confident, complete, reachable target"


def _target_config(sc: _Scene, target: int, mcfg: Any, cfg: PipelineConfig, n: int, use_labels: bool,
                   looked: bool = False) -> Any:
    """The motion config for the ``n``-th target tried: its cut-pose budget and perception margins."""
    budget = cfg.cut_candidate_budget[min(n, len(cfg.cut_candidate_budget) - 1)]
    tcfg = mcfg.with_(max_cut_candidates=min(mcfg.max_cut_candidates, budget))
    if n > 0:  # fail fast: only the best target gets a second round of cut poses
        tcfg = tcfg.with_(more_cut_candidates=0)
    if not use_labels:
        m, mf = _margins(sc.dets[target], [sc.dets[i] for i in sc.complete if i != target], cfg, looked)
        tcfg = tcfg.with_(margin=tcfg.margin + m, target_fruit_margin=tcfg.target_fruit_margin + mf)
    else:  # exact skeletons explained the cloud away: only possible twine keeps the voxel clearance
        tcfg = tcfg.with_(points_dilation=cfg.labels_points_dilation)
    return tcfg


def _look_for(sc: _Scene, target: int, robot: Any, q0: np.ndarray, tcfg: Any, cfg: PipelineConfig,
              index: int) -> Any:
    """A Look at ``target``'s cut zone (harvest.pick.look.plan_look), or the reason there is none."""
    from harvest.motion.collision_shapes import skeleton_primitives
    from harvest.motion.motion import planning_scene
    from harvest.pick.look import plan_look

    sks = [sc.skeletons[i] for i in sc.complete]
    t = sc.complete.index(target)
    # a look move brushes nothing: the pedicel rule holds for the cut's approach only
    scene, _ = planning_scene(robot, sks, t, tcfg.with_(pedicel_brush_diameter=0.0), sc.extra, sc.points, sc.unseen)
    prims = [p for b, s in enumerate(sks) for p in skeleton_primitives(s, b, 0.0, tcfg.stem_extension)]
    occluders = [p for p in prims if not (p.bunch == t and p.part == "peduncle")] + \
        [p for p in sc.extra if p.kind in ("sphere", "capsule")]
    k = sks[t].keypoints
    return plan_look(robot, scene, q0, k["P3"], k["P4"], occluders, sc.points, tcfg, cfg.look, index)


# 9 parameters: plan_pick's per-target state (scene, target, start, attempts)
def _plan_cut(robot: Any, sks: list[BunchSkeleton], t_i: int, q0: np.ndarray, tcfg: Any, sc: _Scene,
              cfg: PipelineConfig, attempts: list[dict[str, Any]], target: int) -> MotionResult:
    """plan_motion on the scene, then, when it finds no way in (IK or planner) and leaves may be
    pushed, once more through them (``_through_leaves``)."""
    from harvest.motion.motion import plan_motion

    motion = plan_motion(robot, sks, t_i, q0, tcfg, obstacles=sc.extra, points=sc.points, unseen=sc.unseen)
    if motion.status in (PlanStatus.IK_FAILED, PlanStatus.PLANNER_FAILED) and cfg.push_leaves and sc.points is not None:
        motion = _through_leaves(motion, robot, sks, t_i, q0, tcfg.with_(speed_scale=cfg.leaf_speed), sc, attempts, target)
    return motion


# 9 parameters: plan_pick's per-target state (scene, target, start, attempts)
def _through_leaves(failed: MotionResult, robot: Any, sks: list[BunchSkeleton], t_i: int, q0: np.ndarray, tcfg: Any,
                    sc: _Scene, attempts: list[dict[str, Any]], target: int) -> MotionResult:
    """The pick planned again with the cloud's leaves (its points on flat sheets, neither
    line-like nor curved: ``cloud.leaf_mask``) pushed aside, timed at ``tcfg.speed_scale``;
    ``failed`` when that fails too. The plan's info says how many leaf voxels it was allowed
    through and whether its trajectory touches them. Curved points stay hard: a fruit no
    detection names is still rigid (with every non-line-like point soft, a Panda's wrist camera
    went through a neighbour's undetected fruit on validation seed 100028)."""
    from harvest.motion.collision import build_scene
    from harvest.motion.motion import plan_motion
    from harvest.pick.cloud import leaf_mask

    assert sc.points is not None
    hard = ~leaf_mask(sc.points)
    if hard.all():
        return failed
    attempts.append({"index": target, "status": failed.status.value, "reason": failed.reason, "leaves": "hard"})
    again = plan_motion(robot, sks, t_i, q0, tcfg, obstacles=sc.extra, points=sc.points[hard], unseen=sc.unseen)
    ms = {k: failed.timings_ms.get(k, 0.0) + again.timings_ms.get(k, 0.0) for k in {*failed.timings_ms, *again.timings_ms}}
    if again.status != PlanStatus.OK or again.trajectory is None:
        return replace(failed, timings_ms=ms)
    leaves = build_scene(robot, [], -1, replace(tcfg.scene, floor_z=None, workspace_radius=np.inf, pedicel_brush_diameter=0.0),
                         points=sc.points[~hard])
    touched = leaves.first_collision(again.trajectory.q[::5]) >= 0
    info = {**again.info, "pushes_leaves": bool(touched), "leaf_voxels": int((~hard).sum()), "speed_scale": tcfg.speed_scale}
    return replace(again, info=info, timings_ms=ms)


PICKED_RADIUS = 0.04
"""[m] a detection whose P3 lies this close to an already-cut truss's P3 is that truss (or its stub)."""


def _was_picked(sk: BunchSkeleton, picked: Sequence[np.ndarray]) -> bool:
    p3 = sk.keypoints.get("P3")
    return p3 is not None and any(float(np.linalg.norm(p3 - np.asarray(q, float))) < PICKED_RADIUS for q in picked)


def _looked_at(sc: _Scene, order: list[int], T_base_look: np.ndarray) -> int:
    """The ranked target whose cut zone lies nearest the look camera's optical axis (the look was
    aimed at its middle): the protocol is stateless, so the target is re-derived, not remembered."""
    c, z = T_base_look[:3, 3], T_base_look[:3, 2]
    best, best_d = order[0], np.inf
    for i in order:
        k = sc.skeletons[i].keypoints
        v = (k["P3"] + k["P4"]) / 2 - c
        along = float(v @ z)
        d = float(np.linalg.norm(v - along * z)) if along > 0 else np.inf
        if d < best_d:
            best, best_d = i, d
    return best


# 10 parameters: the public entry point: one argument per `harvest plan` option, keyword-only past motion_config
def plan_pick(
    frame: Frame | Sequence[Frame],
    robot: Any,
    q_start: np.ndarray | None = None,
    config: PipelineConfig | None = None,
    motion_config: Any = None,
    *,
    use_labels: bool = False,
    model: str | Path | None = None,
    look: str | None = None,
    look_frame: bool | None = None,
    picked: Sequence[np.ndarray] = (),
) -> PickPlan:  # the public entry point: everything past `motion_config` is a keyword-only option
    """Plan a cut of the best ripe bunch in ``frame`` with ``robot`` (a :class:`harvest.motion.robot.Robot`),
    or a look at it first (look, then cut: ``harvest.pick.look``).

    ``model`` is the TPMv2 model for perception (see :func:`harvest.perception.detect`; ``None``:
    the shipped one); it is unused with ``use_labels``. ``look`` overrides the config's look mode
    (auto | always | never).

    ``frame`` may be several frames of the same plant (each with its own ``T_base_camera``). The
    first is the far frame, which chooses the target. When the last one is the wrist camera's
    look frame taken at ``q_start`` (``look_frame``: True = it must be, and a mismatch is
    invalid input naming ``--q-start``; None = when its camera pose is the wrist camera's at
    ``q_start``), the target is found again in it and its cut zone comes from it; every frame's
    detections and clouds are the obstacle model. Otherwise the frames' detections are fused.

    ``picked``: base-frame P3 of trusses already cut (a harvest cycle's memory,
    :class:`harvest.pick.cycle.HarvestCycle`): a detection within ``PICKED_RADIUS`` of one is
    never a target (its stub and neighbours stay obstacles).
    """
    t0 = time.perf_counter()  # timings_ms.total counts from the call's entry, lazy imports included
    frames = [frame] if isinstance(frame, Frame) else list(frame)
    if not frames:
        raise HarvestError("needs at least one frame", field="frames")
    frame = frames[0]
    from harvest.motion.motion import load_motion_config
    from harvest.pick import look as lk

    cfg = config or load_pipeline_config()
    lcfg = cfg.look if look is None else replace(cfg.look, mode=look)
    lcfg.validate()
    mcfg = motion_config or load_motion_config()
    q0 = np.asarray(robot.q_home if q_start is None else q_start, dtype=float)
    timings: dict[str, float] = {"startup": (time.perf_counter() - t0) * 1e3}
    t_detect = time.perf_counter()
    base = dict(robot=robot.name, q_start=q0, T_base_camera=frame.T_base_camera, frame_dir=frame.path,
                frame_dirs=tuple(f.path for f in frames),
                camera_poses=tuple(np.asarray(f.T_base_camera, float) for f in frames))
    if q0.shape != (robot.nq,):
        raise HarvestError(f"must have shape ({robot.nq},) for {robot.name} ({', '.join(robot.joint_names)}), "
                           f"got {q0.shape}", field="q_start")
    if not np.all(np.isfinite(q0)):
        raise HarvestError(f"must be finite, got {q0.tolist()}", field="q_start")
    if not robot.within_limits(q0):  # invalid whatever the frame shows: before any target choice
        bad = [robot.joint_names[j] for j in np.flatnonzero((q0 < robot.lower) | (q0 > robot.upper))]
        return PickPlan(PlanStatus.START_INVALID, f"q_start outside the joint limits at {bad}", detections=(), **base)
    with_look = False
    if len(frames) > 1 and robot.T_flange_camera is not None:
        if look_frame:
            lk.check_look_frame(frames[-1], robot, q0, lcfg)
            with_look = True
        elif look_frame is None:  # a look frame if it is what the wrist camera saw at q_start
            with_look = lk.is_look_frame(frames[-1], robot, q0, lcfg.pose_tol)[0]
    results = [_detect(f, cfg.method, model, use_labels) for f in frames]
    timings["detect"] = (time.perf_counter() - t_detect) * 1e3
    far = results[0]
    if with_look:
        res = far
    else:
        res = far if len(frames) == 1 else _fuse(results, frames)
    if res.status != DetectStatus.OK or not res.detections:
        timings["total"] = (time.perf_counter() - t0) * 1e3
        return PickPlan(PlanStatus.NO_DETECTION, res.reason or "no bunch detected", detections=(), timings_ms=timings, **base)
    t1 = time.perf_counter()
    sc = _scene(frames[:1] if with_look else frames, res.detections, cfg, robot, q0,
                stem_extension=mcfg.stem_extension, scene_cfg=None if with_look else mcfg.scene)
    order = [i for i in rank_targets(sc.dets, sc.skeletons, cfg) if not _was_picked(sc.skeletons[i], picked)]
    looks_taken = 0
    attempts: list[dict[str, Any]] = []
    # no truss ripe for sure: a truss the far frame cannot call green may be looked at, and the
    # close view's reading decides (robots with a wrist camera, perception only)
    unsure = [] if order or robot.T_flange_camera is None or lcfg.mode == "never" or use_labels else [
        i for i in rank_targets(sc.dets, sc.skeletons, cfg, ripe_only=False)
        if maybe_ripe(sc.dets[i], cfg) and not _was_picked(sc.skeletons[i], picked)]
    beyond: list[int] = []
    if not order and mcfg.rail_range > 0:
        # nothing ripe within reach: a ripe truss a rail move brings within it is an answer
        # (out_of_reach and the shift, from the motion stage's search), not "nothing ripe"
        axis = np.asarray(mcfg.rail_axis, float)
        beyond = [i for i in rank_targets(sc.dets, sc.skeletons, cfg, rail=(axis / np.linalg.norm(axis), mcfg.rail_range))
                  if not _was_picked(sc.skeletons[i], picked)]
    lost: tuple[int, str] | None = None  # the looked-at target, when the look did not find it again
    if (order or unsure or beyond) and with_look:
        looks_taken = len(frames) - 1
        far_target = _looked_at(sc, order or unsure + beyond, np.asarray(frames[-1].T_base_camera, float))
        # find the far frame's target in each look frame (an earlier look may have been at another target)
        pred = sc.skeletons[far_target].keypoints["P3"]
        sigma = lk.cut_sigma(sc.dets[far_target])
        drop: dict[int, int] = {0: far_target}
        idx, why = None, ""
        for v in range(1, len(frames)):
            r = results[v]
            idx, why = lk.associate(pred, sigma, r.detections if r.status == DetectStatus.OK else (),
                                    frames[v].T_base_camera, frames[v].camera, lcfg)
            if idx is None and not use_labels and cfg.method != "geometric":
                # nothing proposed it here: the head looks where the far frame puts the target
                proposed = _proposed_in_look(sc.dets[far_target], frame, frames[v], model)
                if proposed is not None:
                    j, why_p = lk.associate(pred, sigma, (proposed,), frames[v].T_base_camera, frames[v].camera, lcfg)
                    if j is not None:
                        results[v] = replace(r, status=DetectStatus.OK, detections=tuple(r.detections) + (proposed,))
                        idx, why = len(results[v].detections) - 1, ""
            if idx is not None:
                drop[v] = idx
        # the close view that decides: the latest look that found the target (a second look that
        # loses it leaves the first one's measurement, still a close view's, never the far one's)
        v_close = max(drop)
        if idx is None and v_close > 0:
            why = f"found again in look frame {v_close} of {looks_taken}, not in the last ({why})"
            idx = drop[v_close]
        attempts.append({"index": far_target, "status": "look_frame", "reason": why or "found again in the look frame",
                         "cut_sigma_far": round(lk.cut_sigma(sc.dets[far_target]), 4)})
        if idx is None and (looks_taken >= lcfg.max_looks or not lcfg.next_after_lost):
            timings["total"] = (time.perf_counter() - t0) * 1e3
            return PickPlan(PlanStatus.NO_DETECTION, why, detections=sc.dets, target=far_target,
                            timings_ms=timings, attempts=tuple(attempts), **base)
        if idx is None:
            # not found again (the far frame placed it where the close view sees none): the far
            # frame's next target, looked at or cut in turn, planned in the far frame's scene
            lost = (far_target, why)
            order, unsure, beyond = ([i for i in x if i != far_target] for x in (order, unsure, beyond))
            with_look = False
        else:
            # the close view decides the cut zone; every view's evidence is the obstacle model
            close_det = results[v_close].detections[idx]
            if not use_labels:  # a close, aimed view: its fitted cut zone is known far better than a far one
                from harvest.perception.refine import look_view_sigma

                close_det = look_view_sigma(close_det)
            close_ref = _in_reference(close_det, frames[v_close].T_base_camera, frame)  # the reference camera's coordinates
            matched = _close_fruit_matches(sc.dets[far_target], close_ref, cfg)
            target_det = _with_cut_zone(sc.dets[far_target], close_ref, matched)
            if far_target in unsure:  # a look to read the ripeness: the close view's reading is the harvest rule's
                if not is_ripe(close_det, cfg):
                    timings["total"] = (time.perf_counter() - t0) * 1e3
                    why = (f"the look read the target's ripeness {_ripeness_text(close_det)}: not ripe by the rule (ripeness - "
                           f"{cfg.ripe_k:g} sigma >= {cfg.ripe_min:g}, every fruit >= {cfg.ripe_fruit_min:g})")
                    return PickPlan(PlanStatus.NO_RIPE_TARGET, why, detections=sc.dets, target=far_target,
                                    timings_ms=timings, attempts=tuple(attempts), **base)
                target_det = replace(target_det, ripeness=close_det.ripeness, ripeness_sigma=close_det.ripeness_sigma,
                                     fruit_ripeness=close_det.fruit_ripeness)
            # a look frame's other bunches are partial views (cut by the image border, their stems and
            # fruits from priors): they join the obstacle model only where the far frame confirms them
            # (P3 within the fusion's association distance); their depth is in the cloud either way
            from harvest.perception.fuse import ASSOCIATE

            far_p3 = [to_base(frame.T_base_camera, d.kpts3d["P3"]) for j, d in enumerate(results[0].detections)
                      if j != far_target and "P3" in d.kpts3d]

            def confirmed(d: Detection, T: np.ndarray) -> bool:
                return "P3" in d.kpts3d and any(float(np.linalg.norm(to_base(T, d.kpts3d["P3"]) - q)) < ASSOCIATE for q in far_p3)

            others = [tuple(d for j, d in enumerate(r.detections) if drop.get(v) != j
                            and (v == 0 or confirmed(d, frames[v].T_base_camera)))
                      for v, r in enumerate(results)]
            rest = _fuse([replace(r, detections=o) for r, o in zip(results, others)], frames)
            dets = tuple(rest.detections) + (target_det,)
            sc = _scene(frames, dets, cfg, robot, q0, near_cut=len(dets) - 1, stem_extension=mcfg.stem_extension,
                        scene_cfg=mcfg.scene)
            target_i = len(dets) - 1
            if not is_complete(sc.skeletons[target_i]):
                timings["total"] = (time.perf_counter() - t0) * 1e3
                return PickPlan(PlanStatus.NO_DETECTION, "the target's cut zone is incomplete in the look frame",
                                detections=sc.dets, target=target_i, timings_ms=timings, attempts=tuple(attempts), **base)
            # the close view's own fruits of the target stand where its cut zone was measured: hard
            # spheres beside the far frame's (whose error relative to that cut zone sent the jaws
            # into the first fruit on held-out 200033), as the look frame's cloud there is cleared
            t_b = sc.complete.index(target_i)
            sc.extra.extend(_close_fruits(close_ref, frame.T_base_camera, t_b, cfg, skip=tuple(matched.values())))
            # and what the close view measured of the fruit surfaces around the cut zone stays hard
            # there: the planner clears cloud points near the cut (leaves are pushed aside), but a
            # fruit 1-2 cm from where the frames put it would meet the jaws
            sc.extra.extend(_fruit_surface(frames[v_close], sc.skeletons[target_i], sc.extra, t_b, cfg))
            order = [target_i] + [i for i in rank_targets(sc.dets, sc.skeletons, cfg)
                                  if i != target_i and not _was_picked(sc.skeletons[i], picked)]
    timings["scene_build"] = (time.perf_counter() - t1) * 1e3
    to_read = bool(unsure) and not with_look and looks_taken < lcfg.max_looks
    if not order and not to_read and not beyond:
        timings["total"] = (time.perf_counter() - t0) * 1e3
        if lost is not None:
            return PickPlan(PlanStatus.NO_DETECTION, f"{lost[1]}; no other target", detections=sc.dets, target=lost[0],
                            timings_ms=timings, attempts=tuple(attempts), **base)
        status, why = _no_target(sc, cfg)
        return PickPlan(status, why, detections=sc.dets, obstacles=tuple(sc.extra), timings_ms=timings, **base)
    if to_read:
        order = unsure + beyond  # only looks at these first: none is cut before the close view calls it ripe
    elif not order:
        order = beyond
    from harvest.motion.collision import skeleton_primitives

    shown: list[Primitive] = []
    for i in sc.complete:
        shown.extend(skeleton_primitives(sc.skeletons[i], i, mcfg.margin, mcfg.stem_extension))
    motion = None
    target = None
    sks = [sc.skeletons[i] for i in sc.complete]
    # targets the far frame's model leaves no way in to: looked at when nothing else can be cut,
    # since the close view may place the cut zone and fruits where there is one
    blocked: list[tuple[int, Any, MotionResult]] = []
    # targets a rail move brings within reach of a look or a cut: the answer when nothing else works
    shifted: list[tuple[int, MotionResult]] = []

    def _look_plan(lp: Any, target: int, why: str) -> PickPlan:
        timings["total"] = (time.perf_counter() - t0) * 1e3
        why = (f"look {lp.index} of at most {lcfg.max_looks}: {why}"
               "; move to look.q, capture a frame, plan again with it and --q-start look.q")
        look_motion = MotionResult(PlanStatus.LOOK, why, trajectory=lp.trajectory,
                                   info={"look_visibility": round(lp.visibility, 3), "look_distance": lp.distance})
        attempts.append({"index": target, "status": "look", "reason": why})
        return PickPlan(PlanStatus.LOOK, why, detections=sc.dets, target=target, motion=look_motion,
                        obstacles=tuple(shown + sc.extra), timings_ms=timings, attempts=tuple(attempts),
                        look=lp, **base)

    def _try_look(target: int, tcfg: Any, since: float, why: str) -> PickPlan | None:
        """The look answer at ``target`` (``why`` says why it pays), or None with the reason
        there is no look pose in ``attempts``; the time from ``since`` counts as the look's."""
        lp = _look_for(sc, target, robot, q0, tcfg, cfg, looks_taken + 1)
        timings["look"] = timings.get("look", 0.0) + (time.perf_counter() - since) * 1e3
        if isinstance(lp, str):
            attempts.append({"index": target, "status": "no_look", "reason": lp})
            return None
        return _look_plan(lp, target, why)

    for n, target in enumerate(order[: cfg.max_targets]):
        t_i = sc.complete.index(target)
        tcfg = _target_config(sc, target, mcfg, cfg, n, use_labels, looked=with_look and n == 0)
        reading = to_read and target in unsure
        if reading or (robot.T_flange_camera is not None and lk.needs_look(sc.dets[target], looks_taken, lcfg)):
            # a look pays only if the cut is possible where the far frame puts the cut zone: probe
            # it without the perception margins first (a blocked target is not worth a look), and
            # without the unseen space, which the look is there to see
            t2 = time.perf_counter()
            probe_cfg = tcfg.with_(margin=mcfg.margin, target_fruit_margin=mcfg.target_fruit_margin)
            probe = _plan_cut(robot, sks, t_i, q0, probe_cfg, replace(sc, unseen=None), cfg, [], target)
            if probe.status == PlanStatus.START_INVALID:
                motion = probe
                break
            if probe.status != PlanStatus.OK:
                attempts.append({"index": target, "status": "look_probe", "reason": f"{probe.status.value}: {probe.reason}"})
                motion = probe
                timings["look"] = timings.get("look", 0.0) + (time.perf_counter() - t2) * 1e3
                if probe.status in _LOOK_PAST:
                    blocked.append((target, tcfg, probe))
                elif probe.status == PlanStatus.OUT_OF_REACH and probe.info.get("rail_shift") is not None:
                    shifted.append((target, probe))
                continue
            sig = lk.cut_sigma(sc.dets[target])
            answer = _try_look(target, tcfg, t2, (
                f"no truss is ripe for sure, this one reads ripeness {_ripeness_text(sc.dets[target])}"
                if reading else
                f"the cut zone is known to {'?' if not np.isfinite(sig) else f'{sig * 1e3:.1f}'} mm "
                f"(cut at <= {lcfg.sigma_max * 1e3:.1f} mm)"))
            if answer is not None:
                return answer
        if reading:
            continue  # not ripe for sure, and no look to read it: never cut
        sig = lk.cut_sigma(sc.dets[target])
        if robot.T_flange_camera is not None and lcfg.mode != "never" and not use_labels and sig > lcfg.max_cut_sigma:
            # a robot that can look does not cut where no view measured the cut zone
            why = (f"the cut zone is known to {sig * 1e3:.0f} mm only and no look can measure it better "
                   f"(cut at <= {lcfg.max_cut_sigma * 1e3:.0f} mm without one)")
            motion = MotionResult(PlanStatus.NO_DETECTION, why)
            attempts.append({"index": target, "status": "unsure_cut_zone", "reason": why})
            continue
        motion = _plan_cut(robot, sks, t_i, q0, tcfg, sc, cfg, attempts, target)
        attempts.append({"index": target, "status": motion.status.value, "reason": motion.reason,
                         "margin": round(tcfg.margin, 4), "target_fruit_margin": round(tcfg.target_fruit_margin, 4)})
        for stage, ms in motion.timings_ms.items():
            timings[stage] = timings.get(stage, 0.0) + float(ms)
        if motion.status == PlanStatus.OK or motion.status == PlanStatus.START_INVALID:
            break
    done = motion is not None and motion.status in (PlanStatus.OK, PlanStatus.START_INVALID)
    if lcfg.look_past_blocked and not done:
        for target, tcfg, probe in blocked:
            answer = _try_look(target, tcfg, time.perf_counter(),
                               f"the far frame's model leaves no way in ({probe.status.value}), "
                               "the close view measures the cut zone and the fruits around it")
            if answer is not None:
                return answer
    shift_answer = bool(shifted) and not done
    if shift_answer:
        target, motion = shifted[0]  # the answer: the platform moves, then the look or the cut
    timings["total"] = (time.perf_counter() - t0) * 1e3
    tried_beyond = shift_answer or any(a["index"] in beyond for a in attempts)
    if to_read and not tried_beyond and (motion is None or motion.status != PlanStatus.START_INVALID):  # no look at the unsure ones
        status, why = _no_target(sc, cfg)
        return PickPlan(status, f"{why}; no look to read the unsure one(s) could be planned", detections=sc.dets,
                        obstacles=tuple(sc.extra), timings_ms=timings, attempts=tuple(attempts), **base)
    assert motion is not None
    if lost is not None and motion.status not in (PlanStatus.OK, PlanStatus.START_INVALID, PlanStatus.OUT_OF_REACH):
        # the next targets did not work out either: the answer is still that the look lost its target
        return PickPlan(PlanStatus.NO_DETECTION, f"{lost[1]}; the next target: {motion.status.value}: {motion.reason}",
                        detections=sc.dets, target=lost[0], timings_ms=timings, attempts=tuple(attempts), **base)
    reason = motion.reason
    n_tried = len({a["index"] for a in attempts if a["status"] not in ("look_frame",)})
    if motion.status != PlanStatus.OK and n_tried > 1:
        reason = f"{motion.reason} (tried {n_tried} bunches)"
    return PickPlan(
        motion.status,
        reason,
        detections=sc.dets,
        target=target,
        motion=motion,
        obstacles=tuple(shown + sc.extra),
        timings_ms=timings,
        attempts=tuple(attempts),
        **base,
    )
