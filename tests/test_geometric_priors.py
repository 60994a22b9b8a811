"""The geometric method's remaining priors, each moved past the plant generator's range: the
method must degrade, not fail (issue 12). benchmarks/bench_geometric_priors.py measures how much."""

from __future__ import annotations

import dataclasses
import functools
import warnings

import numpy as np
import pytest

from harvest.eval.metrics import match_detections
from harvest.perception.geometric import detect_geometric
from harvest.scene.dataset import make_scene
from harvest.scene.plant_config import load_plant_config
from harvest.scene.render_config import load_render_config
from harvest.types import FRUIT_NAMES, DetectStatus

MOVED = {
    "fruits": (9, 10),  # prior: max_bunch_fruits 6
    "rachis_length": (0.2, 0.24),  # prior: max_bunch_extent 0.2 m, junction_above_top
    "knee_length": (0.09, 0.12),  # prior: knee_reach / knee_rise
    "s1_offset": (0.13, 0.15),  # prior: s1_offset 0.09 m
    "fruit_radius": (0.036, 0.039),  # prior: fruit_radius <= 40 mm
    "stem_lean_deg": (20.0, 30.0),  # prior: stem_max_angle 25 deg
}
SEEDS = range(600, 604)
MIN_FRUIT_PRECISION = 0.6
"""Share of detected fruit centres within 1 cm of a true fruit's surface extent (0.7-0.9 here
with every parameter in range)."""


@functools.cache
def _render_config():
    return dataclasses.replace(load_render_config(), cameras=("d435",), heldout_cameras=(), distance=(0.4, 0.6))


def _run(field: str | None):
    base = load_plant_config()
    pc = base if field is None else dataclasses.replace(base, **{field: MOVED[field]})
    hits = total = matched = 0
    for seed in SEEDS:
        _, rf = make_scene(seed, plant_config=pc, render_config=_render_config())
        f = rf.frame
        T_camera_base = np.linalg.inv(f.T_base_camera)
        fruit = [p for p in f.scene.primitives if p.part == "fruit"]
        centres = np.array([(T_camera_base @ p.T_base_prim[:, 3])[:3] for p in fruit])
        extent = np.array([max(p.size) for p in fruit])
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            res = detect_geometric(f)
        assert res.status is DetectStatus.OK, f"{field} seed {seed}: {res.status.value}: {res.reason}"
        for d in res.detections:
            for k in FRUIT_NAMES:
                if k in d.kpts3d:
                    p = np.asarray(d.kpts3d[k])
                    assert np.all(np.isfinite(p))
                    total += 1
                    hits += bool(np.min(np.linalg.norm(centres - p, axis=1) - extent) < 0.01)
        kept = [d for d in res.detections if d.score >= 0.4]
        matched += len(match_detections(f.labels.bunches, kept).pairs)
    return hits / max(total, 1), matched


@pytest.mark.parametrize("field", list(MOVED))
def test_a_moved_prior_degrades_the_method_gracefully(field):
    precision, matched = _run(field)
    assert precision >= MIN_FRUIT_PRECISION, f"{field}: fruit precision {precision:.2f}"
    assert matched >= 2, f"{field}: {matched} bunches matched in {len(SEEDS)} frames"


def test_the_reference_plants_pass_the_same_bar():
    precision, matched = _run(None)
    assert precision >= MIN_FRUIT_PRECISION and matched >= 2
