"""Synthetic datasets: determinism, frame folders, harvest.io.frame round trips and bad-file errors."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from harvest.errors import FrameError
from harvest.io.frame import read_frame, scene_from_json
from harvest.scene.dataset import FRAME_FILES, make_scene, render_dataset, write_rendered


@pytest.fixture(scope="module")
def scene():
    return make_scene(7)


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    out = tmp_path_factory.mktemp("ds")
    paths = render_dataset(out, seed=20, count=3, workers=2, preview=True)
    return out, paths


def test_same_seed_same_frame(scene):
    _, a = scene
    _, b = make_scene(7)
    for x, y in ((a.frame.rgb, b.frame.rgb), (a.frame.depth, b.frame.depth), (a.instance, b.instance),
                 (a.part, b.part)):
        assert x.dtype == y.dtype and np.array_equal(x, y)
    _, c = make_scene(8)
    assert not np.array_equal(a.frame.rgb, c.frame.rgb)


def test_frame_contents(scene):
    plant, rf = scene
    f = rf.frame
    from harvest.scene.camera import CAMERA_MODELS

    H, W = f.depth.shape
    assert f.rgb.shape == (H, W, 3) and f.rgb.dtype == np.uint8 and f.depth.dtype == np.float32
    models = [m for m in CAMERA_MODELS.values() if (m.width, m.height) == (W, H)]
    assert any(abs(f.camera.fx / m.fx - 1) < 0.05 for m in models), f.camera
    assert abs(f.camera.cx - W / 2) < 10 and abs(f.camera.cy - H / 2) < 10
    near = (rf.depth_true > 0) & (rf.depth_true < 2.0)  # beyond ~4 m a D4xx returns nothing anyway
    assert 0.05 < (f.depth[near] == 0).mean() < 0.6  # a RealSense frame has holes, but mostly data
    assert f.scene is plant.scene and len(f.labels.bunches) == len(plant.bunches)
    # the camera looks from the robot's side at a target bunch 0.25-0.9 m away (horizontally)
    T = f.T_base_camera
    assert T[:3, 2] @ np.array([1.0, 0.0, 0.0]) > 0.3
    d = min(np.linalg.norm((b.keypoints["P3"] - T[:3, 3])[:2]) for b in plant.bunches if b.plant == 0)
    assert 0.15 < d < 1.1


def test_dataset_folders_and_bytes(rendered, tmp_path):
    out, paths = rendered
    assert [p.name for p in paths] == ["frame_000020", "frame_000021", "frame_000022"]
    for p in paths:
        assert all((p / name).is_file() for name in FRAME_FILES) and (p / "preview.png").is_file()
    assert (out / "preview.png").is_file()
    # serial rendering into another folder gives the same bytes as the parallel run
    again = render_dataset(tmp_path / "b", seed=21, count=1, workers=1)
    for name in FRAME_FILES:
        assert (again[0] / name).read_bytes() == (out / "frame_000021" / name).read_bytes(), name


def test_rerun_skips_complete_frames(rendered):
    out, paths = rendered
    stamp = {p: (p / "rgb.png").stat().st_mtime_ns for p in paths}
    (paths[1] / "instance.png").unlink()  # an interrupted frame is redone
    render_dataset(out, seed=20, count=3, workers=1, preview=True)
    assert (paths[0] / "rgb.png").stat().st_mtime_ns == stamp[paths[0]]
    assert (paths[1] / "instance.png").is_file()


def test_round_trip_through_io(scene, tmp_path):
    _, rf = scene
    folder = write_rendered(tmp_path / "f", rf)
    g = read_frame(folder)
    f = rf.frame
    assert np.array_equal(g.rgb, f.rgb) and np.array_equal(g.depth, f.depth)  # depth is pre-quantised
    assert g.camera == f.camera and np.allclose(g.T_base_camera, f.T_base_camera, atol=1e-12)
    for a, b in zip(g.labels.bunches, f.labels.bunches, strict=True):
        assert a.visibility == b.visibility and a.fruit_radius == pytest.approx(b.fruit_radius)
        assert all(np.allclose(a.kpts3d[k], b.kpts3d[k]) and np.allclose(a.kpts2d[k], b.kpts2d[k]) for k in b.kpts3d)
        assert np.allclose(a.bbox2d, b.bbox2d) and np.allclose(a.bbox3d, b.bbox3d)
    assert len(g.scene.primitives) == len(f.scene.primitives)
    for p, q in zip(g.scene.primitives, f.scene.primitives, strict=True):
        assert (p.name, p.kind, p.part, p.bunch, p.plant) == (q.name, q.kind, q.part, q.bunch, q.plant)
        assert np.allclose(p.T_base_prim, q.T_base_prim) and np.allclose(p.size, q.size)
    assert np.array_equal(np.asarray(Image.open(folder / "instance.png")), rf.instance)
    assert np.array_equal(np.asarray(Image.open(folder / "part.png")), rf.part)


@pytest.fixture
def folder(scene, tmp_path):
    return write_rendered(tmp_path / "f", scene[1])


def test_corrupt_png_names_file(folder):
    data = (folder / "rgb.png").read_bytes()
    (folder / "rgb.png").write_bytes(data[: len(data) // 3])
    with pytest.raises(FrameError, match="rgb.png"):
        read_frame(folder)


def test_8bit_depth_names_file(folder):
    Image.fromarray(np.zeros((480, 640), np.uint8)).save(folder / "depth.png")
    with pytest.raises(FrameError, match="depth.png.*16-bit"):
        read_frame(folder)


def test_size_mismatch(folder):
    Image.fromarray(np.zeros((240, 320, 3), np.uint8)).save(folder / "rgb.png")
    with pytest.raises(FrameError, match="same size"):
        read_frame(folder)


@pytest.mark.parametrize(
    ("field", "value"),
    [("fx", -1.0), ("width", "640"), ("T_base_camera", [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 2, 0], [0, 0, 0, 1]]),
     ("cy", None)],
)
def test_bad_camera_json_names_field(folder, field, value):
    cam = json.loads((folder / "camera.json").read_text())
    cam[field] = value
    (folder / "camera.json").write_text(json.dumps(cam))
    with pytest.raises(FrameError, match=rf"camera.json.*{field}"):
        read_frame(folder)


@pytest.mark.parametrize(
    ("edit", "field"),
    [({"bunch": "b0"}, "bunch"), ({"plant": 1.5}, "plant"), ({"part": "banana"}, "part"), ({"kind": "cone"}, "kind"),
     ({"size": [0.01, -0.2]}, "size")],
)
def test_bad_scene_json_names_field(scene, edit, field):
    prim = {"name": "x", "kind": "capsule", "T_base_prim": np.eye(4).tolist(), "size": [0.01, 0.2], "part": "stem",
            "bunch": -1, "plant": 0, **edit}
    with pytest.raises(FrameError, match=rf"scene.json.*primitives\[0\]\.{field}"):
        scene_from_json({"primitives": [prim]}, "scene.json")


def test_bad_labels_json_names_field(folder):
    labels = json.loads((folder / "labels.json").read_text())
    labels["bunches"][0]["visibility"]["S7"] = "visible"
    (folder / "labels.json").write_text(json.dumps(labels))
    with pytest.raises(FrameError, match=r"labels.json.*bunches\[0\]\.visibility.*S7"):
        read_frame(folder)


def test_heldout_regions_name_what_a_heldout_frame_draws_inside():
    from harvest.scene.dataset import heldout_regions, split_configs
    from harvest.scene.plant import generate_plant, load_plant_config
    from harvest.scene.render_config import load_render_config

    pc, rc = load_plant_config(), load_render_config()
    names = set(pc.heldout) | set(rc.heldout) | {"camera"}
    seen_fruits = {True: 0, False: 0}
    for seed in range(200000, 200024):
        regions = heldout_regions(seed)
        assert regions and regions <= names
        plant = generate_plant(seed, split_configs(seed, pc, rc, "heldout")[0])
        fruits = [sum(1 for p in plant.scene.primitives if p.part == "fruit" and p.bunch == b)
                  for b in range(len(plant.bunches))]
        inside = "fruits" in regions
        seen_fruits[inside] += 1
        # the held-out fruits region is exactly 8 fruits a bunch; training draws 2-7
        assert all(n == 8 for n in fruits) if inside else max(fruits) < 8, (seed, fruits)
    assert min(seen_fruits.values()) > 0
