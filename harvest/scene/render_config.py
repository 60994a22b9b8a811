"""Typed configuration of the RealSense-like renderer (``configs/render.yaml``).

Every ``tuple[float, float]`` is a ``(low, high)`` range sampled uniformly per frame: these are
the domain-randomisation knobs (camera distance and jitter, intrinsics, lighting, colours,
sensor noise, depth holes, background).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

from harvest.config import CONFIG_DIR, load_config
from harvest.errors import ConfigError
from harvest.scene.camera_models import CAMERA_MODELS

Range = tuple[float, float]
SHADING_MODES = ("smooth", "flat", "matte", "toon")
NAME_TUPLES = ("cameras", "heldout_cameras", "shading_modes", "heldout_shading", "close_cameras")


def _default_part_dropout() -> dict[str, float]:
    return {"stem": 0.35, "peduncle": 0.6, "subpeduncle": 0.85, "calyx": 0.3, "wire": 0.95, "leaf": 0.05}


@dataclass(frozen=True)
class RenderConfig:
    # --- camera placement (see harvest.scene.camera.sample_camera_pose)
    distance: Range = (0.25, 0.9)
    """Horizontal camera-to-target-bunch distance [m] (TPMv2 2.1)."""
    height_offset: Range = (-0.25, 0.2)
    """Camera height relative to the target bunch's fruits [m]."""
    lateral_offset: Range = (-0.2, 0.2)
    """Sideways camera offset (base y) [m]."""
    aim_jitter: float = 0.06
    """Std of the aim point around the bunch centre [m]."""
    pan_deg: float = 10.0
    """Max extra pan / tilt / roll [deg] (uniform +-)."""
    tilt_deg: float = 12.0
    roll_deg: float = 8.0
    target: str = "random"
    """Which bunch of the target plant to frame: 'random' or 'lowest'."""
    # --- camera model (harvest.scene.camera.CAMERA_MODELS) and intrinsics jitter
    cameras: tuple[str, ...] = ('d435', 'd435_848', 'd435_424', 'd435_1280', 'd405', 'd405_848', 'd455', 'd455_1280')
    """Camera models drawn per frame (resolution, focal length, stereo baseline, depth range)."""
    heldout_cameras: tuple[str, ...] = ('d405_848', 'd455_1280')
    """Camera models only the held-out split uses (harvest.scene.split)."""
    focal_jitter: float = 0.04
    """Relative fx/fy jitter (uniform +-)."""
    principal_jitter: float = 8.0
    """Principal point jitter [px] (uniform +-)."""
    # --- lighting and colour
    time_of_day: Range = (0.0, 1.0)
    """0 = early morning, 0.5 = noon, 1 = late afternoon (sun position, colour temperature)."""
    sun: Range = (0.3, 1.8)
    """Direct (sun) light strength."""
    ambient: Range = (0.15, 0.7)
    """Diffuse sky light strength."""
    exposure: Range = (0.6, 1.5)
    """Exposure gain (relative to auto exposure when that is on)."""
    auto_exposure: bool = True
    """Scale the exposure so that the mean image level is mid-grey (as the D435's RGB does)."""
    white_balance: float = 0.12
    """Per-channel gain jitter (uniform +-)."""
    colour_jitter: float = 0.15
    """Per-frame hue/brightness jitter of every albedo (uniform +-)."""
    texture: Range = (0.05, 0.35)
    """Strength of surface texture noise."""
    # --- appearance styles (issue 26): a share of frames leave the one look above
    style_share: float = 0.0
    """Probability that a frame draws a random style: a shading mode from ``shading_modes``,
    per-part colours (``part_colour``), a texture strength from ``styled_texture``. 0 renders
    every frame as before (the styled draws use their own random stream)."""
    shading_modes: tuple[str, ...] = ("smooth", "flat", "matte", "toon")
    """smooth: sun, sky and highlights as above; flat: constant light, no highlights; matte: no
    highlights nor translucency; toon: sun shading posterised into 3 bands."""
    heldout_shading: tuple[str, ...] = ("toon",)
    """Shading modes the train and held-out splits never draw: the 'style' split draws only them."""
    part_colour: float = 0.6
    """Styled frames: per part (stem, peduncle, leaf, calyx, wire, background) and channel, the
    albedo gain is exp(U(-x, x)); fruits only get a brightness gain exp(U(-x/2, x/2)) (their hue
    is their ripeness)."""
    styled_texture: Range = (0.0, 1.0)
    """Texture strength of styled frames."""
    # --- close views (the wrist camera's look, issue 26)
    close_share: float = 0.0
    """Probability that a frame is a close view of the target's cut zone instead of the far one."""
    close_distance: Range = (0.12, 0.35)
    """Close views: camera distance to the P3-P4 midpoint [m]."""
    close_yaw_deg: float = 50.0
    """Close views: max sideways angle off the aisle direction [deg] (uniform +-)."""
    close_elevation_deg: float = 35.0
    """Close views: max angle above or below the horizontal [deg] (uniform +-)."""
    close_roll_deg: float = 90.0
    """Close views: max roll about the optical axis [deg] (uniform +-; a wrist camera turns)."""
    close_cameras: tuple[str, ...] = ("d405", "d405_848")
    """Camera models of close views."""
    background_brightness: Range = (0.3, 2.2)
    """Gain of the greenhouse background (walls, floor, far glass)."""
    shadows: bool = True
    """Cast sun shadows (low-resolution shadow map)."""
    # --- RGB sensor
    rgb_noise: Range = (0.002, 0.035)
    """Read-noise std (fraction of full scale, linear signal; the gamma amplifies it in shadows)."""
    shot_noise: Range = (0.003, 0.03)
    """Photon-noise std at full scale (linear signal; grows with sqrt(signal))."""
    blur: Range = (0.2, 1.2)
    """Optical blur std [px]."""
    vignetting: Range = (0.0, 0.4)
    """Corner darkening."""
    # --- depth sensor (stereo model: disparity = fb / z)
    baseline: float = 0.050
    """Stereo baseline [m] (D435i)."""
    stereo_focal: float = 385.0
    """IR focal length used for disparity [px] (D435i at 640x480)."""
    disparity_noise: Range = (0.03, 0.18)
    """Disparity noise std [px]; depth noise = z^2 / (f b) * this, i.e. grows with z^2."""
    correlated_noise: Range = (0.2, 0.8)
    """Fraction of the disparity noise that is spatially correlated (blotchy, as on a D435)."""
    edge_hole: Range = (0.2, 0.65)
    """Probability that a pixel at a depth edge has no depth."""
    flying_pixels: Range = (0.05, 0.3)
    """Probability that a pixel at a depth edge is a flying pixel (between front and back)."""
    part_dropout: dict[str, float] = field(default_factory=_default_part_dropout)
    """Per-part probability of missing depth (thin stems and peduncles fail stereo matching)."""
    thin_width_px: float = 6.0
    """Structures narrower than this in the image lose depth more often, below a third of it always [px]."""
    dropout: Range = (0.0, 0.1)
    """Fraction of the image lost in random blobs (sunlight, low texture)."""
    specular_dropout: bool = True
    """No depth where a specular highlight saturates the IR images."""
    shadow_band: bool = True
    """The stereo-occlusion band left of foreground objects."""
    min_depth: float = 0.17
    """[m] below this the D435 returns no data."""
    max_depth: float = 4.0
    """[m] beyond this, no data."""
    heldout: dict[str, Range] = field(default_factory=lambda: {"distance": (0.8, 0.9), "disparity_noise": (0.14, 0.18)})
    """Parameter regions the training split never sees (harvest.scene.split)."""

    def validate(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, tuple) and f.name not in NAME_TUPLES and (len(v) != 2 or v[0] > v[1]):
                raise ConfigError(f"must be [low, high] with low <= high, got {list(v)}", field=f.name)
        if self.distance[0] <= 0.1:
            raise ConfigError(f"must be > 0.1 m, got {list(self.distance)}", field="distance")
        if self.target not in ("random", "lowest"):
            raise ConfigError(f"'{self.target}' is not valid (valid: random, lowest)", field="target")
        parts = ("stem", "peduncle", "subpeduncle", "fruit", "calyx", "leaf", "wire", "background")
        for k, p in self.part_dropout.items():
            if k not in parts:
                raise ConfigError(f"unknown part '{k}' (valid: {', '.join(parts)})", field="part_dropout")
            if not 0 <= p <= 1:
                raise ConfigError(f"must lie in [0, 1], got {p}", field=f"part_dropout.{k}")
        if not 0 < self.min_depth < self.max_depth:
            raise ConfigError("need 0 < min_depth < max_depth", field="min_depth")
        for name in ("edge_hole", "flying_pixels", "dropout", "correlated_noise", "time_of_day"):
            lo, hi = getattr(self, name)
            if lo < 0 or hi > 1:
                raise ConfigError(f"must lie in [0, 1], got {[lo, hi]}", field=name)
        if self.edge_hole[1] + self.flying_pixels[1] > 1:
            raise ConfigError("edge_hole + flying_pixels must not exceed 1", field="flying_pixels")
        from harvest.scene.split import check_heldout

        for name in ("shading_modes", "heldout_shading"):
            for m in getattr(self, name):
                if m not in SHADING_MODES:
                    raise ConfigError(f"unknown shading '{m}' (valid: {', '.join(SHADING_MODES)})", field=name)
        if not set(self.shading_modes) - set(self.heldout_shading):
            raise ConfigError("every shading mode is held out: training would have none", field="heldout_shading")
        for name in ("style_share", "close_share"):
            if not 0 <= getattr(self, name) <= 1:
                raise ConfigError(f"must lie in [0, 1], got {getattr(self, name)}", field=name)
        if not 0.05 <= self.close_distance[0]:
            raise ConfigError(f"must be >= 0.05 m, got {list(self.close_distance)}", field="close_distance")
        for c in self.close_cameras:
            if c not in CAMERA_MODELS:
                raise ConfigError(f"unknown camera '{c}' (valid: {', '.join(CAMERA_MODELS)})", field="close_cameras")

        for name in ("cameras", "heldout_cameras"):
            for c in getattr(self, name):
                if c not in CAMERA_MODELS:
                    raise ConfigError(f"unknown camera '{c}' (valid: {', '.join(CAMERA_MODELS)})", field=name)
        if not self.cameras:
            raise ConfigError("needs at least one camera model", field="cameras")
        if set(self.heldout_cameras) >= set(self.cameras) and self.heldout_cameras:
            raise ConfigError("every camera is held out: the training split would have none", field="heldout_cameras")
        check_heldout(self, self.heldout)
        if self.baseline <= 0 or self.stereo_focal <= 0:
            raise ConfigError("must be > 0", field="baseline")


DEFAULT_RENDER_YAML = CONFIG_DIR / "render.yaml"


def load_render_config(path: str | Path | None = None) -> RenderConfig:
    """Load ``configs/render.yaml`` (or ``path``) into a validated :class:`RenderConfig`."""
    return load_config(DEFAULT_RENDER_YAML if path is None else path, RenderConfig)
