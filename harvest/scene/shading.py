"""Surface shading: sun + sky light, waxy highlights, leaf translucency, procedural texture.

Radiance is computed in linear RGB; the sensor model (harvest.scene.sensor) turns it into 8-bit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harvest.scene.noise import smooth_field

PART_IDS: dict[str, int] = {
    "none": 0, "stem": 1, "peduncle": 2, "subpeduncle": 3, "fruit": 4, "calyx": 5, "leaf": 6, "wire": 7,
    "background": 8,
}
"""Values of part.png: 0 = nothing rendered, then one id per Primitive.part."""

# per part id: specular strength, shininess, texture strength, translucency
_MATERIAL = np.array([
    [0.0, 1, 0.0, 0.0],    # none
    [0.10, 12, 0.6, 0.15],  # stem
    [0.10, 12, 0.6, 0.15],  # peduncle
    [0.08, 12, 0.4, 0.15],  # subpeduncle
    [0.55, 70, 0.12, 0.0],  # fruit: waxy skin
    [0.05, 10, 0.7, 0.2],   # calyx
    [0.18, 25, 1.0, 0.45],  # leaf
    [0.02, 5, 0.3, 0.0],    # wire
    [0.02, 5, 1.2, 0.0],    # background
])


@dataclass(frozen=True)
class Lighting:
    """One frame's light, in the camera frame."""

    sun_dir: np.ndarray
    """(3,) unit vector towards the sun."""
    up: np.ndarray
    """(3,) unit world-up vector."""
    sun: np.ndarray
    """(3,) sun radiance (colour x strength)."""
    sky: np.ndarray
    """(3,) sky radiance."""
    background_gain: float
    texture: float


def sun_light(time_of_day: float, strength: float, ambient: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Base-frame sun direction, sun colour and sky colour for a time of day (0 morning .. 1 evening).

    The sun rises low on one side, crosses at ~65 deg elevation and sets on the other; low sun
    is warmer (less blue) and weaker.
    """
    az = np.deg2rad(-110.0 + 220.0 * time_of_day)
    el = np.deg2rad(8.0 + 57.0 * np.sin(np.pi * time_of_day))
    d = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    s = np.sin(el) / np.sin(np.deg2rad(65.0))
    sun = strength * (0.55 + 0.45 * s) * np.array([1.0, 0.82 + 0.16 * s, 0.62 + 0.36 * s])
    sky = ambient * np.array([0.92 + 0.05 * (1 - s), 0.97, 1.0 + 0.05 * s])
    return d, sun, sky


def shade(
    shape: tuple[int, int],
    flat: np.ndarray,
    P: np.ndarray,
    N: np.ndarray,
    part: np.ndarray,
    plant: np.ndarray,
    albedo: np.ndarray,
    light: Lighting,
    shadow: np.ndarray,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray]:
    """Linear radiance planes (3, H, W) and specular strength (H, W) for the hit pixels ``flat``
    (M,) (flat indices) with camera-frame points ``P`` and unit normals ``N`` (3, M), part ids,
    plant indices, ``albedo`` (3, M) and sun visibility ``shadow`` (M,) in [0, 1]; float32."""
    H, W = shape
    ks, shin, tex_amp, trans = (_MATERIAL[:, i].astype(np.float32)[part] for i in range(4))
    fine = smooth_field(rng, shape, 2.5).ravel()[flat]
    coarse = smooth_field(rng, shape, 24.0).ravel()[flat]
    tex = np.clip(1.0 + light.texture * tex_amp * (0.6 * fine + 0.4 * coarse), 0.3, 2.0)
    bgain = np.where(part == 8, np.float32(light.background_gain), np.float32(1.0))
    far = plant >= 100  # canopy shade: the row behind gets less light
    sun_vis = shadow * np.where(far, np.float32(0.45), np.float32(1.0))
    sd, up = light.sun_dir.tolist(), light.up.tolist()
    ndl = N[0] * sd[0] + N[1] * sd[1] + N[2] * sd[2]
    diffuse = (np.maximum(ndl, 0) + trans * np.maximum(-ndl, 0)) * sun_vis
    amb = (0.55 + 0.45 * (N[0] * up[0] + N[1] * up[1] + N[2] * up[2])) * np.where(far, np.float32(0.75), np.float32(1))
    # Blinn-Phong highlight: half vector between the sun and the viewer
    inv = 1.0 / np.sqrt(P[0] * P[0] + P[1] * P[1] + P[2] * P[2])
    hx, hy, hz = sd[0] - P[0] * inv, sd[1] - P[1] * inv, sd[2] - P[2] * inv
    hn = 1.0 / np.maximum(np.sqrt(hx * hx + hy * hy + hz * hz), 1e-6)
    ndh = np.clip((N[0] * hx + N[1] * hy + N[2] * hz) * hn, 0, 1)
    spec = ks * np.power(ndh, shin) * sun_vis * (ndl > 0)
    out = np.zeros((3, H * W), dtype=np.float32)
    gain = tex * bgain
    for c in range(3):
        out[c, flat] = albedo[c] * gain * (diffuse * light.sun[c] + amb * light.sky[c]) + spec * (0.9 * light.sun[c])
    spec_img = np.zeros(H * W, dtype=np.float32)
    spec_img[flat] = spec
    return out.reshape(3, H, W), spec_img.reshape(H, W)


def wall_albedo(albedo: np.ndarray, local: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Far rows of plants (dark green columns) against bright glass higher up, for pixels on the
    greenhouse's far wall: ``albedo`` (3, m), wall-local coords ``local`` (3, m) (y runs along
    the row, z up, centred 3 m above the floor)."""
    knots = np.arange(-16.0, 16.0, 0.25)
    foliage = np.interp(local[1], knots, rng.uniform(0, 1, len(knots)))
    height = np.interp(local[2], [-3.0, -1.8, -0.5, 1.0, 3.0], [0.0, 0.05, 0.3, 0.8, 1.0])
    glass = np.clip(0.7 * height + 0.5 * (foliage - 0.5), 0, 1)
    green = np.array([0.05, 0.13, 0.04])[:, None] * (0.6 + 0.8 * foliage)
    gain = albedo.mean(0) / 0.23
    return (((1 - glass) * green + glass * np.array([0.75, 0.8, 0.85])[:, None]) * gain).astype(np.float32)
