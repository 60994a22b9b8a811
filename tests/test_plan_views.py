"""`harvest plan F1 F2`: two rendered views of one plant, fused."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np

from harvest.io.frame import write_frame
from harvest.scene.camera import look_at
from harvest.scene.dataset import make_scene
from harvest.scene.render import render_frame

SEED = 6  # a scene whose labels give an OK plan on the UR5


def _views(tmp_path):
    plant, rf0 = make_scene(SEED)
    f0 = rf0.frame
    target = np.mean([np.mean(list(b.keypoints.values()), axis=0) for b in plant.bunches if b.plant == 0], axis=0)
    T1 = look_at(f0.T_base_camera[:3, 3] + np.array([0.1, 0.12, 0.05]), target)
    f1 = render_frame(plant, T1, f0.camera, None, SEED).frame
    return write_frame(tmp_path / "v0", f0), write_frame(tmp_path / "v1", f1)


def test_plan_from_two_views_lists_both_frames(tmp_path):
    a, b = _views(tmp_path)
    out = tmp_path / "plan.json"
    r = subprocess.run([sys.executable, "-m", "harvest.cli", "plan", str(a), str(b), "--robot", "ur5", "--use-labels",
                        "--out", str(out)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    plan = json.loads(out.read_text())
    assert plan["status"] == "ok" and plan["frames"] == [str(a), str(b)] and plan["frame_dir"] == str(a)
    assert plan["trajectory"] is not None
    # from perception: a result either way, never a crash; both frames listed
    r = subprocess.run([sys.executable, "-m", "harvest.cli", "plan", str(a), str(b), "--robot", "ur5", "--out", str(out)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode in (0, 1), r.stderr
    assert json.loads(out.read_text())["frames"] == [str(a), str(b)]


def test_viewer_shows_every_view(tmp_path):
    a, b = _views(tmp_path)
    out = tmp_path / "plan.json"
    r = subprocess.run([sys.executable, "-m", "harvest.cli", "plan", str(a), str(b), "--robot", "ur5", "--use-labels",
                        "--out", str(out)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    cams = json.loads(out.read_text())["cameras"]
    assert [c["frame_dir"] for c in cams] == [str(a), str(b)]
    html = tmp_path / "plan.html"
    r = subprocess.run([sys.executable, "-m", "harvest.cli", "view", str(out), "--html", str(html)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    from test_viewer import by_path, commands

    objects = by_path(commands(html.read_text()), "set_object")
    assert {"/meshcat/harvest/camera", "/meshcat/harvest/camera_1", "/meshcat/harvest/cloud_1"} <= set(objects)
