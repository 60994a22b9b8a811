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


# 8 parameters: the sensor model's physical knobs, each drawn per frame
def rgb_sensor(radiance: np.ndarray, rng: np.random.Generator, exposure: float, wb: np.ndarray, blur_px: float,
               read_noise: float, shot_noise: float, vignetting: float) -> np.ndarray:
    """Linear radiance planes (3, H, W) -> (H, W, 3) uint8 image: exposure, white balance,
    vignetting, optical blur, sensor noise ``sqrt(read^2 + shot^2 x)`` on the linear signal x
    (full scale 1), clipping and gamma."""
    _, H, W = radiance.shape
    gain = (1.0 - np.float32(vignetting * 0.5) * _radius2(H, W)) * np.float32(exposure * 4095.0)
    img = blur3(radiance * (gain[None] * wb.astype(np.float32)[:, None, None]), blur_px)
    # noise in units of the 4096-level linear scale: sigma^2 = (4095 read)^2 + 4095 shot^2 x
    sigma = np.maximum(img, 0.0)
    sigma *= np.float32(4095.0 * shot_noise**2)
    sigma += np.float32((4095.0 * read_noise) ** 2)
    np.sqrt(sigma, out=sigma)
    sigma *= white_normal(rng, (3 * H, W)).reshape(3, H, W)
    img += sigma
    np.clip(img, 0.0, 4095.0, out=img)
    enc = _GAMMA_LUT[img.astype(np.uint16)]
    return np.ascontiguousarray(enc.transpose(1, 2, 0))


def minmax3(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """3x3 minimum and maximum filters (edge-replicated) by shifted slices: ~3x faster than
    scipy.ndimage's for this size."""
    zp = np.pad(z, 1, mode="edge")
    out = []
    for op in (np.minimum, np.maximum):
        h = op(op(zp[:, :-2], zp[:, 1:-1]), zp[:, 2:])
        out.append(op(op(h[:-2], h[1:-1]), h[2:]))
    return out[0], out[1]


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


def depth_sensor(z_true: np.ndarray, p_miss: np.ndarray, specular: np.ndarray, p: DepthParams,
                 rng: np.random.Generator) -> np.ndarray:
    """Noise-free depth (H, W) float32 [m] (inf = nothing) -> measured depth (H, W) float32 [m],
    0 = no data.

    ``p_miss`` (H, W) is each pixel's probability of failed matching (its part's, more for
    thin structures; see :func:`thin_miss`), ``specular`` the highlight strength from shading.
    """
    shape = z_true.shape
    hit = z_true < np.inf
    z = np.where(hit, z_true, np.float32(0.0))
    # disparity noise, white + blotchy, converted to depth: 1/z' = 1/z + dn/(f b), sigma_z ~ z^2
    c = p.correlated
    dn = white_normal(rng, shape) * np.float32(p.disparity_noise * np.sqrt(1 - c * c) / (p.stereo_focal * p.baseline))
    dn += smooth_field(rng, shape, 12.0) * np.float32(p.disparity_noise * c / (p.stereo_focal * p.baseline))
    dn *= z
    dn += np.float32(1.0)
    zn = z / dn
    # holes and flying pixels at depth edges (3x3 neighbourhoods straddling a jump)
    zmin, zmax = minmax3(np.where(hit, z_true, np.float32(50.0)))
    edge = (zmax - zmin) > (np.float32(0.03) * zmin + np.float32(0.012))
    u = white_uniform(rng, shape)
    missing = edge & (u < p.edge_hole)
    fly = np.flatnonzero(edge & hit & (u >= p.edge_hole) & (u < p.edge_hole + p.flying))
    lo, hi = zmin.ravel()[fly], np.minimum(zmax.ravel()[fly], np.float32(p.max_depth))
    zn.ravel()[fly] = lo + white_uniform(rng, shape).ravel()[fly] * (hi - lo)
    # failed matching on thin or textureless parts, blob-wise (not salt and pepper)
    missing |= smooth_field(rng, shape, 4.0, uniform=True) < p_miss
    if p.dropout > 0:  # random dropout blobs
        missing |= smooth_field(rng, shape, 40.0, uniform=True) < p.dropout
    if p.specular_dropout:  # saturated highlights
        missing |= specular > 0.35
    missing |= zn > _far_threshold(rng, shape, p.max_depth)
    if p.shadow_band:
        missing |= stereo_shadow(z_true, p.fx * p.baseline)
    missing |= zn < p.min_depth
    zn[missing] = 0.0
    return zn


@functools.cache
def _far_bank(max_depth: float, width: int) -> np.ndarray:
    # a pixel at depth z is lost with probability clip((z - max/2) / max, 0, 0.7): z > max/2 + max u
    u = np.random.default_rng([20261212, 9, width]).random((1536, width), dtype=np.float32)
    t = np.float32(0.5 * max_depth) + np.float32(max_depth) * u
    t[u > 0.7] = max_depth  # the rest is lost only beyond the range
    return t


def _far_threshold(rng: np.random.Generator, shape: tuple[int, int], max_depth: float) -> np.ndarray:
    bank = _far_bank(float(max_depth), shape[1])
    oy = rng.integers(0, bank.shape[0] - shape[0] + 1)
    return bank[oy : oy + shape[0]]


def thin_miss(part_miss: np.ndarray, width_px: np.ndarray, thin_width_px: float) -> np.ndarray:
    """Probability of failed matching for pixels of thin structures: their part's ``part_miss``
    raised towards 1 as their image width ``width_px`` drops below ``thin_width_px`` (always
    lost below a third of it)."""
    thin = np.clip(1.5 - width_px * np.float32(1.5 / thin_width_px), 0.0, 1.0)
    return part_miss + (1.0 - part_miss) * thin
