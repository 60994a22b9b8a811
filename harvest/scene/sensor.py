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

from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.special import ndtr

from harvest.scene.noise import smooth_field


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


def rgb_sensor(radiance: np.ndarray, rng: np.random.Generator, exposure: float, wb: np.ndarray, blur_px: float,
               read_noise: float, shot_noise: float, vignetting: float) -> np.ndarray:
    """Linear radiance planes (3, H, W) -> (H, W, 3) uint8 sRGB-like image (exposure, white
    balance, vignetting, optical blur, shot + read noise, gamma, clipping)."""
    _, H, W = radiance.shape
    yy, xx = np.ogrid[:H, :W]
    r2 = ((xx - W / 2) / (W / 2)) ** 2 + ((yy - H / 2) / (H / 2)) ** 2
    vig = (1.0 - vignetting * 0.5 * r2).astype(np.float32)
    img = radiance * (vig * np.float32(exposure))[None] * wb.astype(np.float32)[:, None, None]
    if blur_px > 0.05:
        img = ndimage.gaussian_filter(img, (0, blur_px, blur_px), truncate=2.5)
    sigma = np.sqrt(np.float32(read_noise**2) + np.float32(shot_noise**2) * np.clip(img, 0, 1))
    img += sigma * rng.standard_normal(img.shape, dtype=np.float32)
    idx = (np.clip(img, 0.0, 1.0) * 4095.0 + 0.5).astype(np.uint16)
    return np.ascontiguousarray(_GAMMA_LUT[idx].transpose(1, 2, 0))


def _uniform_field(rng: np.random.Generator, shape: tuple[int, int], scale: float) -> np.ndarray:
    """Spatially correlated noise with a uniform [0, 1] marginal (thresholds give blob masks)."""
    return ndtr(smooth_field(rng, shape, scale)).astype(np.float32)


def stereo_shadow(z: np.ndarray, fb_px: float) -> np.ndarray:
    """(H, W) bool: pixels the second imager cannot see because something nearer lies to their
    right (the D435's invalid band on the left of foreground objects)."""
    W = z.shape[1]
    with np.errstate(divide="ignore"):
        disp = np.where(np.isfinite(z) & (z > 0), fb_px / z, 0.0)
    key = np.arange(W)[None, :] - disp
    m = np.minimum.accumulate(key[:, ::-1], axis=1)[:, ::-1]
    right_min = np.concatenate([m[:, 1:], np.full((z.shape[0], 1), np.inf)], axis=1)
    return right_min < key - 1.0


def depth_sensor(z_true: np.ndarray, part_dropout: np.ndarray, width_px: np.ndarray, specular: np.ndarray,
                 p: DepthParams, rng: np.random.Generator) -> np.ndarray:
    """Noise-free depth (H, W) [m] (inf = nothing) -> measured depth (H, W) float64 [m], 0 = no data.

    ``part_dropout`` (H, W) is each pixel's base probability of missing depth (its part's),
    ``width_px`` (H, W) the apparent width of thin primitives (inf for others), ``specular`` the
    highlight strength from shading.
    """
    shape = z_true.shape
    hit = np.isfinite(z_true)
    z = np.where(hit, z_true, 0.0)
    # disparity noise: white + blotchy part, converted to depth (sigma_z ~ z^2)
    fb_ir = p.stereo_focal * p.baseline
    c = p.correlated
    dn = p.disparity_noise * (np.sqrt(1 - c * c) * rng.standard_normal(shape, dtype=np.float32)
                              + c * smooth_field(rng, shape, 12.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        zn = np.where(hit, 1.0 / (1.0 / z + dn / fb_ir), 0.0)
    # holes and flying pixels at depth edges
    zf = np.where(hit, z_true, 50.0).astype(np.float32)
    zmax = ndimage.maximum_filter(zf, 3)
    zmin = ndimage.minimum_filter(zf, 3)
    edge = (zmax - zmin) > (0.012 + 0.03 * zmin)
    u = rng.random(shape, dtype=np.float32)
    zn = np.where(edge & (u < p.edge_hole), 0.0, zn)
    fly = edge & (u >= p.edge_hole) & (u < p.edge_hole + p.flying)
    mix = rng.random(shape, dtype=np.float32)
    zn = np.where(fly, zmin + mix * (np.minimum(zmax, p.max_depth) - zmin), zn)
    # thin structures: the matcher fails on them (blob-wise, not salt and pepper)
    thin = np.clip(1.0 - width_px / p.thin_width_px, 0.0, 1.0)
    p_miss = part_dropout + (1.0 - part_dropout) * thin
    zn = np.where(_uniform_field(rng, shape, 4.0) < p_miss, 0.0, zn)
    # random dropout blobs, saturated highlights, far pixels
    if p.dropout > 0:
        zn = np.where(_uniform_field(rng, shape, 40.0) < p.dropout, 0.0, zn)
    if p.specular_dropout:
        zn = np.where(specular > 0.35, 0.0, zn)
    far = np.clip((zn - 0.5 * p.max_depth) / p.max_depth, 0.0, 0.7)
    zn = np.where(rng.random(shape, dtype=np.float32) < far, 0.0, zn)
    if p.shadow_band:
        zn = np.where(stereo_shadow(np.where(hit, z_true, np.inf), p.fx * p.baseline), 0.0, zn)
    zn = np.where((zn < p.min_depth) | (zn > p.max_depth), 0.0, zn)
    return zn
