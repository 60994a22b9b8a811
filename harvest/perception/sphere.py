"""RANSAC sphere fitting for fruit point clouds (TPD §2.12).

The inner loops (4-point solves, inlier counts, Gauss-Newton) are compiled with numba: as numpy
calls on a few hundred points they cost 4-8 us of call overhead each, which made these fits 60 %
of the geometric method's time.

The fit runs in three steps:
1. Vectorised RANSAC: many random 4-point samples are solved at once (the algebraic sphere
   through 4 points is a 4x4 linear system), each hypothesis is scored by its inlier count.
   Hypotheses outside the radius bounds, or whose centre is not *behind* the observed surface
   as seen from the camera, are rejected: a depth camera only sees the near cap of a fruit.
2. Least-squares refit (algebraic) on the best inlier set.
3. A few Gauss-Newton steps on the geometric residual |p - c| - r, which removes the bias the
   algebraic fit has on small caps. The radius is clamped into the bounds, because a 30-degree
   cap cannot tell r apart from the centre depth; the clamp keeps the centre physically plausible.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit


class SphereFit(NamedTuple):
    """Result of :func:`fit_sphere_ransac`."""

    center: np.ndarray
    """(3,) sphere centre [m], same frame as the points."""
    radius: float
    """[m]"""
    inliers: np.ndarray
    """(N,) bool mask of the input points within the inlier threshold."""
    rms: float
    """RMS geometric residual of the inliers [m]."""


@njit(cache=True)
def solve4(A: np.ndarray, b: np.ndarray) -> float:
    """Solve the 4x4 system A x = b in place (Gaussian elimination, partial pivoting; b becomes
    x). Returns det(A); 0 when singular (then b is left unsolved)."""
    det = 1.0
    for k in range(4):
        p = k
        for i in range(k + 1, 4):
            if abs(A[i, k]) > abs(A[p, k]):
                p = i
        if A[p, k] == 0.0:
            return 0.0
        if p != k:
            for j in range(4):
                A[k, j], A[p, j] = A[p, j], A[k, j]
            b[k], b[p] = b[p], b[k]
            det = -det
        det *= A[k, k]
        for i in range(k + 1, 4):
            f = A[i, k] / A[k, k]
            for j in range(k, 4):
                A[i, j] -= f * A[k, j]
            b[i] -= f * b[k]
    for k in range(3, -1, -1):
        for j in range(k + 1, 4):
            b[k] -= A[k, j] * b[j]
        b[k] /= A[k, k]
    return det


@njit(cache=True)
def _sphere_through(points: np.ndarray, min_det: float) -> tuple[np.ndarray, np.ndarray]:
    K = points.shape[0]
    c = np.full((K, 3), np.nan)
    r = np.full(K, np.nan)
    A = np.empty((4, 4))
    b = np.empty(4)
    for k in range(K):
        for i in range(4):
            for j in range(3):
                A[i, j] = 2.0 * points[k, i, j]
            A[i, 3] = 1.0
            b[i] = points[k, i, 0] ** 2 + points[k, i, 1] ** 2 + points[k, i, 2] ** 2
        if abs(solve4(A, b)) <= min_det:
            continue
        r2 = b[3] + b[0] ** 2 + b[1] ** 2 + b[2] ** 2
        c[k, 0], c[k, 1], c[k, 2] = b[0], b[1], b[2]
        if r2 > 0:
            r[k] = np.sqrt(r2)
    return c, r


def sphere_through(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Algebraic spheres through batches of 4 points.

    points: (K, 4, 3). Returns centres (K, 3) and radii (K,); degenerate (coplanar) samples give
    NaN. Uses |p|^2 = 2 c.p + (r^2 - |c|^2), linear in (c, d).
    """
    return _sphere_through(np.ascontiguousarray(points, dtype=np.float64), 1e-15)


# 9 parameters: a numba kernel: flat arrays and scalars only
@njit(cache=True)
def _gauss_newton(
    points: np.ndarray,
    c0: np.ndarray,
    r0: float,
    r_min: float,
    r_max: float,
    iterations: int,
    radius_prior: float,
    prior_w2: float,
    scale: float,
) -> tuple[np.ndarray, float]:
    """refine_sphere's loop, compiled: one pass over the points per iteration accumulates the
    4x4 normal equations. radius_prior NaN: none; scale <= 0: unweighted."""
    n_pts = points.shape[0]
    c = c0.copy()
    r = min(max(r0, r_min), r_max)
    A = np.empty((4, 4))
    g = np.empty(4)
    J = np.empty(4)
    for _ in range(iterations):
        A[:] = 0.0
        g[:] = 0.0
        for i in range(n_pts):
            dx, dy, dz = points[i, 0] - c[0], points[i, 1] - c[1], points[i, 2] - c[2]
            n = max(np.sqrt(dx * dx + dy * dy + dz * dz), 1e-9)
            res = n - r
            J[0], J[1], J[2], J[3] = -dx / n, -dy / n, -dz / n, -1.0  # d res / d (c, r)
            w = 1.0 / (1.0 + (res / scale) ** 2) if scale > 0 else 1.0  # Cauchy weights
            for a in range(4):
                g[a] -= w * J[a] * res
                for b in range(a, 4):
                    A[a, b] += w * J[a] * J[b]
        for a in range(4):
            A[a, a] += 1e-12
            for b in range(a):
                A[a, b] = A[b, a]
        if radius_prior == radius_prior:  # not NaN
            A[3, 3] += prior_w2
            g[3] -= prior_w2 * (r - radius_prior)
        if solve4(A, g) == 0.0:
            break
        for a in range(3):
            c[a] += g[a]
        r_free = r + g[3]
        r_new = min(max(r_free, r_min), r_max)
        if r_new != r_free:
            # radius hit a bound: one Gauss-Newton step for the centre alone with r fixed
            A[:] = 0.0
            A[3, 3] = 1.0
            J[:] = 0.0
            for i in range(n_pts):
                dx, dy, dz = points[i, 0] - c[0], points[i, 1] - c[1], points[i, 2] - c[2]
                n = max(np.sqrt(dx * dx + dy * dy + dz * dz), 1e-9)
                res = n - r_new
                u0, u1, u2 = -dx / n, -dy / n, -dz / n
                A[0, 0] += u0 * u0
                A[0, 1] += u0 * u1
                A[0, 2] += u0 * u2
                A[1, 1] += u1 * u1
                A[1, 2] += u1 * u2
                A[2, 2] += u2 * u2
                J[0] -= u0 * res
                J[1] -= u1 * res
                J[2] -= u2 * res
            A[1, 0], A[2, 0], A[2, 1] = A[0, 1], A[0, 2], A[1, 2]
            for a in range(3):
                A[a, a] += 1e-12
            if solve4(A, J) != 0.0:
                for a in range(3):
                    c[a] += J[a]
        r = r_new
        if g[0] ** 2 + g[1] ** 2 + g[2] ** 2 + g[3] ** 2 < 1e-12:  # [m^2] converged
            break
    return c, r


# 9 parameters: a numerical kernel: the fit and its robust-loss settings
def refine_sphere(
    points: np.ndarray,
    center: np.ndarray,
    radius: float,
    r_min: float,
    r_max: float,
    iterations: int = 6,
    radius_prior: float | None = None,
    prior_weight: float = 1.0,
    scale: float | None = None,
) -> tuple[np.ndarray, float]:
    """Gauss-Newton on the geometric residual |p - c| - r, radius clamped to [r_min, r_max].

    radius_prior [m], if given, adds one residual row ``prior_weight * (r - radius_prior)``: a
    Gaussian prior with sigma = (point noise sigma) / prior_weight. Large caps override it; small
    caps, which cannot separate the radius from the centre depth, are held near it.
    scale [m], if given, makes it iteratively reweighted with Cauchy weights 1 / (1 + (res/scale)^2),
    so that the few outliers that pass an inlier gate cannot tilt a small cap.
    """
    c, r = _gauss_newton(
        np.ascontiguousarray(points, dtype=np.float64),
        np.asarray(center, dtype=np.float64).reshape(3),
        float(radius),
        float(r_min),
        float(r_max),
        int(iterations),
        float("nan") if radius_prior is None else float(radius_prior),
        float(prior_weight) ** 2,
        -1.0 if scale is None else float(scale),
    )
    return c, float(r)


@njit(cache=True)
def _inlier_counts(points: np.ndarray, centres: np.ndarray, radii: np.ndarray, threshold: float) -> np.ndarray:
    """(K,) number of points within ``threshold`` of each of K spheres' surfaces."""
    counts = np.zeros(len(centres), np.int64)
    for k in range(len(centres)):
        cx, cy, cz, r = centres[k, 0], centres[k, 1], centres[k, 2], radii[k]
        for i in range(len(points)):
            d = np.sqrt((points[i, 0] - cx) ** 2 + (points[i, 1] - cy) ** 2 + (points[i, 2] - cz) ** 2)
            if abs(d - r) < threshold:
                counts[k] += 1
    return counts


# 10 parameters: a numba kernel: flat arrays and scalars only
@njit(cache=True)
def _ransac(
    pts: np.ndarray,
    idx: np.ndarray,
    init_c: np.ndarray,
    init_r: float,
    r_min: float,
    r_max: float,
    radius_prior: float,
    viewpoint: np.ndarray,
    threshold: float,
    prior_w2: float,
) -> tuple[bool, np.ndarray, float, np.ndarray]:
    """fit_sphere_ransac after its sampling, compiled: hypotheses through the sampled 4-point
    sets ``idx`` (K, 4) (plus ``init_c``/``init_r`` unless NaN), the bounds / radius-prior /
    behind-the-surface tests (``viewpoint`` NaN: none), the best inlier count, then two robust
    refits re-selecting the inliers. Returns (found, centre, radius, inlier mask)."""
    n = len(pts)
    samples = np.empty((len(idx), 4, 3))
    for k in range(len(idx)):
        for j in range(4):
            samples[k, j] = pts[idx[k, j]]
    hc, hr = _sphere_through(samples, 1e-15)
    has_init = init_r == init_r
    K = len(hr) + (1 if has_init else 0)
    centres = np.empty((K, 3))
    radii = np.empty(K)
    off = 0
    if has_init:
        centres[0], radii[0] = init_c, init_r
        off = 1
    centres[off:], radii[off:] = hc, hr
    has_vp = viewpoint[0] == viewpoint[0]
    mean = np.zeros(3)
    for i in range(n):
        mean += pts[i]
    mean /= n
    mean_range = np.sqrt(np.sum((mean - viewpoint) ** 2)) if has_vp else 0.0
    ok = np.zeros(K, np.bool_)
    for k in range(K):
        rk = radii[k]
        good = rk == rk and rk >= r_min * 0.8 and rk <= r_max * 1.25
        if good and radius_prior == radius_prior:
            good = abs(rk - radius_prior) < 0.4 * radius_prior
        if good and has_vp:
            good = np.sqrt(np.sum((centres[k] - viewpoint) ** 2)) > mean_range
        ok[k] = good
    if not ok.any():
        # no valid hypothesis (e.g. a nearly flat patch): start from the centroid pushed back
        # along the viewing ray by the mid radius, which the refinement then corrects
        if not has_vp:
            return False, np.zeros(3), 0.0, np.zeros(n, np.bool_)
        ray = mean - viewpoint
        ray /= max(np.sqrt(np.sum(ray**2)), 1e-9)
        r0 = radius_prior if radius_prior == radius_prior else 0.5 * (r_min + r_max)
        centres = (mean + ray * r0).reshape(1, 3)
        radii = np.array([r0])
    else:
        centres, radii = centres[ok], radii[ok]
    counts = _inlier_counts(pts, centres, radii, threshold)
    best = int(np.argmax(counts))
    c, r = centres[best].copy(), radii[best]
    inl = np.abs(np.sqrt(((pts - c) ** 2).sum(1)) - r) < threshold
    for k in range(2):  # refit, re-select inliers with a slightly looser gate
        if inl.sum() < 4:
            break
        # the second pass starts converged: 3 iterations
        c, r = _gauss_newton(pts[inl], c, r, r_min, r_max, 6 if k == 0 else 3, radius_prior, prior_w2,
                             0.5 * threshold)
        inl = np.abs(np.sqrt(((pts - c) ** 2).sum(1)) - r) < 1.5 * threshold
    return True, c, r, inl


# 10 parameters: a numerical kernel: points, normals and the RANSAC budget
def fit_sphere_ransac(
    points: np.ndarray,
    *,
    threshold: float = 0.002,
    r_min: float = 0.01,
    r_max: float = 0.04,
    iterations: int = 256,
    viewpoint: np.ndarray | None = None,
    radius_prior: float | None = None,
    radius_sigma: float = 0.003,
    initial: tuple[np.ndarray, float] | None = None,
    rng: np.random.Generator | int | None = 0,
) -> SphereFit | None:
    """Fit a sphere to (N, 3) points with outliers.

    threshold: inlier distance |d - r| [m]. r_min, r_max: radius bounds [m].
    viewpoint: (3,) camera position in the points' frame; when given, the centre must lie
    farther from it than the mean surface point (the camera sees the near cap only).
    radius_prior: expected radius [m] (e.g. from the 2D silhouette); hypotheses more than 40 %
    off are rejected and the refinement is pulled towards it. Small caps (< 40 degrees) cannot
    separate the radius from the centre depth without it. radius_sigma [m]: its uncertainty
    (the point noise is taken as threshold / 2). initial: an extra (centre, radius) hypothesis.
    Returns None when fewer than 4 points or no hypothesis satisfies the bounds.
    """
    allp = np.asarray(points, dtype=float)
    finite = np.isfinite(allp).all(axis=1)
    pts = np.ascontiguousarray(allp if finite.all() else allp[finite])
    n = len(pts)
    if n < 4:
        return None
    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    idx = gen.integers(0, n, size=(iterations, 4))
    nan3 = np.full(3, np.nan)
    found, c, r, inl = _ransac(
        pts,
        idx,
        nan3 if initial is None else np.asarray(initial[0], float).reshape(3),
        np.nan if initial is None else float(initial[1]),
        float(r_min),
        float(r_max),
        np.nan if radius_prior is None else float(radius_prior),
        nan3 if viewpoint is None else np.asarray(viewpoint, float).reshape(3),
        float(threshold),
        (0.5 * threshold / radius_sigma) ** 2,
    )
    if not found:
        return None
    r = float(r)
    # map the inlier mask back to the caller's (unfiltered) indexing
    full = finite.copy()
    full[finite] = inl
    res = np.linalg.norm(pts[inl] - c, axis=1) - r if inl.any() else np.array([np.inf])
    return SphereFit(center=c, radius=r, inliers=full, rms=float(np.sqrt(np.mean(res**2))))


def sample_sphere_cap(
    center: np.ndarray,
    radius: float,
    n: int,
    viewpoint: np.ndarray,
    max_angle: float,
    rng: np.random.Generator,
) -> np.ndarray:
    """n points on the cap of a sphere facing ``viewpoint`` within ``max_angle`` [rad] of the
    direction to it (test and benchmark helper)."""
    axis = np.asarray(viewpoint, dtype=float) - center
    axis /= np.linalg.norm(axis)
    # uniform on the cap: cos(theta) uniform in [cos(max_angle), 1]
    ct = rng.uniform(np.cos(max_angle), 1.0, n)
    st = np.sqrt(1 - ct**2)
    ph = rng.uniform(0, 2 * np.pi, n)
    helper = np.array([1.0, 0, 0]) if abs(axis[0]) < 0.9 else np.array([0, 1.0, 0])
    u = np.cross(axis, helper)
    u /= np.linalg.norm(u)
    v = np.cross(axis, u)
    dirs = ct[:, None] * axis + st[:, None] * (np.cos(ph)[:, None] * u + np.sin(ph)[:, None] * v)
    return center + radius * dirs
