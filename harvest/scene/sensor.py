"""RealSense D435i-like sensor models: RGB (exposure, blur, noise, vignetting) and stereo depth.

Depth artefacts, as the papers describe for the RealSense (TPMv2 2.1, TPD 2.12):
  - noise that grows with z^2 (disparity noise: sigma_z = z^2 / (f b) * sigma_d), partly blotchy;
  - holes and flying pixels at depth edges;
  - missing depth on thin stems and peduncles;
  - the stereo-occlusion ("shadow") band left of foreground objects, of width
    ``fx * b * (1/z_front - 1/z_back)`` pixels;
  - random dropout blobs, no data on saturated specular highlights, and outside the range.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from harvest.scene.noise import blur3, smooth_field, white_normal, white_uniform


@dataclass(frozen=True)
class DepthParams:
    """One frame's sampled depth-artefact strengths."""

    fx: float
    """Colour focal length [px] (depth is aligned to colour)."""
    stereo_focal: float
    baseline: float
    disparity_noise: float
    correlated: float
    edge_hole: float
    flying: float
    dropout: float
    min_depth: float
    max_depth: float
    shadow_band: bool
    specular_dropout: bool
    thin_width_px: float


_GAMMA_LUT = (np.power(np.linspace(0.0, 1.0, 4096), 1 / 2.2) * 255.0 + 0.5).astype(np.uint8)


@functools.cache
def _radius2(H: int, W: int) -> np.ndarray:
    yy, xx = np.ogrid[:H, :W]
    return (((xx - W / 2) / (W / 2)) ** 2 + ((yy - H / 2) / (H / 2)) ** 2).astype(np.float32)


def rgb_sensor(radiance: np.ndarray, rng: np.random.Generator, exposure: float, wb: np.ndarray, blur_px: float,
               read_noise: float, shot_noise: float, vignetting: float) -> np.ndarray:
    """Linear radiance planes (3, H, W) -> (H, W, 3) uint8 image: exposure, white balance,
    vignetting, optical blur, gamma, then signal-dependent noise ``sqrt(read^2 + shot^2 v)`` (v the
    encoded value in [0, 1], as after a camera's ISP), clipping."""
    _, H, W = radiance.shape
    gain = (1.0 - np.float32(vignetting * 0.5) * _radius2(H, W)) * np.float32(exposure * 4095.0)
    img = blur3(radiance * gain[None] * wb.astype(np.float32)[:, None, None], blur_px)
    np.clip(img, 0.0, 4095.0, out=img)
    enc = _GAMMA_LUT[img.astype(np.uint16)]  # (3, H, W) uint8
    sigma_lut = (255.0 * np.sqrt(read_noise**2 + shot_noise**2 * np.linspace(0, 1, 256))).astype(np.float32)
    out = np.empty((H, W, 3), dtype=np.uint8)
    for c in range(3):
        v = enc[c]
        noisy = v + sigma_lut[v] * white_normal(rng, (H, W)) + np.float32(0.5)
        np.clip(noisy, 0, 255, out=noisy)
        out[..., c] = noisy
    return out


def stereo_shadow(z: np.ndarray, fb_px: float) -> np.ndarray:
    """(H, W) bool: pixels the second imager cannot see because something nearer lies to their
    right (the D435's invalid band on the left of foreground objects)."""
    W = z.shape[1]
    with np.errstate(divide="ignore"):
        disp = np.float32(fb_px) / z  # 0 where z is inf (nothing hit)
    key = np.arange(W, dtype=np.float32)[None, :] - disp
    m = np.minimum.accumulate(key[:, ::-1], axis=1)[:, ::-1]
    right_min = np.empty_like(m)
    right_min[:, :-1] = m[:, 1:]
    right_min[:, -1] = np.inf
    return right_min < key - 1.0


def depth_sensor(z_true: np.ndarray, part_dropout: np.ndarray, width_px: np.ndarray, specular: np.ndarray,
                 p: DepthParams, rng: np.random.Generator) -> np.ndarray:
    """Noise-free depth (H, W) float32 [m] (inf = nothing) -> measured depth (H, W) float32 [m],
    0 = no data.

    ``part_dropout`` (H, W) is each pixel's base probability of missing depth (its part's),
    ``width_px`` (H, W) the apparent width of thin primitives (inf for others), ``specular`` the
    highlight strength from shading.
    """
    shape = z_true.shape
    hit = np.isfinite(z_true)
    z = np.where(hit, z_true, np.float32(0.0))
    # disparity noise, white + blotchy, converted to depth: 1/z' = 1/z + dn/(f b), sigma_z ~ z^2
    c = p.correlated
    dn = white_normal(rng, shape) * np.float32(p.disparity_noise * np.sqrt(1 - c * c))
    dn += smooth_field(rng, shape, 12.0) * np.float32(p.disparity_noise * c)
    zn = z / (1.0 + z * dn * np.float32(1.0 / (p.stereo_focal * p.baseline)))
    # holes and flying pixels at depth edges
    zf = np.where(hit, z_true, np.float32(50.0))
    zmax = ndimage.maximum_filter(zf, 3)
    zmin = ndimage.minimum_filter(zf, 3)
    edge = (zmax - zmin) > (0.012 + 0.03 * zmin)
    u = white_uniform(rng, shape)
    missing = edge & (u < p.edge_hole)
    fly = edge & (u >= p.edge_hole) & (u < p.edge_hole + p.flying)
    zfly = zmin + white_uniform(rng, shape) * (np.minimum(zmax, np.float32(p.max_depth)) - zmin)
    np.copyto(zn, zfly, where=fly)
    # thin structures: the matcher fails on them (blob-wise, not salt and pepper)
    thin = np.clip(1.5 - width_px * np.float32(1.5 / p.thin_width_px), 0.0, 1.0)  # always below 1/3
    missing |= smooth_field(rng, shape, 4.0, uniform=True) < part_dropout + (1.0 - part_dropout) * thin
    # random dropout blobs, saturated highlights, far pixels, the stereo shadow, the range
    if p.dropout > 0:
        missing |= smooth_field(rng, shape, 40.0, uniform=True) < p.dropout
    if p.specular_dropout:
        missing |= specular > 0.35
    missing |= white_uniform(rng, shape) < np.clip((zn - 0.5 * p.max_depth) * (1.0 / p.max_depth), 0.0, 0.7)
    if p.shadow_band:
        missing |= stereo_shadow(np.where(hit, z_true, np.float32(np.inf)), p.fx * p.baseline)
    missing |= (zn < p.min_depth) | (zn > p.max_depth)
    zn[missing] = 0.0
    return zn
