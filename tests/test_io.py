"""Frame folder format: round trip and validation errors that name the file and field."""

import json
import warnings

import numpy as np
import pytest
from PIL import Image

from harvest.errors import FrameError
from harvest.io.frame import read_frame, write_frame
from harvest.types import D435I, Bunch, Frame, Labels, Primitive, SceneGeometry


def _frame() -> Frame:
    rng = np.random.default_rng(1)
    rgb = rng.integers(0, 255, (480, 640, 3), dtype=np.uint8)
    depth = rng.uniform(0.3, 1.5, (480, 640)).astype(np.float32)
    depth[:10] = 0
    T = np.eye(4)
    T[:3, 3] = [0.1, -0.2, 0.5]
    b = Bunch(
        bbox2d=np.array([300.0, 200, 40, 60]),
        bbox3d=np.array([0.0, 0.0, 0.5, 0.1, 0.2, 0.1]),
        kpts2d={"S1": np.array([300.0, 180]), "OA": np.array([310.0, 230])},
        kpts3d={"S1": np.array([0.0, -0.1, 0.5]), "OA": np.array([0.01, 0.0, 0.5])},
        visibility={"S1": "visible", "OA": "no_depth"},
        fruit_radius={"OA": 0.02},
    )
    prim = Primitive("fruit0", "sphere", np.eye(4), (0.02,), "fruit", 0)
    return Frame(rgb, depth, D435I, T, Labels((b,)), SceneGeometry((prim,)))


def test_round_trip(tmp_path):
    f = _frame()
    write_frame(tmp_path / "f", f)
    g = read_frame(tmp_path / "f")
    assert np.array_equal(g.rgb, f.rgb)
    assert np.abs(g.depth - f.depth).max() <= 0.0005 + 1e-6
    assert np.allclose(g.T_base_camera, f.T_base_camera)
    assert g.camera == f.camera
    gb, fb = g.labels.bunches[0], f.labels.bunches[0]
    assert np.allclose(gb.kpts3d["OA"], fb.kpts3d["OA"]) and gb.visibility == fb.visibility
    assert g.scene.primitives[0].kind == "sphere"


def test_same_frame_same_bytes(tmp_path):
    f = _frame()
    write_frame(tmp_path / "a", f)
    write_frame(tmp_path / "b", f)
    for name in ("rgb.png", "depth.png", "camera.json", "labels.json", "scene.json"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()


@pytest.fixture
def folder(tmp_path):
    return write_frame(tmp_path / "f", _frame())


def _edit_camera(folder, **changes):
    cam = json.loads((folder / "camera.json").read_text())
    for k, v in changes.items():
        if v is None:
            cam.pop(k)
        else:
            cam[k] = v
    (folder / "camera.json").write_text(json.dumps(cam))


@pytest.mark.parametrize(
    "changes, field",
    [
        ({"fx": None}, "fx"),
        ({"fx": -1.0}, "fx"),
        ({"fy": "615"}, "fy"),
        ({"width": 320}, "width"),
        ({"T_base_camera": [[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]}, "T_base_camera"),
        ({"T_base_camera": [[1, 0, 0]]}, "T_base_camera"),
        ({"depth_scale": 0}, "depth_scale"),
    ],
)
def test_bad_camera_names_field(folder, changes, field):
    _edit_camera(folder, **changes)
    with pytest.raises(FrameError) as e:
        read_frame(folder)
    assert "camera.json" in str(e.value) and field in str(e.value)


def test_unknown_camera_field_warns(folder):
    _edit_camera(folder, serial="123456", model="D435i")
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        read_frame(folder)
    assert any("serial" in str(x.message) for x in w)


def test_corrupt_and_truncated_png(folder):
    data = (folder / "rgb.png").read_bytes()
    (folder / "rgb.png").write_bytes(data[: len(data) // 3])
    with pytest.raises(FrameError, match="rgb.png"):
        read_frame(folder)
    (folder / "rgb.png").write_bytes(b"")
    with pytest.raises(FrameError, match="rgb.png"):
        read_frame(folder)


def test_8bit_depth_rejected(folder):
    Image.fromarray(np.zeros((480, 640), np.uint8)).save(folder / "depth.png")
    with pytest.raises(FrameError, match="depth.png.*16-bit"):
        read_frame(folder)


def test_size_mismatch(folder):
    Image.fromarray(np.zeros((240, 320), np.uint16)).save(folder / "depth.png")
    with pytest.raises(FrameError, match="same size"):
        read_frame(folder)


def test_bad_labels_names_field(folder):
    lab = json.loads((folder / "labels.json").read_text())
    lab["bunches"][0]["visibility"]["S1"] = "hidden"
    (folder / "labels.json").write_text(json.dumps(lab))
    with pytest.raises(FrameError, match=r"labels.json.*bunches\[0\].visibility.S1"):
        read_frame(folder)


def test_labels_without_fruit_radius(folder):
    lab = json.loads((folder / "labels.json").read_text())
    del lab["bunches"][0]["fruit_radius"]
    (folder / "labels.json").write_text(json.dumps(lab))
    assert read_frame(folder).labels.bunches[0].fruit_radius == {}


def test_missing_folder(tmp_path):
    with pytest.raises(FrameError, match="not a frame folder"):
        read_frame(tmp_path / "nope")


# ---------------------------------------------------------------------------------------------
# write_atomic: an interrupted write leaves the old file whole and no partial file behind

OLD = b"old contents\n" * 100
NEW = b"new contents, longer than the old ones\n" * 1000


def _interrupt(monkeypatch, name, exc):
    import os

    def boom(*a, **k):
        raise exc

    monkeypatch.setattr(os, name, boom)


@pytest.mark.parametrize(
    "where, exc",
    [
        ("fsync", KeyboardInterrupt()),
        ("replace", KeyboardInterrupt()),
        ("replace", OSError(28, "No space left")),
    ],
)
def test_write_atomic_interrupted_keeps_the_old_file(tmp_path, monkeypatch, where, exc):
    from harvest.io.frame import write_atomic

    target = tmp_path / "rows" / "000070.json"
    target.parent.mkdir()
    target.write_bytes(OLD)
    _interrupt(monkeypatch, where, exc)
    with pytest.raises(type(exc)):
        write_atomic(target, NEW)
    monkeypatch.undo()
    assert target.read_bytes() == OLD
    assert [p.name for p in target.parent.iterdir()] == ["000070.json"]  # no temporary left over


def test_write_atomic_interrupted_first_write_leaves_nothing(tmp_path, monkeypatch):
    from harvest.io.frame import write_atomic

    _interrupt(monkeypatch, "replace", KeyboardInterrupt())
    with pytest.raises(KeyboardInterrupt):
        write_atomic(tmp_path / "plan.json", NEW)
    monkeypatch.undo()
    assert list(tmp_path.iterdir()) == []


_KILLED_WRITER = """
import os, sys, time
from harvest.io.frame import write_atomic

def stall(fd):  # the data is written but not yet durable or renamed: be killed here
    print("writing", flush=True)
    time.sleep(60)

os.fsync = stall
write_atomic(sys.argv[1], b"new" * 100000)
"""


def test_write_atomic_killed_mid_write_keeps_the_old_file(tmp_path):
    """kill -9 of a writer mid-write: the target still holds the old bytes, whole; what is left of
    the new file is a hidden temporary that no reader of *.json (load_rows) picks up."""
    import os
    import signal
    import subprocess
    import sys

    from harvest.sim.batch import load_rows

    scenes = tmp_path / "scenes"
    scenes.mkdir()
    target = scenes / "000070.json"
    old = json.dumps({"seed": 70, "failure": "none"}).encode()
    target.write_bytes(old)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    proc = subprocess.Popen(
        [sys.executable, "-c", _KILLED_WRITER, str(target)], stdout=subprocess.PIPE, env=env
    )
    try:
        assert proc.stdout.readline() == b"writing\n"
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.kill()
        proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    assert target.read_bytes() == old
    left = sorted(p.name for p in scenes.iterdir())
    assert "000070.json" in left and all(
        n == "000070.json" or (n.startswith(".") and n.endswith(".tmp")) for n in left
    )
    assert load_rows(tmp_path) == {70: {"seed": 70, "failure": "none"}}
