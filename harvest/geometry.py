"""Small geometric helpers shared by stages: rigid transforms and primitive builders."""

from __future__ import annotations

import math

import numpy as np

from harvest import kernels
from harvest.types import Primitive


def make_T(R: np.ndarray | None = None, t: np.ndarray | None = None) -> np.ndarray:
    """4x4 transform from a rotation (3, 3) and a translation (3,) [m]."""
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    if t is not None:
        T[:3, 3] = t
    return T


def inv_T(T: np.ndarray) -> np.ndarray:
    R, t = T[:3, :3], T[:3, 3]
    return make_T(R.T, -R.T @ t)


def cross3(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Cross product of two 3-vectors (np.cross costs ~15 us of argument handling)."""
    return np.array([u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0]])


def segment_pose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(4, 4) pose whose z axis runs from a to b, centred at their midpoint."""
    # scalar arithmetic in the order numpy did it (bitwise the same pose, 4x faster): a
    # planning scene builds thousands of these capsule poses
    ax, ay, az = float(a[0]), float(a[1]), float(a[2])
    bx, by, bz = float(b[0]), float(b[1]), float(b[2])
    zx, zy, zz = bx - ax, by - ay, bz - az
    n = math.sqrt(zx * zx + zy * zy + zz * zz)
    if n > 1e-12:
        zx, zy, zz = zx / n, zy / n, zz / n
    else:
        zx, zy, zz = 0.0, 0.0, 1.0
    if abs(zx) < 0.9:  # x = z cross (1, 0, 0)
        xx, xy, xz = zy * 0.0 - zz * 0.0, zz * 1.0 - zx * 0.0, zx * 0.0 - zy * 1.0
    else:  # x = z cross (0, 1, 0)
        xx, xy, xz = zy * 0.0 - zz * 1.0, zz * 0.0 - zx * 0.0, zx * 1.0 - zy * 0.0
    m = math.sqrt(xx * xx + xy * xy + xz * xz)
    xx, xy, xz = xx / m, xy / m, xz / m
    yx, yy, yz = zy * xz - zz * xy, zz * xx - zx * xz, zx * xy - zy * xx
    return np.array([[xx, yx, zx, (ax + bx) / 2], [xy, yy, zy, (ay + by) / 2], [xz, yz, zz, (az + bz) / 2],
                     [0.0, 0.0, 0.0, 1.0]])


def capsule_between(name: str, a: np.ndarray, b: np.ndarray, radius: float, part: str, bunch: int = -1) -> Primitive:
    """A capsule whose cylinder axis runs from a to b (base frame) [m]."""
    dx, dy, dz = float(b[0]) - float(a[0]), float(b[1]) - float(a[1]), float(b[2]) - float(a[2])
    length = math.sqrt(dx * dx + dy * dy + dz * dz)  # = np.linalg.norm bit for bit, without its overhead
    return Primitive(name, "capsule", segment_pose(a, b), (float(radius), length), part, bunch)


def sphere_at(name: str, c: np.ndarray, radius: float, part: str, bunch: int = -1) -> Primitive:
    return Primitive(name, "sphere", make_T(t=np.asarray(c, dtype=float)), (float(radius),), part, bunch)


def closest_on_segment(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The point of segment a-b nearest to p."""
    ab = b - a
    t = np.clip(np.dot(p - a, ab) / max(np.dot(ab, ab), 1e-12), 0.0, 1.0)
    return a + t * ab


def segment_distance(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance (N,) of each of ``points`` (N, 3) to the segment a-b [m]."""
    ab = b - a
    t = np.clip(((points - a) @ ab) / max(float(ab @ ab), 1e-12), 0.0, 1.0)
    return np.linalg.norm(points - (a + t[:, None] * ab), axis=1)


def voxel_codes(keys: np.ndarray, lo: np.ndarray | None = None, span: np.ndarray | None = None) -> np.ndarray:
    """(N,) int64 code per integer voxel key (N, 3), ordered as the keys are lexicographically
    (a 1D np.unique on these is ~10x faster than np.unique(keys, axis=0), same order). ``lo`` and
    ``span`` fix the grid (default: the keys' own bounding box) so that other keys, e.g.
    neighbours, can be coded on it; keys outside it alias."""
    lo = keys.min(0) if lo is None else lo
    span = keys.max(0) - lo + 1 if span is None else span
    k = keys - lo
    return (k[:, 0] * span[1] + k[:, 1]) * span[2] + k[:, 2]


def unique_keys(keys: np.ndarray) -> np.ndarray:
    """``np.unique(keys, axis=0)`` for integer voxel keys (N, 3), through their codes."""
    lo = keys.min(0)
    span = keys.max(0) - lo + 1
    code = np.unique(voxel_codes(keys, lo, span))
    return np.stack([code // (span[1] * span[2]), (code // span[2]) % span[1], code % span[2]], -1) + lo


def unique_voxels(keys: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``np.unique(keys, axis=0, return_inverse=True, return_counts=True)`` for voxel keys."""
    _, first, inverse, counts = np.unique(voxel_codes(keys), return_index=True, return_inverse=True,
                                          return_counts=True)
    return keys[first], inverse.ravel(), counts


def voxel_downsample(points: np.ndarray, voxel: float) -> np.ndarray:
    """One point (the centroid) per occupied voxel of side ``voxel`` [m]; deterministic order
    (the voxels' keys, lexicographically)."""
    if len(points) == 0:
        return points.reshape(0, 3)
    pts = np.ascontiguousarray(points, dtype=np.float64)
    return kernels.centroids_by_code(pts, voxel_codes(np.floor(pts / voxel).astype(np.int64)))


def _bounds(box: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    box = np.asarray(box, dtype=float)
    k = len(box) // 2
    c, s = box[:k], np.abs(box[k:])
    return c - s / 2, c + s / 2


def box_iou(a: np.ndarray, b: np.ndarray) -> float:
    """IoU of two axis-aligned boxes given as (centre..., size...): (cu, cv, w, h) or
    (cx, cy, cz, w, h, l). 0 when the union is empty."""
    lo_a, hi_a = _bounds(a)
    lo_b, hi_b = _bounds(b)
    inter = float(np.prod(np.clip(np.minimum(hi_a, hi_b) - np.maximum(lo_a, lo_b), 0, None)))
    union = float(np.prod(hi_a - lo_a) + np.prod(hi_b - lo_b) - inter)
    return inter / union if union > 0 else 0.0


def iou_2d(a: np.ndarray, b: np.ndarray) -> float:
    """2D IoU of (cu, cv, w, h) boxes [px]."""
    return box_iou(np.asarray(a)[:4], np.asarray(b)[:4])


def iou_3d(a: np.ndarray, b: np.ndarray) -> float:
    """3D IoU of axis-aligned (cx, cy, cz, w, h, l) boxes [m]."""
    return box_iou(np.asarray(a)[:6], np.asarray(b)[:6])


def min_cost_assignment(cost: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(rows, cols) of a minimum-cost one-to-one assignment of the (n, m) finite ``cost``,
    min(n, m) pairs, rows ascending: scipy's ``linear_sum_assignment`` for the handful of
    fruits perception matches (Hungarian method, O(n^2 m)), without scipy.optimize's ~85 ms
    import on every ``harvest plan``."""
    a = np.asarray(cost, float)
    if a.ndim != 2 or not np.all(np.isfinite(a)):
        raise ValueError(f"cost must be a finite 2-D matrix, got shape {a.shape}")
    if a.shape[0] > a.shape[1]:
        cols, rows = min_cost_assignment(a.T)
        order = np.argsort(rows, kind="stable")
        return rows[order], cols[order]
    n, m = a.shape
    u, v = np.zeros(n + 1), np.zeros(m + 1)
    p = np.zeros(m + 1, int)  # p[j]: row (1-based) holding column j; column 0 is the free slot
    way = np.zeros(m + 1, int)
    for i in range(1, n + 1):
        p[0], j0 = i, 0
        minv = np.full(m + 1, np.inf)
        used = np.zeros(m + 1, bool)
        while True:  # shortest augmenting path from row i (Dijkstra on reduced costs)
            used[j0] = True
            i0 = p[j0]
            cur = a[i0 - 1] - u[i0] - v[1:]
            free = ~used[1:]
            better = free & (cur < minv[1:])
            minv[1:][better] = cur[better]
            way[1:][better] = j0
            j1 = 1 + int(np.argmin(np.where(free, minv[1:], np.inf)))
            delta = minv[j1]
            u[p[used]] += delta
            v[used] -= delta
            minv[~used] -= delta
            j0 = j1
            if p[j0] == 0:
                break
        while j0:  # flip the path
            j1 = way[j0]
            p[j0] = p[j1]
            j0 = j1
    cols = np.flatnonzero(p[1:])
    rows = p[1:][cols] - 1
    order = np.argsort(rows, kind="stable")
    return rows[order], cols[order]


def ball_pairs(points: np.ndarray, queries: np.ndarray, radius: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(query index, point index) arrays of every point within ``radius`` [m] (inclusive; a
    scalar or one per query) of each query, sorted by query then point: what scipy's
    ``cKDTree.query_ball_point`` finds, without scipy's ~0.4 s import on every ``harvest plan``.
    Queries are grouped by radius within a factor of 2; each group searches a uniform grid of
    cells as wide as its largest radius (the 27 cells around a query hold all its neighbours;
    ``kernels.grid_ball_pairs``)."""
    P = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
    Q = np.ascontiguousarray(queries, dtype=np.float64).reshape(-1, 3)
    r = np.broadcast_to(np.asarray(radius, float), (len(Q),))
    empty = np.zeros(0, np.int64)
    if not len(P) or not len(Q):
        return empty, empty
    finite = np.isfinite(P).all(axis=1)
    if not finite.all():  # a non-finite point is near nothing: search the others, map back
        keep = np.flatnonzero(finite)
        qi, pi = ball_pairs(P[keep], Q, radius)
        return qi, keep[pi]
    r = np.array(r, dtype=np.float64)  # writable and contiguous, as the kernel's signature says
    ok = np.isfinite(Q).all(axis=1) & np.isfinite(r)  # a non-finite query or radius finds nothing
    scale = np.floor(np.log2(np.maximum(np.where(ok, r, 1.0), 1e-9))).astype(np.int64)
    classes = np.unique(scale[ok])
    parts = [(empty, empty)]
    for s in classes:
        which = np.flatnonzero(ok & (scale == s))
        parts.append(kernels.grid_ball_pairs(P, Q, which, r, max(float(r[which].max()), 1e-9)))
    if len(parts) <= 2:
        return parts[-1]  # one class: already grouped by query, points ascending
    qi = np.concatenate([q for q, _ in parts])
    pi = np.concatenate([p for _, p in parts])
    srt = np.argsort(qi * len(P) + pi)
    return qi[srt], pi[srt]


KNN_CELL = 3.0
"""Grid cell of :func:`knn_distances`, in point spacings (any size gives the same answer)."""


def knn_distances(points: np.ndarray, k: int) -> np.ndarray:
    """(N, k) ascending distances [m] from each point to its ``k`` nearest points, itself
    included (N >= k): scipy's ``cKDTree(points).query(points, k)[0]``, in a compiled kernel
    on a grid (``kernels.knn_grid``: brute force's values, 1.8x faster on a fruit's few hundred
    surface points), its cells ``KNN_CELL`` spacings of N points spread over the cloud's
    longest side (a surface's spacing)."""
    P = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
    if len(P) < k:
        raise ValueError(f"need at least k={k} points, got {len(P)}")
    extent = float(np.ptp(P, axis=0).max()) if len(P) else 0.0
    if not (extent > 0 and np.isfinite(P).all()):  # no grid to build (one spot, or a NaN)
        return kernels.knn_brute(P, int(k))
    return kernels.knn_grid(P, int(k), KNN_CELL * extent / np.sqrt(len(P)))


def shape_eigenvalues(pts: np.ndarray, radius: float, min_neighbours: int, query: np.ndarray | None = None) -> np.ndarray:
    """(N, 3) ascending covariance eigenvalues of each point's neighbourhood within ``radius``
    [m] (of the rows ``query`` (M,) only, when given: (M, 3)); NaN rows where it has fewer than
    ``min_neighbours`` points. The shape of a cloud at that scale: line-like (stems, twine), flat
    (leaves) or curved (fruits)."""
    centres = pts if query is None else pts[query]
    out = np.full((len(centres), 3), np.nan)
    if len(pts) < min_neighbours or not len(centres):
        return out
    qi, pi = ball_pairs(pts, centres, radius)
    count = np.bincount(qi, minlength=len(centres))
    ends = np.cumsum(count)
    for i in np.flatnonzero(count >= min_neighbours):
        nb = pi[ends[i] - count[i] : ends[i]]
        x = pts[nb] - pts[nb].mean(0)
        out[i] = np.linalg.eigvalsh(x.T @ x)
    return out


def line_like(ev: np.ndarray, linearity: float) -> np.ndarray:
    """(N,) (l1 - l2) / l1 >= ``linearity`` for rows of ascending eigenvalues (False for NaN rows)."""
    with np.errstate(invalid="ignore"):
        return (ev[:, 2] - ev[:, 1]) >= linearity * np.maximum(ev[:, 2], 1e-12)


LEAF_FLATNESS = 0.1
"""l3 / l2 (smallest over middle covariance eigenvalue) of a neighbourhood below which it is a
flat sheet. Measured on the cloud points of 5 held-out and validation scenes (2 cm voxels, 5 cm
neighbourhoods, labelled by the nearest true part; ``benchmarks/calibrate_leaf_flatness.py``):
62 % of leaf points lie below 0.1 and 9 % of fruit points (a fruit's cap is curved at that
scale); at 0.2, 79 % and 38 %."""


def flat_sheet(ev: np.ndarray, flatness: float) -> np.ndarray:
    """(N,) l3 / l2 < ``flatness`` for rows of ascending eigenvalues (False for NaN rows)."""
    with np.errstate(invalid="ignore"):
        return ev[:, 0] < flatness * np.maximum(ev[:, 1], 1e-12)


def rigid_mask(points: np.ndarray, query: np.ndarray, radius: float = 0.05, min_neighbours: int = 5,
               flatness: float = LEAF_FLATNESS) -> np.ndarray:
    """(M,) True for the rows ``query`` of ``points`` (N, 3) [m] whose neighbourhood is not a
    flat sheet: curved (a fruit's surface) or line-like (a stem, a peduncle, twine: a measured
    line has width, so its smallest two eigenvalues are of a size), which a cutter cannot push
    aside as it pushes a leaf; False for a sheet or too few neighbours. Testing line-likeness
    first as well kept leaf rims hard and cost 3 UR5 picks in 160 held-out runs (11th session)."""
    ev = shape_eigenvalues(np.asarray(points, float).reshape(-1, 3), radius, min_neighbours, query)
    return ~np.isnan(ev[:, 0]) & ~flat_sheet(ev, flatness)
