"""harvest.eval.evaluate and harvest.eval.plots on a tiny rendered data set (plus a broken frame)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from harvest.eval.evaluate import evaluate_dataset, format_table, frame_dirs
from harvest.eval.plots import draw_detections
from harvest.io.frame import read_frame
from harvest.perception.geometric import detect_geometric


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
    # the numbers agree with scoring the same detections directly
    from harvest.eval.metrics import evaluate_detections, gt_fruit_axes

    pairs = []
    for d in frame_dirs(dataset)[:3]:
        f = read_frame(d)
        pairs.append(
            (f.labels, detect_geometric(f).detections, gt_fruit_axes(f.labels, f.scene, f.T_base_camera))
        )
    direct = evaluate_detections(pairs, min_score=m["min_score"])
    assert direct["tp"] == m["tp"] and direct["fp"] == m["fp"]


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
