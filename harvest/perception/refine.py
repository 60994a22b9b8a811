"""Cut-zone refinement: fit the peduncle root P3 -> P4 to the depth points that show it.

A detector's P3 and P4 come from a heatmap plus depth at one pixel (DP) or a regression (DC);
either can be a few cm off where the peduncle is thin, partly hidden or without depth. Here the
peduncle itself is measured: the depth points in a tube around the detected P3 -> P4 segment,
minus those explained by the bunch's fruits, are fitted with a line by RANSAC whose direction
may not stray far from the detected one (so the stem's points, which run across it, do not
win). The points lie on the camera-facing surface, so the fitted line moves one peduncle radius
away from the camera. P3 and P4 are then the detected ones projected onto that axis.

Without enough support (depth lost, hidden behind fruit) the detection is kept as it is, and its
uncertainty says so. Every bunch gets a 1-sigma 3D uncertainty per keypoint
(``Detection.sigma3d``): from the fit's residuals where it was fitted, else from how the point
was obtained (``SIGMA_BY_METHOD``).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import numpy as np

from harvest.types import FRUIT_NAMES, CameraIntrinsics, Detection

TUBE = 0.025
"""[m] search radius around the detected segment (its typical error)."""
INLIER = 0.003
"""[m] RANSAC inlier distance to the line (stereo noise at 0.5 m is ~1-2 mm)."""
NOISE_INLIER_K = 2.0
"""On a noisier frame the inlier distance is at least this many sigma of its measured depth
noise at the bunch's range (common.depth_noise) ..."""
MAX_INLIER = 0.008
"""[m] ... but never more than this (wider, and any leaf edge lines up)."""
MAX_TILT_DEG = 35.0
"""Max angle between the fitted line and the detected P3 -> P4 direction."""
MIN_INLIERS = 12
RANSAC_ITERATIONS = 200
"""Line samples of the cut-zone fit."""
KNEE_EXTEND = 0.1
"""The tube runs this share of P3 -> P4 past P4 (the rachis turns down at the knee)."""
TUBE_PX = 12.0
"""[px] least half-width of the 2D search tube around the 2D P3 -> P4."""
DEPTH_GATE = 0.08
"""[m] candidate peduncle points lie this close in depth to the bunch's median keypoint depth."""
CURVE_GROW = 0.01
"""[m] points this close to the RANSAC line seed the curved fit."""
MIN_SPAN = 0.4
"""Inliers must cover this share of the detected P3 -> P4 length along the line."""
PEDUNCLE_RADIUS = 0.004
"""[m] surface -> axis offset; the 3-5 mm of greenhouse tomato peduncles."""
FRUIT_CLEAR = 0.004
"""[m] points this close to a fruit's sphere belong to the fruit."""
SIGMA_BY_METHOD = {"dp": 0.051, "dp_search": 0.049, "sphere": 0.068, "dc": 0.069, "model": 0.05, "labels": 0.0,
                   "fused": 0.03, "cut_fit": 0.025}
"""[m] 1-sigma 3D error by how a keypoint was obtained: the 68th percentile of the shipped
model's errors under ``auto`` on 100 held-out-split frames (benchmarks/calibrate_sigma.py
data/val; 'sphere' and 'model' from the geometric method); 'cut_fit' is the floor of a fitted
cut zone (its cut-zone error's 68th percentile), 'fused' an unmeasured guess between."""
SIGMA_DEFAULT = 0.03


class CutZoneFit(NamedTuple):
    p3: np.ndarray
    """(3,) camera frame [m]."""
    p4: np.ndarray
    sigma: float
    """[m] 1-sigma of the fitted axis."""
    inliers: int
    span: float
    """[m] extent of the inliers along the axis."""


Pixels = tuple[np.ndarray, np.ndarray]
"""(u (n,), v (n,)) integer full-res pixel coordinates."""


def _mask_points(depth: np.ndarray, cam: CameraIntrinsics, pixels: Pixels) -> np.ndarray:
    uu, vv = pixels
    z = depth[vv, uu].astype(float)
    ok = z > 0
    uu, vv, z = uu[ok], vv[ok], z[ok]
    return cam.deproject(np.column_stack([uu + 0.5, vv + 0.5]), z)


def _mask_points_2d(depth: np.ndarray, cam: CameraIntrinsics, pixels: Pixels, uv3: np.ndarray, uv4: np.ndarray,
                    z_ref: float) -> np.ndarray:
    """Camera points of the mask pixels within a 2D tube around uv3 -> uv4 (extended past the
    knee) whose depth is within DEPTH_GATE of the bunch's ``z_ref``."""
    uu, vv = pixels
    if len(uu) == 0:
        return np.zeros((0, 3))
    z = depth[vv, uu].astype(float)
    ab = (uv4 - uv3) * (1 + KNEE_EXTEND)
    p = np.column_stack([uu + 0.5, vv + 0.5])
    t = np.clip((p - uv3) @ ab / max(float(ab @ ab), 1e-9), 0.0, 1.0)
    radius = max(TUBE_PX, TUBE * cam.fx / max(z_ref, 0.1))
    ok = (z > 0) & (np.abs(z - z_ref) < DEPTH_GATE) & (np.linalg.norm(p - (uv3 + t[:, None] * ab), axis=1) < radius)
    uu, vv, z = uu[ok], vv[ok], z[ok]
    return cam.deproject(np.column_stack([uu + 0.5, vv + 0.5]), z)


def _in_tube(pts: np.ndarray, a: np.ndarray, b_ext: np.ndarray) -> np.ndarray:
    ab = b_ext - a
    t = np.clip((pts - a) @ ab / float(ab @ ab), 0.0, 1.0)
    return pts[np.linalg.norm(pts - (a + t[:, None] * ab), axis=1) < TUBE]


def _tube_points(depth: np.ndarray, cam: CameraIntrinsics, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(n, 3) camera points within TUBE of the segment a -> b (extended 30 % past b)."""
    b_ext = b + KNEE_EXTEND * (b - a)
    ends = np.stack([a, b_ext])
    if np.any(ends[:, 2] <= 0.05):
        return np.zeros((0, 3))
    uv = cam.project(ends)
    z_min = float(ends[:, 2].min())
    pad = TUBE * max(cam.fx, cam.fy) / max(z_min - TUBE, 0.05)
    h, w = depth.shape
    u0, u1 = int(max(np.floor(uv[:, 0].min() - pad), 0)), int(min(np.ceil(uv[:, 0].max() + pad) + 1, w))
    v0, v1 = int(max(np.floor(uv[:, 1].min() - pad), 0)), int(min(np.ceil(uv[:, 1].max() + pad) + 1, h))
    if u0 >= u1 or v0 >= v1:
        return np.zeros((0, 3))
    win = depth[v0:v1, u0:u1]
    zlo, zhi = float(ends[:, 2].min()) - TUBE, float(ends[:, 2].max()) + TUBE
    vv, uu = np.nonzero((win > zlo) & (win < zhi))
    if vv.size == 0:
        return np.zeros((0, 3))
    z = win[vv, uu].astype(float)
    pts = cam.deproject(np.column_stack([uu + u0 + 0.5, vv + v0 + 0.5]), z)
    return _in_tube(pts, a, b_ext)


def fit_cut_zone(det: Detection, depth: np.ndarray, cam: CameraIntrinsics, peduncle: Pixels | None = None,
                 seed: int = 0, inlier: float = INLIER) -> CutZoneFit | None:
    """Fit the peduncle root of ``det`` (camera frame) to ``depth``; None without enough support.

    ``peduncle``: the pixels a segmentation calls peduncle; only their depth is used when given
    (without it, every depth point in the tube is a candidate). ``inlier`` [m]: the RANSAC and
    curve inlier distance."""
    if "P3" not in det.kpts3d or "P4" not in det.kpts3d:
        return None
    a, b = np.asarray(det.kpts3d["P3"], float), np.asarray(det.kpts3d["P4"], float)
    length = float(np.linalg.norm(b - a))
    if not 0.01 < length < 0.15:
        return None
    uv = None
    if peduncle is not None and "P3" in det.kpts2d and "P4" in det.kpts2d:
        # the 2D keypoints are far better than the 3D ones (a few px vs a few cm): select the
        # segmented pixels around the 2D P3 -> P4 and gate their depth by the bunch's depth
        uv = (np.asarray(det.kpts2d["P3"], float), np.asarray(det.kpts2d["P4"], float))
        z_ref = float(np.median([p[2] for p in det.kpts3d.values()]))
        pts = _mask_points_2d(np.asarray(depth), cam, peduncle, uv[0], uv[1], z_ref)
    elif peduncle is not None:
        pts = _in_tube(_mask_points(np.asarray(depth), cam, peduncle), a, b + KNEE_EXTEND * (b - a))
    else:
        pts = _tube_points(np.asarray(depth), cam, a, b)
    for name in FRUIT_NAMES:  # points on the bunch's own fruits are not peduncle
        if name in det.kpts3d and len(pts):
            r = float(det.fruit_radius.get(name, 0.0)) or 0.02
            pts = pts[np.linalg.norm(pts - np.asarray(det.kpts3d[name]), axis=1) > r + FRUIT_CLEAR]
    if len(pts) < MIN_INLIERS:
        return None
    prior = (b - a) / length
    rng = np.random.default_rng(seed)
    cos_tilt = np.cos(np.deg2rad(MAX_TILT_DEG))
    best, best_n = None, 0
    n = len(pts)
    if uv is not None:
        px = cam.project(pts)
        d2 = uv[1] - uv[0]
        d2 = d2 / max(float(np.linalg.norm(d2)), 1e-9)
    # all 200 samples' pairs in one draw: the same stream as 200 draws of two (numpy's bounded
    # integers take 32-bit words from one buffered stream), and their differences at once
    pairs = rng.integers(n, size=(RANSAC_ITERATIONS, 2))
    diffs = pts[pairs[:, 1]] - pts[pairs[:, 0]]
    if uv is not None:
        px_diffs = px[pairs[:, 1]] - px[pairs[:, 0]]
    for s in range(RANSAC_ITERATIONS):
        i, d = pairs[s, 0], diffs[s]
        nd = np.linalg.norm(d)
        if nd < 0.005:
            continue
        if uv is not None:  # the line's image must run along the 2D P3 -> P4
            e2 = px_diffs[s]
            if abs(e2 @ d2) < cos_tilt * max(float(np.linalg.norm(e2)), 1e-9):
                continue
        elif abs(d @ prior) / nd < cos_tilt:
            continue
        d = d / nd
        q = pts - pts[i]
        dist = np.linalg.norm(q - (q @ d)[:, None] * d, axis=1)
        inl = dist < inlier
        k = int(inl.sum())
        if k > best_n:
            best, best_n = inl, k
    if best is None or best_n < MIN_INLIERS:
        return None
    P = pts[best]
    c = P.mean(0)
    _, _, vt = np.linalg.svd(P - c, full_matrices=False)
    d = vt[0] if vt[0] @ prior > 0 else -vt[0]
    if uv is not None:
        e2 = cam.project(np.stack([c, c + 0.01 * d]))
        e2 = e2[1] - e2[0]
        if e2 @ d2 < 0:
            d = -d
            e2 = -e2
        if e2 @ d2 < cos_tilt * max(float(np.linalg.norm(e2)), 1e-9):
            return None
    elif d @ prior < cos_tilt:
        return None
    # the peduncle root is a curve (it bulges up to ~1 cm): grow the line's support to nearby
    # points and fit x(t) = c + t d + t^2 e (e orthogonal to d), trimming outliers
    q = pts - c
    t_all = q @ d
    near = np.linalg.norm(q - t_all[:, None] * d, axis=1) < CURVE_GROW
    e = np.zeros(3)
    for _ in range(3):
        t = t_all[near]
        perp = q[near] - t[:, None] * d
        A = np.column_stack([np.ones_like(t), t**2])
        coef, *_ = np.linalg.lstsq(A, perp, rcond=None)  # (2, 3): offset and curvature vectors
        model = coef[0][None] + (t_all**2)[:, None] * coef[1][None]
        resid_all = np.linalg.norm(q - t_all[:, None] * d - model, axis=1)
        keep = resid_all < inlier
        if keep.sum() < MIN_INLIERS:
            break
        near = keep
    else:
        c = c + coef[0]
        e = coef[1] - (coef[1] @ d) * d
    t = (pts[near] - c) @ d
    span = float(t.max() - t.min()) if near.any() else 0.0
    if near.sum() < MIN_INLIERS or (uv is None and span < MIN_SPAN * length):
        return None
    resid = np.linalg.norm((pts[near] - c) - t[:, None] * d - (t**2)[:, None] * e, axis=1)
    # the points are on the camera-facing surface: the axis is one radius further away
    view = c / np.linalg.norm(c)
    away = view - (view @ d) * d
    if np.linalg.norm(away) > 1e-6:
        c = c + PEDUNCLE_RADIUS * away / np.linalg.norm(away)
    # extrapolating the curvature past the seen part is not trusted: clamp t to the support
    if uv is not None:  # P3, P4: the axis points whose images are nearest the 2D keypoints
        ts = np.linspace(t.min() - 0.03, t.max() + 0.03, 241)
        tc = np.clip(ts, t.min() - 0.01, t.max() + 0.01)  # no curvature extrapolated
        curve = c + ts[:, None] * d + (tc**2)[:, None] * e
        proj = cam.project(curve)
        p3 = curve[int(np.argmin(np.linalg.norm(proj - uv[0], axis=1)))]
        p4 = curve[int(np.argmin(np.linalg.norm(proj - uv[1], axis=1)))]
        if np.linalg.norm(p4 - p3) < 0.01 or span < MIN_SPAN * float(np.linalg.norm(p4 - p3)):
            return None
    else:
        t3 = float(np.clip((a - c) @ d, t.min() - 0.01, t.max() + 0.01))
        t4 = float(np.clip((b - c) @ d, t.min() - 0.01, t.max() + 0.01))
        t3_ext, t4_ext = float((a - c) @ d), float((b - c) @ d)
        p3 = c + t3_ext * d + t3**2 * e
        p4 = c + t4_ext * d + t4**2 * e
    best_n = int(near.sum())
    sigma = max(float(np.sqrt(np.mean(resid**2))) * 2.0, SIGMA_BY_METHOD["cut_fit"])
    return CutZoneFit(p3, p4, sigma, best_n, span)


SIGMA_LOOK_BY_METHOD = {"cut_fit": 0.006}
"""[m] 1-sigma of a cut zone seen in a wrist-camera look frame (aimed at the cut zone from
24-32 cm): the 68th percentile of the cut-zone error by how P3 was obtained, measured with
``benchmarks/calibrate_sigma_look.py`` on validation seeds (cut_fit: 5.8 mm, median 4.9, p90
6.4 mm, against 25 mm for a far frame's fit). Methods not listed keep ``SIGMA_BY_METHOD``."""


SIGMA_LOOK_FRUIT = {"dp": 0.0052, "dp_search": 0.0072}
"""[m] 1-sigma of a fruit centre measured in depth in a look frame, closer than
``SIGMA_LOOK_FRUIT_RANGE``: the 68th percentile of the target's fruit-centre errors (each
matched one-to-one to the nearest true fruit) with ``benchmarks/calibrate_sigma_look.py`` on
validation seeds 100000-100079 (dp: 145 fruits, median 3.3 mm; dp_search: 11, median 3.7 mm);
against 49-51 mm for a far frame's."""
SIGMA_LOOK_FRUIT_RANGE = 0.3
"""[m] farther than this the same table measured dp at 59 mm (8 fruits): the far value stays."""


def look_view_sigma(det: Detection) -> Detection:
    """``det``, detected in a look frame, with sigma3d calibrated for that view: the far
    frames' floor of a fitted cut zone is replaced by the look view's, and so is the sigma of a
    fruit centre measured in depth within ``SIGMA_LOOK_FRUIT_RANGE``."""
    sig = dict(det.sigma3d or keypoint_sigma(det))
    for k in ("P3", "P4"):
        m = det.method3d.get(k, "")
        if m in SIGMA_LOOK_BY_METHOD and sig.get(k, 0.0) <= SIGMA_BY_METHOD.get(m, 0.0) + 1e-9:
            sig[k] = SIGMA_LOOK_BY_METHOD[m]
    for k, p in det.kpts3d.items():
        m = det.method3d.get(k, "")
        if k in FRUIT_NAMES and m in SIGMA_LOOK_FRUIT and 0 < float(p[2]) < SIGMA_LOOK_FRUIT_RANGE:
            sig[k] = min(sig.get(k, np.inf), SIGMA_LOOK_FRUIT[m])
    return dataclasses.replace(det, sigma3d=sig)


def keypoint_sigma(det: Detection) -> dict[str, float]:
    """[m] 1-sigma per keypoint from how it was obtained (``Detection.method3d``)."""
    return {k: float(SIGMA_BY_METHOD.get(det.method3d.get(k, ""), SIGMA_DEFAULT)) for k in det.kpts3d}


def refine_detection(det: Detection, depth: np.ndarray, cam: CameraIntrinsics,
                     peduncle: Pixels | None = None, noise: float = float("nan")) -> Detection:
    """``det`` with its cut zone fitted to the depth points (when they support it; only the
    ``peduncle`` pixels when given) and a 3D uncertainty for every keypoint. ``noise``: the
    frame's depth noise s (sigma = s z^2, common.depth_noise), which widens the fit's inlier
    distance on a noisy frame."""
    sigma = keypoint_sigma(det)
    if det.source == "labels":
        return dataclasses.replace(det, sigma3d={k: 0.0 for k in det.kpts3d})
    # without a segmentation every depth point in the tube is a candidate, and leaves and stems
    # then pull the fit off more often than they help (measured: worse in 46 % of bunches)
    inlier = INLIER
    if np.isfinite(noise) and det.kpts3d:
        z = float(np.median([p[2] for p in det.kpts3d.values()]))
        inlier = float(np.clip(NOISE_INLIER_K * noise * z * z, INLIER, MAX_INLIER))
    fit = fit_cut_zone(det, depth, cam, peduncle, inlier=inlier) if peduncle is not None else None
    if fit is None:
        return dataclasses.replace(det, sigma3d=sigma)
    kp, meth = dict(det.kpts3d), dict(det.method3d)
    kp["P3"], kp["P4"] = fit.p3, fit.p4
    meth["P3"] = meth["P4"] = "cut_fit"
    sigma["P3"] = sigma["P4"] = fit.sigma
    kp2 = dict(det.kpts2d)
    for k in ("P3", "P4"):
        if kp[k][2] > 0:
            kp2[k] = cam.project(kp[k])
    return dataclasses.replace(det, kpts3d=kp, kpts2d=kp2, method3d=meth, sigma3d=sigma)
