"""The papers' metrics: hand-computed values, invariants and the data-set aggregator."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from harvest.eval import metrics
from harvest.types import Bunch, Detection, Labels, Primitive, SceneGeometry

boxes2d = st.tuples(st.floats(-100, 700), st.floats(-100, 500), st.floats(1, 300), st.floats(1, 300)).map(
    np.array
)


def _bunch(offset=(0.0, 0.0, 0.0), names=("S1", "S2", "P3", "OA", "OB")) -> Bunch:
    rng = np.random.default_rng(3)
    k3 = {n: np.array([0.0, 0.0, 0.5]) + rng.normal(0, 0.04, 3) + offset for n in names}
    k2 = {n: np.array([615 * p[0] / p[2] + 320, 615 * p[1] / p[2] + 240]) for n, p in k3.items()}
    p3, p2 = np.array(list(k3.values())), np.array(list(k2.values()))
    lo3, hi3, lo2, hi2 = p3.min(0), p3.max(0), p2.min(0), p2.max(0)
    return Bunch(
        bbox2d=np.r_[(lo2 + hi2) / 2, hi2 - lo2],
        bbox3d=np.r_[(lo3 + hi3) / 2, hi3 - lo3],
        kpts2d=k2,
        kpts3d=k3,
        visibility={n: "visible" for n in names},
        fruit_radius={n: 0.025 for n in names if n.startswith("O")},
    )


def _det(b: Bunch, score=0.9, **kw) -> Detection:
    fields = {f.name: getattr(b, f.name) for f in dataclasses.fields(Bunch)}
    return Detection(**{**fields, **kw}, score=score)


def test_iou_hand_computed():
    assert metrics.iou_2d([1, 1, 2, 2], [2, 1, 2, 2]) == pytest.approx(1 / 3)
    assert metrics.iou_2d([0, 0, 2, 2], [10, 10, 2, 2]) == 0.0
    assert metrics.iou_3d([0, 0, 0, 2, 2, 2], [1, 0, 0, 2, 2, 2]) == pytest.approx(4 / 12)
    # a box inside another: IoU = volume ratio
    assert metrics.iou_3d([0, 0, 0, 2, 2, 2], [0, 0, 0, 1, 1, 1]) == pytest.approx(1 / 8)


@settings(max_examples=60, deadline=None)
@given(boxes2d, boxes2d)
def test_iou_properties(a, b):
    v = metrics.iou_2d(a, b)
    assert 0.0 <= v <= 1.0 + 1e-12
    assert v == pytest.approx(metrics.iou_2d(b, a))
    assert metrics.iou_2d(a, a) == pytest.approx(1.0)


def test_error_c_uses_gt_diagonal():
    gt = np.array([0, 0, 0, 0.3, 0.4, 0.0])  # diagonal 0.5
    assert metrics.error_c(np.array([0.1, 0, 0, 1, 1, 1]), gt) == pytest.approx(0.2)
    assert metrics.error_c(np.array([3.0, 4.0, 9, 9]), np.array([0, 0, 6, 8])) == pytest.approx(0.5)


def test_matching_is_greedy_by_score():
    gt = [_bunch(), _bunch(offset=(0.3, 0, 0))]
    exact = _det(gt[0], score=0.5)
    shifted = _det(gt[0], score=0.9, bbox2d=gt[0].bbox2d + np.array([5.0, 0, 0, 0]))
    far = _det(gt[0], score=0.7, bbox2d=np.array([600.0, 20, 10, 10]))
    m = metrics.match_detections(gt, [exact, shifted, far])
    # the higher-scored shifted box takes GT 0; the exact duplicate becomes a false positive
    assert m.pairs == ((0, 1),)
    assert set(m.false_positives) == {0, 2}
    assert m.false_negatives == (1,)


def test_keypoint_deltas_global_vs_local():
    gt = _bunch()
    t = np.array([0.01, -0.02, 0.005])
    moved = _bunch(offset=tuple(t))
    kd = metrics.keypoint_deltas(gt, _det(moved))
    for k in gt.kpts3d:
        assert kd.d3_global[k] == pytest.approx(1000 * np.linalg.norm(t))
        assert kd.d3_local[k] == pytest.approx(0.0, abs=1e-9)
        np.testing.assert_allclose(kd.err3[k], 1000 * t, atol=1e-9)
    missing = _det(gt, kpts3d={k: v for k, v in gt.kpts3d.items() if k != "OB"})
    assert metrics.keypoint_deltas(gt, missing).d3_global["OB"] == np.inf


def test_pck_counts_missing_as_wrong():
    assert metrics.pck([1.0, 5.0, np.inf, 30.0], 20.0) == pytest.approx(0.5)
    assert np.isnan(metrics.pck([], 20.0))


def test_coaxial_cylinder():
    c, a, r = np.array([0.0, 0, 0.5]), np.array([0.0, -1, 0]), 0.025
    assert metrics.coaxial(c, a, r, c, a, r)
    assert metrics.coaxial(c + [0.010, 0, 0], a, r, c, a, r)  # 10 mm off-axis: inside 15 mm
    assert not metrics.coaxial(c + [0.020, 0, 0], a, r, c, a, r)
    tilted = np.array([np.sin(np.radians(70)), -np.cos(np.radians(70)), 0])
    assert not metrics.coaxial(c, tilted, r, c, a, r)  # tip 23 mm off the axis
    small_tilt = np.array([np.sin(np.radians(20)), -np.cos(np.radians(20)), 0])
    assert metrics.coaxial(c, small_tilt, r, c, a, r)
    assert not metrics.coaxial(c + [0, -0.03, 0], a, r, c, a, r)  # beyond the calyx end


def test_gt_fruit_axes_from_scene():
    gt = _bunch(names=("OA", "OB"))
    T_base_cam = np.eye(4)
    T_base_cam[:3, 3] = [0.1, 0.2, 0.3]
    prims = []
    for name, up in (("OA", np.array([0, -1.0, 0])), ("OB", np.array([1.0, 0, 0]))):
        for part, p in (("fruit", gt.kpts3d[name]), ("calyx", gt.kpts3d[name] + 0.025 * up)):
            T = np.eye(4)
            T[:3, 3] = p + T_base_cam[:3, 3]
            prims.append(Primitive(f"{name}_{part}", "sphere", T, (0.01,), part, bunch=0))
    axes = metrics.gt_fruit_axes(Labels((gt,)), SceneGeometry(tuple(prims)), T_base_cam)
    np.testing.assert_allclose(axes[0]["OA"], [0, -1, 0], atol=1e-9)
    np.testing.assert_allclose(axes[0]["OB"], [1, 0, 0], atol=1e-9)


def _frame(k: int):
    gt = Labels((_bunch(offset=(0.1 * k, 0, 0)),))
    axes = [{n: np.array([0, -1.0, 0]) for n in gt.bunches[0].kpts3d if n.startswith("O")}]
    return gt, axes


def test_evaluate_perfect_and_degraded():
    frames = [_frame(k) for k in range(6)]
    perfect = [(gt, (_det(gt.bunches[0], fruit_axis=ax[0]),), ax) for gt, ax in frames]
    res = metrics.evaluate_detections(perfect)
    for key in ("precision_2d", "recall_2d", "qualified_3d", "pck2d_40px", "pck3d_20mm_global"):
        assert res[key] == 1.0, key
    assert res["coaxiality"] == 1.0 and res["coaxiality_all"] == 1.0
    assert res["std"]["precision_2d"] == 0.0
    assert res["per_keypoint"]["OA"]["pck3d_20mm_local"] == 1.0

    # every frame: one extra far detection, one keypoint missing, fruit axes flipped
    degraded = []
    for gt, ax in frames:
        b = gt.bunches[0]
        d = _det(b, kpts3d={k: v for k, v in b.kpts3d.items() if k != "S1"}, fruit_axis={"OA": -ax[0]["OA"]})
        junk = _det(b, score=0.1, bbox2d=np.array([10.0, 10, 5, 5]))
        degraded.append((gt, (d, junk), ax))
    res = metrics.evaluate_detections(degraded)
    assert res["precision_2d"] == pytest.approx(0.5)
    assert res["recall_2d"] == 1.0
    assert res["pck3d_20mm_global"] == pytest.approx(4 / 5)
    assert res["pck2d_40px"] == 1.0
    # OA flipped passes TPD's symmetric cylinder but not the directed check; OB has no axis
    assert res["coaxiality"] == pytest.approx(0.5)
    assert res["coaxiality_directed"] == 0.0
    assert res["per_keypoint"]["S1"]["predicted"] == 0.0
    # a score threshold drops the junk detections
    assert metrics.evaluate_detections(degraded, min_score=0.5)["precision_2d"] == 1.0


def test_false_positive_is_an_unqualified_3d_box():
    """TPMv2 counts every predicted box: one perfect TP and one FP -> qualified 0.5."""
    g = _bunch()
    far = _det(_bunch(offset=(1.0, 0.0, 0.0)), score=0.8)
    far = dataclasses.replace(far, bbox2d=np.asarray(g.bbox2d) + [500.0, 0, 0, 0])
    m = metrics.evaluate_detections([(Labels((g,)), (_det(g), far))], folds=1)
    assert (m["tp"], m["fp"]) == (1, 1) and m["qualified_3d"] == 0.5


def test_coaxiality_is_na_without_fruit_axes():
    g = _bunch()
    axes = {"OA": np.array([0.0, 0.0, -1.0]), "OB": np.array([0.0, 0.0, -1.0])}
    d = _det(g)
    assert not d.fruit_axis and metrics.coaxiality_pairs(g, d, axes) == []
    m = metrics.evaluate_detections([(Labels((g,)), (d,), (axes,))], folds=1)
    assert np.isnan(m["coaxiality"])


def test_coaxial_cylinder_ends_at_the_true_pose():
    """TPD's cylinder covers the true tail-to-calyx segment only: a predicted tip 5 mm past the
    calyx fails, one on it passes."""
    c, a, r = np.zeros(3), np.array([0.0, 0.0, 1.0]), 0.02
    assert metrics.coaxial(c, a, r, c, a, r)
    assert not metrics.coaxial(c, a, r + 0.005, c, a, r)
    assert metrics.coaxial(c + [0.01, 0, 0], a, r, c, a, r)  # 10 mm off the axis: inside the 15 mm


def test_d_lmk_is_the_calyx_landmark_distance():
    """TPD's d_lmk is on the calyx: GT calyx = centre + r * GT axis, predicted = centre + r *
    predicted axis, compared in the image. Worked by hand with f = 615 px: a fruit at 0.5 m whose
    axis is turned from up (-y) to sideways (+x) moves its calyx by r * (1, 1) = 25 mm each way,
    i.e. 615 * 0.025 / 0.5 = 30.75 px each way; the other fruit's axis is exact."""
    from harvest.types import CameraIntrinsics

    cam = CameraIntrinsics(640, 480, 615.0, 615.0, 320.0, 240.0)
    g = _bunch()
    g.kpts3d["OA"][:] = [0.0, 0.0, 0.5]
    up, side = np.array([0.0, -1.0, 0.0]), np.array([1.0, 0.0, 0.0])
    axes = {"OA": up, "OB": up}
    d = _det(g, fruit_axis={"OA": side, "OB": up})
    dist = metrics.calyx_distances(g, d, axes, cam)
    assert sorted(dist) == [pytest.approx(0.0), pytest.approx(np.hypot(30.75, 30.75))]
    m = metrics.evaluate_detections([(Labels((g,)), (d,), (axes,), cam)], folds=1)
    assert m["d_lmk_px"] == pytest.approx(np.hypot(30.75, 30.75) / 2)
    assert m["kpt2d_mean_px"] == pytest.approx(0.0)  # every keypoint exact: only the calyx is off
    # no fruit axis, or no camera: N/A
    none = metrics.evaluate_detections([(Labels((g,)), (_det(g),), (axes,), cam)], folds=1)
    assert np.isnan(none["d_lmk_px"])
    assert np.isnan(metrics.evaluate_detections([(Labels((g,)), (d,), (axes,))], folds=1)["d_lmk_px"])
