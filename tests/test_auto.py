"""``auto``: both proposal sources, the keypoint head on every box, geometric patches, one score."""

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


def _cfg(**kw):
    import dataclasses

    from harvest.perception.auto_config import load_auto_config

    return dataclasses.replace(load_auto_config(), **kw)


def test_uncovered_geometric_bunches_reach_the_keypoint_head(frame, monkeypatch):
    """Every geometric bunch box that no RPN box covers is proposed to the head; the covered
    ones are not proposed twice."""
    from harvest.geometry import iou_2d

    geo = auto._geometric(frame)
    assert geo.detections, "the geometric method finds bunches on this frame"
    seen = {}
    real = tpmv2.run_tpmv2

    def spy(f, m=None, **k):
        res, raws = real(f, m, **k)
        rpn = [r.detection.bbox2d for r in raws if r.detection.score > 0]
        seen["extra"] = k["extra"](rpn)
        seen["rpn"], seen["raws"] = rpn, raws
        return res, raws

    monkeypatch.setattr(auto, "run_tpmv2", spy)
    monkeypatch.setattr(auto, "_geometric", lambda f: geo)
    cfg = _cfg()
    _, cands, _, _ = auto.candidates(frame, config=cfg)
    want = [g for g in geo.detections if all(iou_2d(np.asarray(g.bbox2d), b) <= cfg.proposal_iou for b in seen["rpn"])]
    assert len(seen["extra"]) == len(want)
    for (bb2, _), g in zip(seen["extra"], want, strict=True):
        np.testing.assert_allclose(bb2, g.bbox2d)
    assert len(cands) == len(seen["rpn"]) + len(want)  # one head pass per proposal


def test_untrusted_keypoints_come_from_geometric(frame, monkeypatch):
    monkeypatch.setattr(kcu_mod, "TRUST_DP", 2.0)  # DP never trusted ...
    monkeypatch.setattr(kcu_mod, "TRUST_DC", 2.0)  # ... nor DC: every keypoint needs the fallback
    cfg = _cfg(head_min_conf=0.0, keep_score=0.0, nms_iou=1.0)
    _, raws = tpmv2.run_tpmv2(frame)
    if not raws:
        pytest.skip("the network finds no bunch on this frame")
    geo = auto._geometric(frame)
    monkeypatch.setattr(auto, "_geometric", lambda f: geo)
    with pytest.warns(UserWarning, match="neither DP nor DC"):
        _, cands, _, _ = auto.candidates(frame, config=cfg)
    patched = 0
    for c in cands:
        match = auto._best_match(c.detection, geo.detections, cfg.match_iou)
        if match is None:
            continue
        for name in c.detection.kpts3d:
            if name in match.kpts3d:
                np.testing.assert_allclose(c.detection.kpts3d[name], match.kpts3d[name])
                assert c.detection.method3d[name] == match.method3d.get(name, "geometric")
                patched += 1
    assert patched > 0


def test_a_patch_the_head_does_not_recognise_gives_way_to_the_geometric_detection(frame, monkeypatch):
    cfg = _cfg(head_min_conf=1.01, keep_score=0.0, nms_iou=1.0)  # the head recognises nothing
    geo = auto._geometric(frame)
    monkeypatch.setattr(auto, "_geometric", lambda f: geo)
    _, cands, _, _ = auto.candidates(frame, config=cfg)
    matched = [c for c in cands if auto._best_match(c.detection, geo.detections, cfg.match_iou) is not None]
    assert matched and all(c.detection.source == "geometric" for c in matched)


def test_the_fitted_score_and_operating_point_decide(frame):
    everything = auto.detect_auto(frame, config=_cfg(keep_score=0.0, nms_iou=1.0, nms_p3=1e-9))
    _, cands, _, _ = auto.candidates(frame)
    assert len(everything.detections) == len(cands)
    assert all(0.0 <= d.score <= 1.0 for d in everything.detections)
    none = auto.detect_auto(frame, config=_cfg(keep_score=1.0))
    assert none.status == DetectStatus.NO_BUNCH and "keep_score" in none.reason
    suppressed = auto.detect_auto(frame, config=_cfg(keep_score=0.0))
    from harvest.geometry import iou_2d

    boxes = [np.asarray(d.bbox2d) for d in suppressed.detections]
    assert all(iou_2d(a, b) <= 0.5 for i, a in enumerate(boxes) for b in boxes[i + 1:])
    scores = [d.score for d in suppressed.detections]
    assert scores == sorted(scores, reverse=True)


def test_bad_auto_config_names_field(tmp_path):
    from harvest.errors import ConfigError
    from harvest.perception.auto_config import load_auto_config

    (tmp_path / "auto.yaml").write_text("score_weights: [1.0, 2.0]\n")
    with pytest.raises(ConfigError, match="score_weights"):
        load_auto_config(tmp_path / "auto.yaml")
    (tmp_path / "auto.yaml").write_text("keep_score: 1.5\n")
    with pytest.raises(ConfigError, match="keep_score"):
        load_auto_config(tmp_path / "auto.yaml")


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
    monkeypatch.setattr(auto, "run_tpmv2", lambda f, m=None, **k: (res, raws))
    geos = []  # one geometric detection per bunch: the network's, 3 cm lower
    for r in raws:
        d = r.detection
        k3 = {k: np.asarray(v, float) + [0.0, 0.03, 0.0] for k, v in d.kpts3d.items()}
        meth = {k: ("sphere" if k.startswith("O") else geo_p3) for k in k3}
        geos.append(dataclasses.replace(d, kpts3d=k3, method3d=meth, source="geometric", sigma3d={}))
    monkeypatch.setattr(auto, "_geometric", lambda f: dataclasses.replace(res, detections=tuple(geos)))
    with pytest.warns(UserWarning) if geo_p3 == "dp" else _no_warning():
        _, cands, _, _ = auto.candidates(frame, config=_cfg(head_min_conf=0.0))
    assert len(cands) == len(raws)
    for r, d in zip(raws, [c.detection for c in cands], strict=True):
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
def test_an_unrecognised_bunch_keeps_the_heads_fitted_cut_zone_on_the_geometric_detection(
    frame, monkeypatch, net_cut, offset
):
    """A bunch the head does not recognise (structure confidence below head_min_conf) becomes
    the geometric detection covering it; when the head fitted its cut zone to depth (P3, P4
    'cut_fit') within cut_agree of the geometric P3, that cut zone (2D and 3D, with its sigma3d)
    replaces the geometric prior's, everything else stays geometric."""
    import dataclasses

    from harvest.perception.common import boxes_from_keypoints

    res, low = _with_cut(frame, net_cut, lambda d: 0.3, {"P3": 0.011, "P4": 0.012})
    monkeypatch.setattr(auto, "run_tpmv2", lambda f, m=None, **k: (res, low))
    geos = []
    for r in low:  # one geometric detection per region: the network's, lower by offset, knee a prior
        d = r.detection
        k3 = {k: np.asarray(v, float) + [0.0, offset, 0.0] for k, v in d.kpts3d.items()}
        k2 = {k: frame.camera.project(p) for k, p in k3.items()}
        meth = {k: ("sphere" if k.startswith("O") else "model" if k in ("P4", "P5") else "dp") for k in k3}
        bbox2d, bbox3d = boxes_from_keypoints(k2, k3)
        geos.append(dataclasses.replace(d, kpts3d=k3, kpts2d=k2, method3d=meth, source="geometric", sigma3d={},
                                        score=0.6, bbox2d=bbox2d, bbox3d=bbox3d))
    monkeypatch.setattr(auto, "_geometric", lambda f: dataclasses.replace(res, detections=tuple(geos)))
    cfg = _cfg(head_min_conf=1.01)
    _, cands, _, _ = auto.candidates(frame, config=cfg)
    assert len(cands) == len(low)
    matched = 0
    for r, g, d in zip(low, geos, [c.detection for c in cands], strict=True):
        net = r.detection
        if auto._best_match(net, tuple(geos), cfg.match_iou) is not g:
            assert d.source == "tpmv2"  # no geometric detection of this bunch: the head's stays
            continue
        matched += 1
        assert d.source == "geometric"
        for k in d.kpts3d:
            fitted = net_cut == "cut_fit" and offset <= cfg.cut_agree and k in ("P3", "P4")
            src = net if fitted else g
            np.testing.assert_allclose(d.kpts3d[k], src.kpts3d[k])
            np.testing.assert_allclose(d.kpts2d[k], src.kpts2d[k])
            assert d.method3d[k] == src.method3d[k]
        if net_cut == "cut_fit" and offset <= cfg.cut_agree:
            assert (d.sigma3d["P3"], d.sigma3d["P4"]) == (0.011, 0.012)
        # the boxes still enclose every keypoint
        p3 = np.array(list(d.kpts3d.values()))
        lo, hi = d.bbox3d[:3] - d.bbox3d[3:] / 2, d.bbox3d[:3] + d.bbox3d[3:] / 2
        assert np.all(p3 >= lo - 1e-9) and np.all(p3 <= hi + 1e-9)
        p2 = np.array(list(d.kpts2d.values()))
        assert np.all(np.abs(p2 - d.bbox2d[:2]) <= d.bbox2d[2:] / 2 + 1e-6)
    assert matched > 0


def test_two_detections_of_one_truss_become_one(frame, monkeypatch):
    """Boxes that barely overlap but put P3 within nms_p3 are one truss: the lower score goes
    (as an obstacle it would stand where the other is cut)."""
    import dataclasses

    res, raws = tpmv2.run_tpmv2(frame)
    if not raws:
        pytest.skip("the network finds no bunch on this frame")
    d = raws[0].detection
    twin = dataclasses.replace(d, bbox2d=np.asarray(d.bbox2d, float) + [1.5 * d.bbox2d[2], 0, 0, 0],
                               kpts3d={k: np.asarray(v, float) + [0.01, 0.0, 0.0] for k, v in d.kpts3d.items()})
    far = dataclasses.replace(twin, kpts3d={k: np.asarray(v, float) + [0.2, 0.0, 0.0] for k, v in d.kpts3d.items()})
    cands = [auto.Candidate(d, np.ones(7)), auto.Candidate(twin, np.zeros(7)), auto.Candidate(far, np.zeros(7))]
    monkeypatch.setattr(auto, "candidates", lambda f, m=None, c=None: (res, cands, res, []))
    out = auto.detect_auto(frame, config=_cfg(keep_score=0.0))
    assert len(out.detections) == 2  # the twin went, the one 20 cm away stayed
    np.testing.assert_allclose(out.detections[0].kpts3d["P3"], d.kpts3d["P3"])
    np.testing.assert_allclose(out.detections[1].kpts3d["P3"], far.kpts3d["P3"])
