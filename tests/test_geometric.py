"""The geometric perception fallback: analytic scenes, rendered frames, degenerate frames."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from harvest.io.frame import detections_from_json, detections_to_json
from harvest.perception import detect
from harvest.perception.common import boxes_from_keypoints, depth_at
from harvest.perception.geometric import detect_geometric
from harvest.perception.geometric_config import GeometricConfig, load_geometric_config
from harvest.types import D435I, FRUIT_NAMES, KEYPOINT_NAMES, DetectStatus, Frame


def _sphere_frame(centres, radii, colour=(200, 40, 30), seed=0, noise=0.001) -> Frame:
    """Analytic RGB-D frame: red spheres in front of a grey wall at 2 m, ``noise`` [m] depth noise."""
    rng = np.random.default_rng(seed)
    cam = D435I
    v, u = np.mgrid[0 : cam.height, 0 : cam.width]
    d = np.stack([(u + 0.5 - cam.cx) / cam.fx, (v + 0.5 - cam.cy) / cam.fy, np.ones(u.shape)], -1)
    dn = d / np.linalg.norm(d, axis=-1, keepdims=True)
    z = np.full(u.shape, 2.0)
    rgb = np.full(u.shape + (3,), 128, np.uint8)
    for c, r in zip(centres, radii):
        c = np.asarray(c, float)
        t = dn @ c
        perp2 = c @ c - t**2
        hit = perp2 < r**2
        zs = (t - np.sqrt(np.clip(r**2 - perp2, 0, None))) * dn[..., 2]
        front = hit & (zs < z)
        z = np.where(front, zs, z)
        rgb[front] = colour
    depth = (z + rng.normal(0, noise, z.shape)).astype(np.float32)
    rgb = np.clip(rgb + rng.normal(0, 3, rgb.shape), 0, 255).astype(np.uint8)
    T = np.eye(4)
    T[:3, :3] = [[0, 0, 1], [-1, 0, 0], [0, -1, 0]]  # camera looks along base +x, image up = base +z
    return Frame(rgb=rgb, depth=depth, camera=cam, T_base_camera=T)


def test_analytic_spheres_give_centres_and_one_bunch():
    centres = [(0.0, 0.02, 0.5), (0.045, 0.035, 0.51), (0.02, 0.075, 0.5)]
    radii = [0.022, 0.02, 0.024]
    res = detect_geometric(_sphere_frame(centres, radii))
    assert res.status is DetectStatus.OK, res.reason
    assert len(res.detections) == 1
    det = res.detections[0]
    found = np.array([det.kpts3d[k] for k in FRUIT_NAMES if k in det.kpts3d])
    assert len(found) == 3
    for c, r in zip(centres, radii):
        err = np.linalg.norm(found - c, axis=1).min()
        assert err < 0.004, err
        name = min((k for k in det.fruit_radius), key=lambda k: np.linalg.norm(det.kpts3d[k] - c))
        assert abs(det.fruit_radius[name] - r) < 0.004
    _check_detection_invariants(det)


def test_touching_fruits_are_all_found():
    """Vote clusters overlapping a found fruit are skipped; fruits that only touch are not."""
    r = 0.02
    centres = [(-0.063 + 0.042 * i, 0.03 + 0.004 * (i % 2), 0.5) for i in range(4)]  # gaps of 2 mm
    res = detect_geometric(_sphere_frame(centres, [r] * 4))
    assert res.status is DetectStatus.OK, res.reason
    found = np.array([d.kpts3d[k] for d in res.detections for k in FRUIT_NAMES if k in d.kpts3d])
    assert len(found) == 4
    for c in centres:
        assert np.linalg.norm(found - c, axis=1).min() < 0.004


def test_surface_noise_measures_the_sensor_noise():
    from harvest.perception.fruits import surface_noise

    rng = np.random.default_rng(3)
    v, u = np.mgrid[0:60, 0:80]
    depth = 0.5 + 0.001 * u + 0.0005 * v + rng.normal(0, 0.002, u.shape)  # a tilted plane, 2 mm noise
    pixels = np.stack([u.ravel(), v.ravel()], 1)
    assert surface_noise(depth, pixels) == pytest.approx(0.002, rel=0.15)
    assert np.isnan(surface_noise(depth, pixels[:10]))
    depth[:, 1::2] = 0.0  # every other column without depth: no pixel has both neighbours
    assert np.isnan(surface_noise(depth, pixels))


def test_fruits_on_a_noisier_camera_than_the_noise_model_are_found():
    """3 mm depth noise at 0.5 m is above the configured model's fit tolerance; the fruit's own
    measured noise admits the fit."""
    cfg = load_geometric_config()
    from harvest.perception.fruits import depth_tolerance

    assert 0.003 > cfg.max_rms_rel * float(depth_tolerance(0.5, cfg))
    centres = [(0.0, 0.02, 0.5), (0.05, 0.03, 0.5)]
    res = detect_geometric(_sphere_frame(centres, [0.022, 0.022], noise=0.003))
    assert res.status is DetectStatus.OK, res.reason
    found = np.array([d.kpts3d[k] for d in res.detections for k in FRUIT_NAMES if k in d.kpts3d])
    for c in centres:
        assert np.linalg.norm(found - c, axis=1).min() < 0.015  # 3 mm noise biases the small cap


def test_depth_noise_measures_a_stereo_like_noise():
    from harvest.perception.common import depth_noise

    rng = np.random.default_rng(4)
    v, u = np.mgrid[0:200, 0:300]
    z = 0.4 + 0.001 * u  # a slanted wall from 0.4 to 0.7 m
    depth = (z + rng.normal(0, 1.0, z.shape) * 0.01 * z**2).astype(np.float32)  # sigma = 0.01 z^2
    assert depth_noise(depth) == pytest.approx(0.01, rel=0.15)
    assert np.isnan(depth_noise(np.zeros_like(depth)))


def test_tolerances_widen_to_a_noisier_frame_and_never_narrow():
    from harvest.perception.geometric import noise_adapted

    cfg = load_geometric_config()
    rng = np.random.default_rng(5)
    z = np.full((120, 160), 0.5, np.float32)
    quiet = noise_adapted(cfg, z + rng.normal(0, 1e-4, z.shape).astype(np.float32))
    assert quiet.depth_tol_z2 == cfg.depth_tol_z2 and quiet.window_rms == cfg.window_rms
    loud = noise_adapted(cfg, z + rng.normal(0, 0.006, z.shape).astype(np.float32))  # s = 0.024
    assert loud.depth_tol_z2 > 2 * cfg.depth_tol_z2 and loud.window_rms > 1.5 * cfg.window_rms


def test_fruits_are_found_on_a_much_noisier_camera():
    """5 mm depth noise at 0.5 m (a D435 at ~1 m): the local fits' residuals exceed the configured
    window_rms everywhere unless the tolerances follow the measured noise."""
    centres = [(0.0, 0.02, 0.5), (0.065, 0.03, 0.5)]
    res = detect_geometric(_sphere_frame(centres, [0.03, 0.03], noise=0.005))
    assert res.status is DetectStatus.OK, res.reason
    found = np.array([d.kpts3d[k] for d in res.detections for k in FRUIT_NAMES if k in d.kpts3d])
    for c in centres:
        assert np.linalg.norm(found - c, axis=1).min() < 0.03  # found (within a radius; the fit is biased at this noise)


def test_fruit_radius_and_depth_are_unbiased_under_noise():
    """2 mm depth noise at 0.5 m: the local fits' radii fall with noise; the final refit must
    not inherit that (it used to return r 27-28 mm and centres 3 mm too near for r 30 mm)."""
    centres = [(0.0, 0.02, 0.5), (0.065, 0.03, 0.5)]
    res = detect_geometric(_sphere_frame(centres, [0.03, 0.03], noise=0.002))
    fits = [(d.kpts3d[k], d.fruit_radius[k]) for d in res.detections for k in FRUIT_NAMES if k in d.kpts3d]
    assert len(fits) == 2
    for p, r in fits:
        c = min(centres, key=lambda c: np.linalg.norm(np.asarray(c) - p))
        assert abs(r - 0.03) < 0.0015, r
        assert abs(p[2] - c[2]) < 0.002, p


def test_sphere_candidates_without_usable_windows_are_empty():
    from harvest.perception.fruits import organised_cloud, sphere_candidates

    cfg = load_geometric_config()
    depth = np.zeros((D435I.height, D435I.width), np.float32)
    depth[:, :5] = 0.5  # a sliver of depth: no window around the seeds has enough samples
    seeds = np.array([[320, 240], [100, 100], [2, 200]])
    c, r, rms = sphere_candidates(organised_cloud(depth, D435I), seeds, D435I, cfg, 0.3)
    assert c.shape == (0, 3) and r.shape == (0,) and rms.shape == (0,)


def _check_detection_invariants(det):
    assert set(det.kpts3d) <= set(KEYPOINT_NAMES) and set(det.kpts3d) == set(det.kpts2d)
    assert {"S1", "S2", "P3", "P4", "P5"} <= set(det.kpts3d)
    for k, p in det.kpts3d.items():
        np.testing.assert_allclose(det.kpts2d[k], D435I.project(p) if det.kpts2d else None, atol=1e-6)
        assert det.method3d[k] in ("dp", "dp_search", "sphere", "model")
        assert 0.0 <= det.confidence[k] <= 1.0
    b2, b3 = boxes_from_keypoints(det.kpts2d, det.kpts3d)
    np.testing.assert_allclose(det.bbox2d, b2)
    np.testing.assert_allclose(det.bbox3d, b3)
    assert 0.0 <= det.score <= 1.0 and det.source == "geometric"
    for k, a in det.fruit_axis.items():
        assert k in det.kpts3d and np.linalg.norm(a) == pytest.approx(1.0)


def test_detections_json_round_trip():
    res = detect(_sphere_frame([(0.0, 0.02, 0.5), (0.045, 0.035, 0.5)], [0.022, 0.022]), "geometric")
    back = detections_from_json(detections_to_json(res.detections), "mem")
    assert len(back) == len(res.detections)
    for a, b in zip(res.detections, back):
        assert a.method3d == b.method3d and a.source == b.source
        for k in a.kpts3d:
            np.testing.assert_allclose(a.kpts3d[k], b.kpts3d[k])
        for k in a.fruit_axis:
            np.testing.assert_allclose(a.fruit_axis[k], b.fruit_axis[k])


def _cylinder_frame(radius: float, z_axis: float, colour) -> Frame:
    """A horizontal cylinder (axis along camera x) at depth z_axis: a curled leaf or a stem."""
    f = _sphere_frame([], [])
    cam = f.camera
    v, u = np.mgrid[0 : cam.height, 0 : cam.width]
    ry = (v + 0.5 - cam.cy) / cam.fy
    # ray (x, ry z, z) hits y^2 + (z - z_axis)^2 = radius^2 (axis along x through (0, 0, z_axis))
    a, b, c = ry**2 + 1, -2 * z_axis, z_axis**2 - radius**2
    disc = b * b - 4 * a * c
    hit = disc > 0
    z = np.where(hit, (-b - np.sqrt(np.clip(disc, 0, None))) / (2 * a), 2.0)
    rgb = f.rgb.copy()
    rgb[hit] = colour
    return Frame(
        rgb, (z + np.random.default_rng(1).normal(0, 0.001, z.shape)).astype(np.float32), cam, f.T_base_camera
    )


@pytest.mark.parametrize(
    "frame",
    [
        pytest.param(lambda: _cylinder_frame(0.04, 0.5, (40, 110, 30)), id="green_curled_leaf"),
        pytest.param(lambda: _cylinder_frame(0.006, 0.45, (50, 100, 30)), id="green_stem"),
        pytest.param(lambda: _cylinder_frame(0.3, 0.9, (190, 40, 30)), id="red_flat_wall"),
    ],
)
def test_leaves_stems_and_walls_are_not_fruits(frame):
    res = detect_geometric(frame())
    assert res.status is DetectStatus.NO_BUNCH and not res.detections, res.reason


@pytest.mark.parametrize(
    "case",
    ["no_fruit_pixels", "zero_depth", "nan_depth", "saturated", "black", "far_only", "size_mismatch"],
)
def test_degenerate_frames_give_a_reason_not_an_exception(case):
    f = _sphere_frame([(0.0, 0.0, 0.5)], [0.025])
    rgb, depth = f.rgb.copy(), f.depth.copy()
    if case == "no_fruit_pixels":
        rgb[:] = 128
    elif case == "zero_depth":
        depth[:] = 0
    elif case == "nan_depth":
        depth[:] = np.nan
    elif case == "saturated":
        rgb[:] = 255
    elif case == "black":
        rgb[:] = 0
    elif case == "far_only":
        depth[:] = 5.0
    elif case == "size_mismatch":
        depth = depth[:100]
    res = detect_geometric(Frame(rgb, depth, f.camera, f.T_base_camera))
    assert res.status in (DetectStatus.BAD_FRAME, DetectStatus.NO_BUNCH)
    assert res.detections == () and res.reason


def test_partly_nan_depth_still_works():
    f = _sphere_frame([(0.0, 0.02, 0.5), (0.045, 0.035, 0.5)], [0.022, 0.022])
    depth = f.depth.copy()
    depth[::7] = np.nan  # every 7th row lost
    depth[:, ::11] = np.inf
    res = detect_geometric(Frame(f.rgb, depth, f.camera, f.T_base_camera))
    assert res.status is DetectStatus.OK and len(res.detections) == 1


def test_depth_search_finds_nearest_valid_pixel():
    d = np.zeros((50, 50), np.float32)
    d[20, 30] = 0.5
    d[25, 25] = 0.7
    assert depth_at(d, np.array([25.2, 25.7])) == (pytest.approx(0.7), "dp")
    z, how = depth_at(d, np.array([28.5, 21.5]))
    assert how == "dp_search" and z == pytest.approx(0.5)
    assert depth_at(d, np.array([5.0, 5.0])) is None  # nothing within +-10 px


def test_config_file_matches_defaults():
    assert load_geometric_config() == GeometricConfig()


@pytest.mark.slow
def test_rendered_frames_give_back_fruit_centres():
    """On generator frames from a D435 at 640x480, 0.4-0.6 m in front (the captures the method
    was tuned on), clearly visible fruits are found within a few mm of the truth. On the full
    camera mix it finds fewer (19 of 24 on seeds 11-14): see the README."""
    import dataclasses

    from harvest.scene.dataset import make_scene
    from harvest.scene.render_config import load_render_config

    rc = dataclasses.replace(load_render_config(), cameras=("d435",), heldout_cameras=(), distance=(0.4, 0.6),
                             height_offset=(-0.12, 0.08), lateral_offset=(-0.08, 0.08), pan_deg=4.0, tilt_deg=4.0)
    errs, found, n_vis = [], 0, 0
    for seed in (11, 12, 13, 14):
        _, rf = make_scene(seed, render_config=rc)
        f = rf.frame
        res = detect_geometric(f)
        assert res.status is DetectStatus.OK
        pred = np.array([d.kpts3d[k] for d in res.detections for k in d.kpts3d if k.startswith("O")])
        for b in f.labels.bunches:
            for k, c in b.kpts3d.items():
                if k.startswith("O") and b.visibility[k] == "visible" and c[2] < 0.9:
                    n_vis += 1
                    e = np.linalg.norm(pred - c, axis=1).min() if len(pred) else np.inf
                    found += e < 0.01
                    errs.append(e)
        for d in res.detections:
            _check_detection_invariants_cam(d, f.camera)
    assert n_vis >= 8
    assert found / n_vis >= 0.85
    assert np.median([e for e in errs if e < 0.01]) < 0.004


def _check_detection_invariants_cam(det, cam):
    for k, p in det.kpts3d.items():
        np.testing.assert_allclose(det.kpts2d[k], cam.project(p), atol=1e-6)


def test_region_run_finds_the_same_bunch_in_full_frame_pixels():
    """``roi`` (what auto uses for one unsure bunch) looks only inside the region, on a crop, and
    reports the bunch as the full-frame run does, in full-frame pixels."""
    from harvest.eval.metrics import iou_2d
    from harvest.scene.dataset import make_scene

    f = make_scene(100009)[1].frame
    full = detect_geometric(f)
    assert full.status is DetectStatus.OK
    for d in full.detections[:2]:
        cu, cv, w, h = d.bbox2d
        roi = np.array([cu - 0.75 * w, cv - 0.75 * h, cu + 0.75 * w, cv + 0.75 * h])
        part = detect_geometric(f, roi=roi)
        best = max(part.detections, key=lambda p: iou_2d(p.bbox2d, d.bbox2d))
        assert iou_2d(best.bbox2d, d.bbox2d) > 0.7  # auto matches at > 0.3
        # the same fruits (voting sees fewer candidates near the region's edge: a few mm differ)
        fruits = [k for k in d.kpts3d if k.startswith("O") and k in best.kpts3d]
        assert fruits and all(np.linalg.norm(best.kpts3d[k] - d.kpts3d[k]) < 0.02 for k in fruits)
        for p in part.detections:  # 2D in full-frame pixels, fruits only from inside the region
            _check_detection_invariants_cam(p, f.camera)
            uv = np.array([p.kpts2d[k] for k in p.kpts2d if k.startswith("O")])
            assert np.all((uv >= roi[:2] - 1e-6) & (uv <= roi[2:] + 1e-6))
    empty = detect_geometric(f, roi=np.array([0.0, 0.0, 0.0, 0.0]))
    assert empty.status is DetectStatus.NO_BUNCH and "region" in empty.reason


def test_several_regions_in_one_call_match_one_call_per_region():
    """``detect_geometric_regions`` (auto's batch of unsure bunches) prepares the frame once and
    gives, region by region, what separate ``roi`` runs give."""
    from harvest.perception.geometric import detect_geometric_regions
    from harvest.scene.dataset import make_scene

    f = make_scene(100009)[1].frame
    full = detect_geometric(f)
    rois = [np.r_[d.bbox2d[:2] - 0.75 * d.bbox2d[2:], d.bbox2d[:2] + 0.75 * d.bbox2d[2:]] for d in full.detections[:2]]
    rois.append(np.zeros(4))
    batch = detect_geometric_regions(f, rois)
    assert len(batch) == len(rois)
    for roi, b in zip(rois, batch, strict=True):
        one = detect_geometric(f, roi=roi)
        assert (b.status, b.reason) == (one.status, one.reason)
        assert len(b.detections) == len(one.detections)
        for p, q in zip(b.detections, one.detections, strict=True):
            assert p.kpts3d.keys() == q.kpts3d.keys()
            assert all(np.allclose(p.kpts3d[k], q.kpts3d[k]) for k in p.kpts3d)
    bad = dataclasses.replace(f, depth=np.zeros_like(np.asarray(f.depth)))
    assert all(r.status is DetectStatus.BAD_FRAME for r in detect_geometric_regions(bad, rois))


def test_clean_points_matches_open3d():
    """The numpy/scipy clean-up keeps exactly the points open3d's voxel_down_sample +
    remove_statistical_outlier keep (open3d is no longer imported on the hot path)."""
    import open3d as o3d

    from harvest.perception.fruits import clean_points

    rng = np.random.default_rng(3)
    for n in (15, 200, 2500):
        P = np.array([0.0, 0.0, 0.5]) + rng.normal(0, 0.02, (n, 3))
        P[: max(1, n // 20)] += rng.normal(0, 0.1, (max(1, n // 20), 3))  # outliers
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(P)).voxel_down_sample(0.004)
        if len(pc.points) > 20:
            pc, _ = pc.remove_statistical_outlier(nb_neighbors=20, std_ratio=2.0)
        a, b = np.asarray(pc.points), clean_points(P, 0.004, 20, 2.0)
        assert a.shape == b.shape
        assert np.allclose(a[np.lexsort(a.T)], b[np.lexsort(b.T)], atol=1e-12)


def test_image_operations_match_scipy_ndimage():
    """The numpy image operations that replace scipy.ndimage on the plan path give its results
    exactly, edges included: the box filter's uint8 truncation, runs at the image border."""
    from scipy import ndimage
    from scipy.sparse.csgraph import connected_components

    from harvest.perception.common import box_filter3, dilate_cross, max_filter_rows, short_runs
    from harvest.perception.geometric import _components

    rng = np.random.default_rng(5)
    for _ in range(60):
        H, W = rng.integers(3, 50, 2)
        m = rng.random((H, W)) < rng.random()
        w = int(rng.integers(1, 12))
        opened = ndimage.binary_opening(m, structure=np.ones((1, w), bool))
        np.testing.assert_array_equal(short_runs(m, w), m & ~opened)
        f = rng.random((H, W)).astype(np.float32)
        s = 2 * int(rng.integers(0, 6)) + 1
        np.testing.assert_array_equal(max_filter_rows(f, s), ndimage.maximum_filter1d(f, size=s, axis=1))
        k = int(rng.integers(1, 6))
        np.testing.assert_array_equal(dilate_cross(m, k), ndimage.binary_dilation(m, iterations=k))
        x = rng.integers(0, 256, (H, W, 3)).astype(np.uint8)
        np.testing.assert_array_equal(box_filter3(x), ndimage.uniform_filter(x, (3, 3, 1)))
        n = int(rng.integers(1, 25))
        A = rng.random((n, n)) < 0.15
        A = A | A.T | np.eye(n, dtype=bool)
        np.testing.assert_array_equal(_components(A), connected_components(A, directed=False)[1])
