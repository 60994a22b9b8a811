"""Sun shadows from a low-resolution shadow map (a distant, nearly orthographic sun camera)."""

from __future__ import annotations

import numpy as np

from harvest.scene.camera import look_at
from harvest.scene.plant import Plant
from harvest.scene.raycast import cast
from harvest.types import CameraIntrinsics

_RES = 160  # shadow-map pixels per side
_DIST = 40.0  # [m] sun camera distance: the projection is orthographic to ~1e-3
_BIAS = 0.012  # [m] against self-shadowing on the map's ~5-10 mm texels


def sun_visibility(plant: Plant, points: np.ndarray, sun_dir: np.ndarray) -> np.ndarray:
    """(M,) fraction of the sun visible (0 shadowed .. 1 lit) at base-frame ``points`` (3, M).

    Only plant organs cast shadows (the greenhouse boxes do not); the map covers the points
    within 0.6 m of the target row (the row behind is in canopy shade anyway) and everything else counts as lit.
    """
    vis = np.ones(points.shape[1])
    near = np.abs(points[0] - plant.row_x) < 0.6
    if not near.any() or sun_dir[2] <= 0.02:
        return vis
    occ = plant.__dict__.get("_shadow_casters")
    if occ is None:  # organs of the target row only (cached on the plant)
        # only organs that throw a visible shadow on the map's ~5 mm texels: no thin parts
        keep = np.array([p.part in ("stem", "fruit", "leaf", "peduncle") and (p.kind not in ("capsule", "cylinder")
                         or p.size[0] >= 0.0035) for p in plant.scene.primitives])
        keep &= np.abs(plant.arrays.c[:, 0] - plant.row_x) < 0.8
        occ = plant.__dict__["_shadow_casters"] = plant.arrays.subset(keep)
    pts = points[:, near].T.astype(float)
    centre = 0.5 * (pts.min(0) + pts.max(0))
    T_base_sun = look_at(centre + sun_dir * _DIST, centre, up=np.array([1.0, 0.0, 0.0]) if abs(sun_dir[2]) > 0.95
                         else np.array([0.0, 0.0, 1.0]))
    R, t = T_base_sun[:3, :3], T_base_sun[:3, 3]
    ps = (pts - t) @ R  # sun-camera coordinates
    extent = float(np.max(np.abs(ps[:, :2]))) * 1.02 + 0.01
    f = _DIST * (_RES / 2) / extent
    cam = CameraIntrinsics(_RES, _RES, f, f, _RES / 2, _RES / 2)
    T_sun_base = np.eye(4)
    T_sun_base[:3, :3], T_sun_base[:3, 3] = R.T, -R.T @ t
    zmap, _ = cast(occ.transformed(T_sun_base), cam)
    u = ps[:, 0] / ps[:, 2] * f + _RES / 2 - 0.5
    v = ps[:, 1] / ps[:, 2] * f + _RES / 2 - 0.5
    lit = np.zeros(len(ps))
    # 2x2 percentage-closer filtering: soft edges, fewer map artefacts
    for du in (0, 1):
        for dv in (0, 1):
            iu = np.clip(np.floor(u).astype(int) + du, 0, _RES - 1)
            iv = np.clip(np.floor(v).astype(int) + dv, 0, _RES - 1)
            w = (1 - np.abs(u - iu)) * (1 - np.abs(v - iv))
            lit += np.clip(w, 0, 1) * (zmap[iv, iu] >= ps[:, 2] - _BIAS)
    vis[near] = lit
    return vis
