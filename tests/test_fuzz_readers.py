"""Readers fed random bytes raise FrameError (never anything else)."""

import json

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from harvest.errors import FrameError
from harvest.io.frame import (
    camera_from_json,
    detections_from_json,
    labels_from_json,
    read_frame,
    scene_from_json,
    write_frame,
)
from harvest.types import D435I, Frame

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")
SETTINGS = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


def _folder(tmp_path):
    rng = np.random.default_rng(0)
    f = Frame(rng.integers(0, 255, (48, 64, 3), dtype=np.uint8), np.full((48, 64), 0.5, np.float32),
              D435I.__class__(64, 48, 60.0, 60.0, 32.0, 24.0), np.eye(4))
    return write_frame(tmp_path / "f", f)


@SETTINGS
@given(name=st.sampled_from(["rgb.png", "depth.png", "camera.json", "labels.json", "scene.json"]), data=st.binary(max_size=300))
def test_random_bytes_in_any_file(tmp_path, name, data):
    folder = _folder(tmp_path)
    (folder / name).write_bytes(data)
    try:
        read_frame(folder)
    except FrameError as e:
        assert name in str(e) or str(folder) in str(e)


json_values = st.recursive(
    st.none() | st.booleans() | st.floats(allow_nan=True) | st.integers() | st.text(max_size=5),
    lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=8), c, max_size=4),
    max_leaves=20,
)


@SETTINGS
@given(data=json_values)
def test_random_json_structures(data):
    for reader in (labels_from_json, detections_from_json, scene_from_json, camera_from_json):
        try:
            reader(data, "x.json")
        except FrameError:
            pass


@SETTINGS
@given(fields=st.dictionaries(st.sampled_from(["width", "height", "fx", "fy", "cx", "cy", "depth_scale", "T_base_camera"]), json_values))
def test_random_camera_fields(fields):
    try:
        camera_from_json(json.loads(json.dumps(fields, allow_nan=True)), "camera.json")
    except FrameError as e:
        assert "camera.json" in str(e)
