"""Small geometric helpers shared by stages: rigid transforms and primitive builders."""

from __future__ import annotations

import numpy as np

from harvest.types import Primitive


def make_T(R: np.ndarray | None = None, t: np.ndarray | None = None) -> np.ndarray:
    """4x4 transform from a rotation (3, 3) and a translation (3,) [m]."""
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    if t is not None:
        T[:3, 3] = t
    return T


def inv_T(T: np.ndarray) -> np.ndarray:
    R, t = T[:3, :3], T[:3, 3]
    return make_T(R.T, -R.T @ t)


def rotation_z_to(axis: np.ndarray) -> np.ndarray:
    """A rotation whose z column is the unit vector ``axis`` (the x column is arbitrary but stable)."""
    z = np.asarray(axis, dtype=float)
    z = z / np.linalg.norm(z)
    ref = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(ref, z)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z], axis=1)


def capsule_between(name: str, a: np.ndarray, b: np.ndarray, radius: float, part: str, bunch: int = -1) -> Primitive:
    """A capsule whose cylinder axis runs from a to b (base frame) [m]."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    d = b - a
    length = float(np.linalg.norm(d))
    R = rotation_z_to(d) if length > 1e-9 else np.eye(3)
    return Primitive(name, "capsule", make_T(R, (a + b) / 2), (float(radius), max(length, 1e-6)), part, bunch)


def sphere_at(name: str, c: np.ndarray, radius: float, part: str, bunch: int = -1) -> Primitive:
    return Primitive(name, "sphere", make_T(t=np.asarray(c, dtype=float)), (float(radius),), part, bunch)


def voxel_downsample(points: np.ndarray, voxel: float) -> np.ndarray:
    """One point (the centroid) per occupied voxel of side ``voxel`` [m]; deterministic order."""
    if len(points) == 0:
        return points.reshape(0, 3)
    keys = np.floor(points / voxel).astype(np.int64)
    _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    sums = np.zeros((len(counts), 3))
    np.add.at(sums, inverse.ravel(), points)
    return sums / counts[:, None]
