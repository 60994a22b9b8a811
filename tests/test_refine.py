"""Cut-zone refinement: a peduncle seen in depth pulls a wrong P3 -> P4 onto itself."""

from __future__ import annotations

import numpy as np

from harvest.eval.metrics import cut_zone_error
from harvest.perception.refine import SIGMA_BY_METHOD, fit_cut_zone, refine_detection
from harvest.types import Bunch, CameraIntrinsics, Detection

CAM = CameraIntrinsics(640, 480, 600.0, 600.0, 320.0, 240.0)


def _peduncle_depth(p3: np.ndarray, p4: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact depth of a cylinder p3 -> p4 (camera frame) over a far background, and its mask."""
    v, u = np.mgrid[0:480, 0:640]
    rays = np.stack([(u + 0.5 - CAM.cx) / CAM.fx, (v + 0.5 - CAM.cy) / CAM.fy, np.ones_like(u, float)], -1)
    d = (p4 - p3) / np.linalg.norm(p4 - p3)
    L = np.linalg.norm(p4 - p3)
    # ray x = s * r hits the infinite cylinder where |(s r - p3) x d| = radius
    rc = rays - (rays @ d)[..., None] * d
    pc = p3 - (p3 @ d) * d
    a = (rc * rc).sum(-1)
    b = -2 * (rc @ pc)
    c = pc @ pc - radius**2
    disc = b * b - 4 * a * c
    s = (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a)
    hit = s[..., None] * rays
    t = (hit - p3) @ d
    mask = (disc > 0) & (t >= 0) & (t <= L)
    depth = np.where(mask, hit[..., 2], 2.0).astype(np.float32)
    return depth, mask


def _detection(p3, p4) -> Detection:
    kp = {"S1": p3 + [0, -0.09, 0], "S2": p3 - [0.005, 0, 0], "P3": p3, "P4": p4}
    return Detection(np.array([320, 240, 80, 80.0]), np.zeros(6), {k: CAM.project(v) for k, v in kp.items()}, kp,
                     {k: "visible" for k in kp}, score=0.9, source="tpmv2", method3d={k: "dc" for k in kp})


def test_fit_pulls_a_wrong_cut_zone_onto_the_seen_peduncle():
    rng = np.random.default_rng(0)
    p3, p4 = np.array([0.0, 0.02, 0.5]), np.array([0.045, 0.0, 0.49])
    depth, mask = _peduncle_depth(p3, p4, 0.004)
    truth = Bunch(np.zeros(4), np.zeros(6), {}, {"P3": p3, "P4": p4}, {})
    for _ in range(5):
        det = _detection(p3 + rng.normal(0, 0.008, 3), p4 + rng.normal(0, 0.008, 3))
        vv, uu = np.nonzero(mask)
        out = refine_detection(det, depth, CAM, (uu, vv))
        assert out.method3d["P3"] == out.method3d["P4"] == "cut_fit"
        assert cut_zone_error(truth, out) < 2.5 < cut_zone_error(truth, det) or cut_zone_error(truth, out) < 1.5
        assert SIGMA_BY_METHOD["cut_fit"] <= out.sigma3d["P3"] < 0.05
        # 2D keypoints follow the 3D ones
        assert np.allclose(out.kpts2d["P3"], CAM.project(out.kpts3d["P3"]))


def test_no_segmentation_or_no_depth_keeps_the_detection_with_its_uncertainty():
    p3, p4 = np.array([0.0, 0.02, 0.5]), np.array([0.045, 0.0, 0.49])
    depth, mask = _peduncle_depth(p3, p4, 0.004)
    det = _detection(p3 + 0.01, p4 - 0.01)
    kept = refine_detection(det, depth, CAM)  # no peduncle mask: not fitted
    assert np.array_equal(kept.kpts3d["P3"], det.kpts3d["P3"]) and kept.sigma3d["P3"] == SIGMA_BY_METHOD["dc"]
    vv, uu = np.nonzero(mask)
    empty = refine_detection(det, np.zeros_like(depth), CAM, (uu, vv))  # depth lost on the peduncle
    assert np.array_equal(empty.kpts3d["P4"], det.kpts3d["P4"]) and empty.method3d["P4"] == "dc"
    assert fit_cut_zone(det, np.zeros_like(depth), CAM, (uu, vv)) is None


def test_cut_zone_error_by_hand():
    g = Bunch(np.zeros(4), np.zeros(6), {}, {"P3": np.zeros(3), "P4": np.array([0.1, 0, 0])}, {})
    same = Bunch(np.zeros(4), np.zeros(6), {}, {"P3": np.zeros(3), "P4": np.array([0.1, 0, 0])}, {})
    up = Bunch(np.zeros(4), np.zeros(6), {}, {"P3": np.array([0, 0, 0.01]), "P4": np.array([0.1, 0, 0.01])}, {})
    short = Bunch(np.zeros(4), np.zeros(6), {}, {"P3": np.zeros(3), "P4": np.array([0.04, 0, 0])}, {})
    none = Bunch(np.zeros(4), np.zeros(6), {}, {"P3": np.zeros(3)}, {})
    assert cut_zone_error(g, same) < 1e-9
    assert np.isclose(cut_zone_error(g, up), 10.0)  # 10 mm parallel offset
    assert np.isclose(cut_zone_error(g, short), 30.0)  # the true 70 % point is 3 cm past the detected P4
    assert cut_zone_error(g, none) == np.inf


def test_a_noisy_frame_widens_the_fit_to_its_measured_noise():
    """3 mm depth noise at 0.5 m and depth on 5 % of the peduncle's pixels (stereo loses thin
    tubes): the fixed 3 mm inlier distance finds no 12 collinear points; the frame's measured
    noise widens it and the fit lands on the peduncle."""
    from harvest.perception.common import depth_noise

    rng = np.random.default_rng(1)
    p3, p4 = np.array([0.0, 0.02, 0.5]), np.array([0.05, 0.0, 0.49])
    depth, mask = _peduncle_depth(p3, p4, 0.004)
    depth = (depth + rng.normal(0, 0.003, depth.shape) * (depth / 0.5) ** 2).astype(np.float32)
    s = depth_noise(np.where(mask, depth, 0.0), step=1)  # the frame's noise, on its surfaces
    assert 0.008 < s < 0.016  # sigma / z^2 of 3 mm at 0.5 m is 0.012
    depth[~mask | (rng.random(depth.shape) > 0.05)] = 0.0
    vv, uu = np.nonzero(mask)
    truth = Bunch(np.zeros(4), np.zeros(6), {}, {"P3": p3, "P4": p4}, {})
    fixed = wide = 0
    for _ in range(8):
        det = _detection(p3 + rng.normal(0, 0.008, 3), p4 + rng.normal(0, 0.008, 3))
        fixed += refine_detection(det, depth, CAM, (uu, vv)).method3d["P3"] == "cut_fit"
        out = refine_detection(det, depth, CAM, (uu, vv), noise=s)
        if out.method3d["P3"] == "cut_fit":
            wide += 1
            assert cut_zone_error(truth, out) < 5.0
    assert fixed <= 2 and wide >= 6


def test_a_look_views_depth_measured_fruits_get_the_close_sigma():
    """look_view_sigma: a fruit centre measured in depth within SIGMA_LOOK_FRUIT_RANGE takes the
    look view's calibrated sigma; a farther one and a regressed one keep theirs."""
    from harvest.perception.refine import SIGMA_LOOK_FRUIT, SIGMA_LOOK_FRUIT_RANGE, look_view_sigma
    from harvest.types import Detection

    near, far_z = 0.8 * SIGMA_LOOK_FRUIT_RANGE, 1.2 * SIGMA_LOOK_FRUIT_RANGE
    det = Detection(bbox2d=np.zeros(4), bbox3d=np.zeros(6), kpts2d={}, visibility={}, score=1.0,
                    kpts3d={"OA": np.array([0, 0, near]), "OB": np.array([0, 0, far_z]), "OC": np.array([0, 0, near])},
                    method3d={"OA": "dp", "OB": "dp", "OC": "dc"}, sigma3d={"OA": 0.05, "OB": 0.05, "OC": 0.07})
    sig = look_view_sigma(det).sigma3d
    assert sig == {"OA": SIGMA_LOOK_FRUIT["dp"], "OB": 0.05, "OC": 0.07}
