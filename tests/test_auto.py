"""``auto``: TPMv2 with geometric fallbacks (whole frame, per bunch, per keypoint)."""

from __future__ import annotations

import numpy as np
import pytest

import harvest.perception.auto as auto
import harvest.perception.geometric  # noqa: F401  (the fallback must import)
import harvest.perception.tpmv2 as tpmv2
import harvest.perception.tpmv2_kcu as kcu_mod
import harvest.scene.dataset as dataset
from harvest.types import DetectStatus


@pytest.fixture(scope="module")
def frame():
    return dataset.make_scene(100009)[1].frame  # the shipped network finds 3 bunches here


def test_missing_model_falls_back_to_geometric(frame, tmp_path, monkeypatch):
    monkeypatch.setattr(tpmv2, "DEFAULT_MODEL", tmp_path / "gone_rpn.onnx")
    with pytest.warns(UserWarning, match="geometric"):
        res = auto.detect_auto(frame)
    assert any("gone_rpn.onnx" in w for w in res.warnings)
    assert all(d.source == "geometric" for d in res.detections)


def test_corrupt_model_falls_back_to_geometric(frame, tmp_path, monkeypatch):
    (tmp_path / "x_rpn.onnx").write_bytes(b"\x00garbage")
    (tmp_path / "x_kpn.onnx").write_bytes(b"\x00garbage")
    monkeypatch.setattr(tpmv2, "DEFAULT_MODEL", tmp_path / "x_rpn.onnx")
    with pytest.warns(UserWarning, match="unavailable"):
        res = auto.detect_auto(frame)
    assert any("x_rpn.onnx" in w for w in res.warnings)
    assert all(d.source == "geometric" for d in res.detections)


def test_low_score_bunches_go_to_geometric(frame, monkeypatch):
    net, _ = tpmv2.run_tpmv2(frame)
    if not net.detections:
        pytest.skip("the network finds no bunch on this frame")
    monkeypatch.setattr(auto, "AUTO_SCORE", 1.01)  # every bunch is now 'below threshold'
    with pytest.warns(UserWarning, match="scored"):
        res = auto.detect_auto(frame)
    assert all(d.source == "geometric" for d in res.detections)
    assert len(res.warnings) >= len(net.detections)
    assert "geometric" in res.timings_ms


def test_untrusted_keypoints_come_from_geometric(frame, monkeypatch):
    monkeypatch.setattr(kcu_mod, "TRUST_DP", 2.0)  # DP never trusted ...
    monkeypatch.setattr(kcu_mod, "TRUST_DC", 2.0)  # ... nor DC: every keypoint needs the fallback
    monkeypatch.setattr(auto, "AUTO_SCORE", 0.0)
    net, raws = tpmv2.run_tpmv2(frame)
    if not raws:
        pytest.skip("the network finds no bunch on this frame")
    assert all(r.untrusted == frozenset(r.detection.kpts3d) for r in raws)
    with pytest.warns(UserWarning, match="neither DP nor DC"):
        res = auto.detect_auto(frame)
    assert res.status == DetectStatus.OK and len(res.detections) == len(raws)
    parts = auto._geometric_for(frame, [r.detection.bbox2d for r in raws])
    for r, d, geo in zip(raws, res.detections, parts):
        match = auto._best_match(r.detection, geo.detections)
        for name, p in d.kpts3d.items():
            if match is not None and name in match.kpts3d:
                assert np.allclose(p, match.kpts3d[name])
                assert d.method3d[name] == match.method3d.get(name, "geometric")
            else:
                assert np.allclose(p, r.detection.kpts3d[name])


def test_one_unsure_bunch_runs_the_geometric_method_on_its_region_only(frame, monkeypatch):
    net, raws = tpmv2.run_tpmv2(frame)
    if not raws:
        pytest.skip("the network finds no bunch on this frame")
    worst = min(raws, key=lambda r: r.detection.score)
    monkeypatch.setattr(auto, "AUTO_SCORE", worst.detection.score + 1e-6)
    monkeypatch.setattr(kcu_mod, "TRUST_DP", -1.0)  # every keypoint trusted: only the score decides
    monkeypatch.setattr(kcu_mod, "TRUST_DC", -1.0)
    monkeypatch.setattr(auto, "_regressed_cut", lambda det: False)  # nor a regressed cut zone
    calls, full = [], []
    real, real_full = auto._geometric_regions, auto._geometric
    monkeypatch.setattr(auto, "_geometric_regions", lambda f, rois: calls.append(rois) or real(f, rois))
    monkeypatch.setattr(auto, "_geometric", lambda f: full.append(f) or real_full(f))
    with pytest.warns(UserWarning, match="scored"):
        res = auto.detect_auto(frame)
    assert not full and len(calls) == 1 and len(calls[0]) == 1  # one region, not the whole frame
    roi = calls[0][0]
    cu, cv, w, h = worst.detection.bbox2d
    assert roi[0] < cu - w / 2 and roi[2] > cu + w / 2 and roi[1] < cv - h / 2
    assert len(res.detections) >= len(raws) - 1


def test_confident_network_needs_no_geometric(frame):
    res = auto.detect_auto(frame)
    if not res.warnings:
        assert "geometric" not in res.timings_ms and all(d.source == "tpmv2" for d in res.detections)


def test_any_capture_size_reaches_the_network_as_the_same_image():
    """A 2x upscaled capture is shrunk back for the network: same depth, same intrinsics, nearly
    the same colour; and detections on it come back in the capture's pixels."""
    from PIL import Image

    from harvest.perception import tpmv2_codec as C
    from harvest.perception.tpmv2 import detect_tpmv2
    from harvest.scene.dataset import make_scene
    from harvest.types import CameraIntrinsics, Frame

    f = make_scene(7)[1].frame
    H, W = f.depth.shape
    assert max(H, W) <= 640
    rgb = np.array(Image.fromarray(f.rgb).resize((2 * W, 2 * H), Image.NEAREST))
    depth = np.array(Image.fromarray(f.depth).resize((2 * W, 2 * H), Image.NEAREST))
    c = f.camera
    big = Frame(rgb, depth, CameraIntrinsics(2 * W, 2 * H, 2 * c.fx, 2 * c.fy, 2 * c.cx, 2 * c.cy), f.T_base_camera)
    rgb2, depth2, cam2, s = C.canonical(big.rgb, big.depth, big.camera)
    assert s == 0.5 and np.array_equal(depth2, f.depth) and cam2 == f.camera
    assert np.abs(rgb2.astype(int) - f.rgb).mean() < 6.0  # antialiasing smooths the sensor noise a little
    res = detect_tpmv2(big)
    for d in res.detections:
        for uv in d.kpts2d.values():
            assert -W < uv[0] < 3 * W and -H < uv[1] < 3 * H  # capture pixels, not the shrunk ones
        assert np.allclose(d.kpts2d["P3"], big.camera.project(d.kpts3d["P3"]), atol=8.0)


def test_model_is_passed_explicitly_through_detect(frame, tmp_path, monkeypatch):
    # the API takes the model itself: no environment variable, no monkeypatched default
    from harvest.errors import ModelError
    from harvest.perception import detect

    monkeypatch.delenv("HARVEST_TPMV2_MODEL", raising=False)
    with pytest.warns(UserWarning, match="geometric"):
        res = detect(frame, "auto", model=tmp_path / "given_rpn.onnx")
    assert any("given_rpn.onnx" in w for w in res.warnings)
    with pytest.raises(ModelError, match="given_rpn.onnx"):
        detect(frame, "tpmv2", model=str(tmp_path / "given_rpn.onnx"))


def test_cli_model_option_sets_no_environment(tmp_path, monkeypatch):
    import os
    import warnings

    from harvest.cli import main

    monkeypatch.delenv("HARVEST_TPMV2_MODEL", raising=False)
    monkeypatch.setattr(warnings, "formatwarning", warnings.formatwarning)  # main() sets its own
    rc = main(["detect", str(tmp_path / "no_frame"), "--model", str(tmp_path / "m_rpn.onnx")])
    assert rc == 2 and "HARVEST_TPMV2_MODEL" not in os.environ


def _with_cut(frame, how: str, score, sigma: dict | None = None):
    """The frame's TPMv2 result with every bunch's P3 and P4 obtained by ``how`` (method3d), its
    score ``score(detection)`` and its sigma3d updated by ``sigma``."""
    import dataclasses

    res, raws = tpmv2.run_tpmv2(frame)
    if not raws:
        pytest.skip("the network finds no bunch on this frame")
    out = []
    for r in raws:
        d = r.detection
        meth = dict(d.method3d) | {"P3": how, "P4": how}
        d = dataclasses.replace(d, method3d=meth, score=score(d), sigma3d=dict(d.sigma3d) | (sigma or {}))
        out.append(tpmv2.RawBunch(d, frozenset()))
    return res, out


def _regressed(frame):
    """The frame's TPMv2 result with every bunch's P3 and P4 marked as regressed (DC)."""
    return _with_cut(frame, "dc", lambda d: max(d.score, 0.9))


@pytest.mark.parametrize("geo_p3", ["dp", "model"])
def test_regressed_cut_zone_takes_the_geometric_structure_where_it_measured_the_stem(frame, monkeypatch, geo_p3):
    """A bunch whose P3/P4 the network could only regress gets S1-P5 in 3D from the geometric
    detection covering it, if that stands on measured stem depth; its 2D keypoints and box stay
    the network's, its 3D box and sigma3d follow the new keypoints."""
    import dataclasses

    from harvest.perception.refine import SIGMA_BY_METHOD
    from harvest.types import STRUCTURE_NAMES

    res, raws = _regressed(frame)
    monkeypatch.setattr(auto, "run_tpmv2", lambda f, m=None: (res, raws))

    def fake_regions(f, rois):  # one geometric detection per region: the network's, 3 cm lower
        out = []
        for r in raws:
            d = r.detection
            k3 = {k: np.asarray(v, float) + [0.0, 0.03, 0.0] for k, v in d.kpts3d.items()}
            meth = {k: ("sphere" if k.startswith("O") else geo_p3) for k in k3}
            out.append(dataclasses.replace(d, kpts3d=k3, method3d=meth, source="geometric", sigma3d={}))
        return [dataclasses.replace(res, detections=(g,)) for g in out][: len(rois)]

    monkeypatch.setattr(auto, "_geometric_regions", fake_regions)
    monkeypatch.setattr(auto, "FULL_FRAME_SHARE", 10.0)
    with pytest.warns(UserWarning) if geo_p3 == "dp" else _no_warning():
        out = auto.detect_auto(frame)
    assert len(out.detections) == len(raws)
    for r, d in zip(raws, out.detections, strict=True):
        net = r.detection
        for k in STRUCTURE_NAMES:
            moved = np.asarray(net.kpts3d[k]) + [0.0, 0.03, 0.0]
            want = moved if geo_p3 == "dp" else np.asarray(net.kpts3d[k])
            np.testing.assert_allclose(d.kpts3d[k], want)
            np.testing.assert_allclose(d.kpts2d[k], net.kpts2d[k])
        if geo_p3 == "dp":
            assert d.method3d["P3"] == "dp" and d.sigma3d["P3"] == SIGMA_BY_METHOD["dp"]
            p3 = np.array(list(d.kpts3d.values()))
            lo, hi = d.bbox3d[:3] - d.bbox3d[3:] / 2, d.bbox3d[:3] + d.bbox3d[3:] / 2
            assert np.all(p3 >= lo - 1e-9) and np.all(p3 <= hi + 1e-9)
        else:
            assert d.method3d["P3"] == "dc"
        np.testing.assert_allclose(d.bbox2d, net.bbox2d)
        for k in d.kpts3d:  # fruits stay the network's
            if k.startswith("O"):
                np.testing.assert_allclose(d.kpts3d[k], net.kpts3d[k])


def _no_warning():
    import contextlib
    import warnings

    @contextlib.contextmanager
    def cm():
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            yield

    return cm()


@pytest.mark.parametrize(("net_cut", "offset"), [("cut_fit", 0.03), ("dp", 0.03), ("cut_fit", 0.06)])
def test_a_low_scoring_bunch_keeps_the_networks_fitted_cut_zone_on_the_geometric_detection(
    frame, monkeypatch, net_cut, offset
):
    """A bunch the network scores below AUTO_SCORE becomes the geometric detection covering it;
    when the network fitted its cut zone to depth (P3, P4 'cut_fit') within CUT_AGREE of the
    geometric P3, that cut zone (2D and 3D, with its sigma3d) replaces the geometric prior's,
    everything else stays geometric."""
    import dataclasses

    from harvest.perception.common import boxes_from_keypoints

    res, low = _with_cut(frame, net_cut, lambda d: 0.3, {"P3": 0.011, "P4": 0.012})
    monkeypatch.setattr(auto, "run_tpmv2", lambda f, m=None: (res, low))
    geos = []
    for r in low:  # one geometric detection per region: the network's, lower by offset, knee a prior
        d = r.detection
        k3 = {k: np.asarray(v, float) + [0.0, offset, 0.0] for k, v in d.kpts3d.items()}
        k2 = {k: frame.camera.project(p) for k, p in k3.items()}
        meth = {k: ("sphere" if k.startswith("O") else "model" if k in ("P4", "P5") else "dp") for k in k3}
        bbox2d, bbox3d = boxes_from_keypoints(k2, k3)
        geos.append(dataclasses.replace(d, kpts3d=k3, kpts2d=k2, method3d=meth, source="geometric", sigma3d={},
                                        score=0.6, bbox2d=bbox2d, bbox3d=bbox3d))
    monkeypatch.setattr(auto, "_geometric_regions",
                        lambda f, rois: [dataclasses.replace(res, detections=(g,)) for g in geos][: len(rois)])
    monkeypatch.setattr(auto, "FULL_FRAME_SHARE", 10.0)
    with pytest.warns(UserWarning, match="scored"):
        out = auto.detect_auto(frame)
    assert len(out.detections) == len(low)
    for r, g, d in zip(low, geos, out.detections, strict=True):
        net = r.detection
        assert d.source == "geometric" and d.score == g.score
        for k in d.kpts3d:
            fitted = net_cut == "cut_fit" and offset <= auto.CUT_AGREE and k in ("P3", "P4")
            src = net if fitted else g
            np.testing.assert_allclose(d.kpts3d[k], src.kpts3d[k])
            np.testing.assert_allclose(d.kpts2d[k], src.kpts2d[k])
            assert d.method3d[k] == src.method3d[k]
        if net_cut == "cut_fit" and offset <= auto.CUT_AGREE:
            assert (d.sigma3d["P3"], d.sigma3d["P4"]) == (0.011, 0.012)
        # the boxes still enclose every keypoint
        p3 = np.array(list(d.kpts3d.values()))
        lo, hi = d.bbox3d[:3] - d.bbox3d[3:] / 2, d.bbox3d[:3] + d.bbox3d[3:] / 2
        assert np.all(p3 >= lo - 1e-9) and np.all(p3 <= hi + 1e-9)
        p2 = np.array(list(d.kpts2d.values()))
        assert np.all(np.abs(p2 - d.bbox2d[:2]) <= d.bbox2d[2:] / 2 + 1e-6)
