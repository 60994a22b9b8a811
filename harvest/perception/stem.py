"""Find a plant stem near a bunch: a long, thin, green, nearly vertical line in the image,
lifted to 3D with whatever depth the thin structure has.

Stems lose much of their depth on a RealSense (thin structures fail stereo matching), so the
line is found in 2D first (a sheared column sum over a "thin green" mask, i.e. a Hough search
restricted to directions near the projected gravity axis) and its depth is then fitted robustly
as a linear function of the image row from the pixels that do have depth.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from harvest import kernels
from harvest.perception.common import max_filter_rows, short_runs
from harvest.types import CameraIntrinsics


class StemLine(NamedTuple):
    """A stem axis in the camera frame."""

    point: np.ndarray
    """(3,) a point on the axis [m]."""
    direction: np.ndarray
    """(3,) unit direction, pointing up (against gravity)."""
    radius: float
    """[m] from the apparent width."""
    coverage: float
    """Share of the searched rows where the line runs over thin green pixels."""
    depth_points: int
    """How many depth pixels supported the depth fit (0: depth inferred)."""


def thin_mask(green: np.ndarray, max_width_px: int) -> np.ndarray:
    """Green pixels in horizontal runs shorter than ``max_width_px`` (stems, peduncles, petioles;
    leaves and fruits are wider). A horizontal white top-hat of the mask."""
    return short_runs(green, max_width_px)


def find_stem_2d(
    evidence: np.ndarray,
    rows: tuple[int, int],
    cols: tuple[int, int],
    up_uv: np.ndarray,
    max_angle_deg: float,
    band_px: int,
) -> tuple[float, float, float, int] | None:
    """Best near-vertical line through ``evidence`` (per-pixel stem evidence in [0, 1]) within
    the row and column window.

    up_uv: image direction of gravity-up (unit (2,), v negative when up is up). Returns
    (u at row rows[0], du/dv slope, coverage, median width px) or None.
    """
    H, W = evidence.shape
    v0, v1 = max(rows[0], 0), min(rows[1], H)
    u0, u1 = max(cols[0], 0), min(cols[1], W)
    if v1 - v0 < 10 or u1 - u0 < 5:
        return None
    base = -up_uv[0] / up_uv[1] if abs(up_uv[1]) > 1e-6 else 0.0  # du/dv of the gravity axis
    band = max_filter_rows(evidence[v0:v1].astype(np.float32), 2 * band_px + 1)
    vs = np.arange(v0, v1)
    best = None

    def score(ang: float) -> tuple[float, float, float]:
        a = np.tan(np.arctan(base) + ang)
        shift = np.round(a * (vs - v0)).astype(np.int64)  # u offset of the line at each row
        cov = kernels.sheared_column_means(band, int(u0), int(u1), shift)
        j = int(np.argmax(cov))
        return float(u0 + j), float(a), float(cov[j])

    # coarse-to-fine over the angle: 6-degree steps, then 2 degrees around the best
    coarse = np.deg2rad(np.arange(-max_angle_deg, max_angle_deg + 1e-9, 6.0))
    scores = [score(a) for a in coarse]
    k = int(np.argmax([s[2] for s in scores]))
    best = scores[k]
    for a in (
        coarse[k] - np.deg2rad(2.0),
        coarse[k] + np.deg2rad(2.0),
        coarse[k] - np.deg2rad(4.0),
        coarse[k] + np.deg2rad(4.0),
    ):
        s = score(a)
        if s[2] > best[2]:
            best = s
    if best is None:
        return None
    # apparent width: thin-pixel run lengths across the line on covered rows
    uc, a, cov = best
    widths = []
    for i in range(0, len(vs), 4):
        u = int(round(uc + a * i))
        if 0 <= u < W and evidence[vs[i], u] > 0:
            row = evidence[vs[i]] > 0
            lo, hi = u, u
            while lo > 0 and row[lo - 1]:
                lo -= 1
            while hi < W - 1 and row[hi + 1]:
                hi += 1
            widths.append(hi - lo + 1)
    return uc, a, cov, int(np.median(widths)) if widths else 0


# 9 parameters: a numerical kernel: the stem line, the depth image and its tolerances
def lift_stem(
    line2d: tuple[float, float, float, int],
    v_start: int,
    rows: tuple[int, int],
    depth: np.ndarray,
    thin: np.ndarray,
    camera: CameraIntrinsics,
    up: np.ndarray,
    z_guess: float,
    z_gate: float,
) -> StemLine:
    """3D stem axis from its 2D line: depth as a robust linear function of the row."""
    uc, a, cov, width = line2d
    H, W = depth.shape
    vs = np.arange(max(rows[0], 0), min(rows[1], H))
    us = np.round(uc + a * (vs - v_start)).astype(int)
    half = max(width // 2, 1) + 1
    # depth samples across the line on every row, NaN where invalid; one median per row
    cols = us[:, None] + np.arange(-half, half + 1)[None, :]
    inside = (cols >= 0) & (cols < W)
    cols = np.clip(cols, 0, W - 1)
    seg = depth[vs[:, None], cols]
    ok = inside & (seg > 0) & thin[vs[:, None], cols] & (np.abs(seg - z_guess) < z_gate)
    has = ok.any(axis=1)
    with np.errstate(all="ignore"):
        med = np.nanmedian(np.where(ok[has], seg[has], np.nan), axis=1) if has.any() else np.zeros(0)
    v_arr, z_arr = vs[has].astype(float), med
    coef = np.array([0.0, z_guess])
    n_in = 0
    if len(v_arr) >= 8:
        rng = np.random.default_rng(0)
        best = (0, coef)
        for _ in range(40):  # RANSAC on z = c0 * v + c1
            i, j = rng.choice(len(v_arr), 2, replace=False)
            if v_arr[i] == v_arr[j]:
                continue
            c0 = (z_arr[j] - z_arr[i]) / (v_arr[j] - v_arr[i])
            c1 = z_arr[i] - c0 * v_arr[i]
            n = int(np.sum(np.abs(c0 * v_arr + c1 - z_arr) < 0.01))
            if n > best[0]:
                best = (n, np.array([c0, c1]))
        inl = np.abs(best[1][0] * v_arr + best[1][1] - z_arr) < 0.01
        if inl.sum() >= 6:
            coef = (
                np.polyfit(v_arr[inl], z_arr[inl], 1)
                if np.ptp(v_arr[inl]) > 20
                else np.array([0.0, np.median(z_arr[inl])])
            )
            n_in = int(inl.sum())
    va, vb = float(vs[0]), float(vs[-1])
    za, zb = coef[0] * va + coef[1], coef[0] * vb + coef[1]
    radius = max(width, 2) * 0.5 * max(za, zb) / camera.fx
    pa = camera.deproject(np.array([uc + a * (va - v_start) + 0.5, va + 0.5]), za)
    pb = camera.deproject(np.array([uc + a * (vb - v_start) + 0.5, vb + 0.5]), zb)
    # measured depth is the stem's near surface: the axis lies one radius farther along the ray
    pa = pa + radius * pa / np.linalg.norm(pa)
    pb = pb + radius * pb / np.linalg.norm(pb)
    d = pa - pb
    d = d / np.linalg.norm(d) if np.linalg.norm(d) > 1e-9 else up
    if d @ up < 0:
        d = -d
    if n_in == 0:
        # no depth: keep the 2D line but make the 3D axis follow gravity within its image plane
        d_plane = up - (up @ _plane_normal(pa, pb)) * _plane_normal(pa, pb)
        d = d_plane / np.linalg.norm(d_plane)
    return StemLine(pb, d, float(radius), cov, n_in)


def _plane_normal(pa: np.ndarray, pb: np.ndarray) -> np.ndarray:
    n = np.cross(pa, pb)
    return n / max(np.linalg.norm(n), 1e-12)
