"""TPD's fruit-pose check (coaxiality, TPD §2.2) and the true fruit axes from scene geometry.

See :mod:`harvest.eval.metrics` for the definition; this module is re-exported there.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from scipy.optimize import linear_sum_assignment

from harvest.types import Bunch, CameraIntrinsics, Detection, Labels, SceneGeometry

COAXIAL_RADIUS = 0.015  # [m] TPD's cylinder radius


def gt_fruit_axes(
    labels: Labels, scene: SceneGeometry, T_base_camera: np.ndarray
) -> list[dict[str, np.ndarray]]:
    """Per GT bunch: fruit name -> (3,) unit axis (fruit centre -> calyx), camera frame.

    Each fruit keypoint is paired with the nearest 'fruit' primitive of its bunch, and that
    primitive with the nearest 'calyx' primitive of the same bunch.
    """
    T_cam_base = np.linalg.inv(np.asarray(T_base_camera, dtype=float))

    def cam(p) -> np.ndarray:
        return T_cam_base[:3, :3] @ p.T_base_prim[:3, 3] + T_cam_base[:3, 3]

    out: list[dict[str, np.ndarray]] = []
    for bi, b in enumerate(labels.bunches):
        fruits = np.array([cam(p) for p in scene.primitives if p.part == "fruit" and p.bunch == bi])
        calyxes = np.array([cam(p) for p in scene.primitives if p.part == "calyx" and p.bunch == bi])
        axes: dict[str, np.ndarray] = {}
        if len(fruits) and len(calyxes):
            for k, c in b.kpts3d.items():
                if not k.startswith("O"):
                    continue
                f = fruits[np.argmin(np.linalg.norm(fruits - c, axis=1))]
                cal = calyxes[np.argmin(np.linalg.norm(calyxes - f, axis=1))]
                a = cal - c
                if np.linalg.norm(a) > 1e-6:
                    axes[k] = a / np.linalg.norm(a)
        out.append(axes)
    return out


def in_cylinder(p: np.ndarray, c: np.ndarray, a: np.ndarray, half_len: float, radius: float) -> bool:
    """Is point p inside the finite cylinder centred at c along unit a (|t| <= half_len)?"""
    d = np.asarray(p, float) - c
    t = float(d @ a)
    return abs(t) <= half_len and float(np.linalg.norm(d - t * a)) <= radius


def coaxial(
    pd_centre: np.ndarray,
    pd_axis: np.ndarray,
    pd_radius: float,
    gt_centre: np.ndarray,
    gt_axis: np.ndarray,
    gt_radius: float,
    radius: float = COAXIAL_RADIUS,
) -> bool:
    """TPD's check: is the predicted pose segment inside the 15 mm cylinder around the true one?"""
    a = np.asarray(pd_axis, float)
    n = np.linalg.norm(a)
    if not np.isfinite(n) or n < 1e-9:
        return False
    tip = np.asarray(pd_centre, float) + pd_radius * a / n
    # TPD §2.2: the cylinder is built on the true pose, the stick from the tail to the calyx
    # centre (on the fruit surface), and nothing beyond it
    half = gt_radius
    return in_cylinder(pd_centre, gt_centre, gt_axis, half, radius) and in_cylinder(
        tip, gt_centre, gt_axis, half, radius
    )


def _assigned(gt: Bunch, pd: Detection, gt_axes: Mapping[str, np.ndarray]) -> list[tuple[str, str]]:
    """(GT fruit, predicted fruit) pairs by minimum total centre distance (TPD scores single
    fruits, not letters); empty when the method estimates no fruit axis (N/A, not 0)."""
    gk = [k for k in gt_axes if k in gt.kpts3d]
    pk = [k for k in pd.kpts3d if k.startswith("O")]
    if not gk or not pk or not pd.fruit_axis:
        return []
    cost = np.array([[np.linalg.norm(pd.kpts3d[p] - gt.kpts3d[g]) for p in pk] for g in gk])
    rows, cols = linear_sum_assignment(cost)
    return [(gk[r], pk[c]) for r, c in zip(rows, cols)]


def coaxiality_pairs(gt: Bunch, pd: Detection, gt_axes: Mapping[str, np.ndarray]) -> list[tuple[bool, bool]]:
    """Per GT fruit (with a known axis) that was assigned a predicted fruit: (coaxial, coaxial and
    pointing the same way). TPD's cylinder is symmetric, so a pose pointing at the tail passes
    its test; the second flag also asks for a positive dot product with the true axis."""
    res = []
    for g, p in _assigned(gt, pd, gt_axes):
        r_gt = float(gt.fruit_radius.get(g, 0.025))
        if p not in pd.fruit_axis:
            res.append((False, False))
            continue
        r_pd = float(pd.fruit_radius.get(p, r_gt))
        ok = coaxial(pd.kpts3d[p], pd.fruit_axis[p], r_pd, gt.kpts3d[g], gt_axes[g], r_gt)
        res.append((ok, ok and float(np.dot(pd.fruit_axis[p], gt_axes[g])) > 0))
    return res


def calyx_distances(
    gt: Bunch, pd: Detection, gt_axes: Mapping[str, np.ndarray], camera: CameraIntrinsics
) -> list[float]:
    """TPD's d_lmk terms: per assigned fruit with a predicted axis, the image distance [px] between
    the predicted calyx landmark (centre + r * axis, on the fruit's surface) and the true one
    (the GT centre + r * the GT axis). Empty (N/A) for a method without fruit axes."""
    out = []
    for g, p in _assigned(gt, pd, gt_axes):
        if p not in pd.fruit_axis:
            continue
        r_gt = float(gt.fruit_radius.get(g, 0.025))
        r_pd = float(pd.fruit_radius.get(p, r_gt))
        a = np.asarray(pd.fruit_axis[p], float)
        tip_pd = np.asarray(pd.kpts3d[p], float) + r_pd * a / max(float(np.linalg.norm(a)), 1e-9)
        tip_gt = np.asarray(gt.kpts3d[g], float) + r_gt * np.asarray(gt_axes[g], float)
        out.append(float(np.linalg.norm(camera.project(tip_pd) - camera.project(tip_gt))))
    return out
