"""TPMv2 inference: codec geometry, KCU, model loading errors and the shipped ONNX model.

Needs onnxruntime only (no torch)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from harvest.errors import ModelError
from harvest.perception import tpmv2_codec as C
from harvest.perception.tpmv2 import DEFAULT_MODEL, _peaks, detect_tpmv2, run_tpmv2
from harvest.perception.tpmv2_kcu import AGREE_M, deproject, depth_at, kcu
from harvest.types import D435I, KEYPOINT_NAMES, DetectStatus, Frame

SHIPPED = [DEFAULT_MODEL, DEFAULT_MODEL.with_name("tpmv2_kpn.onnx")]


def plane_frame(z: float = 0.6, seed: int = 0) -> Frame:
    rng = np.random.default_rng(seed)
    rgb = rng.integers(0, 255, (480, 640, 3), dtype=np.uint8)
    return Frame(rgb, np.full((480, 640), z, np.float32), D435I, np.eye(4))


def test_rpn_input_layout():
    f = plane_frame(0.7)
    x = C.rpn_input(f.rgb, f.depth, f.camera)
    assert x.shape == (6, C.S, C.S) and x.dtype == np.float32
    rows = int(round(480 * C.S / C.PAD))
    assert np.all(x[3, :rows] == pytest.approx(0.7)) and np.all(x[3, rows:] == 0)  # bottom padding
    assert np.all(x[:3] >= -0.5) and np.all(x[:3] <= 0.5)
    # PE_u is (u - cx) / PAD at the input pixel centre
    assert x[4, 0, 0] == pytest.approx((0.5 * C.PAD / C.S - D435I.cx) / C.PAD)
    assert np.all(np.diff(x[4], axis=1) > 0) and np.all(np.diff(x[5], axis=0) > 0)


def test_raw_patch_is_zero_centred():
    f = plane_frame(0.6)
    centre = np.array([0.01, -0.02, 0.55])
    sq = np.array([320.0, 240.0, 100.0])
    p = C.raw_patch(f.rgb, f.depth, f.camera, sq, centre)
    assert p.shape == (C.RAW_C, C.P, C.P)
    assert np.allclose(p[5], (0.6 - 0.55) / C.XYZ_UNIT, atol=1e-5)
    assert np.all(p[6] == 1)
    # x grows with u, and is zero-centred by the box centre
    mid = C.P // 2
    assert p[3, mid, mid - 1] < p[3, mid, mid] and abs(p[3, mid, mid] * C.XYZ_UNIT + 0.01) < 0.002
    far = C.raw_patch(f.rgb, f.depth, f.camera, np.array([700.0, 240.0, 100.0]), centre)
    assert np.all(far[6, :, -5:] == 0) and np.all(far[3:6, :, -5:] == 0)  # outside the image


@settings(max_examples=30, deadline=None)
@given(st.floats(0, 640), st.floats(0, 480), st.floats(20, 400), st.floats(-50, 700), st.floats(-50, 500))
def test_patch_coordinates_roundtrip(cu, cv, side, u, v):
    sq = np.array([cu, cv, side])
    uv = np.array([u, v])
    assert np.allclose(C.patch_to_pixels(C.pixels_to_patch(uv, sq), sq), uv, atol=1e-6)


def test_feat_patch_bilinear():
    g = np.arange(C.G, dtype=np.float32)
    feat = np.stack([np.broadcast_to(g[None, :], (C.G, C.G)), np.broadcast_to(g[:, None], (C.G, C.G))])
    sq = np.array([300.0, 200.0, 120.0])
    out = C.feat_patch(feat, sq)
    us, vs = C.square_grid(sq, C.PF)
    # a linear ramp is reproduced exactly: value = continuous cell coordinate
    assert np.allclose(out[0], (us / C.CELL - 0.5)[None, :], atol=1e-4)
    assert np.allclose(out[1], (vs / C.CELL - 0.5)[:, None], atol=1e-4)


def test_depth_search_and_fruit_radius():
    depth = np.full((480, 640), 0.5, np.float32)
    depth[231:250, 311:330] = 0.0  # a 19 px hole: valid depth 10 px from its centre
    z, searched = depth_at(depth, np.array([320.5, 240.5]))
    assert searched and z == pytest.approx(0.5)
    depth[200:281, 280:361] = 0.0
    assert depth_at(depth, np.array([320.5, 240.5])) == (0.0, True)
    p0, m0 = deproject(np.full((480, 640), 0.5, np.float32), D435I, np.array([400.0, 100.0]))
    p1, _ = deproject(np.full((480, 640), 0.5, np.float32), D435I, np.array([400.0, 100.0]), 0.03)
    assert m0 == "dp" and np.linalg.norm(p1) - np.linalg.norm(p0) == pytest.approx(0.03)
    assert np.allclose(np.cross(p0, p1), 0, atol=1e-9)  # along the viewing ray


def test_kcu_rules():
    dc = np.array([0.0, 0.0, 0.5])
    near, far = dc + [0, 0, AGREE_M / 2], dc + [0, 0, AGREE_M * 2]
    assert kcu(near, "dp", dc, 0.9, 0.9).method == "dp"
    assert kcu(far, "dp", dc, 0.9, 0.9).method == "dc"  # DP disagrees with DC's trend
    assert kcu(near, "dp", dc, 0.1, 0.9).method == "dc"  # the network says depth is not this point's
    assert kcu(None, "dp_search", dc, 0.9, 0.9).method == "dc"
    assert not kcu(None, "dp_search", dc, 0.9, 0.05).trusted  # neither source
    assert kcu(far, "dp", dc, 0.0, 0.0, mode="dp").method == "dp"
    assert kcu(near, "dp", dc, 1.0, 1.0, mode="dc").method == "dc"


def test_peaks_nms():
    hm = np.zeros((10, 10), np.float32)
    hm[2, 2], hm[2, 3], hm[7, 7] = 0.9, 0.8, 0.5
    assert _peaks(hm, 0.3, 5) == [(2, 2, pytest.approx(0.9)), (7, 7, pytest.approx(0.5))]
    assert len(_peaks(hm, 0.3, 1)) == 1 and _peaks(hm, 0.95, 5) == []


def test_missing_and_corrupt_model(tmp_path):
    with pytest.raises(ModelError, match="nothere_rpn.onnx"):
        detect_tpmv2(plane_frame(), tmp_path / "nothere_rpn.onnx")
    bad = tmp_path / "bad_rpn.onnx"
    bad.write_bytes(b"not an onnx model")
    (tmp_path / "bad_kpn.onnx").write_bytes(b"junk")
    with pytest.raises(ModelError, match="bad_rpn.onnx"):
        detect_tpmv2(plane_frame(), bad)


def test_shipped_model_is_small():
    assert all(p.is_file() for p in SHIPPED), "run `harvest train` and copy the ONNX files to harvest/models/"
    assert sum(p.stat().st_size for p in SHIPPED) <= 20e6


def test_shipped_model_output_contract():
    res, raws = run_tpmv2(plane_frame())
    assert res.status in (DetectStatus.OK, DetectStatus.NO_BUNCH)
    assert {"rpn", "total"} <= set(res.timings_ms)
    for r in raws:
        d = r.detection
        assert set(d.kpts3d) <= set(KEYPOINT_NAMES) and set(d.kpts2d) == set(d.kpts3d)
        assert 0 <= d.score <= 1 and d.source == "tpmv2"
        assert all(np.all(np.isfinite(p)) for p in d.kpts3d.values())
        assert r.untrusted <= set(d.kpts3d)


def test_bad_frame_is_a_result():
    f = Frame(np.zeros((700, 700, 3), np.uint8), np.zeros((700, 700), np.float32), D435I, np.eye(4))
    assert detect_tpmv2(f).status == DetectStatus.BAD_FRAME


@pytest.mark.parametrize("level", [0, 255])
def test_black_or_blown_out_image_is_a_bad_frame_not_a_bunch(level):
    """A blank image has depth but nothing to see: the network must not propose bunches there."""
    f = Frame(np.full((D435I.height, D435I.width, 3), level, np.uint8),
              np.full((D435I.height, D435I.width), 0.5, np.float32), D435I, np.eye(4))
    res = detect_tpmv2(f)
    assert res.status == DetectStatus.BAD_FRAME and "saturated or black" in res.reason


def test_a_frame_without_depth_is_a_bad_frame_not_a_bunch():
    """A real scene's colour with no depth at all: no 3D keypoint could stand on anything, so the
    network's proposals are not detections (stage 9 proposed one there)."""
    import harvest.scene.dataset as dataset

    frame = dataset.make_scene(200000, split="heldout")[1].frame
    f = Frame(frame.rgb, np.zeros_like(frame.depth), frame.camera, frame.T_base_camera)
    res = detect_tpmv2(f)
    assert res.status == DetectStatus.BAD_FRAME and "no valid depth" in res.reason


FLOOR_SEEDS = tuple(range(200000, 200012))
"""Held-out parameter-region frames (never trained on) for the shipped model's accuracy floor."""
FLOOR_RECALL = 0.68
FLOOR_PCK3D = 0.42
FLOOR_CUT_ZONE_MM = 14.0
"""Below (above) what the shipped model (stage 9) measures on FLOOR_SEEDS (recall 0.727,
PCK3D@20 0.461, cut-zone median 10.0 mm), so that a model change that regresses it fails here;
the model shipped before it (stage 4, 999bec3) measured 0.61, 0.37 and 16 mm and fails all
three. The full evaluation is in harvest/models/MODEL_CARD.md."""
AUTO_FLOOR_RECALL = 0.68
AUTO_FLOOR_PCK3D = 0.37
AUTO_FLOOR_CUT_ZONE_MM = 24.0
"""``auto`` (both proposal sources, the fitted score) with stage 9 on FLOOR_SEEDS measures
recall 0.727, PCK3D@20 0.401, cut zone 20.9 mm; with stage 4 (999bec3) 0.61, 0.35 and 21 mm,
failing the first two; the auto of 6d6a411 (TPMv2 first, geometric for unsure bunches, the
model of then) measured 0.52, 0.325 and 26 mm, and fails all three."""


def _floor_metrics(detect) -> dict:
    """``detect`` (frame -> DetectionResult) scored on FLOOR_SEEDS, every detection counted."""
    import harvest.scene.dataset as dataset
    from harvest.eval.metrics import evaluate_detections

    pairs = []
    for seed in FLOOR_SEEDS:
        frame = dataset.make_scene(seed, split="heldout")[1].frame
        pairs.append((frame.labels, detect(frame).detections))
    return evaluate_detections(pairs, min_score=0.0, folds=1)


@pytest.mark.slow
def test_shipped_model_accuracy_floor():
    """On 12 held-out-split frames: bunches found (>= 6 keypoints in view), 3D keypoints within
    20 mm and the cut zone at least as good as when the model shipped."""
    m = _floor_metrics(detect_tpmv2)
    assert m["recall_2d_6kp"] >= FLOOR_RECALL, m["recall_2d_6kp"]
    assert m["pck3d_20mm_global"] >= FLOOR_PCK3D, m["pck3d_20mm_global"]
    assert m["cut_zone_mm"]["median"] <= FLOOR_CUT_ZONE_MM, m["cut_zone_mm"]


@pytest.mark.slow
def test_shipped_auto_accuracy_floor():
    """``--method auto`` with the shipped model and configs/auto.yaml, on the same 12 frames."""
    from harvest.perception.auto import detect_auto

    m = _floor_metrics(detect_auto)
    assert m["recall_2d_6kp"] >= AUTO_FLOOR_RECALL, m["recall_2d_6kp"]
    assert m["pck3d_20mm_global"] >= AUTO_FLOOR_PCK3D, m["pck3d_20mm_global"]
    assert m["cut_zone_mm"]["median"] <= AUTO_FLOOR_CUT_ZONE_MM, m["cut_zone_mm"]


def _outputs_from_targets(row: np.ndarray) -> tuple[tuple[np.ndarray, ...], np.ndarray]:
    """Perfect KPN outputs for one encoded patch target row (harvest.train.data layout)."""
    from harvest.train.data import N_K, SEG0

    t = C.N_TYPES
    hm, off = np.zeros((t, C.PG, C.PG), np.float32), np.zeros((2 * t, C.PG, C.PG), np.float32)
    k3, vis = np.zeros((3 * t, C.PG, C.PG), np.float32), np.zeros((t, C.PG, C.PG), np.float32)
    rad = np.zeros((2, C.PG, C.PG), np.float32)
    k = row[9 : 9 + 8 * N_K].reshape(N_K, 8)
    for j in range(N_K):
        if k[j, 0] < 0.5:
            continue
        ty = min(j, 5)
        c = k[j, 1:3]
        col, r = int(np.floor(c[0])), int(np.floor(c[1]))
        hm[ty, r, col] = 0.9
        off[2 * ty : 2 * ty + 2, r, col] = c - [col, r]
        k3[3 * ty : 3 * ty + 3, r, col] = k[j, 3:6]
        vis[ty, r, col] = k[j, 6]
        if j >= 5:
            rad[:, r, col] = [k[j, 7], (j - 5) / 5]
    assert SEG0 == 9 + 8 * N_K
    return (hm, off, k3, vis, rad), row[-6:]


def test_decode_recovers_encoded_keypoints():
    """encode (training targets) -> perfect network outputs -> decode (inference) gives the
    ground truth back: one codec for training and inference."""
    from harvest.perception.tpmv2 import _decode_bunch
    from harvest.scene.dataset import make_scene
    from harvest.train.data import _in_view, _kpt_targets, canonical_frame

    checked = 0
    for seed in (3, 4, 5):
        frame, _ = canonical_frame(make_scene(seed)[1].frame)
        for b in frame.labels.bunches:
            if not _in_view(b):
                continue
            prop = np.asarray(b.bbox3d, float) + [0.01, -0.005, 0.008, 0, 0, 0]
            sq = C.patch_square(np.asarray(b.bbox2d, float))
            row = _kpt_targets(b, frame, sq, prop)
            out, delta = _outputs_from_targets(row)
            raw = _decode_bunch(out, sq, np.asarray(b.bbox2d), prop, delta, 0.9, frame.depth, frame.camera, "dc")
            d = raw.detection
            inside = [n for n in b.kpts3d if np.all((C.pixels_to_patch(b.kpts2d[n], sq) >= 0)
                                                    & (C.pixels_to_patch(b.kpts2d[n], sq) < C.PG))]
            assert inside and set(inside) <= set(d.kpts3d)
            for n in inside:  # DC is exact, 2D to float precision, fruit letters by slot
                assert np.allclose(d.kpts3d[n], b.kpts3d[n], atol=1e-5), n
                assert np.allclose(d.kpts2d[n], b.kpts2d[n], atol=1e-3), n
            assert np.allclose(d.bbox3d, b.bbox3d, atol=1e-5)
            checked += 1
    assert checked >= 3


def test_rpn_proposals_decode_to_boxes():
    """RPN peaks -> proposals: _peaks finds every separated peak above the threshold, best first."""
    hm = np.zeros((C.G, C.G), np.float32)
    hm[10, 12], hm[30, 5], hm[11, 13] = 0.9, 0.6, 0.5  # the last is suppressed by its neighbour
    assert [(r, c) for r, c, _ in _peaks(hm, 0.4, 8)] == [(10, 12), (30, 5)]
    assert _peaks(hm, 0.95, 8) == []


def test_keypoint_network_on_a_given_box():
    """detect_at: the keypoint network decodes the box it is given (no RPN proposal needed), and
    run_tpmv2's extra proposals come after the RPN's."""
    import numpy as np

    from harvest.perception.tpmv2 import detect_at, run_tpmv2
    from harvest.scene.dataset import make_scene

    frame = make_scene(200003, split="heldout")[1].frame
    truth = max(frame.labels.bunches, key=lambda b: sum(v == "visible" for v in b.visibility.values()))
    det = detect_at(frame, truth.bbox2d, truth.bbox3d)
    assert det is not None and det.score == 0.0
    assert np.linalg.norm(det.bbox3d[:3] - truth.bbox3d[:3]) < 0.08
    plain, raws = run_tpmv2(frame)
    more, raws2 = run_tpmv2(frame, proposals=((truth.bbox2d, truth.bbox3d),))
    assert len(raws2) == len(raws) + 1 and raws2[-1].detection.score == 0.0
