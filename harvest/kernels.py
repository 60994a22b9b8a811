"""The compiled inner loops of the geometric method and the collision certificates, in one module so they can be compiled ahead of time.

As numpy calls on a few hundred points these loops cost 4-8 us of call overhead per call (they
were 60 % of the geometric method's time), so they are numba code. Two ways to run them:
- **Ahead of time** (the default): ``setup.py`` compiles every kernel with a signature into the
  C extension ``harvest._kernels_aot`` at install (``numba.pycc``). Importing it takes under a
  millisecond and needs no numba at run time, where a numba JIT start costs ~0.8 s of every
  ``harvest plan`` process (its import and its CPU target's set-up, even from the disk cache).
- **Just in time**, when that extension is missing or was built from another version of this
  file (its ``source_hash`` differs: an edited checkout; ``pip install -e .`` rebuilds it), or
  with ``HARVEST_KERNELS=jit`` in the environment: ``numba.njit(signature, cache=True)``, compiled
  (or loaded from numba's disk cache) on import.

This module imports nothing of harvest: ``setup.py`` loads it by path, before harvest installs.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

SIGNATURES: dict[str, str] = {}
"""numba signature of every kernel that Python calls (what the ahead-of-time build exports)."""

SOURCE_HASH = int(hashlib.sha1(Path(__file__).read_bytes()).hexdigest()[:15], 16)
"""This file's version, compiled into the extension: a stale build is not used."""

JIT_ONLY = os.environ.get("HARVEST_KERNELS") in ("jit", "build")
"""Set by the ahead-of-time build itself ("build"), and by tests that compare the two ("jit")."""

DISK_CACHE = os.environ.get("HARVEST_KERNELS") != "build"
"""numba's disk cache for jitted kernels; never in the ahead-of-time build, whose isolated
environment cannot import harvest to unpickle a cached helper (a helper compiled for a second
argument type is looked up there), and which compiles each kernel once, ahead of time only."""


def _load_aot() -> Any:
    if JIT_ONLY:
        return None
    try:
        from harvest import _kernels_aot
    except ImportError:
        return None
    if _kernels_aot.source_hash() != SOURCE_HASH:
        import warnings

        warnings.warn("harvest._kernels_aot was built from another harvest/kernels.py: numba jits the kernels "
                      "instead (~0.8 s a process; `pip install -e .` rebuilds the extension)", stacklevel=2)
        return None
    return _kernels_aot


AOT = _load_aot()
"""The compiled extension, or None (then the kernels are numba-jitted on import)."""


def kernel(signature: str | None) -> Callable[[Callable[..., Any]], Any]:
    """Compile a kernel: the ahead-of-time one when built, else numba's jit. ``signature`` None:
    a helper that only other kernels call (compiled into them; plain Python when AOT is in use)."""

    def wrap(fn: Callable[..., Any]) -> Any:
        if signature is not None:
            SIGNATURES[fn.__name__] = signature
        if AOT is not None:
            return getattr(AOT, fn.__name__) if signature is not None else fn
        from numba import njit

        if signature is None:  # compiled into its callers, as each needs it
            return njit(cache=DISK_CACHE)(fn)
        if not DISK_CACHE:  # the ahead-of-time build compiles it (build()); jitted lazily, for a kernel that calls it
            return njit(cache=False)(fn)
        # eager, with the same signature as the extension: the two accept the same arguments
        return njit(signature, cache=True)(fn)

    return wrap


@kernel(None)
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


@kernel("Tuple((f8[:, :], f8[:]))(f8[:, :, :], f8)")
def sphere_through(points: np.ndarray, min_det: float) -> tuple[np.ndarray, np.ndarray]:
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


# 9 parameters: a numba kernel: flat arrays and scalars only
@kernel("Tuple((f8[:], f8))(f8[:, :], f8[:], f8, f8, f8, i8, f8, f8, f8)")
def gauss_newton(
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


@kernel(None)
def inlier_counts(points: np.ndarray, centres: np.ndarray, radii: np.ndarray, threshold: float) -> np.ndarray:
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
@kernel("Tuple((b1, f8[:], f8, b1[:]))(f8[:, :], i8[:, :], f8[:], f8, f8, f8, f8, f8[:], f8, f8)")
def ransac(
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
    hc, hr = sphere_through(samples, 1e-15)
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
    counts = inlier_counts(pts, centres, radii, threshold)
    best = int(np.argmax(counts))
    c, r = centres[best].copy(), radii[best]
    inl = np.abs(np.sqrt(((pts - c) ** 2).sum(1)) - r) < threshold
    for k in range(2):  # refit, re-select inliers with a slightly looser gate
        if inl.sum() < 4:
            break
        # the second pass starts converged: 3 iterations
        c, r = gauss_newton(pts[inl], c, r, r_min, r_max, 6 if k == 0 else 3, radius_prior, prior_w2,
                             0.5 * threshold)
        inl = np.abs(np.sqrt(((pts - c) ** 2).sum(1)) - r) < 1.5 * threshold
    return True, c, r, inl


@kernel("Tuple((f8[:, :], f8[:], f8[:], b1[:]))(f4[:, :, :], i8[:], i8[:], i8[:, :], i8[:, :], f8, f8)")
def window_fits(
    cloud: np.ndarray,
    su: np.ndarray,
    sv: np.ndarray,
    du: np.ndarray,
    dv: np.ndarray,
    gate: float,
    min_valid: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Algebraic sphere |q|^2 = 2 c.q + d through each seed's window of the organised cloud, q
    centred on the seed point (conditioning): window pixels (su + du[k, i], sv + dv[k, j]),
    clipped to the image, with depth within ``gate`` of the seed's. Returns centres (K, 3),
    radii (K,), rms residuals (K,) and whether the window had ``min_valid`` such pixels (K,)."""
    H, W = cloud.shape[0], cloud.shape[1]
    K, n = du.shape
    centre = np.zeros((K, 3))
    radius = np.zeros(K)
    rms = np.zeros(K)
    usable = np.zeros(K, np.bool_)
    Q = np.empty((n * n, 3))
    A = np.empty((4, 4))
    b = np.empty(4)
    for k in range(K):
        p0 = cloud[sv[k], su[k]]
        m = 0
        for i in range(n):
            u = min(max(su[k] + du[k, i], 0), W - 1)
            for j in range(n):
                v = min(max(sv[k] + dv[k, j], 0), H - 1)
                z = cloud[v, u, 2]
                if z > 0 and abs(z - p0[2]) < gate:
                    for a in range(3):
                        Q[m, a] = np.float64(cloud[v, u, a]) - np.float64(p0[a])
                    m += 1
        if m < min_valid:
            continue
        usable[k] = True
        A[:] = 0.0
        b[:] = 0.0
        for t in range(m):
            q2 = Q[t, 0] ** 2 + Q[t, 1] ** 2 + Q[t, 2] ** 2
            for a in range(3):
                b[a] += 2.0 * Q[t, a] * q2
                A[a, 3] += 2.0 * Q[t, a]
                for c in range(a, 3):
                    A[a, c] += 4.0 * Q[t, a] * Q[t, c]
            b[3] += q2
        A[3, 3] = m
        for a in range(4):
            A[a, a] += 1e-12
            for c in range(a):
                A[a, c] = A[c, a]
        A[3, 0], A[3, 1], A[3, 2] = A[0, 3], A[1, 3], A[2, 3]
        if solve4(A, b) == 0.0:
            usable[k] = False
            continue
        r = np.sqrt(max(b[3] + b[0] ** 2 + b[1] ** 2 + b[2] ** 2, 0.0))
        e = 0.0
        for t in range(m):
            d = np.sqrt((Q[t, 0] - b[0]) ** 2 + (Q[t, 1] - b[1]) ** 2 + (Q[t, 2] - b[2]) ** 2) - r
            e += d * d
        radius[k] = r
        rms[k] = np.sqrt(e / m)
        for a in range(3):
            centre[k, a] = b[a] + p0[a]
    return centre, radius, rms, usable


# 9 parameters: a numba kernel: flat arrays and scalars only
@kernel("Tuple((i8[:], i8[:], f8[:], f8[:]))(f8[:], f8, f8, f8, f8, f8, i8, i8, f8)")
def disc_pixels(
    centre: np.ndarray, radius: float, fx: float, fy: float, cx: float, cy: float, H: int, W: int, scale: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    z = centre[2]
    pu, pv = fx * centre[0] / z + cx, fy * centre[1] / z + cy
    r_px = scale * fx * radius / max(z - radius * 0.5, 1e-3)
    u0, u1 = int(max(pu - r_px, 0)), int(min(pu + r_px + 1, W))
    v0, v1 = int(max(pv - r_px, 0)), int(min(pv + r_px + 1, H))
    size = max(u1 - u0, 0) * max(v1 - v0, 0)
    uu, vv = np.empty(size, np.int64), np.empty(size, np.int64)
    front, rho = np.empty(size), np.empty(size)
    c2 = centre[0] ** 2 + centre[1] ** 2 + centre[2] ** 2
    lim2, r2 = (scale * radius) ** 2, radius**2
    m = 0
    for v in range(v0, v1):
        y = (v + 0.5 - cy) / fy
        for u in range(u0, u1):
            x = (u + 0.5 - cx) / fx
            inv = 1.0 / np.sqrt(x * x + y * y + 1.0)  # the unit ray's z
            t = (x * centre[0] + y * centre[1] + centre[2]) * inv
            perp2 = c2 - t * t
            if perp2 >= lim2:
                continue
            uu[m], vv[m] = u, v
            front[m] = (t - np.sqrt(r2 - perp2)) * inv if perp2 < r2 else np.nan  # z of the entry point
            rho[m] = np.sqrt(max(perp2, 0.0))
            m += 1
    return uu[:m], vv[:m], front[:m], rho[:m]


@kernel("Tuple((b1[:], i8, i8, f8))(f4[:, :], i8[:], i8[:], f8[:], f8[:], f8, f8)")
def free_space(
    depth: np.ndarray, uu: np.ndarray, vv: np.ndarray, front: np.ndarray, rho: np.ndarray, tol: float, radius: float
) -> tuple[np.ndarray, int, int, float]:
    """check_free_space's pixel pass, compiled: (on-surface mask, pixels behind the surface,
    pixels with depth, embedded)."""
    n = len(uu)
    on = np.zeros(n, np.bool_)
    rim = np.empty(n)
    n_behind, n_has, n_rim = 0, 0, 0
    for i in range(n):
        d = depth[vv[i], uu[i]]
        f = front[i]
        if not (d > 0 and f == f):
            continue
        n_has += 1
        if abs(d - f) <= tol:
            on[i] = True
        elif d > f + tol:
            n_behind += 1
        if rho[i] > 0.55 * radius and f - d > -tol and f - d < 0.5 * radius:
            rim[n_rim] = f - d
            n_rim += 1
    embedded = np.median(rim[:n_rim]) / tol if n_rim >= 10 else 0.0
    return on, n_behind, n_has, embedded


@kernel("f8[:, :](f8[:, :], i8[:])")
def centroids_by_code(points: np.ndarray, codes: np.ndarray) -> np.ndarray:
    """Mean of the points sharing a code, one row per distinct code in ascending order (one pass
    over the points sorted by code)."""
    order = np.argsort(codes, kind="mergesort")
    out = np.empty((len(codes), 3))
    m, n, i = 0, 0, 0
    while i < len(order):
        c = codes[order[i]]
        sx = sy = sz = 0.0
        n = 0
        while i < len(order) and codes[order[i]] == c:
            p = points[order[i]]
            sx += p[0]
            sy += p[1]
            sz += p[2]
            n += 1
            i += 1
        out[m, 0], out[m, 1], out[m, 2] = sx / n, sy / n, sz / n
        m += 1
    return out[:m]


@kernel("f8[:](f4[:, :], i8, i8, i8[:])")
def sheared_column_means(band: np.ndarray, u0: int, u1: int, shift: np.ndarray) -> np.ndarray:
    """Mean of ``band`` (rows, W) along each line u = u0 + j + shift[row], j in [0, u1 - u0);
    columns outside the image count 0."""
    n_rows, W = band.shape
    out = np.zeros(u1 - u0)
    for i in range(n_rows):
        for j in range(u1 - u0):
            c = u0 + j + shift[i]
            if 0 <= c < W:
                out[j] += band[i, c]
    return out / n_rows


@kernel(None)
def _keep_smallest(best: np.ndarray, m: int, k: int, d: float) -> int:
    """``best[:m]`` holds the ascending smallest of the distances seen (at most k): take ``d``
    in by insertion (the slot to fill, then sifted down into order); the new count."""
    if m == k and d >= best[k - 1]:
        return m
    pos = m if m < k else k - 1
    while pos > 0 and best[pos - 1] > d:
        best[pos] = best[pos - 1]
        pos -= 1
    best[pos] = d
    return m + 1 if m < k else m


@kernel("f8[:, :](f8[:, :], i8)")
def knn_brute(points: np.ndarray, k: int) -> np.ndarray:
    """(N, k) ascending distances from each point to its k nearest points (itself included):
    every pair, each row's k smallest kept by insertion (k is small: ~N^2 work, no sort)."""
    n = points.shape[0]
    out = np.empty((n, k))
    for i in range(n):
        best = out[i]
        m = 0
        for j in range(n):
            dx, dy, dz = points[j, 0] - points[i, 0], points[j, 1] - points[i, 1], points[j, 2] - points[i, 2]
            d = np.sqrt(dx**2 + dy**2 + dz**2)
            m = _keep_smallest(best, m, k, d)
    return out


@kernel(None)
def _grid_cells(points: np.ndarray, lo: np.ndarray, cell: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Each point's cell (N, 3) on a ``cell`` grid from ``lo``, the grid's dims (3,), the points
    in cell order (a stable sort of the cell codes) and their sorted codes."""
    n = points.shape[0]
    kp = np.empty((n, 3), np.int64)
    dims = np.zeros(3, np.int64)
    for i in range(n):
        for a in range(3):
            kp[i, a] = int(np.floor((points[i, a] - lo[a]) / cell))
            dims[a] = max(dims[a], kp[i, a] + 1)
    code = (kp[:, 0] * dims[1] + kp[:, 1]) * dims[2] + kp[:, 2]
    order = np.argsort(code, kind="mergesort")
    sorted_code = code[order]
    return kp, dims, order, sorted_code


@kernel("f8[:, :](f8[:, :], i8, f8)")
def knn_grid(points: np.ndarray, k: int, cell: float) -> np.ndarray:
    """:func:`knn_brute`'s answer, bit for bit, on a grid of ``cell`` [m]: each point scans the
    cells in rings about its own until its k-th distance is no farther than the scanned cube's
    nearest face (every point not scanned lies beyond it). The same pairs' distances by the same
    arithmetic, so the k smallest are the same values."""
    n = points.shape[0]
    out = np.empty((n, k))
    lo, ext = np.empty(3), np.empty(3)
    for a in range(3):
        lo[a] = points[:, a].min()
        ext[a] = points[:, a].max() - lo[a]
    # at most a few cells a point (a far outlier would make a fine grid huge): coarser cells
    while (ext[0] // cell + 1) * (ext[1] // cell + 1) * (ext[2] // cell + 1) > 4 * n + 64:
        cell *= 2.0
    kp, dims, order, sorted_code = _grid_cells(points, lo, cell)
    n_cells = dims[0] * dims[1] * dims[2]
    start = np.searchsorted(sorted_code, np.arange(n_cells + 1))
    far = max(dims[0], max(dims[1], dims[2]))
    for i in range(n):
        best = out[i]
        m = 0
        for r in range(far + 1):
            for cx in range(kp[i, 0] - r, kp[i, 0] + r + 1):
                if cx < 0 or cx >= dims[0]:
                    continue
                for cy in range(kp[i, 1] - r, kp[i, 1] + r + 1):
                    if cy < 0 or cy >= dims[1]:
                        continue
                    for cz in range(kp[i, 2] - r, kp[i, 2] + r + 1):
                        if cz < 0 or cz >= dims[2]:
                            continue
                        if max(abs(cx - kp[i, 0]), max(abs(cy - kp[i, 1]), abs(cz - kp[i, 2]))) != r:
                            continue  # an inner ring's cell: already scanned
                        c = (cx * dims[1] + cy) * dims[2] + cz
                        for s in range(start[c], start[c + 1]):
                            j = order[s]
                            dx, dy, dz = points[j, 0] - points[i, 0], points[j, 1] - points[i, 1], points[j, 2] - points[i, 2]
                            d = np.sqrt(dx**2 + dy**2 + dz**2)
                            m = _keep_smallest(best, m, k, d)
            if m == k:
                # every point not yet scanned lies outside the scanned cells' cube
                reach = np.inf
                for a in range(3):
                    p = points[i, a] - lo[a]
                    reach = min(reach, min(p - (kp[i, a] - r) * cell, (kp[i, a] + r + 1) * cell - p))
                if best[k - 1] <= reach - 1e-9 * cell:  # rounding in the cell indices
                    break
    return out


@kernel("Tuple((u1[:, :, :], f4[:, :]))(u1[:, :, :], f8[:, :])")
def half_images(rgb: np.ndarray, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """2x2 bins of an (H, W, C) uint8 image (the integer mean, sum >> 2) and of an (H, W) depth
    (the nearest value > 0 of each block, 0 where none): ``perception.common.half_resolution``."""
    H2, W2, C = depth.shape[0] // 2, depth.shape[1] // 2, rgb.shape[2]
    out = np.empty((H2, W2, C), np.uint8)
    d2 = np.empty((H2, W2), np.float32)
    for v in range(H2):
        for u in range(W2):
            for c in range(C):
                s = (np.uint16(rgb[2 * v, 2 * u, c]) + np.uint16(rgb[2 * v + 1, 2 * u, c])
                     + np.uint16(rgb[2 * v, 2 * u + 1, c]) + np.uint16(rgb[2 * v + 1, 2 * u + 1, c]))
                out[v, u, c] = np.uint8(s >> 2)
            m = np.inf
            for dv in range(2):
                for du in range(2):
                    x = depth[2 * v + dv, 2 * u + du]
                    if x > 0 and x < m:
                        m = x
            d2[v, u] = np.float32(m) if m < np.inf else np.float32(0.0)
    return out, d2


@kernel(None)
def _median(x: np.ndarray) -> float:
    """numpy's median of a 1-D array: the middle value, or the mean of the two middle ones."""
    s = np.sort(x)
    h = len(s) // 2
    return s[h] if len(s) % 2 else (s[h - 1] + s[h]) / 2.0


@kernel("f8[:, :](i8[:], i8[:], i8[:], i8[:], f8[:, :], f8[:], i8)")
def vote_clusters(neighbours: np.ndarray, ends: np.ndarray, counts: np.ndarray, order: np.ndarray,
                  centres: np.ndarray, radii: np.ndarray, min_votes: int) -> np.ndarray:
    """(M, 5) clusters (median centre x, y, z, median radius, votes) of the greedy vote
    (``harvest.perception.fruits.vote``): in ``order``, each unused candidate takes its unused
    ``neighbours[ends - counts : ends]`` when they are at least ``min_votes``."""
    used = np.zeros(len(radii), np.bool_)
    out = np.empty((len(order), 5))
    m = 0
    for i in order:
        if used[i]:
            continue
        idx = neighbours[ends[i] - counts[i] : ends[i]]
        idx = idx[~used[idx]]
        if len(idx) < min_votes:
            continue
        used[idx] = True
        for a in range(3):
            out[m, a] = _median(centres[idx, a])
        out[m, 3] = _median(radii[idx])
        out[m, 4] = len(idx)
        m += 1
    return out[:m]


@kernel("Tuple((i8[:], i8[:]))(f8[:, :], f8[:, :], i8[:], f8[:], f8)")
def grid_ball_pairs(points: np.ndarray, queries: np.ndarray, which: np.ndarray, radii: np.ndarray,
                    cell: float) -> tuple[np.ndarray, np.ndarray]:
    """(query, point) index pairs within ``radii[q]`` (inclusive) of the queries ``which``, on a
    grid of ``cell`` >= every such radius: each query scans its 27 neighbouring cells. Grouped by
    query in ``which`` order, points ascending within a query."""
    n = points.shape[0]
    lo = np.empty(3)
    for a in range(3):
        lo[a] = points[:, a].min()
    kp, dims, order, sorted_code = _grid_cells(points, lo, cell)
    cap = 64 * len(which) + 64
    qi = np.empty(cap, np.int64)
    pi = np.empty(cap, np.int64)
    m = 0
    buf = np.empty(n, np.int64)
    for w in range(len(which)):
        q = which[w]
        r2 = radii[q] ** 2
        c0 = int(np.floor((queries[q, 0] - lo[0]) / cell))
        c1 = int(np.floor((queries[q, 1] - lo[1]) / cell))
        c2 = int(np.floor((queries[q, 2] - lo[2]) / cell))
        k = 0
        for a in range(c0 - 1, c0 + 2):
            if a < 0 or a >= dims[0]:
                continue
            for b in range(c1 - 1, c1 + 2):
                if b < 0 or b >= dims[1]:
                    continue
                for c in range(c2 - 1, c2 + 2):
                    if c < 0 or c >= dims[2]:
                        continue
                    key = (a * dims[1] + b) * dims[2] + c
                    j = np.searchsorted(sorted_code, key)
                    while j < n and sorted_code[j] == key:
                        i = order[j]
                        dx, dy, dz = points[i, 0] - queries[q, 0], points[i, 1] - queries[q, 1], points[i, 2] - queries[q, 2]
                        if dx**2 + dy**2 + dz**2 <= r2:
                            buf[k] = i
                            k += 1
                        j += 1
        if m + k > cap:
            cap = 2 * (m + k)
            qi2, pi2 = np.empty(cap, np.int64), np.empty(cap, np.int64)
            qi2[:m], pi2[:m] = qi[:m], pi[:m]
            qi, pi = qi2, pi2
        found = np.sort(buf[:k])
        for t in range(k):
            qi[m + t] = q
            pi[m + t] = found[t]
        m += k
    return qi[:m], pi[:m]


@kernel("i4[:, :, :](i8[:, :], i8[:, :], i8[:])")
def occupancy_table(lo: np.ndarray, hi: np.ndarray, dims: np.ndarray) -> np.ndarray:
    """Summed-volume table of a ``dims`` cell grid in which the boxes of cells ``lo[k]`` to
    ``hi[k]`` (inclusive, clipped to the grid) are occupied: ``S[x, y, z]`` counts the occupied
    cells below (x, y, z), so S has one more cell per axis than the grid."""
    nx, ny, nz = dims[0], dims[1], dims[2]
    occ = np.zeros((nx, ny, nz), np.uint8)
    for k in range(lo.shape[0]):
        x0, y0, z0 = max(lo[k, 0], 0), max(lo[k, 1], 0), max(lo[k, 2], 0)
        x1, y1, z1 = min(hi[k, 0], nx - 1), min(hi[k, 1], ny - 1), min(hi[k, 2], nz - 1)
        for x in range(x0, x1 + 1):
            for y in range(y0, y1 + 1):
                for z in range(z0, z1 + 1):
                    occ[x, y, z] = 1
    S = np.zeros((nx + 1, ny + 1, nz + 1), np.int32)
    for x in range(nx):
        for y in range(ny):
            row = 0
            for z in range(nz):
                row += occ[x, y, z]
                S[x + 1, y + 1, z + 1] = row + S[x, y + 1, z + 1] + S[x + 1, y, z + 1] - S[x, y, z + 1]
    return S


@kernel("f8[:, :](f8[:, :], f8)")
def checkpoints(qs: np.ndarray, resolution: float) -> np.ndarray:
    """``harvest.motion.planning.checkpoints`` of a motion ``qs`` (N >= 1, n): its Python loop
    took half of a dense validation. The same operations in the same order, so the same bits."""
    N, m = qs.shape
    bound = 2
    for i in range(1, N):  # at most the sample before and ceil(|dq| / resolution) fill-ins each
        d = 0.0
        for j in range(m):
            d = max(d, abs(qs[i, j] - qs[i - 1, j]))
        bound += 2 + int(np.ceil(d / resolution))
    out = np.empty((bound, m))
    out[0] = qs[0]
    k, last, prev = 1, 0, -1
    for i in range(1, N):
        d = 0.0
        for j in range(m):
            d = max(d, abs(qs[i, j] - qs[last, j]))
        if d <= resolution:
            prev = i
            continue
        if prev >= 0:  # keep the farthest sample still within reach, then move on
            out[k] = qs[prev]
            k += 1
            last, prev = prev, -1
            d = 0.0
            for j in range(m):
                d = max(d, abs(qs[i, j] - qs[last, j]))
        if d > resolution:  # planning.densify's linear fill-ins, last -> i
            n = max(1, int(np.ceil(d / resolution - 1e-9)))
            for s in range(1, n + 1):
                t = s / n
                for j in range(m):
                    out[k, j] = qs[last, j] + t * (qs[i, j] - qs[last, j])
                k += 1
            last = i
        else:
            prev = i
    if prev >= 0:
        out[k] = qs[prev]
        k += 1
    return out[:k].copy()


# 8 parameters: a numba kernel: flat arrays and scalars only
@kernel("f8[:](f8[:, :], f8[:, :], f8[:, :], f8[:, :], f8[:, :], f8[:], f8[:, :, :], f8[:, :])")
def tool_penetration(D: np.ndarray, A: np.ndarray, X: np.ndarray, Y: np.ndarray, C: np.ndarray, r: np.ndarray,
                     swept: np.ndarray, hull: np.ndarray) -> np.ndarray:
    """(B,) how deep [m] the swept tool of candidate b reaches into the spheres (centres ``C``
    (N, 3), relative to the candidates' mean cut point; radii ``r``): 0 where it clears every
    one (``harvest.motion.cut_pose._penetration``, whose numpy passes this fuses). Candidate b's
    TCP axes are ``X[b]``, ``Y[b]``, ``A[b]`` at the mean cut point shifted by ``D[b]``; the
    tool is the boxes ``swept`` (M, 2, 3) in the TCP frame, their union box ``hull`` (2, 3)."""
    B, N, M = A.shape[0], C.shape[0], swept.shape[0]
    pen = np.zeros(B)
    E = np.empty((B, 3))
    for b in range(B):  # each candidate's own origin shift along its axes
        E[b, 0] = D[b, 0] * X[b, 0] + D[b, 1] * X[b, 1] + D[b, 2] * X[b, 2]
        E[b, 1] = D[b, 0] * Y[b, 0] + D[b, 1] * Y[b, 1] + D[b, 2] * Y[b, 2]
        E[b, 2] = D[b, 0] * A[b, 0] + D[b, 1] * A[b, 1] + D[b, 2] * A[b, 2]
    for n in range(N):
        c0, c1, c2, rn = C[n, 0], C[n, 1], C[n, 2], r[n]
        r2 = rn * rn
        for b in range(B):
            x = c0 * X[b, 0] + c1 * X[b, 1] + c2 * X[b, 2] - E[b, 0]
            y = c0 * Y[b, 0] + c1 * Y[b, 1] + c2 * Y[b, 2] - E[b, 1]
            z = c0 * A[b, 0] + c1 * A[b, 1] + c2 * A[b, 2] - E[b, 2]
            gx = max(max(hull[0, 0] - x, x - hull[1, 0]), 0.0)
            gy = max(max(hull[0, 1] - y, y - hull[1, 1]), 0.0)
            gz = max(max(hull[0, 2] - z, z - hull[1, 2]), 0.0)
            if gx * gx + gy * gy + gz * gz >= r2:
                continue  # clear of the union box: of every piece
            depth = -1.0
            for m in range(M):
                gx = max(max(swept[m, 0, 0] - x, x - swept[m, 1, 0]), 0.0)
                gy = max(max(swept[m, 0, 1] - y, y - swept[m, 1, 1]), 0.0)
                gz = max(max(swept[m, 0, 2] - z, z - swept[m, 1, 2]), 0.0)
                d2 = gx * gx + gy * gy + gz * gz
                if d2 < r2:
                    depth = max(depth, rn - np.sqrt(d2))
            if depth >= 0.0:
                pen[b] = max(pen[b], max(depth, 1e-12))  # a hit is > 0 however shallow
    return pen


@kernel(None)
def chain_frames(q: np.ndarray, M: np.ndarray, axes: np.ndarray, F: np.ndarray) -> None:
    """Writes every joint frame of a serial chain of revolute joints (placements ``M`` (n, 4, 4)
    in the parent's frame, axis 0/1/2 each) at ``q`` (n,) into ``F`` (n + 1, 4, 4); F[0] is the
    base (identity). Pinocchio's FK, to rounding (``harvest.motion.batch_ik.SerialChain.frames``)."""
    F[0] = 0.0
    for x in range(4):
        F[0, x, x] = 1.0
    for j in range(q.shape[0]):
        for r in range(4):
            for c in range(4):
                F[j + 1, r, c] = F[j, r, 0] * M[j, 0, c] + F[j, r, 1] * M[j, 1, c] + F[j, r, 2] * M[j, 2, c] + F[j, r, 3] * M[j, 3, c]
        a = axes[j]
        u, v = (a + 1) % 3, (a + 2) % 3
        cq, sq = np.cos(q[j]), np.sin(q[j])
        for r in range(3):
            fu, fv = F[j + 1, r, u], F[j + 1, r, v]
            F[j + 1, r, u] = fu * cq + fv * sq
            F[j + 1, r, v] = fv * cq - fu * sq


# 9 parameters: a numba kernel: flat arrays and scalars only
@kernel(None)
def boxes_free(F: np.ndarray, joint: np.ndarray, centre: np.ndarray, half_axes: np.ndarray,
               S: np.ndarray, origin: np.ndarray, cell: float, floor_z: float, lo: np.ndarray) -> bool:
    """Whether every moving box k (``centre[k]``, ``half_axes[k]`` in joint ``joint[k]``'s frame
    ``F[joint[k]]``), posed, has a world AABB above ``floor_z`` that touches no occupied cell of
    the summed-volume table ``S`` (:func:`occupancy_table`, cells of ``cell`` [m] from
    ``origin``). ``lo``: (6,) int64 scratch."""
    top0, top1, top2 = S.shape[0] - 1, S.shape[1] - 1, S.shape[2] - 1
    for k in range(joint.shape[0]):
        if joint[k] == 0:  # the base's geometry never moves: not in the scene test
            continue
        T = F[joint[k]]
        inside = True
        for a in range(3):
            c = T[a, 3]
            h = 0.0
            for b in range(3):
                c += T[a, b] * centre[k, b]
                h += abs(T[a, 0] * half_axes[k, 0, b] + T[a, 1] * half_axes[k, 1, b] + T[a, 2] * half_axes[k, 2, b])
            if a == 2 and c - h <= floor_z:
                return False
            top = top0 if a == 0 else (top1 if a == 1 else top2)
            lo[a] = max(int(np.floor((c - h - origin[a]) / cell)), 0)
            lo[3 + a] = min(int(np.floor((c + h - origin[a]) / cell)) + 1, top)
            if lo[3 + a] <= lo[a]:
                inside = False  # beyond the grid on this axis: no obstacle cell
        if inside:
            x0, y0, z0, x1, y1, z1 = lo[0], lo[1], lo[2], lo[3], lo[4], lo[5]
            count = (S[x1, y1, z1] - S[x0, y1, z1] - S[x1, y0, z1] - S[x1, y1, z0]
                     + S[x0, y0, z1] + S[x0, y1, z0] + S[x1, y0, z0] - S[x0, y0, z0])
            if count != 0:
                return False
    return True


@kernel(None)
def segments_distance2(P: np.ndarray, u: int, v: int) -> float:
    """Squared distance between segments ``P[u]`` and ``P[v]`` (rows: end a (3), end b (3))
    (Ericson, Real-Time Collision Detection 5.1.9), in scalars: no temporaries."""
    d1x, d1y, d1z = P[u, 3] - P[u, 0], P[u, 4] - P[u, 1], P[u, 5] - P[u, 2]
    d2x, d2y, d2z = P[v, 3] - P[v, 0], P[v, 4] - P[v, 1], P[v, 5] - P[v, 2]
    rx, ry, rz = P[u, 0] - P[v, 0], P[u, 1] - P[v, 1], P[u, 2] - P[v, 2]
    a = d1x * d1x + d1y * d1y + d1z * d1z
    e = d2x * d2x + d2y * d2y + d2z * d2z
    f = d2x * rx + d2y * ry + d2z * rz
    eps = 1e-12
    s, t = 0.0, 0.0
    if a <= eps and e <= eps:
        s, t = 0.0, 0.0
    elif a <= eps:
        t = min(max(f / e, 0.0), 1.0)
    else:
        c = d1x * rx + d1y * ry + d1z * rz
        if e <= eps:
            s = min(max(-c / a, 0.0), 1.0)
        else:
            b = d1x * d2x + d1y * d2y + d1z * d2z
            den = a * e - b * b
            s = min(max((b * f - c * e) / den, 0.0), 1.0) if den > eps else 0.0
            t = (b * s + f) / e
            if t < 0.0:
                s, t = min(max(-c / a, 0.0), 1.0), 0.0
            elif t > 1.0:
                s, t = min(max((b - c) / a, 0.0), 1.0), 1.0
    dx = rx + d1x * s - d2x * t
    dy = ry + d1y * s - d2y * t
    dz = rz + d1z * s - d2z * t
    return dx * dx + dy * dy + dz * dz


@kernel(None)
def pose_box(T: np.ndarray, centre: np.ndarray, half_axes: np.ndarray, C: np.ndarray, W: np.ndarray, row: int) -> None:
    """Writes box ``centre`` (3,), ``half_axes`` (3, 3) posed by ``T`` (4, 4) into ``C[row]``, ``W[row]``."""
    for x in range(3):
        C[row, x] = T[x, 3] + T[x, 0] * centre[0] + T[x, 1] * centre[1] + T[x, 2] * centre[2]
        for c in range(3):
            W[row, x, c] = T[x, 0] * half_axes[0, c] + T[x, 1] * half_axes[1, c] + T[x, 2] * half_axes[2, c]


@kernel(None)
def separated_on(L0: float, L1: float, L2: float, C: np.ndarray, W: np.ndarray, u: int, v: int) -> bool:
    """Whether axis L separates posed boxes u and v (any length: both sides scale with it)."""
    d = abs(L0 * (C[v, 0] - C[u, 0]) + L1 * (C[v, 1] - C[u, 1]) + L2 * (C[v, 2] - C[u, 2]))
    r = 0.0
    for c in range(3):
        r += abs(L0 * W[u, 0, c] + L1 * W[u, 1, c] + L2 * W[u, 2, c])
        r += abs(L0 * W[v, 0, c] + L1 * W[v, 1, c] + L2 * W[v, 2, c])
    return d > r


@kernel(None)
def boxes_meet(C: np.ndarray, W: np.ndarray, u: int, v: int) -> bool:
    """Whether posed boxes u and v overlap: no separating axis among their 15 candidates."""
    for c in range(3):
        if separated_on(W[u, 0, c], W[u, 1, c], W[u, 2, c], C, W, u, v):
            return False
        if separated_on(W[v, 0, c], W[v, 1, c], W[v, 2, c], C, W, u, v):
            return False
    for i in range(3):
        a0, a1, a2 = W[u, 0, i], W[u, 1, i], W[u, 2, i]
        for j in range(3):
            b0, b1, b2 = W[v, 0, j], W[v, 1, j], W[v, 2, j]
            if separated_on(a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0, C, W, u, v):
                return False
    return True


# 13 parameters: a numba kernel: flat arrays and scalars only
@kernel(None)
def geometries_apart(F: np.ndarray, joint: np.ndarray, caps: np.ndarray, box_joint: np.ndarray,
                     centre: np.ndarray, half_axes: np.ndarray, first_box: np.ndarray, first: np.ndarray,
                     second: np.ndarray, P: np.ndarray, C: np.ndarray, W: np.ndarray, posed: np.ndarray) -> bool:
    """Whether every geometry pair (``first[p]``, ``second[p]``) is apart at joint frames ``F``:
    its capsules ``caps`` (rows a (3), b (3), radius in joint ``joint[g]``'s frame) are, or else
    no box of one overlaps a box of the other (boxes ``first_box[g]`` to ``first_box[g + 1]`` of
    geometry g). P, C, W, posed: scratch of (G, 7), (K, 3), (K, 3, 3), (K,)."""
    for g in range(joint.shape[0]):
        T = F[joint[g]]
        for x in range(3):
            P[g, x] = T[x, 3] + T[x, 0] * caps[g, 0] + T[x, 1] * caps[g, 1] + T[x, 2] * caps[g, 2]
            P[g, 3 + x] = T[x, 3] + T[x, 0] * caps[g, 3] + T[x, 1] * caps[g, 4] + T[x, 2] * caps[g, 5]
        P[g, 6] = caps[g, 6]
    posed[:] = False
    for p in range(first.shape[0]):
        u, v = first[p], second[p]
        if segments_distance2(P, u, v) > (P[u, 6] + P[v, 6]) ** 2:
            continue
        for g in (u, v):
            for b in range(first_box[g], first_box[g + 1]):
                if not posed[b]:
                    pose_box(F[box_joint[b]], centre[b], half_axes[b], C, W, b)
                    posed[b] = True
        for bu in range(first_box[u], first_box[u + 1]):
            for bv in range(first_box[v], first_box[v + 1]):
                if boxes_meet(C, W, bu, bv):
                    return False
    return True


# 15 parameters: a numba kernel: flat arrays and scalars only
@kernel("b1[:, :](f8[:, :], f8[:, :, :], i8[:], i8[:], f8[:, :], f8[:, :, :], i4[:, :, :], f8[:], f8, f8, "
        "i8[:], f8[:, :], i8[:], i8[:], i8[:])")
def certify(Q: np.ndarray, M: np.ndarray, axes: np.ndarray, joint: np.ndarray, centre: np.ndarray,
            half_axes: np.ndarray, S: np.ndarray, origin: np.ndarray, cell: float, floor_z: float,
            capsule_joint: np.ndarray, caps: np.ndarray, first_box: np.ndarray, first: np.ndarray,
            second: np.ndarray) -> np.ndarray:
    """(N, 2) for configurations ``Q`` (N, n) of a serial chain (:func:`chain_frames`): whether
    the robot's boxes are clear of the scene (:func:`boxes_free`) and, where they are, whether
    its SRDF pairs are apart (:func:`geometries_apart`; False where not tested)."""
    n, k = Q.shape[0], joint.shape[0]
    out = np.zeros((n, 2), np.bool_)
    F = np.empty((Q.shape[1] + 1, 4, 4))
    lo = np.empty(6, np.int64)
    P = np.empty((capsule_joint.shape[0], 7))
    C = np.empty((k, 3))
    W = np.empty((k, 3, 3))
    posed = np.zeros(k, np.bool_)
    for i in range(n):
        chain_frames(Q[i], M, axes, F)
        if not boxes_free(F, joint, centre, half_axes, S, origin, cell, floor_z, lo):
            continue
        out[i, 0] = True
        out[i, 1] = geometries_apart(F, capsule_joint, caps, joint, centre, half_axes, first_box, first, second,
                                     P, C, W, posed)
    return out


def build(output_dir: str) -> Any:
    """The ``numba.pycc.CC`` that compiles every signed kernel into ``harvest._kernels_aot``."""
    from numba.pycc import CC

    cc = CC("_kernels_aot", __name__)  # loaded as harvest.kernels: the extension is harvest._kernels_aot
    cc.output_dir = output_dir
    cc.verbose = False
    for name, sig in SIGNATURES.items():
        fn = globals()[name]
        cc.export(name, sig)(getattr(fn, "py_func", fn))
    h = SOURCE_HASH

    def source_hash() -> int:
        return h

    cc.export("source_hash", "i8()")(source_hash)
    return cc
