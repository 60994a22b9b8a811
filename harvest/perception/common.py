"""Perception helpers shared by the geometric method and the network's post-processing.

All functions take plain arrays (image rows v, columns u; depth in meters, 0 = no data) and the
frame's :class:`~harvest.types.CameraIntrinsics`, so they work on real captures as well.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping

import numpy as np

from harvest import kernels
from harvest.types import CameraIntrinsics


def sanitize_depth(depth: np.ndarray, min_depth: float = 0.0, max_depth: float = np.inf) -> np.ndarray:
    """float32 copy of ``depth`` [m] with NaN, inf, negative and out-of-range values set to 0."""
    d = np.asarray(depth, dtype=np.float32)
    ok = np.isfinite(d) & (d > min_depth) & (d < max_depth)
    return np.where(ok, d, np.float32(0.0)).astype(np.float32)


def second_difference_sigma(sd: np.ndarray, min_samples: int) -> float:
    """1-sigma noise from second differences ``sd`` = d[u-1] - 2 d[u] + d[u+1] of independent
    noise (variance 6 sigma^2), robustly (MAD: depth edges and curvature are outliers). NaN with
    fewer than ``min_samples`` values."""
    if len(sd) < min_samples:
        return float("nan")
    return float(1.4826 * np.median(np.abs(sd - np.median(sd))) / np.sqrt(6.0))


def depth_noise(depth: np.ndarray, step: int = 4) -> float:
    """The frame's depth noise as a stereo model sigma(z) = s * z^2: returns s [1/m], from the
    row-wise second differences over every ``step``-th row, each scaled by 1 / z^2
    (:func:`second_difference_sigma`). NaN with fewer than 100 valid samples. ``depth`` [m], 0
    where invalid. Depth stored in whole millimetres makes it coarse below ~1 mm of noise, which
    is below what the configured tolerances allow anyway (geometric.noise_adapted)."""
    d = np.asarray(depth, dtype=np.float32)[::step]
    a, b, c = d[:, :-2], d[:, 1:-1], d[:, 2:]
    ok = (a > 0) & (b > 0) & (c > 0)
    return second_difference_sigma((a - 2.0 * b + c)[ok] / b[ok] ** 2, 100)


def rgb_to_hsv(rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(..., 3) uint8 RGB -> hue [deg, 0..360), saturation [0..1], value [0..1] (float32)."""
    x = np.asarray(rgb)
    r, g, b = (x[..., i].astype(np.float32) for i in range(3))
    mx = np.maximum(np.maximum(r, g), b)
    mn = np.minimum(np.minimum(r, g), b)
    c = mx - mn
    safe = np.where(c > 0, c, np.float32(1.0))
    h = np.where(mx == r, (g - b) / safe, np.where(mx == g, (b - r) / safe + 2.0, (r - g) / safe + 4.0))
    h = np.where(c > 0, (h * np.float32(60.0)) % np.float32(360.0), np.float32(0.0)).astype(np.float32)
    s = (c / np.where(mx > 0, mx, np.float32(1.0))).astype(np.float32)
    return h, s, (mx / np.float32(255.0)).astype(np.float32)


@functools.cache
def hsv_lut() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(32768,) hue [deg], saturation and value of every :func:`colour_index` value: a mask over
    them, indexed by a frame's colour index, is one lookup per pixel."""
    q = np.arange(32, dtype=np.uint16) * 8 + 4  # bin centres of 5-bit channels
    r, g, b = np.meshgrid(q, q, q, indexing="ij")
    h, s, v = rgb_to_hsv(np.stack([r, g, b], -1).reshape(-1, 3).astype(np.uint8))
    return h, s, v


def colour_index(rgb: np.ndarray) -> np.ndarray:
    """(H, W) uint16 index of each pixel's colour quantised to 5 bits per channel; look hue,
    saturation and value up in :func:`hsv_lut` (10x faster than per-pixel HSV)."""
    x = np.asarray(rgb, dtype=np.uint8) >> 3
    return (x[..., 0].astype(np.uint16) << 10) | (x[..., 1].astype(np.uint16) << 5) | x[..., 2]


def hue_in(h: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Hue in [lo, hi] degrees; lo may be negative to wrap around red (e.g. -20..40)."""
    return ((h - lo) % 360.0) <= (hi - lo)


def depth_at(
    depth: np.ndarray, uv: np.ndarray, search_px: int = 10, mask: np.ndarray | None = None
) -> tuple[float, str] | None:
    """Depth [m] at continuous pixel ``uv`` and how it was found.

    'dp' when the pixel itself has depth, else 'dp_search': the median depth of the nearest valid
    pixels (Chebyshev distance) within +-``search_px`` (TPD §2.12's 10-pixel search). ``mask``
    restricts which pixels may lend their depth (e.g. only the same organ). None if nothing valid.
    """
    h, w = depth.shape
    u, v = int(np.floor(uv[0])), int(np.floor(uv[1]))
    if not (0 <= u < w and 0 <= v < h):
        # a keypoint outside the image can still borrow depth from the border within the window
        if not (-search_px <= u < w + search_px and -search_px <= v < h + search_px):
            return None
    else:
        z = float(depth[v, u])
        if z > 0 and (mask is None or mask[v, u]):
            return z, "dp"
    u0, u1 = max(u - search_px, 0), min(u + search_px + 1, w)
    v0, v1 = max(v - search_px, 0), min(v + search_px + 1, h)
    if u0 >= u1 or v0 >= v1:
        return None
    win = depth[v0:v1, u0:u1]
    ok = win > 0
    if mask is not None:
        ok &= mask[v0:v1, u0:u1]
    if not ok.any():
        return None
    vv, uu = np.nonzero(ok)
    cheb = np.maximum(np.abs(uu + u0 - u), np.abs(vv + v0 - v))
    ring = cheb == cheb.min()
    return float(np.median(win[vv[ring], uu[ring]])), "dp_search"


def deproject_mask(
    depth: np.ndarray, camera: CameraIntrinsics, mask: np.ndarray, stride: int = 1
) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame points (N, 3) [m] and their pixels (N, 2) int (u, v) for mask & valid depth.

    ``stride`` subsamples rows and columns (cheap down-sampling before the voxel grid). Pixel
    centres are at integer + 0.5 (see harvest.types).
    """
    m = mask & (depth > 0)
    if stride > 1:
        sub = np.zeros_like(m)
        sub[::stride, ::stride] = m[::stride, ::stride]
        m = sub
    v, u = np.nonzero(m)
    z = depth[v, u].astype(float)
    pts = camera.deproject(np.stack([u + 0.5, v + 0.5], -1), z)
    return pts, np.stack([u, v], -1)


def boxes_from_keypoints(
    kpts2d: Mapping[str, np.ndarray], kpts3d: Mapping[str, np.ndarray]
) -> tuple[np.ndarray, np.ndarray]:
    """The label boxes: (cu, cv, w, h) enclosing the 2D and (cx, cy, cz, w, h, l) the 3D keypoints."""
    p2 = np.array(list(kpts2d.values()), dtype=float).reshape(-1, 2)
    p3 = np.array(list(kpts3d.values()), dtype=float).reshape(-1, 3)
    lo2, hi2 = p2.min(0), p2.max(0)
    lo3, hi3 = p3.min(0), p3.max(0)
    return np.r_[(lo2 + hi2) / 2, hi2 - lo2], np.r_[(lo3 + hi3) / 2, hi3 - lo3]


def half_resolution(
    rgb: np.ndarray, depth: np.ndarray, camera: CameraIntrinsics
) -> tuple[np.ndarray, np.ndarray, CameraIntrinsics]:
    """2x2-binned RGB (mean: halves the sensor noise), depth (nearest valid of each block, so
    thin foreground structures keep their depth) and the matching intrinsics."""
    import dataclasses

    H, W = depth.shape
    H2, W2 = H // 2, W // 2
    # one compiled pass (numpy's strided temporaries were 5 ms a frame), the same values
    rgb2, d2 = kernels.half_images(np.asarray(rgb, np.uint8).reshape(H, W, -1), np.asarray(depth, np.float64))
    if np.ndim(rgb) == 2:
        rgb2 = rgb2[:, :, 0]
    cam2 = dataclasses.replace(
        camera, width=W2, height=H2, fx=camera.fx / 2, fy=camera.fy / 2, cx=camera.cx / 2, cy=camera.cy / 2
    )
    return rgb2, d2, cam2


def up_in_camera(T_base_camera: np.ndarray) -> np.ndarray:
    """The base frame's +z (up, against gravity) expressed in camera axes (unit (3,))."""
    return np.asarray(T_base_camera, dtype=float)[:3, :3].T @ np.array([0.0, 0.0, 1.0])


def ripeness_from_hue(hue_deg: np.ndarray) -> float:
    """0 (green, hue >= 75 deg) .. 1 (red, hue <= 10 deg), linear in between, from fruit-pixel hues."""
    h = np.asarray(hue_deg, dtype=float)
    if h.size == 0:
        return float("nan")
    h = np.where(h > 300.0, h - 360.0, h)  # magenta-reds wrap to negative hue
    return float(np.clip((75.0 - np.median(h)) / 65.0, 0.0, 1.0))


def exposure_problem(rgb: np.ndarray) -> str | None:
    """'image is saturated or black (exposure)' when over 90 % of the pixels (every 4th row and
    column) are blown out or black, else None: no method can see a bunch there."""
    v = np.asarray(rgb)[::4, ::4].max(axis=-1)
    if np.mean(v > 247) > 0.9 or np.mean(v < 5) > 0.9:
        return "image is saturated or black (exposure)"
    return None


def frame_problem(rgb: np.ndarray, depth: np.ndarray, camera: CameraIntrinsics) -> str | None:
    """A reason why a frame cannot be used at all, or None. Checks shapes, dtypes and depth."""
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        return f"rgb must be (H, W, 3), got {rgb.shape}"
    if depth.shape != rgb.shape[:2]:
        return f"depth {depth.shape} and rgb {rgb.shape[:2]} differ in size"
    if (camera.height, camera.width) != depth.shape:
        return f"camera says {camera.width}x{camera.height} but images are {depth.shape[1]}x{depth.shape[0]}"
    return depth_problem(depth)


def depth_problem(depth: np.ndarray) -> str | None:
    """Why a depth image holds no measurement at all, or None."""
    d = np.asarray(depth)
    if not np.any(np.isfinite(d) & (d > 0)):
        return "no valid depth (all zero or NaN)"
    return None


# Image operations of the geometric method in numpy: scipy.ndimage's results, without its
# ~0.3 s import on every `harvest plan` (tests/test_geometric.py compares them).


def box_filter3(img: np.ndarray) -> np.ndarray:
    """3x3 mean over the first two axes of a uint8 (H, W[, C]) image, edges reflected, each axis
    truncated to uint8 in turn: ``ndimage.uniform_filter(img, (3, 3[, 1]))`` (integer sums:
    for them trunc(s / 3) is s // 3)."""
    out = np.asarray(img)
    for axis in (0, 1):
        a = np.moveaxis(out, axis, 0).astype(np.uint16)
        if len(a) < 2:
            continue  # one row: its reflected neighbours are itself
        s = a.copy()
        s[1:] += a[:-1]
        s[:-1] += a[1:]
        s[0] += a[0]  # the reflected neighbour past each edge is the edge itself
        s[-1] += a[-1]
        out = np.moveaxis((s // 3).astype(np.uint8), 0, axis)
    return out


def short_runs(mask: np.ndarray, min_run: int) -> np.ndarray:
    """Pixels of the (H, W) bool ``mask`` in horizontal runs shorter than ``min_run``: ``mask &
    ~ndimage.binary_opening(mask, structure=np.ones((1, min_run)))``."""
    m = np.asarray(mask, bool)
    H, W = m.shape
    pad = np.zeros((H, W + 2), np.int8)
    pad[:, 1:-1] = m
    d = np.diff(pad, axis=1)  # +1 where a run starts, -1 one past its end
    rows, start = np.nonzero(d == 1)
    _, end = np.nonzero(d == -1)  # row-major: the i-th end closes the i-th start
    length = end - start
    edges = np.zeros((H, W + 1), np.int32)  # +1 at a short run's start, -1 one past its end
    short = length < min_run
    np.add.at(edges, (rows[short], start[short]), 1)
    np.add.at(edges, (rows[short], end[short]), -1)
    return np.cumsum(edges[:, :W], axis=1) > 0


def max_filter_rows(img: np.ndarray, size: int) -> np.ndarray:
    """Running maximum along axis 1 over an odd window ``size``, clipped at the image edges:
    ``ndimage.maximum_filter1d(img, size, axis=1)`` (its 'reflect' edge adds nothing new). Maxima
    over doubling spans, then two overlapping ones per window (O(W log size))."""
    a = np.asarray(img)
    h, W = size // 2, a.shape[1]
    m = np.full((a.shape[0], W + 2 * h), -np.inf, dtype=np.float64)
    m[:, h : h + W] = a
    span = 1
    while 2 * span <= size:
        m = np.maximum(m[:, :-span], m[:, span:])  # m[:, j] = max of span*2 from j
        span *= 2
    return np.maximum(m[:, :W], m[:, size - span : size - span + W]).astype(a.dtype)


def dilate_cross(mask: np.ndarray, iterations: int) -> np.ndarray:
    """``iterations`` dilations of the (H, W) bool ``mask`` by the 4-neighbour cross, nothing
    outside the image: ``ndimage.binary_dilation(mask, iterations=iterations)``."""
    out = np.asarray(mask, bool).copy()
    for _ in range(iterations):
        grown = out.copy()
        grown[1:] |= out[:-1]
        grown[:-1] |= out[1:]
        grown[:, 1:] |= out[:, :-1]
        grown[:, :-1] |= out[:, 1:]
        out = grown
    return out
