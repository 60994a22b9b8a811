"""Typed configuration of the procedural tomato plant (``configs/plant.yaml``).

Every ``tuple[float, float]`` is a ``(low, high)`` range sampled uniformly per plant or per
organ. Lengths are meters, angles degrees (converted at use).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

from harvest.config import CONFIG_DIR, load_config
from harvest.errors import ConfigError

Range = tuple[float, float]


@dataclass(frozen=True)
class PlantConfig:
    # --- row layout, robot base frame (z up, row along y in front of the robot along +x)
    row_x: Range = (0.55, 0.75)
    """x of the target plant's row [m]."""
    target_y: Range = (-0.05, 0.05)
    """y of the target stem at bunch height [m]."""
    floor_z: Range = (-0.55, -0.35)
    """Greenhouse floor height [m] (the robot rides a pipe-rail trolley above it)."""
    # --- main stem
    stem_radius: Range = (0.004, 0.008)
    """[m]"""
    stem_z: Range = (-0.35, 1.25)
    """Bottom and top of the modelled stem [m] (runs through the whole view)."""
    stem_lean_deg: Range = (0.0, 16.0)
    """Lean of the stem from vertical [deg], random direction."""
    stem_bend: Range = (0.0, 0.05)
    """Amplitude of the stem's slow sideways bend [m]."""
    stem_segment: float = 0.1
    """Length of one capsule of the stem tube [m]."""
    # --- bunches
    bunches: tuple[int, int] = (1, 4)
    """Number of bunches on the target plant (inclusive range)."""
    bunch_z: Range = (0.2, 0.7)
    """Height of the junction S2 (on the stem axis) [m]."""
    bunch_spacing: float = 0.11
    """Minimum vertical distance between junctions [m]."""
    s1_offset: Range = (0.07, 0.11)
    """Arc length of S1 above S2 along the stem [m] (a labeller's choice, so it varies)."""
    peduncle_radius: Range = (0.003, 0.005)
    """[m]"""
    knee_length: Range = (0.03, 0.08)
    """P3 -> P4 distance [m]."""
    knee_rise_deg: Range = (5.0, 50.0)
    """Elevation of the P3 -> P4 direction above horizontal [deg]."""
    peduncle_curvature: Range = (-0.05, 0.2)
    """Sideways/upwards bulge of the P3 -> P4 curve, as a fraction of its length."""
    rachis_length: Range = (0.06, 0.16)
    """P4 -> P5 distance [m] (the fruit-bearing part)."""
    rachis_drop_deg: Range = (15.0, 65.0)
    """Depression of the P4 -> P5 direction below horizontal [deg]."""
    rachis_twist_deg: float = 25.0
    """Max. azimuth change between P3 -> P4 and P4 -> P5 [deg]."""
    fruit_radius: Range = (0.012, 0.035)
    """Mean equatorial fruit radius of a bunch [m]."""
    fruit_radius_spread: float = 0.12
    """Relative per-fruit radius variation (fruits at the tip are smaller)."""
    fruit_oblateness: Range = (0.82, 0.95)
    """Polar / equatorial semi-axis ratio."""
    fruits: tuple[int, int] = (2, 8)
    """Fruits per bunch (inclusive range); the six nearest the stem are labelled OA..OF."""
    fruit_alternation: Range = (0.3, 1.0)
    """Probability that a fruit hangs on the other side of the rachis than the one before."""
    subpeduncle_length: Range = (0.008, 0.022)
    """[m]"""
    subpeduncle_radius: float = 0.0018
    """[m]"""
    ripeness: Range = (0.0, 1.0)
    """Bunch ripeness, 0 green .. 1 red; fruits near the stem are a little riper."""
    # --- leaves (occluders)
    leaves: tuple[int, int] = (2, 8)
    """Compound leaves per plant (inclusive range)."""
    leaf_z: Range = (0.1, 1.0)
    """Height where a leaf leaves the stem [m]."""
    leaflets: tuple[int, int] = (5, 9)
    leaflet_length: Range = (0.04, 0.13)
    """Leaflet length [m] (width is 40-60 % of it)."""
    leaf_length: Range = (0.25, 0.45)
    """Length of the leaf's rachis [m]."""
    # --- surroundings
    neighbours: tuple[int, int] = (0, 4)
    """Neighbour plants in the same row (inclusive range), alternating -y/+y."""
    neighbour_spacing: Range = (0.2, 0.5)
    """Distance along the row between neighbouring stems [m]."""
    neighbour_bunches: tuple[int, int] = (1, 3)
    back_row_offset: Range = (1.3, 1.7)
    """Distance behind the target row to the next row [m]."""
    back_row_plants: int = 7
    back_row_spacing: Range = (0.3, 0.45)
    background_distance: Range = (3.5, 7.0)
    """Distance behind the target row to the greenhouse's far wall [m]."""
    twine_radius: float = 0.0012
    """Support twine running up each stem [m]; 0 disables it."""
    heldout: dict[str, Range] = field(default_factory=lambda: {
        "knee_length": (0.065, 0.08), "fruit_radius": (0.03, 0.035), "stem_lean_deg": (12.0, 16.0),
        "fruits": (8.0, 8.0), "rachis_length": (0.14, 0.16)})
    """Parameter regions the training split never sees: field -> (low, high), a sub-range at one
    end of that field's range (see harvest.scene.split)."""

    def validate(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, tuple):
                if len(v) != 2 or v[0] > v[1]:
                    raise ConfigError(f"must be [low, high] with low <= high, got {list(v)}", field=f.name)
        positive = ("stem_radius", "peduncle_radius", "fruit_radius", "knee_length", "rachis_length",
                    "leaflet_length", "leaf_length", "subpeduncle_length", "neighbour_spacing",
                    "back_row_spacing", "fruit_oblateness")
        for name in positive:
            if getattr(self, name)[0] <= 0:
                raise ConfigError("must be > 0", field=name)
        if self.stem_segment <= 0.005:
            raise ConfigError(f"must be > 0.005 m, got {self.stem_segment}", field="stem_segment")
        if not (1 <= self.bunches[0] and self.bunches[1] <= 8):
            raise ConfigError(f"must lie in [1, 8], got {list(self.bunches)}", field="bunches")
        if not (1 <= self.fruits[0] and self.fruits[1] <= 12):
            raise ConfigError(f"must lie in [1, 12], got {list(self.fruits)}", field="fruits")
        if self.s1_offset[0] <= 0.01:
            raise ConfigError("must be > 0.01 m", field="s1_offset")
        if not (0.0 <= self.fruit_alternation[0] and self.fruit_alternation[1] <= 1.0):
            raise ConfigError("must lie in [0, 1]", field="fruit_alternation")
        if not (0.0 <= self.ripeness[0] and self.ripeness[1] <= 1.0):
            raise ConfigError("must lie in [0, 1]", field="ripeness")
        if self.neighbours[0] < 0 or self.back_row_plants < 0:
            raise ConfigError("must be >= 0", field="neighbours")
        from harvest.scene.split import check_heldout

        check_heldout(self, self.heldout)
        span = self.bunch_z[1] - self.bunch_z[0]
        if (self.bunches[1] - 1) * self.bunch_spacing > span + 1e-9:
            raise ConfigError(
                f"{self.bunches[1]} bunches spaced {self.bunch_spacing} m do not fit in bunch_z {list(self.bunch_z)}",
                field="bunch_spacing",
            )


DEFAULT_PLANT_YAML = CONFIG_DIR / "plant.yaml"


def load_plant_config(path: str | Path | None = None) -> PlantConfig:
    """Load ``configs/plant.yaml`` (or ``path``) into a validated :class:`PlantConfig`."""
    return load_config(DEFAULT_PLANT_YAML if path is None else path, PlantConfig)
