"""Ripeness of each fruit and truss, from colour (every method's detections go through here).

**Colour space.** The CIELAB hue angle ``h = atan2(b*, a*)`` of the fruit's pixels, the
post-harvest literature's standard tomato colour index (it falls from ~115-125 deg for mature
green through ~100 breaker, ~85 turning, ~70 pink, ~55 light red to ~40 deg for red, USDA
stages 1-6). Ripeness ``t`` is "how far from green to red": the hue of a linear-light mix
``(1 - t) * green + t * red`` of a mature-green and a red tomato albedo (``HUE_KEYS``,
interpolated linearly between them). A hue angle ignores
lightness, so exposure and shading drop out; white balance moves it a little (measured in
``tests/test_ripeness.py``: the renderer's +-12 % per-channel gains, R and G pulled in opposite
directions, move a truss by up to ~0.11, most in the orange range where the hue turns fastest;
its sigma covers that, and the harvest rule keeps 1.5 sigma to spare).

**Which pixels.** A disc of ``DISC`` times the fruit's projected radius around its 2D
keypoint, kept where the depth lies on the fruit (an occluding leaf in front, or the background
behind, is not the fruit), not saturated nor dark, and with chroma (highlights and deep shade
are grey). A fruit with fewer than ``MIN_PIXELS`` such pixels has no measurement.

**Uncertainty.** Per fruit the spread of its pixels' ripeness (MAD) over sqrt(n), plus
``SIGMA_FLOOR`` for the white balance the hue cannot undo; per truss the pixel-weighted mean
of its fruits with the fruits' spread and that floor.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from harvest.types import FRUIT_NAMES, Detection, DetectionResult, Frame

RIPENESS_KEYS = (0.0, 0.2, 0.4, 0.6, 0.8, 1.0)
HUE_KEYS = (127.6, 115.7, 97.7, 74.8, 53.9, 37.8)
"""[deg] CIELAB hue angle of the linear-light mix at RIPENESS_KEYS of mature green (linear RGB
0.20, 0.42, 0.08) and red (0.50, 0.04, 0.02)."""
DISC = 0.6
"""Fraction of the projected fruit radius sampled (the rim is shaded and mixes with neighbours)."""
MIN_PIXELS = 12
SIGMA_FLOOR = 0.07
"""Ripeness uncertainty that remains after any number of pixels: white balance and illuminant."""
MIN_CHROMA = 8.0
"""CIELAB chroma below which a pixel is grey (highlight, deep shade): no hue."""


def _srgb_to_linear(c: np.ndarray) -> np.ndarray:
    c = c / 255.0
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def lab_hue_chroma(rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(n, 3) uint8 sRGB -> CIELAB (D65) hue angle [deg, -180..180] and chroma, per pixel."""
    lin = _srgb_to_linear(np.asarray(rgb, dtype=np.float64).reshape(-1, 3))
    M = np.array([[0.4124, 0.3576, 0.1805], [0.2126, 0.7152, 0.0722], [0.0193, 0.1192, 0.9505]])
    xyz = lin @ M.T / np.array([0.95047, 1.0, 1.08883])
    f = np.where(xyz > 0.008856, np.cbrt(xyz), 7.787 * xyz + 16.0 / 116.0)
    a = 500.0 * (f[:, 0] - f[:, 1])
    b = 200.0 * (f[:, 1] - f[:, 2])
    return np.degrees(np.arctan2(b, a)), np.hypot(a, b)


def ripeness_of_hue(hue_deg: np.ndarray) -> np.ndarray:
    """CIELAB hue angle [deg] -> ripeness 0 (green) .. 1 (red). Magenta-reds (hue < 0) are red."""
    h = np.asarray(hue_deg, dtype=float)
    h = np.where(h < -90.0, h + 360.0, h)  # blue-greens stay green; purples past red stay red
    return np.interp(-h, -np.asarray(HUE_KEYS), np.asarray(RIPENESS_KEYS))


def fruit_pixels(frame: Frame, uv: np.ndarray, z: float, radius: float) -> np.ndarray:
    """(n, 3) uint8 colours of the fruit pixels in the disc around ``uv`` (fruit centre at depth
    ``z`` [m], radius ``radius`` [m]); see the module docstring for which pixels count."""
    cam = frame.camera
    r_px = max(1.5, DISC * radius * cam.fx / max(z, 1e-3))
    H, W = frame.depth.shape
    u0, v0 = float(uv[0]), float(uv[1])
    x0, x1 = int(max(0, np.floor(u0 - r_px))), int(min(W, np.ceil(u0 + r_px) + 1))
    y0, y1 = int(max(0, np.floor(v0 - r_px))), int(min(H, np.ceil(v0 + r_px) + 1))
    if x1 <= x0 or y1 <= y0:
        return np.zeros((0, 3), np.uint8)
    yy, xx = np.mgrid[y0:y1, x0:x1]
    disc = (xx + 0.5 - u0) ** 2 + (yy + 0.5 - v0) ** 2 <= r_px**2
    d = frame.depth[y0:y1, x0:x1]
    # the visible surface lies between the front of the fruit and its centre (plus depth noise)
    on = (d > z - 1.6 * radius - 0.01) & (d < z + 0.5 * radius + 0.01)
    rgb = frame.rgb[y0:y1, x0:x1][disc & on]
    if len(rgb) == 0:
        return rgb.reshape(0, 3)
    mx, mn = rgb.max(axis=1), rgb.min(axis=1)
    return rgb[(mx < 250) & (mx > 20) & (mn < 245)]


@dataclasses.dataclass(frozen=True)
class Ripeness:
    truss: float | None
    """0..1, None when no fruit could be measured."""
    sigma: float | None
    fruits: dict[str, float]
    """fruit letter -> 0..1 (measured fruits only)."""
    fruit_sigma: dict[str, float]


def estimate_ripeness(frame: Frame, det: Detection) -> Ripeness:
    """Ripeness of the truss ``det`` and of each of its fruits seen in ``frame``."""
    fruits: dict[str, float] = {}
    sig: dict[str, float] = {}
    counts: dict[str, int] = {}
    for k in FRUIT_NAMES:
        if k not in det.kpts2d or k not in det.kpts3d or det.visibility.get(k) in ("occluded", "out_of_view"):
            continue
        z = float(det.kpts3d[k][2])
        if not np.isfinite(z) or z <= 0:
            continue
        px = fruit_pixels(frame, np.asarray(det.kpts2d[k]), z, float(det.fruit_radius.get(k, 0.025)))
        if len(px) < MIN_PIXELS:
            continue
        hue, chroma = lab_hue_chroma(px)
        hue = hue[chroma >= MIN_CHROMA]
        if len(hue) < MIN_PIXELS:
            continue
        r = ripeness_of_hue(hue)
        med = float(np.median(r))
        mad = 1.4826 * float(np.median(np.abs(r - med)))
        fruits[k] = med
        sig[k] = float(np.hypot(SIGMA_FLOOR, mad / np.sqrt(len(r) / 4.0)))  # neighbouring pixels correlate
        counts[k] = len(r)
    if not fruits:
        return Ripeness(None, None, {}, {})
    w = np.array([counts[k] for k in fruits], float)
    v = np.array(list(fruits.values()))
    truss = float(np.sum(w * v) / w.sum())
    spread = float(np.std(v)) / np.sqrt(len(v)) if len(v) > 1 else float(next(iter(sig.values())))
    return Ripeness(truss, float(np.hypot(SIGMA_FLOOR, spread)), fruits, sig)


def with_ripeness(frame: Frame, result: DetectionResult) -> DetectionResult:
    """``result`` with every detection's ripeness, its sigma and the per-fruit ripeness measured."""
    if not result.detections:
        return result
    dets = []
    for d in result.detections:
        r = estimate_ripeness(frame, d)
        dets.append(dataclasses.replace(d, ripeness=r.truss, ripeness_sigma=r.sigma,
                                        fruit_ripeness={k: round(v, 4) for k, v in r.fruits.items()}))
    return dataclasses.replace(result, detections=tuple(dets))
