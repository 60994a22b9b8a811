"""Readers fed random bytes or random JSON raise FrameError (never anything else), and the error
names the file exactly and, where the input parsed, the field that is wrong.

Every example gets a fresh copy of a valid frame folder (with labels.json and scene.json), so
one file's garbage never hides another's, and each file gets its own 60 examples.
"""

import json
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from harvest.errors import FrameError
from harvest.io.frame import (
    CAMERA_FIELDS,
    camera_from_json,
    detections_from_json,
    labels_from_json,
    read_frame,
    scene_from_json,
    write_frame,
)
from harvest.types import D435I, Bunch, Frame, Labels, Primitive, SceneGeometry

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")
EXAMPLES = 60
"""Examples per file, per reader and for the camera fields (the README's number)."""
SETTINGS = settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
FILES = ("rgb.png", "depth.png", "camera.json", "labels.json", "scene.json")
ROOT_FIELDS = {"camera.json": CAMERA_FIELDS, "labels.json": ("bunches",), "scene.json": ("primitives",)}
"""The top-level fields of each JSON file: an error's field must start with one of them."""


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    """A valid 64x48 frame folder with labels.json and scene.json; checked to read back."""
    rng = np.random.default_rng(0)
    b = Bunch(
        bbox2d=np.array([32.0, 24, 10, 12]),
        bbox3d=np.array([0.0, 0.0, 0.5, 0.1, 0.2, 0.1]),
        kpts2d={"P3": np.array([30.0, 20]), "OA": np.array([33.0, 26])},
        kpts3d={"P3": np.array([0.0, -0.02, 0.5]), "OA": np.array([0.01, 0.0, 0.5])},
        visibility={"P3": "visible", "OA": "no_depth"},
        fruit_radius={"OA": 0.02},
    )
    f = Frame(rng.integers(0, 255, (48, 64, 3), dtype=np.uint8), np.full((48, 64), 0.5, np.float32),
              D435I.__class__(64, 48, 60.0, 60.0, 32.0, 24.0), np.eye(4),
              Labels((b,)), SceneGeometry((Primitive("fruit0", "sphere", np.eye(4), (0.02,), "fruit", 0),)))
    folder = write_frame(tmp_path_factory.mktemp("fuzz") / "f", f)
    back = read_frame(folder)
    assert back.labels is not None and back.scene is not None
    return folder


def _fresh(base: Path) -> Path:
    folder = Path(tempfile.mkdtemp(prefix="fuzz-")) / "f"
    shutil.copytree(base, folder)
    return folder


def _field_ok(name: str, field: str | None) -> bool:
    if field is None:
        return True
    return any(field == r or field.startswith((f"{r}.", f"{r}[", f"{r}/")) for r in ROOT_FIELDS.get(name, ()))


@pytest.mark.parametrize("name", FILES)
def test_random_bytes_in_each_file(base, name):
    seen, rejected = [], []

    @SETTINGS
    @given(data=st.binary(max_size=300))
    def check(data):
        folder = _fresh(base)
        try:
            (folder / name).write_bytes(data)
            seen.append(data)
            try:
                read_frame(folder)
            except FrameError as e:
                rejected.append(data)
                assert e.source == str(folder / name), (e.source, str(e))
                assert str(e).startswith(str(folder / name)), str(e)
                if name.endswith(".png"):
                    assert e.field is None, str(e)
                else:
                    assert _field_ok(name, e.field), str(e)
        finally:
            shutil.rmtree(folder.parent)

    check()
    assert len(seen) >= EXAMPLES, len(seen)
    assert len(rejected) >= EXAMPLES - 5  # random bytes are almost never a valid file


# one field of a valid file replaced by a random JSON value: the error names that field
json_values = st.recursive(
    st.none() | st.booleans() | st.floats(allow_nan=True) | st.integers() | st.text(max_size=5),
    lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=8), c, max_size=4),
    max_leaves=20,
)
TARGETS = {
    "camera.json": [(f,) for f in CAMERA_FIELDS],
    "labels.json": [("bunches",), ("bunches", 0), *(("bunches", 0, k) for k in ("bbox2d", "bbox3d", "kpts2d", "kpts3d", "visibility", "fruit_radius"))],
    "scene.json": [("primitives",), ("primitives", 0), *(("primitives", 0, k) for k in ("kind", "size", "T_base_prim", "part", "bunch"))],
}


def _path_name(path: tuple) -> str:
    out = ""
    for p in path:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else p)
    return out


def _expected_fields(name: str, path: tuple) -> tuple[str, ...]:
    fld = _path_name(path)
    if path == ("primitives", 0, "kind"):  # a bad kind is reported on kind; a valid other kind, on size
        return (fld, "primitives[0].size")
    if name == "camera.json" and path[0] in ("width", "height"):
        return (fld, "width/height")  # a valid other size disagrees with the images
    return (fld,)


@pytest.mark.parametrize("name", sorted(TARGETS))
def test_one_bad_field_is_named(base, name):
    seen = []

    @SETTINGS
    @given(path=st.sampled_from(TARGETS[name]), value=json_values)
    def check(path, value):
        folder = _fresh(base)
        try:
            doc = json.loads((folder / name).read_text())
            node = doc
            for p in path[:-1]:
                node = node[p]
            node[path[-1]] = value
            (folder / name).write_text(json.dumps(doc, allow_nan=True))
            seen.append(path)
            try:
                read_frame(folder)
            except FrameError as e:
                assert e.source == str(folder / name), str(e)
                want = _expected_fields(name, path)
                assert e.field is not None and any(
                    e.field == w or e.field.startswith((f"{w}.", f"{w}[")) for w in want
                ), (path, value, str(e))
        finally:
            shutil.rmtree(folder.parent)

    check()
    assert len(seen) >= EXAMPLES


READERS = {
    "labels": labels_from_json,
    "detections": detections_from_json,
    "scene": scene_from_json,
    "camera": camera_from_json,
}


@pytest.mark.parametrize("reader", sorted(READERS))
def test_random_json_structures(reader):
    seen = []

    @SETTINGS
    @given(data=json_values)
    def check(data):
        seen.append(data)
        try:
            READERS[reader](data, "x.json")
        except FrameError as e:
            assert e.source == "x.json" and str(e).startswith("x.json"), str(e)

    check()
    assert len(seen) >= EXAMPLES


def test_random_camera_fields():
    seen = []

    @SETTINGS
    @given(fields=st.dictionaries(st.sampled_from(list(CAMERA_FIELDS)), json_values))
    def check(fields):
        seen.append(fields)
        data = json.loads(json.dumps(fields, allow_nan=True))
        try:
            camera_from_json(data, "camera.json")
        except FrameError as e:
            assert e.source == "camera.json", str(e)
            # either a field it was given, or a required one it was not
            assert e.field in CAMERA_FIELDS, str(e)
            assert e.field in data or e.field != "depth_scale", str(e)  # depth_scale has a default

    check()
    assert len(seen) >= EXAMPLES
