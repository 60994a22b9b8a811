"""Unlabelled clutter around the target row: the row behind and the greenhouse itself."""

from __future__ import annotations

import numpy as np

from harvest.scene import plant_parts as pp
from harvest.scene.plant_config import PlantConfig

BACK_ROW_PLANT = 100
"""Plant index of the first plant of the row behind (bunches there are not labelled)."""
FLOOR = np.array([0.55, 0.55, 0.52])  # white ground sheet
WALL = np.array([0.22, 0.27, 0.20])
PIPE = np.array([0.60, 0.60, 0.62])


def add_back_row(sb: pp.SceneBuilder, rng: np.random.Generator, cfg: PlantConfig, row_x: float) -> float:
    """A coarser row of plants behind the target row (stems, big leaves, fruit clusters); returns
    its x [m]."""
    x = row_x + rng.uniform(*cfg.back_row_offset)
    if cfg.back_row_plants == 0:
        return x
    n = cfg.back_row_plants
    y = -0.5 * (n - 1) * np.mean(cfg.back_row_spacing) + rng.uniform(-0.2, 0.2)
    for i in range(n):
        plant = BACK_ROW_PLANT + i
        y += rng.uniform(*cfg.back_row_spacing)
        base = np.array([x + rng.uniform(-0.05, 0.05), y, cfg.stem_z[0]])
        top = base + np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), cfg.stem_z[1] - cfg.stem_z[0]])
        mid = (base + top) / 2 + np.array([rng.uniform(-0.04, 0.04), rng.uniform(-0.04, 0.04), 0.0])
        pts = pp.bezier(base, mid, top, 6)
        r = rng.uniform(*cfg.stem_radius)
        sb.chain(f"plant{plant}/stem", pts, r, "stem", pp.jitter_colour(rng, pp.GREEN_STEM, 0.2), plant=plant)
        for j in range(int(rng.integers(3, 6))):
            z = rng.uniform(*cfg.leaf_z)
            s = (z - base[2]) / (top[2] - base[2])
            origin = (1 - s) ** 2 * base + 2 * (1 - s) * s * mid + s**2 * top
            pp.add_leaf(sb, rng, origin, rng.uniform(-np.pi, np.pi), rng.uniform(0.35, 0.5), 5, (0.1, 0.16),
                        plant, f"plant{plant}/leaf{j}", rachis=False)
        for j in range(int(rng.integers(1, 3))):
            z = rng.uniform(*cfg.bunch_z)
            s = (z - base[2]) / (top[2] - base[2])
            origin = (1 - s) ** 2 * base + 2 * (1 - s) * s * mid + s**2 * top
            az = rng.uniform(-np.pi, np.pi)
            h = np.array([np.cos(az), np.sin(az), 0.0])
            ripe = rng.uniform(*cfg.ripeness)
            rf = rng.uniform(*cfg.fruit_radius)
            lat = np.array([-h[1], h[0], 0.0])
            drop = rng.uniform(0.3, 1.0)
            for k in range(int(rng.integers(4, 7))):
                side = 1.0 if k % 2 == 0 else -1.0
                c = origin + h * (0.04 + 0.03 * k) + side * lat * rf * 0.9 \
                    + np.array([0, 0, -0.03 - drop * 0.025 * k]) + rng.normal(0, 0.004, 3)
                colour = pp.ripeness_colour(ripe + 0.1 * (2 - k) * min(ripe, 1 - ripe) * 2)
                sb.sphere(f"plant{plant}/cluster{j}_{k}", c, rf * rng.uniform(0.85, 1.05), "fruit",
                          pp.jitter_colour(rng, colour, 0.08), plant=plant)
    return x


def add_greenhouse(sb: pp.SceneBuilder, rng: np.random.Generator, cfg: PlantConfig, row_x: float, back_x: float,
                   floor_z: float) -> None:
    """Floor (white ground sheet), heating pipes along the rows, the rows further back as one
    leafy backdrop ('greenhouse/foliage') and the far glass wall ('greenhouse/wall')."""
    eye = np.eye(3)
    far = max(row_x + rng.uniform(*cfg.background_distance), back_x + 1.0)
    rows = back_x + rng.uniform(*cfg.back_row_offset)
    if rows < far - 0.3:
        h = rng.uniform(2.4, 3.2)
        sb.box("greenhouse/foliage", [rows, 0.0, floor_z + h / 2], eye, (0.3, 12.0, h), "background",
               pp.jitter_colour(rng, pp.GREEN_LEAF, 0.2), plant=-1)
    sb.box("greenhouse/floor", [(far - 1.0) / 2, 0.0, floor_z - 0.05], eye, (far + 1.0, 30.0, 0.1), "background",
           pp.jitter_colour(rng, FLOOR, 0.2), plant=-1)
    sb.box("greenhouse/wall", [far + 0.1, 0.0, floor_z + 3.0], eye, (0.2, 30.0, 6.0), "background",
           pp.jitter_colour(rng, WALL, 0.3), plant=-1)
    for k, x in enumerate((row_x - 0.3, row_x + 0.3, back_x - 0.3, back_x + 0.3)):
        sb.cylinder(f"greenhouse/pipe{k}", [x, -6.0, floor_z + 0.1], [x, 6.0, floor_z + 0.1], 0.026, "background",
                    PIPE, plant=-1)
