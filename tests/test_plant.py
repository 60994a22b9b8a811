"""The procedural plant: config validation, determinism, geometry and keypoint invariants."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from harvest.config import from_mapping
from harvest.errors import ConfigError
from harvest.scene.plant import POSE_CLASSES, PlantConfig, generate_plant, load_plant_config, pose_class
from harvest.scene.plant_config import DEFAULT_PLANT_YAML
from harvest.types import FRUIT_NAMES, PRIMITIVE_KINDS, STRUCTURE_NAMES

SEEDS = range(12)


@pytest.fixture(scope="module")
def cfg() -> PlantConfig:
    return load_plant_config()


@pytest.fixture(scope="module")
def plants(cfg):
    return [generate_plant(s, cfg) for s in SEEDS]


def test_yaml_matches_defaults(cfg):
    assert cfg == PlantConfig(), f"{DEFAULT_PLANT_YAML} drifted from the PlantConfig defaults"


@pytest.mark.parametrize(
    ("key", "value", "field"),
    [("fruit_radius", [0.03, 0.01], "fruit_radius"), ("bunches", [0, 3], "bunches"),
     ("nonsense", 1, "nonsense"), ("s1_offset", [0.005, 0.09], "s1_offset"),
     ("heldout", {"knee_length": [0.04, 0.05]}, "heldout.knee_length"), ("stem_radius", "thick", "stem_radius")],
)
def test_bad_config_names_field(key, value, field):
    with pytest.raises(ConfigError, match=field):
        from_mapping(PlantConfig, {key: value}, "plant.yaml")


def test_same_seed_same_plant(cfg):
    a, b = generate_plant(3, cfg), generate_plant(3, cfg)
    assert len(a.scene.primitives) == len(b.scene.primitives)
    for p, q in zip(a.scene.primitives, b.scene.primitives, strict=True):
        assert p.name == q.name and p.size == q.size and np.array_equal(p.T_base_prim, q.T_base_prim)
    for x, y in zip(a.bunches, b.bunches, strict=True):
        assert x.keypoints.keys() == y.keypoints.keys()
        assert all(np.array_equal(x.keypoints[k], y.keypoints[k]) for k in x.keypoints)
    c = generate_plant(4, cfg)
    assert not np.allclose(a.bunches[0].keypoints["P3"], c.bunches[0].keypoints["P3"])


def test_primitives_valid(plants):
    for plant in plants:
        assert plant.albedo.shape == (len(plant.scene.primitives), 3)
        for p in plant.scene.primitives:
            assert p.kind in PRIMITIVE_KINDS and all(s > 0 for s in p.size), p.name
            R = p.T_base_prim[:3, :3]
            assert np.allclose(R @ R.T, np.eye(3), atol=1e-9) and np.linalg.det(R) > 0, p.name
            assert -1 <= p.bunch < len(plant.bunches)
            if p.bunch >= 0:
                assert plant.bunches[p.bunch].plant == p.plant


def test_bunch_counts_and_ranges(plants, cfg):
    for plant in plants:
        own = [b for b in plant.bunches if b.plant == 0]
        assert cfg.bunches[0] <= len(own) <= cfg.bunches[1]
        assert cfg.row_x[0] - 0.1 < own[0].keypoints["P3"][0] < cfg.row_x[1] + 0.1
        for b in plant.bunches:
            names = list(b.keypoints)
            assert names[:5] == list(STRUCTURE_NAMES)
            fruits = names[5:]
            # letters are packed from the stem outwards: OA, OB, ... (fruits past the sixth unlabelled)
            assert min(cfg.fruits[0], 6) <= len(fruits) <= min(cfg.fruits[1], 6)
            assert fruits == list(FRUIT_NAMES[: len(fruits)])
            assert set(b.fruit_radius) == set(fruits)
            assert all(cfg.fruit_radius[0] <= r <= cfg.fruit_radius[1] for r in b.fruit_radius.values())
            assert 0.004 <= b.stem_radius <= 0.008 and 0.003 <= b.peduncle_radius <= 0.005
            assert cfg.bunch_z[0] - 0.01 <= b.keypoints["S2"][2] <= cfg.bunch_z[1] + 0.01  # the junction
            assert b.pose_class in POSE_CLASSES and 0.0 <= b.ripeness <= 1.0


def test_keypoint_convention(plants, cfg):
    """TPMv2's convention: S2 on the stem axis at the junction, P3 where the peduncle leaves the
    stem surface, S1 on the stem axis 7-11 cm above S2."""
    for plant in plants:
        stems = {p.plant: [] for p in plant.scene.primitives if p.part == "stem"}
        for p in plant.scene.primitives:
            if p.part == "stem":
                stems[p.plant].append(p)
        for b in plant.bunches:
            k = b.keypoints

            def axis_distance(x, plant=b.plant, stems=stems):
                best = np.inf
                for p in stems[plant]:
                    a = p.T_base_prim[:3, 3] - p.T_base_prim[:3, 2] * p.size[1] / 2
                    d = p.T_base_prim[:3, 2] * p.size[1]
                    t = np.clip((x - a) @ d / (d @ d), 0, 1)
                    best = min(best, float(np.linalg.norm(x - a - t * d)))
                return best

            assert axis_distance(k["S2"]) < 1.5e-3 and axis_distance(k["S1"]) < 1.5e-3
            assert abs(axis_distance(k["P3"]) - b.stem_radius) < 2e-3
            # along the peduncle from the junction to the surface: r / sin(peduncle-stem angle)
            assert np.linalg.norm(k["P3"] - k["S2"]) < 3.0 * b.stem_radius
            chord = np.linalg.norm(k["S1"] - k["S2"])
            assert cfg.s1_offset[0] * 0.97 <= chord <= cfg.s1_offset[1] + 1e-6 and k["S1"][2] > k["S2"][2]


def test_keypoints_match_geometry(plants):
    for plant in plants:
        prims = plant.scene.primitives
        for b in plant.bunches:
            for f in b.fruit_radius:
                fruit, calyx = (prims[i] for i in b.owners[f])
                assert fruit.part == "fruit" and calyx.part == "calyx"
                assert np.allclose(fruit.T_base_prim[:3, 3], b.keypoints[f])  # fruit keypoint = centre
                a, _, c = fruit.size
                assert a == pytest.approx(b.fruit_radius[f]) and 0.8 * a <= c < a  # slightly oblate
            for name in ("S1", "S2", "P3"):
                assert any(prims[i].part == "stem" for i in b.owners[name])
            ped = [prims[i] for i in b.owners["P5"]]
            assert ped and all(p.part == "peduncle" for p in ped)
            # P4 and P5 lie on the peduncle axis: inside one of its capsules
            for name in ("P4", "P5"):
                assert min(_capsule_distance(p, b.keypoints[name]) for p in ped) < 1e-6


def _capsule_distance(p, x) -> float:
    r, length = p.size
    loc = p.T_base_prim[:3, :3].T @ (x - p.T_base_prim[:3, 3])
    z = np.clip(loc[2], -length / 2, length / 2)
    return max(float(np.linalg.norm(loc - [0, 0, z])) - r, 0.0)


def test_fruits_do_not_interpenetrate(plants):
    worst = 0.0
    for plant in plants:
        fruits = [(b.keypoints[f], b.fruit_radius[f]) for b in plant.bunches for f in b.fruit_radius]
        for i in range(len(fruits)):
            for j in range(i + 1, len(fruits)):
                (ci, ri), (cj, rj) = fruits[i], fruits[j]
                worst = max(worst, ri + rj - float(np.linalg.norm(ci - cj)))
    assert worst < 0.003, f"fruits overlap by {worst * 1e3:.1f} mm"


def test_poses_cover_left_right_front_back(plants):
    seen = {b.pose_class for p in plants for b in p.bunches}
    assert {"left", "right", "front", "back"} <= seen, seen
    assert pose_class(np.array([1.0, 0.0])) == "back" and pose_class(np.array([0.0, 1.0])) == "left"
    assert pose_class(np.array([-1.0, 0.05])) == "front" and pose_class(np.array([0.0, -1.0])) == "right"


def test_skeletons_mirror_bunches(plants):
    plant = plants[0]
    sk = plant.skeletons()
    assert len(sk) == len(plant.bunches)
    for s, b in zip(sk, plant.bunches, strict=True):
        assert s.keypoints.keys() == b.keypoints.keys() and s.fruit_radius == b.fruit_radius
        assert s.stem_radius == b.stem_radius and s.peduncle_radius == b.peduncle_radius
        s.keypoints["P3"][0] += 1.0  # a copy: editing it leaves the plant alone
        assert b.keypoints["P3"][0] != s.keypoints["P3"][0]


def test_config_knobs_take_effect(cfg):
    one = dataclasses.replace(cfg, bunches=(1, 1), fruits=(6, 6), neighbours=(0, 0), back_row_plants=0)
    plant = generate_plant(0, one)
    assert len(plant.bunches) == 1 and len(plant.bunches[0].fruit_radius) == 6
    assert {p.plant for p in plant.scene.primitives} <= {0, -1}
