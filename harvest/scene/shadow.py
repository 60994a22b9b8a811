"""Sun shadows from a low-resolution shadow map (a distant, nearly orthographic sun camera)."""

from __future__ import annotations

import numpy as np

from harvest.geometry import inv_T
from harvest.scene.camera import look_at
from harvest.scene.plant import Plant
from harvest.scene.raycast import cast
from harvest.types import CameraIntrinsics

_RES = 160  # shadow-map pixels per side
_DIST = 40.0  # [m] sun camera distance: the projection is orthographic to ~1e-3
_BIAS = 0.012  # [m] against self-shadowing on the map's ~5-10 mm texels


def sun_visibility(plant: Plant, points: np.ndarray, sun_dir: np.ndarray) -> np.ndarray:
    """(M,) float32 fraction of the sun visible (0 shadowed .. 1 lit) at base-frame ``points``
    (3, M) of plant organs. Only the target row's organs cast shadows (cached on the plant)."""
    M = points.shape[1]
    if M == 0 or sun_dir[2] <= 0.02:
        return np.ones(M, dtype=np.float32)
    occ = plant.__dict__.get("_shadow_casters")
    if occ is None:
        # only organs that throw a visible shadow on the map's ~5 mm texels: no thin parts
        keep = np.array([p.part in ("stem", "fruit", "leaf", "peduncle") and (p.kind not in ("capsule", "cylinder")
                         or p.size[0] >= 0.0035) for p in plant.scene.primitives])
        keep &= np.abs(plant.arrays.c[:, 0] - plant.row_x) < 0.8
        occ = plant.__dict__["_shadow_casters"] = plant.arrays.subset(keep)
    lo = np.array([float(points[i].min()) for i in range(3)])
    hi = np.array([float(points[i].max()) for i in range(3)])
    centre = 0.5 * (lo + hi)
    up = np.array([1.0, 0.0, 0.0]) if abs(sun_dir[2]) > 0.95 else np.array([0.0, 0.0, 1.0])
    T_base_sun = look_at(centre + sun_dir * _DIST, centre, up=up)
    R, t = T_base_sun[:3, :3], T_base_sun[:3, 3]
    # the map must cover the points' box, seen from the sun
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    extent = float(np.abs((corners - t) @ R[:, :2]).max()) * 1.02 + 0.01
    f = _DIST * (_RES / 2) / extent
    cam = CameraIntrinsics(_RES, _RES, f, f, _RES / 2, _RES / 2)
    zmap, _ = cast(occ.transformed(inv_T(T_base_sun)), cam)
    Rl, tl = R.tolist(), t.tolist()
    d = [points[j] - np.float32(tl[j]) for j in range(3)]
    ps = [Rl[0][i] * d[0] + Rl[1][i] * d[1] + Rl[2][i] * d[2] for i in range(3)]  # sun-camera coordinates
    inv = np.float32(f) / ps[2]
    iu = np.clip((ps[0] * inv + np.float32(_RES / 2)).astype(np.int32), 0, _RES - 1)
    iv = np.clip((ps[1] * inv + np.float32(_RES / 2)).astype(np.int32), 0, _RES - 1)
    # soft test: fully lit when the map is deeper than the point, fading over a second bias
    return np.clip((zmap[iv, iu] - ps[2]) * np.float32(1.0 / _BIAS) + np.float32(2.0), 0.0, 1.0)
