"""Convex hulls of the robots' link meshes, shipped precomputed (``convex_hulls.npz``).

coal here lacks qhull, and scipy's ``ConvexHull`` costs a ~0.4 s import on every ``harvest
plan``: the hulls of the meshes that ``robots/*.yaml`` name are computed once with scipy and
looked up by the sha1 of the mesh's vertices; any other mesh (another robot, another
example-robot-data version) falls back to scipy. Regenerate after such a change:

    python -m harvest.motion.robot --write-hulls
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

HULLS_FILE = Path(__file__).with_name("convex_hulls.npz")


def vertices_key(vertices: np.ndarray) -> str:
    return hashlib.sha1(np.ascontiguousarray(vertices, dtype=np.float64).tobytes()).hexdigest()


@functools.cache
def _shipped() -> dict[str, tuple[np.ndarray, np.ndarray]]:
    if not HULLS_FILE.exists():
        return {}
    with np.load(HULLS_FILE) as z:
        return {k[:-2]: (z[k], z[k[:-2] + ".s"]) for k in z.files if k.endswith(".v")}


def scipy_hull(vertices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    from scipy.spatial import ConvexHull

    hull = ConvexHull(vertices)
    return hull.vertices.astype(np.int64), hull.simplices.astype(np.int64)


_RECORDING: list[np.ndarray] | None = None
"""Inside :func:`recorded_meshes`: every mesh asked for, else None (nothing is kept)."""


@contextlib.contextmanager
def recorded_meshes() -> Iterator[list[np.ndarray]]:
    """The (N, 3) vertices of every mesh :func:`convex_hull` is asked for inside the block
    (what ``harvest.motion.robot.write_convex_hulls`` ships)."""
    global _RECORDING
    _RECORDING = []
    try:
        yield _RECORDING
    finally:
        _RECORDING = None


def convex_hull(vertices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(hull vertex indices (K,), triangles (T, 3) as indices into ``vertices``) of a mesh's
    (N, 3) vertices: scipy's ``ConvexHull`` ``vertices`` and ``simplices``."""
    v = np.asarray(vertices, dtype=np.float64)
    if _RECORDING is not None:
        _RECORDING.append(v)
    return _shipped().get(vertices_key(v)) or scipy_hull(v)


def write(meshes: list[np.ndarray]) -> None:
    """Ship scipy's hulls of ``meshes`` (N_i, 3) in ``convex_hulls.npz``."""
    arrays: dict[str, Any] = {}
    for v in meshes:
        key = vertices_key(v)
        arrays[key + ".v"], arrays[key + ".s"] = scipy_hull(v)
    np.savez_compressed(HULLS_FILE, **arrays)
