"""Register a depth image to the colour camera: a vectorised z-buffer reprojection.

Each depth pixel is a small square patch at its depth. The patch is moved into the colour
camera (``T_color_depth``), projected, and written into every colour pixel whose centre it
covers; where several patches land on one colour pixel the nearest depth wins (a z-buffer).
This is what ``rs.align(rs.stream.color)`` does, in numpy.

Pixel convention as in :mod:`harvest.types`: pixel ``i`` covers ``[i, i + 1)`` and its centre
is at ``i + 0.5``.
"""

from __future__ import annotations

import numpy as np

from harvest.types import CameraIntrinsics

MAX_FOOTPRINT = 8
"""Largest patch [colour px] one depth pixel may fill (more means a projection glitch)."""


def _corners(depth_cam: CameraIntrinsics, valid: np.ndarray, z: np.ndarray):
    """Camera-frame points of the centre and the two opposite corners of each valid pixel."""
    v, u = np.nonzero(valid)
    pts = []
    for du in (0.5, 0.0, 1.0):  # centre, top-left corner, bottom-right corner
        uv = np.stack([u + du, v + du], -1).astype(np.float64)
        pts.append(depth_cam.deproject(uv, z))
    return pts


def register_depth(
    depth: np.ndarray,
    depth_cam: CameraIntrinsics,
    color_cam: CameraIntrinsics,
    T_color_depth: np.ndarray,
) -> np.ndarray:
    """Depth seen by the depth camera -> depth along the colour camera's z, on its pixel grid.

    Args:
        depth: (Hd, Wd) depth along the depth camera's z [m]; 0 (or NaN) = no data.
        depth_cam: intrinsics of ``depth`` (its width/height must match the array).
        color_cam: intrinsics of the colour camera; the result has its size.
        T_color_depth: (4, 4) maps depth-camera coordinates to colour-camera coordinates [m].

    Returns:
        (Hc, Wc) float64 depth along the colour camera's z [m]; 0 where no depth pixel landed.
    """
    d = np.nan_to_num(np.asarray(depth, dtype=np.float64), nan=0.0, posinf=0.0, neginf=0.0)
    if d.shape != (depth_cam.height, depth_cam.width):
        raise ValueError(f"depth is {d.shape[1]}x{d.shape[0]} but its intrinsics say {depth_cam.width}x{depth_cam.height}")
    T = np.asarray(T_color_depth, dtype=np.float64)
    Hc, Wc = color_cam.height, color_cam.width
    valid = d > 0
    z = d[valid]
    centre, lo, hi = (p @ T[:3, :3].T + T[:3, 3] for p in _corners(depth_cam, valid, z))
    zc = centre[:, 2]
    front = (zc > 0) & (lo[:, 2] > 0) & (hi[:, 2] > 0)
    centre, lo, hi, zc = centre[front], lo[front], hi[front], zc[front]
    uc, u0, u1 = (color_cam.project(p) for p in (centre, lo, hi))
    # colour pixels whose centre lies inside the patch; always at least the one under its centre
    pc = np.floor(uc).astype(np.int64)
    a = np.ceil(np.minimum(u0, u1) - 0.5).astype(np.int64)
    b = np.ceil(np.maximum(u0, u1) - 0.5).astype(np.int64) - 1
    a = np.minimum(a, pc)
    b = np.maximum(b, pc)
    size = np.minimum(b - a + 1, MAX_FOOTPRINT)
    out_idx, out_z = [], []
    for dy in range(int(size[:, 1].max(initial=0))):
        for dx in range(int(size[:, 0].max(initial=0))):
            m = (dx < size[:, 0]) & (dy < size[:, 1])
            x, y = a[m, 0] + dx, a[m, 1] + dy
            inside = (x >= 0) & (x < Wc) & (y >= 0) & (y < Hc)
            out_idx.append(y[inside] * Wc + x[inside])
            out_z.append(zc[m][inside])
    out = np.zeros(Hc * Wc, dtype=np.float64)
    if out_idx:
        idx, zz = np.concatenate(out_idx), np.concatenate(out_z)
        order = np.lexsort((zz, idx))  # by pixel, then nearest first
        idx, zz = idx[order], zz[order]
        first = np.ones(len(idx), dtype=bool)
        first[1:] = idx[1:] != idx[:-1]
        out[idx[first]] = zz[first]
    return out.reshape(Hc, Wc)
