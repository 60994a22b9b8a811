"""Fuse the detections of several frames of one plant (each with its own ``T_base_camera``).

Every detection is moved into the reference frame's camera coordinates (frame 0). Bunches are
associated by 3D proximity of their peduncle root (P3, else the box centre); per keypoint the
estimates are combined by inverse variance (``Detection.sigma3d``, else ``SIGMA_BY_METHOD``),
a visible keypoint counting more than an inferred one. Estimates that disagree by more than
``GATE`` sigmas are not averaged: the most certain one wins. Fruits are matched by position,
not letter (letters can swap between views), and lettered as in the detection with most fruits.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from harvest.geometry import inv_T, min_cost_assignment
from harvest.perception.refine import SIGMA_DEFAULT, keypoint_sigma
from harvest.types import FRUIT_NAMES, STRUCTURE_NAMES, CameraIntrinsics, Detection

ASSOCIATE = 0.06
"""[m] two views' bunches are the same when their anchors are this close."""
FRUIT_MATCH = 0.03
"""[m] two views' fruits are the same fruit when their centres are this close."""
GATE = 3.0
"""Estimates further apart than GATE combined sigmas are not averaged."""
VISIBLE_WEIGHT = 2.0
"""A keypoint seen in a view weighs this much more than one inferred (occluded) in another."""


def _to_reference(det: Detection, T_ref_cam: np.ndarray, cam_ref: CameraIntrinsics) -> Detection:
    R, t = T_ref_cam[:3, :3], T_ref_cam[:3, 3]
    k3 = {k: R @ np.asarray(v, float) + t for k, v in det.kpts3d.items()}
    k2 = {k: cam_ref.project(p) if p[2] > 1e-6 else np.asarray(det.kpts2d.get(k, [np.nan, np.nan]), float)
          for k, p in k3.items()}
    axis = {k: R @ np.asarray(v, float) for k, v in det.fruit_axis.items()}
    sig = dict(det.sigma3d) if det.sigma3d else keypoint_sigma(det)
    return dataclasses.replace(det, kpts3d=k3, kpts2d=k2, fruit_axis=axis, sigma3d=sig,
                               bbox3d=_box3d(k3, det.bbox3d), bbox2d=_box2d(k2, det.bbox2d))


def _box3d(k3: dict[str, np.ndarray], fallback: np.ndarray) -> np.ndarray:
    if not k3:
        return np.asarray(fallback, float)
    P = np.stack(list(k3.values()))
    lo, hi = P.min(0), P.max(0)
    return np.concatenate([(lo + hi) / 2, hi - lo])


def _box2d(k2: dict[str, np.ndarray], fallback: np.ndarray) -> np.ndarray:
    P = np.stack([v for v in k2.values() if np.all(np.isfinite(v))]) if k2 else np.zeros((0, 2))
    if len(P) == 0:
        return np.asarray(fallback, float)
    lo, hi = P.min(0), P.max(0)
    return np.concatenate([(lo + hi) / 2, hi - lo])


def _anchor(d: Detection) -> np.ndarray:
    return np.asarray(d.kpts3d["P3"] if "P3" in d.kpts3d else d.bbox3d[:3], float)


def _weight(d: Detection, k: str) -> float:
    s = max(float(d.sigma3d.get(k, SIGMA_DEFAULT)), 1e-3)
    w = 1.0 / (s * s)
    return w * (VISIBLE_WEIGHT if d.visibility.get(k) == "visible" else 1.0)


def _combine(ests: list[tuple[np.ndarray, float, float]]) -> tuple[np.ndarray, float]:
    """(point, sigma) from [(point, weight, sigma)]: inverse-variance mean of the estimates that
    agree with the most certain one."""
    best = max(ests, key=lambda e: e[1])
    keep = [e for e in ests if np.linalg.norm(e[0] - best[0]) <= GATE * np.hypot(e[2], best[2])]
    w = np.array([e[1] for e in keep])
    p = (np.stack([e[0] for e in keep]) * w[:, None]).sum(0) / w.sum()
    sigma = float(1.0 / np.sqrt(sum(1.0 / max(e[2], 1e-3) ** 2 for e in keep)))
    return p, sigma


def _fuse_group(group: list[Detection], cam_ref: CameraIntrinsics) -> Detection:
    if len(group) == 1:
        return group[0]
    base = max(group, key=lambda d: (sum(k in d.kpts3d for k in FRUIT_NAMES), d.score))
    k3, sig, meth, conf, vis = {}, {}, {}, {}, {}
    for k in STRUCTURE_NAMES:
        ests = [(np.asarray(d.kpts3d[k]), _weight(d, k), float(d.sigma3d.get(k, SIGMA_DEFAULT))) for d in group
                if k in d.kpts3d]
        if not ests:
            continue
        k3[k], sig[k] = _combine(ests)
        meth[k] = "fused" if len(ests) > 1 else next(d.method3d.get(k, "dc") for d in group if k in d.kpts3d)
        conf[k] = max(float(d.confidence.get(k, d.score)) for d in group if k in d.kpts3d)
        vis[k] = "visible" if any(d.visibility.get(k) == "visible" for d in group if k in d.kpts3d) else \
            next(d.visibility.get(k, "occluded") for d in group if k in d.kpts3d)
    # fruits: the base view's letters; the others' fruits matched to them by position
    names = [k for k in FRUIT_NAMES if k in base.kpts3d]
    per_fruit: dict[str, list[tuple[np.ndarray, float, float, Detection, str]]] = {
        k: [(np.asarray(base.kpts3d[k]), _weight(base, k), float(base.sigma3d.get(k, SIGMA_DEFAULT)), base, k)]
        for k in names}
    for d in group:
        if d is base:
            continue
        other = [k for k in FRUIT_NAMES if k in d.kpts3d]
        if not names or not other:
            continue
        cost = np.array([[np.linalg.norm(np.asarray(base.kpts3d[a]) - np.asarray(d.kpts3d[b])) for b in other]
                         for a in names])
        for i, j in zip(*min_cost_assignment(cost)):
            if cost[i, j] < FRUIT_MATCH:
                b = other[j]
                per_fruit[names[i]].append((np.asarray(d.kpts3d[b]), _weight(d, b),
                                            float(d.sigma3d.get(b, SIGMA_DEFAULT)), d, b))
    radius, axis = {}, {}
    for k, fe in per_fruit.items():
        k3[k], sig[k] = _combine([(e[0], e[1], e[2]) for e in fe])
        meth[k] = "fused" if len(fe) > 1 else base.method3d.get(k, "dc")
        conf[k] = max(float(e[3].confidence.get(e[4], e[3].score)) for e in fe)
        vis[k] = "visible" if any(e[3].visibility.get(e[4]) == "visible" for e in fe) else "occluded"
        rs = [float(e[3].fruit_radius[e[4]]) for e in fe if e[4] in e[3].fruit_radius]
        if rs:
            radius[k] = float(np.median(rs))
        if k in base.fruit_axis:
            axis[k] = np.asarray(base.fruit_axis[k])
    k2 = {k: cam_ref.project(p) if p[2] > 1e-6 else np.array([np.nan, np.nan]) for k, p in k3.items()}
    vis = {k: ("out_of_view" if not (0 <= k2[k][0] < cam_ref.width and 0 <= k2[k][1] < cam_ref.height)
               and v != "visible" else v) for k, v in vis.items()}
    return dataclasses.replace(base, kpts3d=k3, kpts2d=k2, sigma3d=sig, method3d=meth, confidence=conf,
                               visibility=vis, fruit_radius=radius, fruit_axis=axis,
                               score=max(d.score for d in group), bbox3d=_box3d(k3, base.bbox3d),
                               bbox2d=_box2d(k2, base.bbox2d))


def fuse_detections(views: Sequence[tuple[Sequence[Detection], np.ndarray]], cam_ref: CameraIntrinsics
                    ) -> tuple[Detection, ...]:
    """Detections of several views -> one set in the reference view's camera coordinates.

    ``views``: per frame, (its detections, its T_base_camera); view 0 is the reference."""
    if not views:
        return ()
    T_ref = np.asarray(views[0][1], float)
    T_ref_inv = inv_T(T_ref)
    moved = [[_to_reference(d, T_ref_inv @ np.asarray(T, float), cam_ref) for d in dets] for dets, T in views]
    groups: list[list[Detection]] = []
    for dets in moved:  # greedy: each view's bunches join the nearest group not yet holding that view
        taken: set[int] = set()
        for d in sorted(dets, key=lambda d: -d.score):
            dist = [float(np.linalg.norm(_anchor(g[0]) - _anchor(d))) if i not in taken else np.inf
                    for i, g in enumerate(groups)]
            i = int(np.argmin(dist)) if dist else -1
            if i >= 0 and dist[i] < ASSOCIATE:
                groups[i].append(d)
                taken.add(i)
            else:
                groups.append([d])
                taken.add(len(groups) - 1)
    return tuple(_fuse_group(g, cam_ref) for g in groups)
