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

**Strong casts** (grow lights, a camera's white balance, another renderer's tone). The hue
survives a white balance of +-12 %, not a magenta LED light: with linear gains (1.5, 0.6, 1.6)
50 of 103 green trusses on 30 held-out frames read as ripe. The plant's foliage is a colour
reference the scene carries: :func:`foliage_colour` measures it around the detections, and
the von Kries gains that turn it into a healthy leaf's reflectance (``LEAF_REFLECTANCE``)
undo a cast. They also "undo" a foliage that is simply another green (a darker or bluer leaf
palette) and then redden green fruit, so neither reading is trusted alone: a truss counts as
ripe as far as the lower of the two readings says (:func:`with_ripeness`), and it keeps the
larger sigma; readings within ``SIGMA_FLOOR`` of each other keep the one as seen (the floor
already covers that much white balance). On those 30 frames, through 7 casts and 4 foliage
palettes, no green truss is called ripe (the hue alone: up to 50 of 103), at 43 instead of 46
of 111 ripe trusses called ripe with no cast (``benchmarks/bench_ripeness_casts.py``).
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


def linear_to_srgb(lin: np.ndarray) -> np.ndarray:
    """Linear light (clipped to [0, 1]) -> uint8 sRGB, the inverse of the decoding above."""
    c = np.clip(lin, 0.0, 1.0)
    s = np.where(c <= 0.0031308, 12.92 * c, 1.055 * c ** (1 / 2.4) - 0.055)
    return np.clip(np.rint(s * 255), 0, 255).astype(np.uint8)


def lab_hue_chroma(rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(n, 3) uint8 sRGB -> CIELAB (D65) hue angle [deg, -180..180] and chroma, per pixel."""
    return _hue_chroma_linear(_srgb_to_linear(np.asarray(rgb, dtype=np.float64).reshape(-1, 3)))


def _hue_chroma_linear(lin: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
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


def _disc(shape: tuple[int, ...], uv: np.ndarray, r_px: float) -> tuple[tuple[slice, slice], np.ndarray] | None:
    """The window (rows, columns) of an image of ``shape`` (H, W) that holds the disc of radius
    ``r_px`` [px] about ``uv`` (pixel centres at +0.5), and the disc's mask in it; None where
    the disc lies outside the image."""
    H, W = shape[:2]
    u0, v0 = float(uv[0]), float(uv[1])
    x0, x1 = int(max(0, np.floor(u0 - r_px))), int(min(W, np.ceil(u0 + r_px) + 1))
    y0, y1 = int(max(0, np.floor(v0 - r_px))), int(min(H, np.ceil(v0 + r_px) + 1))
    if x1 <= x0 or y1 <= y0:
        return None
    yy, xx = np.mgrid[y0:y1, x0:x1]
    return (slice(y0, y1), slice(x0, x1)), (xx + 0.5 - u0) ** 2 + (yy + 0.5 - v0) ** 2 <= r_px**2


def fruit_pixels(frame: Frame, uv: np.ndarray, z: float, radius: float) -> np.ndarray:
    """(n, 3) uint8 colours of the fruit pixels in the disc around ``uv`` (fruit centre at depth
    ``z`` [m], radius ``radius`` [m]); see the module docstring for which pixels count."""
    cam = frame.camera
    found = _disc(frame.depth.shape, uv, max(1.5, DISC * radius * cam.fx / max(z, 1e-3)))
    if found is None:
        return np.zeros((0, 3), np.uint8)
    win, disc = found
    d = frame.depth[win]
    # the visible surface lies between the front of the fruit and its centre (plus depth noise)
    on = (d > z - 1.6 * radius - 0.01) & (d < z + 0.5 * radius + 0.01)
    rgb = frame.rgb[win][disc & on]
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


def fruit_samples(frame: Frame, det: Detection) -> dict[str, np.ndarray]:
    """Fruit letter -> (n, 3) linear-light colours of its pixels (:func:`fruit_pixels`), for the
    fruits of ``det`` seen in ``frame`` with at least ``MIN_PIXELS`` of them."""
    out: dict[str, np.ndarray] = {}
    for k in FRUIT_NAMES:
        if k not in det.kpts2d or k not in det.kpts3d or det.visibility.get(k) in ("occluded", "out_of_view"):
            continue
        z = float(det.kpts3d[k][2])
        if not np.isfinite(z) or z <= 0:
            continue
        px = fruit_pixels(frame, np.asarray(det.kpts2d[k]), z, float(det.fruit_radius.get(k, 0.025)))
        if len(px) >= MIN_PIXELS:
            out[k] = _srgb_to_linear(px.astype(np.float64))
    return out


def ripeness_of_samples(samples: dict[str, np.ndarray], gains: np.ndarray | None = None) -> Ripeness:
    """The truss and fruit ripeness of :func:`fruit_samples`; ``gains``: (3,) linear-light
    channel gains applied to the pixels first (a white balance)."""
    fruits: dict[str, float] = {}
    sig: dict[str, float] = {}
    counts: dict[str, int] = {}
    for k, lin in samples.items():
        hue, chroma = _hue_chroma_linear(lin if gains is None else np.clip(lin * gains, 0.0, 1.0))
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


def estimate_ripeness(frame: Frame, det: Detection, gains: np.ndarray | None = None) -> Ripeness:
    """Ripeness of the truss ``det`` and of each of its fruits seen in ``frame``; ``gains``: (3,)
    linear-light channel gains applied to the pixels first (a white balance)."""
    return ripeness_of_samples(fruit_samples(frame, det), gains)


LEAF_REFLECTANCE = (0.06, 0.13, 0.05)
"""Linear R, G, B reflectance of a healthy green leaf (~6 % at 650 nm, ~13 % at 550 nm, ~5 % at
450 nm: the chlorophyll spectrum's red and blue absorption), the reference the foliage of a
frame is white-balanced to. Its CIELAB hue is 138 deg."""
FOLIAGE_GROW = 0.75
"""The foliage window: a detection's 2D box grown by this share of its size on every side ..."""
FOLIAGE_DEPTH = 0.1
"""[m] ... at most this far in depth beyond its keypoints (the leaves and stems around it)."""
FOLIAGE_FRUIT = 1.3
"""Fruit discs of this many projected radii are not foliage."""
MIN_FOLIAGE_PIXELS = 200
MAX_GAIN = 10.0
"""A white balance outside [1 / MAX_GAIN, MAX_GAIN] per channel is no foliage at all. Within it
even a wrong one is safe: the lower reading is kept (a strong magenta light needs 0.18 on red)."""


def foliage_colour(frame: Frame, dets: tuple[Detection, ...] | list[Detection]) -> np.ndarray | None:
    """(3,) median linear RGB of the foliage around ``dets`` in ``frame`` (stems, peduncles,
    leaves: the pixels in each grown box within the bunch's depth range, off its fruits), or None
    where fewer than ``MIN_FOLIAGE_PIXELS`` qualify."""
    H, W = frame.depth.shape
    m = np.zeros((H, W), bool)
    for d in dets:
        zs = [float(p[2]) for p in d.kpts3d.values() if np.isfinite(p[2]) and p[2] > 0]
        if not zs:
            continue
        cu, cv, w, h = (float(x) for x in d.bbox2d)
        x0, x1 = int(max(0, cu - (0.5 + FOLIAGE_GROW) * w)), int(min(W, cu + (0.5 + FOLIAGE_GROW) * w + 1))
        y0, y1 = int(max(0, cv - (0.5 + FOLIAGE_GROW) * h)), int(min(H, cv + (0.5 + FOLIAGE_GROW) * h + 1))
        if x1 > x0 and y1 > y0:
            win = frame.depth[y0:y1, x0:x1]
            m[y0:y1, x0:x1] |= (win > min(zs) - FOLIAGE_DEPTH) & (win < max(zs) + FOLIAGE_DEPTH)
    for d in dets:
        for k in FRUIT_NAMES:
            if k not in d.kpts2d or k not in d.kpts3d or not float(d.kpts3d[k][2]) > 0:
                continue
            r = FOLIAGE_FRUIT * float(d.fruit_radius.get(k, 0.025)) * frame.camera.fx / max(float(d.kpts3d[k][2]), 0.05)
            found = _disc(m.shape, d.kpts2d[k], r)
            if found is not None:
                m[found[0]] &= ~found[1]
    px = frame.rgb[m]
    mx = px.max(axis=1) if len(px) else np.zeros(0)
    px = px[(mx > 20) & (mx < 250)]
    if len(px) < MIN_FOLIAGE_PIXELS:
        return None
    return np.median(_srgb_to_linear(px.astype(np.float64)), axis=0)


def foliage_gains(foliage: np.ndarray | None) -> np.ndarray | None:
    """(3,) linear gains (green kept) that white-balance ``foliage`` to ``LEAF_REFLECTANCE``, or
    None where there is no foliage colour or it needs more than ``MAX_GAIN``."""
    if foliage is None or not np.all(np.asarray(foliage) > 0):
        return None
    ref = np.asarray(LEAF_REFLECTANCE)
    g = (ref / ref[1]) / (np.asarray(foliage, float) / float(foliage[1]))
    return g if np.all((g > 1.0 / MAX_GAIN) & (g < MAX_GAIN)) else None


def robust_ripeness(frame: Frame, det: Detection, gains: np.ndarray | None) -> Ripeness:
    """The lower of ``det``'s two readings, as the frame shows it and white-balanced by
    ``gains`` (the foliage's), with the larger sigma: a cast and a foliage of another green
    cannot be told apart, and either reading alone calls green trusses ripe under the other.
    Readings within ``SIGMA_FLOOR`` of each other keep the one as seen."""
    samples = fruit_samples(frame, det)
    r = ripeness_of_samples(samples)
    if gains is None:
        return r
    b = ripeness_of_samples(samples, gains)
    if r.truss is None or b.truss is None:
        return r if b.truss is None else b
    if abs(r.truss - b.truss) <= SIGMA_FLOOR:  # within the white balance the floor already covers
        return r
    lo = r if r.truss <= b.truss else b
    fruits = {k: min(v, b.fruits.get(k, v)) for k, v in r.fruits.items()} | {k: v for k, v in b.fruits.items() if k not in r.fruits}
    return dataclasses.replace(lo, sigma=max(float(r.sigma or 0.0), float(b.sigma or 0.0)), fruits=fruits)


def with_ripeness(frame: Frame, result: DetectionResult) -> DetectionResult:
    """``result`` with every detection's ripeness, its sigma and the per-fruit ripeness measured
    (:func:`robust_ripeness`, white-balanced by the foliage around all of them)."""
    if not result.detections:
        return result
    gains = foliage_gains(foliage_colour(frame, result.detections))
    dets = []
    for d in result.detections:
        r = robust_ripeness(frame, d, gains)
        dets.append(dataclasses.replace(d, ripeness=r.truss, ripeness_sigma=r.sigma,
                                        fruit_ripeness={k: round(v, 4) for k, v in r.fruits.items()}))
    return dataclasses.replace(result, detections=tuple(dets))
