"""Multi-view fusion on two rendered views of one plant whose ground truth is known."""

from __future__ import annotations

import dataclasses

import numpy as np

from harvest.geometry import inv_T
from harvest.perception.fuse import fuse_detections
from harvest.scene.camera import look_at
from harvest.scene.dataset import make_scene
from harvest.scene.render import render_frame
from harvest.types import Detection


def _as_detections(frame, rng, sigma: float, names=("P3", "P4")) -> list[Detection]:
    """The frame's labels as detections with noise of ``sigma`` [m] on ``names`` (and 3 mm elsewhere)."""
    out = []
    for b in frame.labels.bunches:
        if all(v == "out_of_view" for v in b.visibility.values()):
            continue
        k3 = {k: np.asarray(v) + rng.normal(0, sigma if k in names else 0.003, 3) for k, v in b.kpts3d.items()}
        sig = {k: (sigma if k in names else 0.003) for k in k3}
        out.append(Detection(b.bbox2d, b.bbox3d, dict(b.kpts2d), k3, dict(b.visibility), dict(b.fruit_radius),
                             score=0.9, source="tpmv2", sigma3d=sig, method3d={k: "dc" for k in k3}))
    return out


def test_two_views_fuse_into_the_reference_frame_and_beat_the_worse_view():
    rng = np.random.default_rng(0)
    plant, rf0 = make_scene(4)
    f0 = rf0.frame
    T0 = f0.T_base_camera
    target = np.mean(list(plant.bunches[0].keypoints.values()), axis=0)
    T1 = look_at(T0[:3, 3] + np.array([0.05, 0.15, 0.05]), target)  # a second, closer look
    f1 = render_frame(plant, T1, f0.camera, None, 4).frame
    d0 = _as_detections(f0, rng, 0.02)
    d1 = _as_detections(f1, rng, 0.004)
    fused = fuse_detections([(d0, T0), (d1, T1)], f0.camera)
    # every bunch seen in either view, once
    n0, n1 = len(d0), len(d1)
    assert max(n0, n1) <= len(fused) <= n0 + n1
    # fused points are in the reference camera's coordinates, closer to the truth than view 0
    T_c0_b = inv_T(T0)
    err0, errf = [], []
    for b in plant.bunches:
        p3_c0 = T_c0_b[:3, :3] @ b.keypoints["P3"] + T_c0_b[:3, 3]
        near = [d for d in fused if "P3" in d.kpts3d and np.linalg.norm(d.kpts3d["P3"] - p3_c0) < 0.06]
        near0 = [d for d in d0 if np.linalg.norm(d.kpts3d["P3"] - p3_c0) < 0.06]
        if near and near0:
            errf.append(np.linalg.norm(near[0].kpts3d["P3"] - p3_c0))
            err0.append(np.linalg.norm(near0[0].kpts3d["P3"] - p3_c0))
            assert near[0].sigma3d["P3"] <= 0.02
    assert len(errf) >= 1 and np.median(errf) < np.median(err0)
    for d in fused:  # 2D keypoints are the reference camera's projection
        for k, p in d.kpts3d.items():
            if p[2] > 0:
                assert np.allclose(d.kpts2d[k], f0.camera.project(p), atol=1e-6)


def test_one_view_is_unchanged_and_disagreeing_estimates_are_not_averaged():
    rng = np.random.default_rng(1)
    _, rf = make_scene(4)
    f = rf.frame
    d = _as_detections(f, rng, 0.005)
    same = fuse_detections([(d, f.T_base_camera)], f.camera)
    assert len(same) == len(d)
    for a, b in zip(same, d):
        assert all(np.allclose(a.kpts3d[k], b.kpts3d[k]) for k in b.kpts3d)
    # a confident and a wildly wrong, unsure estimate of the same bunch: the confident one wins
    good = d[0]
    bad = dataclasses.replace(good, kpts3d={**good.kpts3d, "P4": good.kpts3d["P4"] + [0.0, 0.0, 0.05]},
                              sigma3d={**good.sigma3d, "P4": 0.01})
    fused = fuse_detections([((good,), f.T_base_camera), ((bad,), f.T_base_camera)], f.camera)
    assert len(fused) == 1
    assert np.linalg.norm(fused[0].kpts3d["P4"] - good.kpts3d["P4"]) < 1e-9
