"""Typed configuration of the geometric perception method (``configs/geometric.yaml``).

Thresholds are physical (meters, pixels, degrees of hue) so that they carry over to captures
from other plants and cameras; see the comments for where each comes from.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from harvest.config import CONFIG_DIR, load_config
from harvest.errors import ConfigError


@dataclass(frozen=True)
class GeometricConfig:
    # --- range and depth noise
    min_range: float = 0.15
    """[m] nearer depth is ignored (a D435 reports nothing below ~0.17 m)."""
    max_range: float = 1.0
    """[m] farther surfaces are ignored: beyond the arm's reach (~0.85 m)."""
    depth_tol: float = 0.003
    """[m] constant part of the depth agreement tolerance."""
    depth_tol_z2: float = 0.008
    """[1/m] z^2 part of the tolerance (stereo noise grows with z^2)."""
    tol_noise_factor: float = 1.0
    """The z^2 part is at least this multiple of the frame's measured noise s (sigma = s z^2,
    common.depth_noise); 1.0 keeps the default 0.008 up to s = 0.008, about the 90th percentile of
    the training split's frames (median 0.004), so it widens only for a noisier camera."""
    window_noise_factor: float = 1.1
    """window_rms is at least this multiple of the measured noise at the frame's median depth
    (1.1: the default 2.5 mm holds up to s = 0.009 at 0.5 m)."""
    # --- colour (HSV, hue in degrees; thin structures are classified on a 2x2-binned, 3x3-box
    # filtered image to average the sensor noise out)
    min_saturation: float = 0.18
    """Plant organs are coloured; greys (walls, floor, sky) are not."""
    min_value: float = 0.06
    """Too dark to classify."""
    red_hue: tuple[float, float] = (-30.0, 45.0)
    """Red, orange and yellow fruit hues [deg] (wraps below 0)."""
    green_hue: tuple[float, float] = (40.0, 125.0)
    """Green organs (leaves, stems, peduncles, calyx, mature-green fruit) [deg]."""
    # --- fruit finding (harvest.perception.fruits)
    fruit_radius: tuple[float, float] = (0.012, 0.040)
    """Physical tomato radius range [m] (cocktail to large truss tomatoes)."""
    seed_step: int = 5
    """Grid step of the local sphere fits [px]."""
    window_samples: int = 7
    """Samples per side of a local fit window."""
    window_fracs: tuple[float, ...] = (0.3, 0.55)
    """Window half-sizes as fractions of a mid-size fruit's apparent radius (small windows for
    small or near fruits, large ones for a less noisy curvature)."""
    window_min_valid: float = 0.4
    """Min share of a window's samples with depth near the seed's for a local fit."""
    window_depth_gate: float = 0.02
    """[m] window pixels farther than this in depth from the seed are ignored."""
    window_rms: float = 0.0025
    """[m] max RMS residual of a local fit."""
    vote_radius: float = 0.01
    """[m] candidate centres closer than this vote together."""
    min_votes: int = 3
    ransac_iterations: int = 32
    max_fit_points: int = 300
    min_fruit_pixels: int = 40
    """A fruit needs at least this many depth pixels on its surface."""
    disc_scale: float = 0.9
    """Free-space check within this fraction of the projected radius (edges are noisy)."""
    min_support: float = 0.75
    """Min share of disc pixels on the surface (vs. seen behind it)."""
    max_embedded: float = 0.2
    """Max median depth [tolerances] by which the disc's rim lies in front of the sphere (a
    larger, flatter surface around a sphere hypothesis: a wall or a big leaf, not a fruit)."""
    max_rms_rel: float = 0.35
    """Max sphere-fit RMS as a fraction of the depth tolerance at the fruit's range."""
    green_min_support: float = 0.95
    """Stricter support for green fruits (a green sphere could be a curled leaf)."""
    green_max_rms_rel: float = 0.3
    """max_rms_rel for green fruits. A fit passing neither may still pass max_rms_noise /
    green_max_rms_noise (the noise measured on the fruit's own pixels)."""
    max_rms_noise: float = 1.8
    """Max sphere-fit RMS as a multiple of the depth noise measured on the fruit's own pixels
    (fruits.surface_noise): a sphere's residual is the sensor noise, a curled leaf's is larger.
    On 60 held-out frames, true fruits have a median ratio 0.95-1.0 (p90 1.4-1.5), spheres off
    any fruit 1.7 (p90 3.3)."""
    green_max_rms_noise: float = 1.5
    """max_rms_noise for green fruits (a green sphere could be a curled leaf)."""
    voxel: float = 0.003
    """[m] voxel grid for the final per-fruit refit (TPD's down-sampling)."""
    outlier_neighbours: int = 16
    """Statistical outlier removal: neighbours per point (TPD's outlier step)."""
    outlier_std: float = 2.0
    """Statistical outlier removal: drop points this many sigmas beyond the mean distance."""
    # --- bunches
    link_gap: tuple[float, ...] = (0.05, 0.025, 0.012)
    """[m] fruits whose surfaces are closer than this belong to one bunch; a group breaking the
    size limits below is re-split with the next, smaller gap."""
    max_bunch_fruits: int = 6
    max_bunch_extent: float = 0.2
    """[m] largest distance between two fruit centres of one truss."""
    # --- stem and skeleton (harvest.perception.stem, .skeleton)
    stem_search_up: float = 0.15
    """[m] how far above the bunch's top the stem is searched."""
    stem_search_down: float = 0.05
    """[m] how far below the bunch's lowest fruit centre the stem is searched."""
    stem_search_side: float = 0.1
    """[m] how far beside the bunch (horizontally) the stem is searched."""
    stem_max_angle: float = 25.0
    """[deg] max stem angle from the gravity axis in the image."""
    stem_max_width: float = 0.03
    """[m] thicker green structures are leaves, not stems."""
    stem_depth_gate: float = 0.15
    """[m] stem depth must lie this close to the bunch's depth (neighbours are farther)."""
    depth_gap_px: int = 3
    """Green pixels without depth count as structure within this many half-resolution pixels of
    green pixels with depth (stereo loses blobs of depth on thin stems)."""
    no_depth_evidence: float = 0.25
    """Weight of a thin green pixel without depth as stem evidence (1 with depth near the bunch)."""
    stem_min_coverage: float = 0.25
    """Min share of searched rows on which the stem line is seen to use it."""
    stem_sure_coverage: float = 0.45
    """Below this coverage the stem is used but the bunch scores as if no stem was seen (a
    faintly seen line is often another plant's stem or a leaf stalk)."""
    junction_above_top: float = 0.003
    """[m] height of the junction P3 above the uppermost fruit centre."""
    knee_rise: float = 0.02
    """[m] the knee P4 above the junction P3."""
    knee_reach: float = 0.038
    """[m] the knee P4 out from the stem (horizontally, towards the fruits)."""
    p5_up: float = 1.2
    """Rachis end P5 above the last fruit's centre, in fruit radii."""
    p5_back: float = 1.0
    p5_extend: float = 0.5
    """How many spacings P5 runs on per empty slot after the last fruit."""
    """Rachis end P5 back towards the knee from the last fruit's centre, in fruit radii."""
    fruit_spacing: tuple[float, float] = (0.011, 0.026)
    """[m] range of the flower spacing along the rachis."""
    first_slot: float = 0.2
    """Where the first fruit's centre projects on the rachis direction, in spacings beyond the
    knee (it hangs back towards the stem from its pedicel, so this is less than one)."""
    side_weight: float = 0.5
    """Cost of a fruit on the 'wrong' side of the rachis vs. a squared spacing of misplacement."""
    axis_up_blend: float = 0.3
    """Weight of gravity-up added to the fruit -> pedicel direction for the fruit pose axis."""
    s1_offset: float = 0.09
    """[m] S1 above S2 along the stem: the middle of the labellers' 7-11 cm (TPMv2 convention)."""
    score_fruit_scale: float = 1.5
    """Bunch score completeness 1 - exp(-(n - 1) / this) for n fruits."""
    score_no_stem: float = 0.5
    """Score factor when no stem was seen."""
    score_cut: float = 0.85
    """Score factor when a fruit touches the image border."""
    depth_search_px: int = 10
    """TPD's +-10 px search for the nearest valid depth of a keypoint."""

    def validate(self) -> None:
        if not 0 < self.min_range < self.max_range:
            raise ConfigError(
                f"need 0 < min_range < max_range, got {self.min_range}, {self.max_range}", field="min_range"
            )
        lo, hi = self.fruit_radius
        if not 0 < lo < hi:
            raise ConfigError(f"need 0 < low < high, got {list(self.fruit_radius)}", field="fruit_radius")
        for name in ("seed_step", "window_samples", "min_votes", "ransac_iterations", "min_fruit_pixels", "depth_gap_px"):
            if getattr(self, name) < 1:
                raise ConfigError(f"must be >= 1, got {getattr(self, name)}", field=name)
        if not 0 < self.min_support <= 1:
            raise ConfigError(f"must lie in (0, 1], got {self.min_support}", field="min_support")


DEFAULT_GEOMETRIC_YAML = CONFIG_DIR / "geometric.yaml"


def load_geometric_config(path: str | Path | None = None) -> GeometricConfig:
    """Load ``configs/geometric.yaml`` (or ``path``); defaults when the default file is absent."""
    if path is None:
        if not DEFAULT_GEOMETRIC_YAML.exists():
            return GeometricConfig()
        path = DEFAULT_GEOMETRIC_YAML
    return load_config(path, GeometricConfig)
