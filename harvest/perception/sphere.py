"""RANSAC sphere fitting for fruit point clouds (TPD §2.12), in numpy.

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


def sphere_through(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Algebraic spheres through batches of 4 points.

    points: (K, 4, 3). Returns centres (K, 3) and radii (K,); degenerate (coplanar) samples give
    NaN. Uses |p|^2 = 2 c.p + (r^2 - |c|^2), linear in (c, d).
    """
    A = np.concatenate([2.0 * points, np.ones(points.shape[:2] + (1,))], axis=2)  # (K, 4, 4)
    b = np.sum(points**2, axis=2)  # (K, 4)
    det = np.linalg.det(A)
    ok = np.abs(det) > 1e-15
    sol = np.full((len(points), 4), np.nan)
    if np.any(ok):
        sol[ok] = np.linalg.solve(A[ok], b[ok][..., None])[..., 0]
    c = sol[:, :3]
    r2 = sol[:, 3] + np.sum(c**2, axis=1)
    r = np.sqrt(np.where(r2 > 0, r2, np.nan))
    return c, r


def fit_sphere_lsq(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Algebraic least-squares sphere through (N>=4, 3) points."""
    A = np.c_[2.0 * points, np.ones(len(points))]
    b = np.sum(points**2, axis=1)
    sol, *_ = np.linalg.lstsq(A, b, rcond=None)
    c = sol[:3]
    return c, float(np.sqrt(max(sol[3] + c @ c, 0.0)))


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
    c = np.asarray(center, dtype=float).copy()
    r = float(np.clip(radius, r_min, r_max))
    J = np.empty((len(points), 4))
    J[:, 3] = -1.0
    eye4 = 1e-12 * np.eye(4)
    for _ in range(iterations):
        d = points - c
        n = np.sqrt(np.einsum("ij,ij->i", d, d))
        np.maximum(n, 1e-9, out=n)
        res = n - r
        J[:, :3] = d / -n[:, None]  # d res / d (c, r)
        if scale is not None:
            w = 1.0 / (1.0 + (res / scale) ** 2)  # Cauchy weights
            JtJ, Jtr = (J.T * w) @ J, J.T @ (w * res)
        else:
            JtJ, Jtr = J.T @ J, J.T @ res  # normal equations: 4x4, much cheaper than lstsq
        if radius_prior is not None:
            JtJ[3, 3] += prior_weight**2
            Jtr[3] += prior_weight**2 * (r - radius_prior)
        try:
            step = np.linalg.solve(JtJ + eye4, -Jtr)
        except np.linalg.LinAlgError:
            break
        c = c + step[:3]
        r_new = float(np.clip(r + step[3], r_min, r_max))
        if r_new != r + step[3]:
            # radius hit a bound: re-solve the centre alone with r fixed
            d = points - c
            n = np.maximum(np.sqrt(np.einsum("ij,ij->i", d, d)), 1e-9)
            J3 = d / -n[:, None]
            c = c + np.linalg.solve(J3.T @ J3 + 1e-12 * np.eye(3), -J3.T @ (n - r_new))
        r = r_new
        if step @ step < 1e-12:  # [m^2] converged
            break
    return c, r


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
    pts = np.asarray(points, dtype=float)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    n = len(pts)
    if n < 4:
        return None
    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    idx = gen.integers(0, n, size=(iterations, 4))
    centres, radii = sphere_through(pts[idx])
    if initial is not None:  # a known good guess competes with the random hypotheses
        centres = np.r_[np.asarray(initial[0], float)[None], centres]
        radii = np.r_[float(initial[1]), radii]
    ok = np.isfinite(radii) & (radii >= r_min * 0.8) & (radii <= r_max * 1.25)
    if radius_prior is not None:
        ok &= np.abs(radii - radius_prior) < 0.4 * radius_prior
    if viewpoint is not None:
        vp = np.asarray(viewpoint, dtype=float)
        mean_range = np.linalg.norm(pts.mean(axis=0) - vp)
        ok &= np.linalg.norm(centres - vp, axis=1) > mean_range
    if not np.any(ok):
        # no valid hypothesis (e.g. a nearly flat patch): start from the centroid pushed back
        # along the viewing ray by the mid radius, which the refinement then corrects
        if viewpoint is None:
            return None
        ray = pts.mean(axis=0) - np.asarray(viewpoint, dtype=float)
        ray /= max(np.linalg.norm(ray), 1e-9)
        r0 = radius_prior if radius_prior is not None else 0.5 * (r_min + r_max)
        centres, radii = (pts.mean(axis=0) + ray * r0)[None], np.array([r0])
        ok = np.array([True])
    centres, radii = centres[ok], radii[ok]
    # score in chunks to bound memory: (K, N) residual matrix
    counts = np.empty(len(centres), dtype=int)
    for s in range(0, len(centres), 64):
        d = np.linalg.norm(pts[None] - centres[s : s + 64, None], axis=2)
        counts[s : s + 64] = np.sum(np.abs(d - radii[s : s + 64, None]) < threshold, axis=1)
    best = int(np.argmax(counts))
    c, r = centres[best], float(radii[best])
    inl = np.abs(np.linalg.norm(pts - c, axis=1) - r) < threshold
    for k in range(2):  # refit, re-select inliers with a slightly looser gate
        if inl.sum() < 4:
            break
        c, r = refine_sphere(
            pts[inl],
            c,
            r,
            r_min,
            r_max,
            iterations=6 if k == 0 else 3,  # the second pass starts converged
            radius_prior=radius_prior,
            prior_weight=0.5 * threshold / radius_sigma,
            scale=0.5 * threshold,
        )
        inl = np.abs(np.linalg.norm(pts - c, axis=1) - r) < 1.5 * threshold
    # map the inlier mask back to the caller's (unfiltered) indexing
    full = np.zeros(len(points), dtype=bool)
    full[np.flatnonzero(np.all(np.isfinite(np.asarray(points, dtype=float)), axis=1))] = inl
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
