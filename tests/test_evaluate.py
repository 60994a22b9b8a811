"""harvest.eval.evaluate and harvest.eval.plots: on a tiny rendered data set (plus a broken frame),
and on hand-made frames and detections whose metrics are worked out by hand."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from harvest.eval.evaluate import evaluate_dataset, format_table, frame_dirs
from harvest.eval.plots import draw_detections
from harvest.io.frame import read_frame, write_frame
from harvest.perception.geometric import detect_geometric
from harvest.types import D435I, Bunch, Detection, DetectionResult, DetectStatus, Frame, Labels


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    from harvest.scene.dataset import render_dataset

    out = tmp_path_factory.mktemp("frames")
    render_dataset(out, seed=21, count=3, workers=1)
    bad = out / "frame_999999"
    bad.mkdir()
    (bad / "camera.json").write_text("{not json")
    return out


def test_evaluate_dataset_writes_metrics_and_plots(dataset, tmp_path, capsys):
    m = evaluate_dataset(dataset, "geometric", tmp_path)
    printed = capsys.readouterr().out
    assert "2D BBox" in printed and "3D Kpt GCS" in printed and "TPMv2 paper" in printed
    assert m["frames"] == 3
    assert len(m["unreadable"]) == 1 and "frame_999999" in m["unreadable"][0]["frame"]
    on_disk = json.loads((tmp_path / "metrics.json").read_text())
    assert on_disk["frames"] == 3 and on_disk["method"] == "geometric"
    for key in ("precision_2d", "qualified_3d", "pck2d_40px", "pck3d_20mm_global", "pck3d_20mm_local"):
        assert key in on_disk and (on_disk[key] is None or 0.0 <= on_disk[key] <= 1.0)
    assert on_disk["latency_ms"]["frame_median"] > 0
    if m["tp"]:
        for name in ("fig10_boxes.png", "fig11_delta2d.png", "fig12_delta3d.png", "fig13_error3d.png"):
            with Image.open(tmp_path / name) as im:
                assert im.size[0] > 100


def test_format_table_handles_missing_numbers():
    text = format_table({"method": "x", "precision_2d": float("nan"), "std": {}})
    assert text.splitlines()[0].startswith("| Method") and "| x " in text


def test_draw_detections_png(dataset, tmp_path):
    f = read_frame(frame_dirs(dataset)[0])
    res = detect_geometric(f)
    path = draw_detections(f, res.detections, tmp_path / "preview.png")
    with Image.open(path) as im:
        arr = np.asarray(im)
    assert arr.shape == f.rgb.shape
    if res.detections:
        assert np.any(arr != f.rgb)  # something was drawn


# ---------------------------------------------------------------------------------------------
# hand-made cases with known answers


def _bunch(cls, box2d, box3d, k2, k3, vis="visible", **kw):
    names = sorted(set(k2) | set(k3))
    return cls(bbox2d=np.array(box2d, float), bbox3d=np.array(box3d, float),
               kpts2d={k: np.array(v, float) for k, v in k2.items()},
               kpts3d={k: np.array(v, float) for k, v in k3.items()},
               visibility={k: vis for k in names}, **kw)


G1 = _bunch(Bunch, (20, 20, 10, 10), (0, 0, 0.5, 0.1, 0.1, 0.1), {"P3": (20, 20), "P4": (22, 20)},
            {"P3": (0, 0, 0.5), "P4": (0.02, 0, 0.5)})
G2 = _bunch(Bunch, (50, 30, 8, 8), (0.1, 0, 0.5, 0.05, 0.05, 0.05), {"P3": (50, 30), "P4": (52, 30)},
            {"P3": (0.1, 0, 0.5), "P4": (0.12, 0, 0.5)})
G3 = _bunch(Bunch, (10, 10, 6, 6), (-0.1, 0, 0.5, 0.05, 0.05, 0.05), {"P3": (10, 10)}, {"P3": (-0.1, 0, 0.5)},
            vis="out_of_view")
DETECTIONS = {
    "frame_a": (
        # on G1, the 2D box 1 px off (IoU 90/110); P3 30 px and 25 mm off (box shifted with it:
        # 0 mm in the bunch's own frame), P4 50 px off and no 3D P4
        _bunch(Detection, (21, 20, 10, 10), (0.025, 0, 0.5, 0.1, 0.1, 0.1), {"P3": (50, 20), "P4": (72, 20)},
               {"P3": (0.025, 0, 0.5)}, score=0.9),
        _bunch(Detection, (5, 40, 4, 4), (0, 0.1, 0.5, 0.02, 0.02, 0.02), {}, {}, score=0.8),  # on nothing
        _bunch(Detection, (50, 30, 8, 8), (0.1, 0, 0.5, 0.05, 0.05, 0.05), {"P3": (50, 30), "P4": (52, 30)},
               {"P3": (0.1, 0, 0.5), "P4": (0.12, 0, 0.5)}, score=0.5),  # G2 exactly, but a low score
    ),
    "frame_b": (_bunch(Detection, (10, 10, 6, 6), (-0.1, 0, 0.5, 0.05, 0.05, 0.05), {}, {}, score=0.9),),  # on G3
}


@pytest.fixture
def hand_made(tmp_path, monkeypatch):
    import harvest.perception

    data = tmp_path / "data"
    cam = D435I.__class__(64, 48, 60.0, 60.0, 32.0, 24.0)
    for name, gt in (("frame_a", (G1, G2)), ("frame_b", (G3,))):
        f = Frame(np.zeros((48, 64, 3), np.uint8), np.full((48, 64), 0.5, np.float32), cam, np.eye(4), Labels(gt))
        write_frame(data / name, f)
    (data / "frame_c").mkdir()
    (data / "frame_c" / "camera.json").write_text("{not json")

    def fake_detect(frame, method="auto", model=None):
        return DetectionResult(DetectStatus.OK, "", DETECTIONS[frame.path.name])

    monkeypatch.setattr(harvest.perception, "detect", fake_detect)
    return data


def test_metrics_of_hand_made_detections(hand_made, tmp_path):
    """Worked by hand. At score >= 0.7: G1 is matched (TP), the box on nothing is an FP, G2 (its
    only detection scores 0.5) an FN, and G3 is out of view: ignored, so its detection counts
    neither way. G1's keypoints: 2D deltas 30 and 50 px; 3D P3 25 mm off (0 mm relative to the
    box), P4 missing."""
    m = evaluate_dataset(hand_made, "handmade", tmp_path / "out")
    assert m["frames"] == 2 and [u["frame"].endswith("frame_c") for u in m["unreadable"]] == [True]
    assert (m["tp"], m["fp"], m["fn"]) == (1, 1, 1)
    assert m["precision_2d"] == 0.5 and m["recall_2d"] == 0.5
    assert m["pck2d_40px"] == 0.5  # 30 px in, 50 px out
    assert m["pck3d_20mm_global"] == 0.0  # 25 mm, and a missing P4
    assert m["pck3d_20mm_local"] == 0.5  # 0 mm in the box frame, and a missing P4
    assert m["kpt2d_mean_px"] == pytest.approx(40.0)  # mean of 30 and 50
    assert np.isnan(m["d_lmk_px"])  # TPD's d_lmk is on the calyx: N/A without fruit axes
    # 3D box: shifted 25 mm along a 0.1 m side: IoU 0.075 / 0.125 = 0.6; error_c 0.025 / 0.173:
    # qualified; the false positive counts as an unqualified box (TPMv2 counts TP + FP)
    assert m["qualified_3d"] == 0.5
    assert m["boxes"]["iou3d"] == [pytest.approx(0.6)]
    assert m["boxes"]["iou2d"] == [pytest.approx(90 / 110)]
    assert m["boxes"]["error_c3d"] == [pytest.approx(0.025 / np.sqrt(0.03))]
    assert m["cut_zone_mm"]["n"] == 1 and m["cut_zone_mm"]["missing"] == 1  # no detected P4
    assert m["per_keypoint"]["P3"]["median_3d_mm"] == pytest.approx(25.0)
    assert m["per_keypoint"]["P4"]["predicted"] == 0.0
    assert m["errors3d"]["P3"] == [pytest.approx([25.0, 0.0, 0.0])]
    # every score: G2 is matched too (its keypoints exact)
    a = m["all_scores"]
    assert (a["tp"], a["fp"], a["fn"]) == (2, 1, 0)
    assert a["precision_2d"] == pytest.approx(2 / 3) and a["recall_2d"] == 1.0
    assert a["pck3d_20mm_global"] == 0.5  # 25 mm, missing, 0, 0
    pr = {p["min_score"]: p for p in m["pr_curve"]}
    assert (pr[0.9]["tp"], pr[0.9]["fp"], pr[0.9]["fn"]) == (1, 0, 1)
    assert (pr[0.0]["tp"], pr[0.0]["fp"], pr[0.0]["fn"]) == (2, 1, 0)
    on_disk = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert on_disk["precision_2d"] == 0.5 and on_disk["pck3d_20mm_local"] == 0.5
    assert on_disk["coaxiality"] is None  # no scene.json: no fruit axes, NaN written as null


def test_no_detections_at_all(hand_made, tmp_path, monkeypatch):
    import harvest.perception

    monkeypatch.setattr(harvest.perception, "detect", lambda f, m="auto", model=None: DetectionResult(
        DetectStatus.NO_BUNCH, "nothing", ()))
    m = evaluate_dataset(hand_made, "none", tmp_path / "out")
    assert (m["tp"], m["fp"], m["fn"]) == (0, 0, 2)  # G1 and G2 missed; G3 out of view
    assert m["recall_2d"] == 0.0 and np.isnan(m["precision_2d"]) and np.isnan(m["pck3d_20mm_global"])
    assert m["status_counts"] == {"no_bunch": 2}


def test_ripeness_error_against_labels():
    from harvest.eval.evaluate import ripeness_error

    box = np.array([100.0, 100.0, 50.0, 50.0])
    g = Bunch(box, np.array([0, 0, 0.5, 0.1, 0.1, 0.1]), {}, {}, {}, ripeness=0.8)
    g_none = Bunch(box + [200, 0, 0, 0], np.array([0, 0, 0.5, 0.1, 0.1, 0.1]), {}, {}, {})
    d = Detection(box, g.bbox3d, {}, {}, {}, score=0.9, ripeness=0.7, ripeness_sigma=0.05)
    d2 = Detection(box + [200, 0, 0, 0], g.bbox3d, {}, {}, {}, score=0.9, ripeness=0.1)
    r = ripeness_error([(Labels((g, g_none)), (d, d2), None, D435I)])
    assert r["n"] == 1 and r["median_abs"] == pytest.approx(0.1) and r["within_1sigma"] == 0.0
    r = ripeness_error([(Labels((g,)), (Detection(box, g.bbox3d, {}, {}, {}, score=0.9),), None, D435I)])
    assert r == {"n": 0, "missing": 1}
    assert "truss ripeness" in format_table({"ripeness": {"n": 3, "median_abs": 0.05, "p90_abs": 0.1,
                                                          "within_1sigma": 0.7, "missing": 0}})
