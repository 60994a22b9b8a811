"""Render-side domain randomisation for training: the renderer's knobs, widened beyond the
generator defaults so the network has to generalise past them (held-out evaluation uses the
defaults). Every range is still sampled per frame by the renderer itself."""

from __future__ import annotations

import dataclasses

WIDE_RENDER: dict[str, object] = {
    # distances and poses
    "distance": (0.3, 0.8),
    "height_offset": (-0.18, 0.12),
    "lateral_offset": (-0.12, 0.12),
    "aim_jitter": 0.06,
    "pan_deg": 8.0,
    "tilt_deg": 8.0,
    "roll_deg": 6.0,
    "focal_jitter": 0.04,
    "principal_jitter": 8.0,
    # lighting, colours, background
    "sun": (0.3, 1.8),
    "ambient": (0.15, 0.7),
    "exposure": (0.6, 1.5),
    "white_balance": 0.12,
    "colour_jitter": 0.15,
    "texture": (0.05, 0.35),
    "background_brightness": (0.3, 2.2),
    # RGB sensor
    "rgb_noise": (0.004, 0.035),
    "shot_noise": (0.003, 0.03),
    "blur": (0.2, 1.2),
    "vignetting": (0.0, 0.4),
    # depth noise and holes
    "disparity_noise": (0.03, 0.18),
    "correlated_noise": (0.2, 0.8),
    "edge_hole": (0.2, 0.65),
    "flying_pixels": (0.05, 0.3),
    "dropout": (0.0, 0.1),
}


def RenderRandomiser(seed: int = 0):  # noqa: N802 - reads as a factory of the training RenderConfig
    """The widened RenderConfig used for the training set (``seed`` is kept for the API; the
    renderer draws every range per frame from the frame's own seed)."""
    from harvest.scene.render_config import RenderConfig

    base = RenderConfig()
    known = {f.name for f in dataclasses.fields(base)}
    return dataclasses.replace(base, **{k: v for k, v in WIDE_RENDER.items() if k in known})
