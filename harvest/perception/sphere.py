"""RANSAC sphere fitting for fruit point clouds (TPD §2.12).

The inner loops (4-point solves, inlier counts, Gauss-Newton) are compiled kernels
(``harvest.kernels``: ahead of time at install, else numba's jit): as numpy calls on a few hundred
points they cost 4-8 us of call overhead each, which made these fits 60 % of the geometric
method's time.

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

from harvest import kernels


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
    return kernels.sphere_through(np.ascontiguousarray(points, dtype=np.float64), 1e-15)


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
    c, r = kernels.gauss_newton(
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
    found, c, r, inl = kernels.ransac(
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
