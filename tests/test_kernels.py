"""The compiled kernels of the geometric method (``harvest.kernels``) against plain numpy
references, ahead of time and jitted alike."""

from __future__ import annotations

import numpy as np
import pytest

from harvest.kernels import sheared_column_means, solve4, window_fits
from harvest.perception.fruits import disc_pixels, organised_cloud
from harvest.perception.sphere import refine_sphere, sample_sphere_cap
from harvest.types import D435I


def test_solve4_matches_numpy_and_flags_singular_systems():
    rng = np.random.default_rng(0)
    for _ in range(50):
        A = rng.normal(size=(4, 4))
        b = rng.normal(size=4)
        x = b.copy()
        det = solve4(A.copy(), x)
        np.testing.assert_allclose(x, np.linalg.solve(A, b), rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(det, np.linalg.det(A), rtol=1e-9)
    A = rng.normal(size=(4, 4))
    A[2] = 0.0
    assert solve4(A, rng.normal(size=4)) == 0.0


def test_disc_pixels_match_a_ray_sphere_intersection():
    c, r = np.array([0.03, -0.02, 0.5]), 0.025
    uu, vv, front, rho = disc_pixels(c, r, D435I, (480, 640), scale=1.2)
    # every pixel of the image, brute force
    u, v = np.meshgrid(np.arange(640), np.arange(480))
    ray = np.stack([(u + 0.5 - D435I.cx) / D435I.fx, (v + 0.5 - D435I.cy) / D435I.fy, np.ones(u.shape)], -1)
    ray /= np.linalg.norm(ray, axis=-1, keepdims=True)
    t = ray @ c
    perp = np.sqrt(np.maximum(c @ c - t**2, 0.0))
    inside = perp < 1.2 * r
    assert set(zip(uu.tolist(), vv.tolist())) == set(zip(u[inside].tolist(), v[inside].tolist()))
    np.testing.assert_allclose(rho, perp[vv, uu], atol=1e-9)
    hit = perp[vv, uu] < r
    z_entry = (t[vv, uu] - np.sqrt(np.maximum(r**2 - perp[vv, uu] ** 2, 0))) * ray[vv, uu, 2]
    np.testing.assert_allclose(front[hit], z_entry[hit], atol=1e-9)
    assert np.all(np.isnan(front[~hit]))


def test_window_fits_recover_a_sphere_and_skip_sparse_windows():
    c, r = np.array([0.0, 0.0, 0.5]), 0.03
    u, v = np.meshgrid(np.arange(640) + 0.5, np.arange(480) + 0.5)
    ray = np.stack([(u - D435I.cx) / D435I.fx, (v - D435I.cy) / D435I.fy, np.ones(u.shape)], -1)
    rn = ray / np.linalg.norm(ray, axis=-1, keepdims=True)
    t = rn @ c
    disc = c @ c - t**2
    depth = np.where(disc < r**2, (t - np.sqrt(np.abs(r**2 - disc))) * rn[..., 2], 0.0).astype(np.float32)
    cloud = organised_cloud(depth, D435I)
    su = np.array([320, 325, 50], np.int64)  # two seeds on the sphere, one on empty background
    sv = np.array([240, 236, 50], np.int64)
    d = np.tile(np.round(np.linspace(-1, 1, 7) * 8).astype(np.int64), (3, 1))
    centre, radius, rms, usable = window_fits(cloud, su, sv, d, d, 0.05, 0.6 * 49)
    assert usable.tolist() == [True, True, False]
    np.testing.assert_allclose(centre[:2], np.broadcast_to(c, (2, 3)), atol=2e-4)
    np.testing.assert_allclose(radius[:2], r, atol=2e-4)
    assert np.all(rms[:2] < 1e-4)


def test_refine_sphere_converges_with_the_radius_at_its_bound():
    """A cap whose true radius lies above r_max: the radius is clamped and the centre re-solved
    for it, so the fitted centre stays behind the surface at r_max from the points' mean."""
    rng = np.random.default_rng(3)
    c = np.array([0.0, 0.0, 0.6])
    pts = sample_sphere_cap(c, 0.04, 300, np.zeros(3), 0.6, rng)
    cf, rf = refine_sphere(pts, c + 0.002, 0.03, 0.015, 0.03)
    assert rf == 0.03
    assert cf[2] > pts[:, 2].mean()
    assert abs(np.median(np.linalg.norm(pts - cf, axis=1)) - rf) < 0.002


def test_sheared_column_means_match_numpy():
    rng = np.random.default_rng(1)
    band = rng.random((40, 60)).astype(np.float32)
    shift = np.round(np.linspace(0, -12, 40)).astype(np.int64)
    u0, u1 = 5, 50
    cols = np.arange(u0, u1)[None, :] + shift[:, None]
    ok = (cols >= 0) & (cols < 60)
    ref = np.where(ok, band[np.arange(40)[:, None], np.clip(cols, 0, 59)], 0).mean(axis=0)
    np.testing.assert_allclose(sheared_column_means(band, u0, u1, shift), ref, rtol=1e-6)


def test_voxel_downsample_gives_each_voxels_centroid_in_key_order():
    from harvest.geometry import voxel_downsample

    rng = np.random.default_rng(2)
    pts = rng.uniform(-0.02, 0.02, (500, 3)) + [0.1, -0.3, 0.7]
    out = voxel_downsample(pts, 0.005)
    keys = np.floor(pts / 0.005).astype(np.int64)
    uniq, inv = np.unique(keys, axis=0, return_inverse=True)
    inv = inv.ravel()
    ref = np.stack([pts[inv == i].mean(0) for i in range(len(uniq))])
    np.testing.assert_allclose(out, ref, atol=1e-12)
    assert voxel_downsample(np.zeros((0, 3)), 0.005).shape == (0, 3)


_FRAME_SCRIPT = """
import json, sys
import numpy as np
from harvest import kernels
from harvest.perception.geometric import detect_geometric, detect_geometric_regions
from harvest.scene.dataset import make_scene
f = make_scene(100009)[1].frame
full = detect_geometric(f)
d = full.detections[0]
regions = detect_geometric_regions(f, [np.r_[d.bbox2d[:2] - d.bbox2d[2:], d.bbox2d[:2] + d.bbox2d[2:]]])
out = [[(n, np.asarray(v).tolist()) for n, v in sorted(x.kpts3d.items())] + [x.score, list(x.bbox3d)]
       for x in [*full.detections, *(y for r in regions for y in r.detections)]]
print(json.dumps({"detections": out, "jit": kernels.AOT is None, "numba": "numba" in sys.modules}))
"""


def _detect_in_process(env: dict[str, str]) -> dict:
    import json
    import os
    import subprocess
    import sys

    run = subprocess.run([sys.executable, "-c", _FRAME_SCRIPT], env={**os.environ, **env}, capture_output=True,
                         text=True, check=True)
    return json.loads(run.stdout.strip().splitlines()[-1])


@pytest.mark.slow
def test_ahead_of_time_kernels_detect_what_the_jitted_ones_do_without_numba():
    """The installed extension (setup.py) holds every kernel Python calls and runs a frame's full
    and region detections without importing numba; the jitted kernels (HARVEST_KERNELS=jit, or
    no extension; compiled for the same signatures) give the same keypoints to the bit."""
    from harvest import kernels

    assert kernels.AOT is not None, "harvest._kernels_aot is missing or stale: run pip install -e ."
    assert set(kernels.SIGNATURES) <= set(dir(kernels.AOT))
    aot = _detect_in_process({})
    jit = _detect_in_process({"HARVEST_KERNELS": "jit"})
    assert not aot["jit"] and not aot["numba"] and jit["jit"] and jit["numba"]
    assert aot["detections"] and aot["detections"] == jit["detections"]


def test_min_cost_assignment_matches_scipy():
    """The Hungarian method perception uses instead of scipy.optimize finds the same optimum
    (the same pairs where the optimum is unique), on square and rectangular matrices."""
    from scipy.optimize import linear_sum_assignment

    from harvest.geometry import min_cost_assignment

    rng = np.random.default_rng(3)
    for t in range(500):
        n, m = rng.integers(1, 9, 2)
        cost = rng.random((n, m)) * 10
        if t % 4 == 0:
            cost = np.round(cost)  # ties: the optimum cost still agrees
        r1, c1 = linear_sum_assignment(cost)
        r2, c2 = min_cost_assignment(cost)
        assert len(r2) == min(n, m) == len(set(r2)) == len(set(c2))
        assert abs(cost[r1, c1].sum() - cost[r2, c2].sum()) < 1e-9
        if t % 4:
            assert (r1 == r2).all() and (c1 == c2).all()
    with pytest.raises(ValueError, match="finite"):
        min_cost_assignment(np.array([[1.0, np.inf]]))


def test_knn_grid_is_brute_force_bit_for_bit():
    """The grid k nearest neighbours give knn_brute's distances exactly, whatever the cell: a
    fruit-like cap on a voxel grid, a uniform cloud, repeated points, far outliers, and cells
    from far below the spacing to wider than the cloud."""
    from harvest import kernels

    rng = np.random.default_rng(11)
    for t in range(60):
        n = int(rng.integers(16, 900))
        if t % 3 == 0:  # a cap of a 3 cm sphere, one point per 3 mm voxel, with noise
            th, ph = rng.uniform(0, np.pi / 2, n), rng.uniform(0, 2 * np.pi, n)
            P = 0.03 * np.column_stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), -np.cos(th)])
            _, first = np.unique(np.floor(P / 0.003), axis=0, return_index=True)
            P = P[np.sort(first)] + rng.normal(0.0, 5e-4, (len(first), 3)) + [0.1, -0.05, 0.6]
        else:
            P = rng.random((n, 3)) * rng.random(3) * 0.2
        if t % 4 == 1:
            P = np.vstack([P, P[: len(P) // 3], rng.uniform(-1, 1, (3, 3))])  # repeats, outliers
        P = np.ascontiguousarray(P)
        k = min(len(P), int(rng.integers(1, 20)))
        want = kernels.knn_brute(P, k)
        for cell in (1e-4, 0.002, 0.01, 0.05, 3.0):
            np.testing.assert_array_equal(kernels.knn_grid(P, k, cell), want)


def test_half_resolution_is_numpys_binning():
    """The compiled 2x2 binning gives the numpy expressions' images: the uint8 mean (sum >> 2)
    and each block's nearest depth > 0 (no data: 0; NaN, inf and negative are no data), odd
    sizes cropped, float32 and float64 depth alike."""
    from harvest.perception.common import half_resolution
    from harvest.types import CameraIntrinsics

    rng = np.random.default_rng(8)
    for H, W in ((6, 8), (7, 9), (1, 5), (48, 64)):
        rgb = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
        depth = rng.uniform(0.2, 2.0, (H, W))
        depth[rng.random((H, W)) < 0.3] = 0.0
        depth[rng.random((H, W)) < 0.05] = np.nan
        depth[rng.random((H, W)) < 0.05] = -1.0
        depth[rng.random((H, W)) < 0.02] = np.inf
        cam = CameraIntrinsics(W, H, 500.0, 500.0, W / 2, H / 2)
        H2, W2 = H // 2, W // 2
        x = rgb[: 2 * H2, : 2 * W2].astype(np.uint16)
        want_rgb = ((x[0::2, 0::2] + x[1::2, 0::2] + x[0::2, 1::2] + x[1::2, 1::2]) >> 2).astype(np.uint8)
        for dt in (np.float32, np.float64):
            dd = depth.astype(dt)
            with np.errstate(invalid="ignore"):
                d = np.where(dd[: 2 * H2, : 2 * W2] > 0, dd[: 2 * H2, : 2 * W2], np.inf)
            d2 = np.minimum(np.minimum(d[0::2, 0::2], d[1::2, 0::2]), np.minimum(d[0::2, 1::2], d[1::2, 1::2]))
            want_d = np.where(np.isfinite(d2), d2, 0.0).astype(np.float32)
            rgb2, got_d, cam2 = half_resolution(rgb, dd, cam)
            assert np.array_equal(rgb2, want_rgb) and np.array_equal(got_d, want_d) and got_d.dtype == np.float32
            assert (cam2.width, cam2.height, cam2.fx, cam2.cx) == (W2, H2, 250.0, W / 4)


def test_vote_is_the_numpy_loops_answer():
    """The compiled greedy vote (fruit centre clustering) gives the numpy loop's clusters bit
    for bit: numpy's medians (odd and even counts), the same order and vote counts."""
    from harvest.geometry import ball_pairs
    from harvest.perception.fruits import vote
    from harvest.perception.geometric_config import load_geometric_config

    cfg = load_geometric_config()

    def reference(centres, radii):
        qi, pi = ball_pairs(centres, centres, cfg.vote_radius)
        counts = np.bincount(qi, minlength=len(centres))
        ends = np.cumsum(counts)
        order = np.argsort(-counts, kind="stable")
        used, out = np.zeros(len(centres), bool), []
        for i in order[counts[order] >= cfg.min_votes]:
            idx = pi[ends[i] - counts[i] : ends[i]]
            idx = idx[~used[idx]]
            if used[i] or len(idx) < cfg.min_votes:
                continue
            used[idx] = True
            out.append((np.median(centres[idx], axis=0), float(np.median(radii[idx])), len(idx)))
        return out

    rng = np.random.default_rng(5)
    for _ in range(25):
        k = int(rng.integers(1, 8))
        blobs = rng.uniform(-0.2, 0.2, (k, 3)) + [0, 0, 0.7]
        n = int(rng.integers(0, 400))
        centres = blobs[rng.integers(0, k, n)] + rng.normal(0, 0.004, (n, 3))
        radii = rng.uniform(0.015, 0.04, n)
        got, want = vote(centres, radii, cfg), reference(centres, radii)
        assert len(got) == len(want)
        for (c, r, v), (c2, r2, v2) in zip(got, want):
            assert np.array_equal(c, c2) and r == r2 and v == v2


def test_ball_pairs_and_knn_distances_match_scipys_kd_tree():
    """The grid ball query and the compiled k nearest neighbours that replace cKDTree on the
    plan path find exactly its neighbours and distances (per-query radii, queries off the grid)."""
    from scipy.spatial import cKDTree

    from harvest.geometry import ball_pairs, knn_distances

    rng = np.random.default_rng(4)
    for t in range(30):
        P = rng.random((int(rng.integers(1, 2000)), 3)) * rng.random(3) * 2
        Q = rng.random((int(rng.integers(1, 80)), 3)) * 2 - 0.5
        r = rng.random(len(Q)) * 0.3 if t % 2 else 0.1
        qi, pi = ball_pairs(P, Q, r)
        assert np.all(np.diff(qi) >= 0)
        for i, hits in enumerate(cKDTree(P).query_ball_point(Q, r)):
            assert sorted(hits) == pi[qi == i].tolist()
        k = min(len(P), int(rng.integers(1, 30)))
        np.testing.assert_array_equal(knn_distances(P, k), cKDTree(P).query(P, k=k)[0].reshape(len(P), k))
    empty = ball_pairs(np.zeros((0, 3)), Q, 0.1)
    assert len(empty[0]) == len(empty[1]) == 0
    # a non-finite point is near nothing, a non-finite query finds nothing (a depth artefact)
    P = rng.random((50, 3))
    P[7] = np.nan
    Q = np.vstack([P[:3], [[np.nan, 0.0, 0.0]]])
    qi, pi = ball_pairs(P, Q, 0.3)
    finite = np.isfinite(P).all(axis=1)
    for i in range(3):
        want = np.flatnonzero(finite & (np.linalg.norm(np.nan_to_num(P - Q[i], nan=1e9), axis=1) <= 0.3))
        assert pi[qi == i].tolist() == want.tolist()
    assert 3 not in qi and 7 not in pi
    with pytest.raises(ValueError, match="k=5"):
        knn_distances(np.zeros((3, 3)), 5)
