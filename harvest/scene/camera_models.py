"""RealSense-like camera models the renderer draws from (``RenderConfig.cameras``)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class CameraModel:
    """A RealSense-like colour + stereo-depth camera at one capture resolution."""

    width: int
    height: int
    fx: float
    """Colour focal length [px] at this resolution."""
    baseline: float
    """Stereo baseline [m]."""
    stereo_focal: float
    """IR focal length used for disparity [px]."""
    min_depth: float
    """[m] below this, no depth."""


CAMERA_MODELS: dict[str, CameraModel] = {
    # D435(i): 69 deg colour HFOV; 50 mm baseline
    "d435": CameraModel(640, 480, 615.0, 0.050, 385.0, 0.17),
    "d435_848": CameraModel(848, 480, 610.0, 0.050, 425.0, 0.17),
    "d435_424": CameraModel(424, 240, 305.0, 0.050, 213.0, 0.17),
    "d435_1280": CameraModel(1280, 720, 915.0, 0.050, 640.0, 0.28),
    # D405: short range, 87 deg HFOV from the depth imager itself, 18 mm baseline
    "d405": CameraModel(640, 480, 385.0, 0.018, 385.0, 0.07),
    "d405_848": CameraModel(848, 480, 430.0, 0.018, 430.0, 0.07),
    # D455: 90 deg colour HFOV, 95 mm baseline, long minimum range
    "d455": CameraModel(640, 480, 380.0, 0.095, 390.0, 0.40),
    "d455_1280": CameraModel(1280, 720, 640.0, 0.095, 640.0, 0.52),
}
"""Camera models the renderer draws from (RenderConfig.cameras). Nominal values, not calibrations."""

__all__ = ["CAMERA_MODELS", "CameraModel"]
