"""Find tomato fruits as spheres in an organised RGB-D point cloud.

Colour alone cannot tell a mature-green fruit from a leaf, so fruits are found by shape:
1. **Candidates**: on a pixel grid, a small algebraic sphere is fitted to each window of the
   organised cloud (its normal equations, compiled). Windows on a fruit give a radius in the fruit
   range with a small residual; leaves (flat), stems (thin cylinders) and depth edges do not.
2. **Voting**: candidate centres that agree (within a fraction of the radius) are merged.
3. **Refinement**: RANSAC sphere fit (harvest.perception.sphere) on the pixels of the
   candidate's projected disc, with the voted radius as prior and the camera as viewpoint.
4. **Free-space check**: inside the fitted sphere's image disc the camera must see either the
   sphere's front surface or something in front of it. Depth measured *behind* the surface
   means the ray passed where the solid fruit would be: the hypothesis is rejected. This is what
   separates touching fruits and rejects spheres fitted through leaves. A sphere whose disc rim
   lies systematically just *behind* a larger, flatter surface (a wall, a big leaf) is rejected
   too.
5. **Final fit** (TPD §2.12): the fruit's surface points are voxel down-sampled and cleaned of
   statistical outliers as open3d does them, then the sphere is refitted (robust Gauss-Newton).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from harvest import kernels
from harvest.geometry import ball_pairs, knn_distances, unique_voxels, voxel_downsample
from harvest.perception.common import second_difference_sigma
from harvest.perception.geometric_config import GeometricConfig
from harvest.perception.sphere import fit_sphere_ransac, refine_sphere
from harvest.types import CameraIntrinsics


class Fruit(NamedTuple):
    centre: np.ndarray
    """(3,) camera frame [m]."""
    radius: float
    """[m]"""
    uv: np.ndarray
    """(2,) projected centre [px]."""
    support: float
    """Share of the disc's depth pixels on the front surface, of those on it or behind it."""
    pixels: np.ndarray
    """(N, 2) int (u, v) of the pixels on the fruit's front surface."""
    rms: float
    """[m] RMS residual of the sphere fit."""
    coverage: float
    """Share of the disc's depth pixels on the front surface (occluders included)."""
    embedded: float
    """How far the disc's rim lies in front of the sphere, in depth tolerances (check_free_space)."""
    noise: float = float("nan")
    """[m] the depth noise measured on the fruit's own surface pixels (:func:`surface_noise`);
    NaN with too few samples."""


MIN_NOISE_SAMPLES = 20


def surface_noise(depth: np.ndarray, pixels: np.ndarray) -> float:
    """Depth noise [m] (1 sigma) on the pixels (N, 2) (u, v) of a smooth surface, from the
    row-wise second differences (common.second_difference_sigma); the surface's own curvature is
    far below the noise at one pixel's spacing. NaN with fewer than MIN_NOISE_SAMPLES pixels with
    both neighbours valid. This lets the shape test compare a fit's residual with the frame's own
    sensor noise, not with a noise model of one camera."""
    W = depth.shape[1]
    u, v = pixels[:, 0], pixels[:, 1]
    m = (u > 0) & (u < W - 1)
    u, v = u[m], v[m]
    a, b, c = depth[v, u - 1], depth[v, u], depth[v, u + 1]
    ok = (a > 0) & (b > 0) & (c > 0)
    return second_difference_sigma((a - 2.0 * b + c)[ok], MIN_NOISE_SAMPLES)


def organised_cloud(depth: np.ndarray, camera: CameraIntrinsics) -> np.ndarray:
    """(H, W, 3) float32 camera-frame points [m] of every pixel (0 where depth is 0)."""
    H, W = depth.shape
    u = (np.arange(W, dtype=np.float32) + 0.5 - camera.cx) / camera.fx
    v = (np.arange(H, dtype=np.float32) + 0.5 - camera.cy) / camera.fy
    z = depth.astype(np.float32)
    return np.stack([u[None, :] * z, v[:, None] * z, z], axis=-1)


def depth_tolerance(z: np.ndarray | float, cfg: GeometricConfig) -> np.ndarray | float:
    """Depth agreement tolerance [m] at range z [m]: stereo noise grows with z^2."""
    return cfg.depth_tol + cfg.depth_tol_z2 * np.asarray(z) ** 2


def sphere_candidates(
    cloud: np.ndarray, seeds_uv: np.ndarray, camera: CameraIntrinsics, cfg: GeometricConfig, frac: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Local sphere fits around seed pixels. Returns centres (K, 3), radii (K,), rms (K,) of the
    seeds whose fit is plausible (radius in range, centre behind the surface, small residual)."""
    n = cfg.window_samples
    # contiguous int64 and float arguments: one compiled signature for every caller
    su, sv = (np.ascontiguousarray(seeds_uv[:, i], dtype=np.int64) for i in (0, 1))
    z0 = cloud[sv, su, 2]
    # window half-size ~ half the apparent radius of a mid-size fruit
    half = np.clip(frac * camera.fx * np.mean(cfg.fruit_radius) / np.maximum(z0, 1e-3), 3, 40)
    g = np.linspace(-1.0, 1.0, n)
    d = (g[None, :] * half[:, None]).round().astype(np.int64)  # (K, n) window offsets [px]
    centre, r, rms, usable = kernels.window_fits(np.ascontiguousarray(cloud, dtype=np.float32), su, sv, d, d,
                                          float(cfg.window_depth_gate), float(cfg.window_min_valid * n * n))
    p0 = cloud[sv, su].astype(np.float64)
    centre, r, rms, p0 = centre[usable], r[usable], rms[usable], p0[usable]
    lo, hi = cfg.fruit_radius
    good = (
        np.isfinite(r)
        & (r > 0.8 * lo)
        & (r < 1.25 * hi)
        & (np.linalg.norm(centre, axis=1) > np.linalg.norm(p0, axis=1))
        & (rms < cfg.window_rms)
    )
    return centre[good], r[good], rms[good]


def vote(centres: np.ndarray, radii: np.ndarray, cfg: GeometricConfig) -> list[tuple[np.ndarray, float, int]]:
    """Greedy mean-shift-like merging of candidate centres: (centre, radius, votes)."""
    if len(centres) == 0:
        return []
    qi, pi = ball_pairs(centres, centres, cfg.vote_radius)
    counts = np.bincount(qi, minlength=len(centres))
    ends = np.cumsum(counts)
    order = np.argsort(-counts, kind="stable")
    order = order[counts[order] >= cfg.min_votes]
    f8, i8 = np.float64, np.int64
    clusters = kernels.vote_clusters(np.ascontiguousarray(pi, i8), ends.astype(i8), counts.astype(i8), order.astype(i8),
                                     np.ascontiguousarray(centres, f8), np.ascontiguousarray(radii, f8), int(cfg.min_votes))
    return [(c[:3].copy(), float(c[3]), int(c[4])) for c in clusters]


def disc_pixels(
    centre: np.ndarray, radius: float, camera: CameraIntrinsics, shape: tuple[int, int], scale: float = 1.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Pixels (u, v) whose ray passes within ``scale * radius`` of ``centre``, the sphere's
    front-surface depth along each ray (NaN where the ray misses the sphere) and each ray's
    distance from the centre [m]."""
    c = np.asarray(centre, dtype=np.float64).reshape(3)
    return kernels.disc_pixels(c, float(radius), float(camera.fx), float(camera.fy), float(camera.cx), float(camera.cy),
                        int(shape[0]), int(shape[1]), float(scale))


def check_free_space(
    depth: np.ndarray, centre: np.ndarray, radius: float, camera: CameraIntrinsics, cfg: GeometricConfig
) -> tuple[float, np.ndarray, float, float]:
    """(support, on-surface pixels (N, 2), coverage, embedded) for a sphere hypothesis: support
    is on / (on + behind), coverage on / all disc pixels with depth, and embedded the median
    depth by which the disc's rim (0.55-0.9 r) lies in front of the sphere, in tolerances: high
    when a small sphere hides under a larger, flatter surface (a wall, a bigger curved leaf)."""
    uu, vv, front, rho = disc_pixels(centre, radius, camera, depth.shape, scale=cfg.disc_scale)
    tol = float(depth_tolerance(centre[2], cfg))
    on, n_behind, n_has, embedded = kernels.free_space(np.ascontiguousarray(depth, dtype=np.float32), uu, vv, front, rho, tol,
                                                float(radius))
    n_on = int(on.sum())
    support = n_on / max(n_on + n_behind, 1)
    return support, np.stack([uu[on], vv[on]], 1), n_on / max(n_has, 1), embedded


def find_fruits(
    depth: np.ndarray,
    cloud: np.ndarray,
    seed_mask: np.ndarray,
    camera: CameraIntrinsics,
    cfg: GeometricConfig,
) -> list[Fruit]:
    """All fruits in the frame whose centres lie within cfg.max_range (see module docstring)."""
    step = cfg.seed_step
    sm = np.zeros_like(seed_mask)
    sm[step // 2 :: step, step // 2 :: step] = seed_mask[step // 2 :: step, step // 2 :: step]
    sv, su = np.nonzero(sm & (depth > 0))
    if len(su) == 0:
        return []
    fits = [sphere_candidates(cloud, np.stack([su, sv], 1), camera, cfg, f) for f in cfg.window_fracs]
    cents = np.concatenate([f[0] for f in fits])
    radii = np.concatenate([f[1] for f in fits])
    voted = vote(cents, radii, cfg)
    fruits: list[Fruit] = []
    lo, hi = cfg.fruit_radius
    rng = np.random.default_rng(0)
    found_c, found_r = np.zeros((len(voted), 3)), np.zeros(len(voted))  # the fruits' centres and radii so far
    for c0, r0, _votes in voted:
        r0 = float(np.clip(r0, lo, hi))
        k = len(fruits)
        if k and (np.linalg.norm(found_c[:k] - c0, axis=1) < 0.7 * (found_r[:k] + r0)).any():
            continue  # overlaps a fruit already found (clusters come in order of votes): solids do not interpenetrate
        uu, vv, _, _ = disc_pixels(c0, r0, camera, depth.shape, scale=1.15)
        if len(uu) < 8:
            continue
        pts = cloud[vv, uu].astype(float)
        keep = (pts[:, 2] > 0) & (pts[:, 2] > c0[2] - r0 - 0.01) & (pts[:, 2] < c0[2] + 0.3 * r0)
        pts = pts[keep]
        if len(pts) > cfg.max_fit_points:
            pts = pts[rng.choice(len(pts), cfg.max_fit_points, replace=False)]
        fit = fit_sphere_ransac(
            pts,
            threshold=float(depth_tolerance(c0[2], cfg)),
            r_min=lo,
            r_max=hi,
            iterations=cfg.ransac_iterations,
            viewpoint=np.zeros(3),
            radius_prior=r0,
            initial=(c0, r0),
            rng=rng,
        )
        if fit is None or fit.inliers.sum() < cfg.min_fruit_pixels or fit.radius > 0.98 * hi:
            continue  # at the upper bound: the surface is flatter than any tomato (a leaf)
        c, r = fit.center, fit.radius
        if c[2] > cfg.max_range:
            continue
        support, on_px, coverage, embedded = check_free_space(depth, c, r, camera, cfg)
        if support < cfg.min_support or len(on_px) < cfg.min_fruit_pixels or embedded > cfg.max_embedded:
            continue
        noise = surface_noise(depth, on_px)
        found_c[len(fruits)], found_r[len(fruits)] = c, r
        fruits.append(Fruit(c, r, camera.project(c), support, on_px, fit.rms, coverage, embedded, noise))
    return [_final_fit(f, cloud, camera, cfg) for f in _suppress(fruits)]


def clean_points(points: np.ndarray, voxel: float, neighbours: int, std_ratio: float) -> np.ndarray:
    """TPD's point-cloud clean-up: voxel down-sampling (the mean of each voxel's points, voxels
    anchored half a voxel below the minimum, as open3d's ``voxel_down_sample``), then statistical
    outlier removal (a point goes when its mean distance to its ``neighbours`` nearest points,
    itself included, is ``std_ratio`` sigmas above the cloud's mean, as open3d's
    ``remove_statistical_outlier``). numpy and a compiled k-nearest-neighbour kernel: the same
    points as open3d (``tests/test_geometric.py`` compares them), without open3d's ~1 s import
    (or scipy's 0.4 s) on every ``harvest plan`` call."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if not len(pts):
        return pts
    key = np.floor((pts - (pts.min(axis=0) - 0.5 * voxel)) / voxel).astype(np.int64)
    _, inverse, counts = unique_voxels(key)  # np.unique(key, axis=0, ...) through 1-D codes: 5x faster
    # per-voxel sums in point order (bincount adds in input order, as np.add.at did)
    sums = np.stack([np.bincount(inverse, weights=pts[:, j], minlength=len(counts)) for j in range(3)], axis=1)
    down = sums / counts[:, None]
    if len(down) <= neighbours:
        return down
    dist = knn_distances(down, neighbours)
    mean = dist.mean(axis=1)
    valid = mean > 0
    mu = float(mean[valid].mean())
    sd = float(np.sqrt(((mean[valid] - mu) ** 2).sum() / max(int(valid.sum()) - 1, 1)))
    return down[valid & (mean < mu + std_ratio * sd)]


REFIT_ROUNDS = 2
"""Rounds of re-selecting a fruit's surface points around its latest sphere before refitting."""
REFIT_DISC = 1.1
"""... within this multiple of the sphere's projected radius,"""
REFIT_BAND = 2.0
"""... and this many depth tolerances of its surface."""
REFIT_MAX_GROWTH = 1.25
"""A refit may grow the radius at most this much: more means it has taken in a neighbouring
surface (a leaf, another fruit, the background at range), and the first fit is kept."""


def _final_fit(f: Fruit, cloud: np.ndarray, camera: CameraIntrinsics, cfg: GeometricConfig) -> Fruit:
    """Refit the accepted sphere to its own surface pixels, cleaned as in TPD (voxel grid +
    statistical outlier removal), with robust Gauss-Newton from the RANSAC solution; then
    re-select the points around the refitted sphere and refit again.

    The re-selection removes a shrinking bias: the first fit sees only the pixels inside 0.9 of
    a sphere that noise has already made too small (the local fits' radii fall with noise), so
    the limb, which pins the radius, is never in its data. On 60 held-out frames (fruits matched
    to their true fruit) it took the centre error from 6.1 to 3.5 mm (median) and the radius bias
    from -5.0 to -2.0 mm (the fruits are oblate, so some of that is real)."""
    pts = cloud[f.pixels[:, 1], f.pixels[:, 0]].astype(float)
    pts = clean_points(pts, cfg.voxel, cfg.outlier_neighbours, cfg.outlier_std)
    if len(pts) < 10:
        return f
    lo, hi = cfg.fruit_radius
    tol = float(depth_tolerance(f.centre[2], cfg))
    c, r = refine_sphere(pts, f.centre, f.radius, lo, hi, radius_prior=f.radius, prior_weight=0.5, scale=0.5 * tol)
    c1, r1 = c, r
    for _ in range(REFIT_ROUNDS):
        if not np.all(np.isfinite(c)):
            break
        uu, vv, _, _ = disc_pixels(c, r, camera, cloud.shape[:2], scale=REFIT_DISC)
        q = cloud[vv, uu].astype(float)
        q = q[q[:, 2] > 0]
        # the band already gates outliers; a voxel grid keeps the fit's cost bounded
        q = voxel_downsample(q[np.abs(np.linalg.norm(q - c, axis=1) - r) < REFIT_BAND * tol], cfg.voxel)
        if len(q) < 10:
            break
        c, r = refine_sphere(q, c, r, lo, hi, iterations=3, radius_prior=f.radius, prior_weight=0.5, scale=0.5 * tol)
    if not np.all(np.isfinite(c)) or r > REFIT_MAX_GROWTH * r1 or r > 0.98 * hi:
        c, r = c1, r1
    if not np.all(np.isfinite(c)) or np.linalg.norm(c - f.centre) > 0.5 * f.radius:
        return f
    return f._replace(centre=c, radius=float(r), uv=camera.project(c))


def _suppress(fruits: list[Fruit]) -> list[Fruit]:
    """Solid fruits cannot interpenetrate: keep the better-supported of overlapping spheres."""
    order = sorted(fruits, key=lambda f: -(f.support * len(f.pixels)))
    kept: list[Fruit] = []
    for f in order:
        if all(np.linalg.norm(f.centre - k.centre) > 0.7 * (f.radius + k.radius) for k in kept):
            kept.append(f)
    return kept
