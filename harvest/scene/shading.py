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
    mode: str = "smooth"
    """Shading mode (RenderConfig.shading_modes): smooth, flat, matte or toon."""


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


# 11 parameters: a vectorised kernel over flat pixel arrays (no objects on the hot path)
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
    bg_start: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Linear radiance planes (3, H, W) and specular strength (H, W) for the hit pixels ``flat``
    (M,) (flat indices) with camera-frame points ``P`` and unit normals ``N`` (3, M), part ids,
    plant indices, ``albedo`` (3, M) and sun visibility ``shadow`` (M,) in [0, 1]; float32.

    Pixels from ``bg_start`` on are greenhouse background (matte, no highlights): they take a
    cheaper path. That is half the image, and the arrays are sorted by primitive, so it is a slice.
    """
    H, W = shape
    M = len(flat)
    b = M if bg_start is None else int(bg_start)
    fine = smooth_field(rng, shape, 2.5).ravel()[flat]
    coarse = smooth_field(rng, shape, 24.0).ravel()[flat]
    sd, up, amp = light.sun_dir.tolist(), light.up.tolist(), np.float32(light.texture)
    out = np.zeros((3, H * W), dtype=np.float32)
    spec_img = np.zeros(H * W, dtype=np.float32)
    # plant organs: texture, sun (with leaf translucency), sky, waxy highlights
    pt = part[:b]
    ks, tex_amp, trans = (_MATERIAL[:, i].astype(np.float32)[pt] for i in (0, 2, 3))
    if light.mode in ("flat", "matte"):
        ks, trans = np.zeros_like(ks), np.zeros_like(trans)
    tex = np.clip(1.0 + amp * tex_amp * (0.6 * fine[:b] + 0.4 * coarse[:b]), 0.3, 2.0)
    far = plant[:b] >= 100  # canopy shade: the row behind gets less light
    sun_vis = shadow[:b] * np.where(far, np.float32(0.45), np.float32(1.0))
    n0, n1, n2 = N[0, :b], N[1, :b], N[2, :b]
    ndl = n0 * sd[0] + n1 * sd[1] + n2 * sd[2]
    diffuse = (np.maximum(ndl, 0) + trans * np.maximum(-ndl, 0)) * sun_vis
    amb = (0.55 + 0.45 * (n0 * up[0] + n1 * up[1] + n2 * up[2])) * np.where(far, np.float32(0.75), np.float32(1))
    if light.mode == "flat":  # one colour per surface: no light direction at all
        diffuse = np.full_like(diffuse, 0.5) * np.where(far, np.float32(0.45), np.float32(1.0))
        amb = np.full_like(amb, 0.8)
    elif light.mode == "toon":  # cel shading: three bands
        diffuse = np.floor(np.clip(diffuse, 0, 0.999) * 3.0) / np.float32(3.0) + np.float32(1 / 6)
    # Blinn-Phong highlight (half vector between sun and viewer); exponent 16, fruit skin 64
    p0, p1, p2 = P[0, :b], P[1, :b], P[2, :b]
    inv = 1.0 / np.sqrt(p0 * p0 + p1 * p1 + p2 * p2)
    hx, hy, hz = sd[0] - p0 * inv, sd[1] - p1 * inv, sd[2] - p2 * inv
    ndh = np.clip((n0 * hx + n1 * hy + n2 * hz) / np.sqrt(hx * hx + hy * hy + hz * hz + 1e-12), 0, 1)
    for _ in range(4):
        ndh *= ndh
    fruit = pt == 4
    ndh[fruit] = (ndh[fruit] * ndh[fruit]) ** 2
    if light.mode == "toon":
        ndh = (ndh > 0.5).astype(np.float32)
    spec = ks * ndh * sun_vis * (ndl > 0)
    fl = flat[:b]
    for c in range(3):
        out[c, fl] = albedo[c, :b] * tex * (diffuse * np.float32(light.sun[c]) + amb * np.float32(light.sky[c])) \
            + spec * np.float32(0.9 * light.sun[c])
    spec_img[fl] = spec
    if b < M:  # greenhouse background: matte, canopy-shaded
        tex = np.clip(1.0 + amp * 1.2 * (0.6 * fine[b:] + 0.4 * coarse[b:]), 0.3, 2.0) * np.float32(light.background_gain)
        n0, n1, n2 = N[0, b:], N[1, b:], N[2, b:]
        diffuse = np.maximum(n0 * sd[0] + n1 * sd[1] + n2 * sd[2], 0) * (0.45 * shadow[b:])
        amb = 0.75 * (0.55 + 0.45 * (n0 * up[0] + n1 * up[1] + n2 * up[2]))
        fl = flat[b:]
        for c in range(3):
            out[c, fl] = albedo[c, b:] * tex * (diffuse * np.float32(light.sun[c]) + amb * np.float32(light.sky[c]))
    return out.reshape(3, H, W), spec_img.reshape(H, W)


FOLIAGE_DARK = np.array([0.035, 0.08, 0.03], dtype=np.float32)
FOLIAGE_LIGHT = np.array([0.15, 0.28, 0.08], dtype=np.float32)
GLASS = np.array([0.75, 0.8, 0.85], dtype=np.float32)


def backdrop_albedo(rng: np.random.Generator, shape: tuple[int, int], flat: np.ndarray, kind: int) -> np.ndarray:
    """(3, m) albedo of one backdrop's pixels (flat indices ``flat``): ``kind`` 1 = the far rows
    of foliage (leafy blotches with a few bright gaps), 2 = the far glass wall (bright, with the
    dark bars of the greenhouse structure)."""
    big = smooth_field(rng, shape, 60.0, uniform=True).ravel()[flat]
    if kind == 2:
        u = (flat % shape[1]).astype(np.float32)
        bars = (np.abs(((u + rng.uniform(0, 80)) % 80.0) - 40.0) < 2.0).astype(np.float32)
        return GLASS[:, None] * ((1.0 - 0.6 * bars) * (0.8 + 0.4 * big))
    leaf = smooth_field(rng, shape, 9.0, uniform=True).ravel()[flat]
    mid = smooth_field(rng, shape, 16.0, uniform=True).ravel()[flat]
    mix = np.clip(1.3 * leaf * (0.4 + 1.2 * big) - 0.25, 0, 1)
    out = FOLIAGE_DARK[:, None] + (FOLIAGE_LIGHT - FOLIAGE_DARK)[:, None] * mix
    gap = np.flatnonzero((mid > 0.965) & (big > 0.3))  # glimpses of the bright greenhouse beyond
    out[:, gap] = GLASS[:, None] * (0.4 + 0.4 * big[gap])
    return out
