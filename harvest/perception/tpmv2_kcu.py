"""Keypoints Concatenate Unit (TPMv2 §2.3.2): fuse deprojected (DP) and decoded (DC) 3D keypoints.

DP deprojects a 2D keypoint through the depth image; when that pixel has no depth, the nearest
valid depth within ``SEARCH_PX`` is used ('dp_search'). Depth hits the fruit *surface*, so for a
fruit centre the fruit radius is added along the viewing ray. The KCU takes DP where the network's
DP-trust output says the depth there belongs to this keypoint and DP agrees with DC's trend
(within ``AGREE_M``), and DC elsewhere; a keypoint that neither source supports is flagged
untrusted so ``auto`` can fall back per keypoint.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from harvest.types import CameraIntrinsics

SEARCH_PX = 10
"""Half-size of the valid-depth search window [px]."""
AGREE_M = 0.04
"""DP is accepted only within this distance of DC [m]."""
TRUST_DP = 0.5
"""Minimum DP-trust probability."""
TRUST_DC = 0.3
"""Minimum keypoint heatmap score for DC to be trusted on its own."""


def depth_at(depth: np.ndarray, uv: np.ndarray) -> tuple[float, bool]:
    """Depth [m] at pixel ``uv`` (0 if none within the window) and whether it needed the search."""
    h, w = depth.shape
    u, v = int(np.floor(uv[0])), int(np.floor(uv[1]))
    if 0 <= u < w and 0 <= v < h and depth[v, u] > 0:
        return float(depth[v, u]), False
    u0, u1 = max(u - SEARCH_PX, 0), min(u + SEARCH_PX + 1, w)
    v0, v1 = max(v - SEARCH_PX, 0), min(v + SEARCH_PX + 1, h)
    if u0 >= u1 or v0 >= v1:
        return 0.0, True
    win = depth[v0:v1, u0:u1]
    vv, uu = np.nonzero(win > 0)
    if vv.size == 0:
        return 0.0, True
    i = int(np.argmin((uu + u0 - u) ** 2 + (vv + v0 - v) ** 2))
    return float(win[vv[i], uu[i]]), True


def deproject(
    depth: np.ndarray, cam: CameraIntrinsics, uv: np.ndarray, radius: float = 0.0
) -> tuple[np.ndarray | None, str]:
    """DP of one 2D keypoint: (3,) camera point [m] or None, and 'dp' / 'dp_search'.

    ``radius`` > 0 (fruits) moves the surface hit that far further along the viewing ray."""
    z, searched = depth_at(depth, uv)
    if z <= 0:
        return None, "dp_search"
    p = cam.deproject(np.asarray(uv, float), np.float64(z))
    if radius > 0:
        p = p + radius * p / np.linalg.norm(p)
    return p, "dp_search" if searched else "dp"


class Fused(NamedTuple):
    point: np.ndarray
    """(3,) chosen camera point [m]."""
    method: str
    """'dp', 'dp_search' or 'dc'."""
    trusted: bool
    """False when neither DP nor DC is supported (auto may replace the keypoint)."""


def kcu(
    dp: np.ndarray | None, dp_method: str, dc: np.ndarray, dp_trust: float, score: float, mode: str = "kcu"
) -> Fused:
    """Choose DP or DC for one keypoint. ``mode``: 'kcu' (fuse), 'dp' (DP only, DC where no
    depth at all) or 'dc' (DC only) — the latter two for the ablation."""
    if mode == "dc" or dp is None:
        return Fused(np.asarray(dc, float), "dc", mode == "dc" or score >= TRUST_DC)
    if mode == "dp":
        return Fused(dp, dp_method, True)
    if dp_trust >= TRUST_DP and float(np.linalg.norm(dp - dc)) < AGREE_M:
        return Fused(dp, dp_method, True)
    return Fused(np.asarray(dc, float), "dc", score >= TRUST_DC)
