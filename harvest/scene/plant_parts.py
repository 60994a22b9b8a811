"""Builders for the organs of a procedural tomato plant (stem, peduncle, fruits, leaves).

A :class:`SceneBuilder` collects :class:`harvest.types.Primitive` objects (base frame) together
with their albedo (linear RGB), so the renderer can colour them without a material table.
"""

from __future__ import annotations

import math

import numpy as np

from harvest.geometry import make_T
from harvest.scene.plant_config import PlantConfig
from harvest.types import Primitive

# linear-RGB albedos of the organs
GREEN_STEM = np.array([0.16, 0.30, 0.07])
GREEN_LEAF = np.array([0.07, 0.20, 0.035])
GREEN_CALYX = np.array([0.10, 0.26, 0.05])
TWINE = np.array([0.55, 0.52, 0.42])
_RIPENESS_KEYS = np.array([0.0, 0.35, 0.6, 0.8, 1.0])
_RIPENESS_RGB = np.array([
    [0.20, 0.42, 0.08],   # mature green
    [0.45, 0.48, 0.08],   # breaker / turning
    [0.72, 0.32, 0.04],   # orange
    [0.66, 0.12, 0.03],   # light red
    [0.50, 0.04, 0.02],   # red
])


def ripeness_colour(r: float) -> np.ndarray:
    """Linear-RGB fruit albedo for ripeness ``r`` (0 green .. 1 red)."""
    r = min(max(float(r), 0.0), 1.0)
    return np.array([np.interp(r, _RIPENESS_KEYS, _RIPENESS_RGB[:, i]) for i in range(3)])


def cross(a, b) -> np.ndarray:
    """Cross product of two 3-vectors (np.cross costs ~10x more for one pair)."""
    a0, a1, a2 = float(a[0]), float(a[1]), float(a[2])
    b0, b1, b2 = float(b[0]), float(b[1]), float(b[2])
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


def norm(v) -> float:
    return math.sqrt(float(v[0]) ** 2 + float(v[1]) ** 2 + float(v[2]) ** 2)


def rotation_z_to(axis) -> np.ndarray:
    """A rotation whose z column is the unit vector along ``axis`` (x column arbitrary but stable),
    without numpy overhead."""
    n = norm(axis)
    z = np.asarray(axis, dtype=float) / n
    ref = (1.0, 0.0, 0.0) if abs(z[0]) < 0.9 else (0.0, 1.0, 0.0)
    x = cross(ref, z)
    x /= norm(x)
    return np.array([x, cross(z, x), z]).T


def bezier(p0: np.ndarray, p1: np.ndarray, p2: np.ndarray, n: int) -> np.ndarray:
    """(n, 3) points of the quadratic Bezier curve p0 -> p2 with control point p1."""
    s = np.linspace(0.0, 1.0, n)[:, None]
    return (1 - s) ** 2 * p0 + 2 * (1 - s) * s * p1 + s**2 * p2


def frame_from_axes(z: np.ndarray, x_hint: np.ndarray) -> np.ndarray:
    """Rotation with z column ``z`` and x column as close as possible to ``x_hint``."""
    z = z / norm(z)
    x = x_hint - (x_hint @ z) * z
    nx = norm(x)
    if nx < 1e-9:
        return rotation_z_to(z)
    x = x / nx
    return np.array([x, cross(z, x), z]).T


class SceneBuilder:
    """Accumulates primitives and their albedos."""

    def __init__(self) -> None:
        self.prims: list[Primitive] = []
        self.albedo: list[np.ndarray] = []

    def add(self, prim: Primitive, colour: np.ndarray) -> int:
        self.prims.append(prim)
        self.albedo.append(np.asarray(colour, dtype=float))
        return len(self.prims) - 1

    # 8 parameters: one primitive's geometry and material
    def capsule(self, name: str, a, b, r: float, part: str, colour, bunch: int = -1, plant: int = 0) -> int:
        a, b = np.asarray(a, float), np.asarray(b, float)
        d = b - a
        length = norm(d)
        R = rotation_z_to(d) if length > 1e-9 else np.eye(3)
        prim = Primitive(name, "capsule", make_T(R, (a + b) / 2), (float(r), max(length, 1e-5)), part, bunch, plant)
        return self.add(prim, colour)

    def chain(self, name: str, pts: np.ndarray, r: float, part: str, colour, bunch: int = -1, plant: int = 0) -> list[int]:
        """Capsules along a polyline: a smooth tube, since consecutive capsules share end spheres."""
        return [self.capsule(f"{name}{i}", pts[i], pts[i + 1], r, part, colour, bunch, plant) for i in range(len(pts) - 1)]

    # 8 parameters: one primitive's geometry and material
    def ellipsoid(self, name: str, c, R, axes, part: str, colour, bunch: int = -1, plant: int = 0) -> int:
        prim = Primitive(name, "ellipsoid", make_T(R, np.asarray(c, float)), tuple(float(a) for a in axes), part, bunch, plant)
        return self.add(prim, colour)

    def sphere(self, name: str, c, r: float, part: str, colour, bunch: int = -1, plant: int = 0) -> int:
        return self.add(Primitive(name, "sphere", make_T(t=np.asarray(c, float)), (float(r),), part, bunch, plant), colour)

    def box(self, name: str, c, R, size, part: str, colour, plant: int = 0) -> int:
        prim = Primitive(name, "box", make_T(R, np.asarray(c, float)), tuple(float(s) for s in size), part, -1, plant)
        return self.add(prim, colour)

    def cylinder(self, name: str, a, b, r: float, part: str, colour, plant: int = 0) -> int:
        a, b = np.asarray(a, float), np.asarray(b, float)
        d = b - a
        prim = Primitive(name, "cylinder", make_T(rotation_z_to(d), (a + b) / 2), (float(r), norm(d)),
                         part, -1, plant)
        return self.add(prim, colour)


def jitter_colour(rng: np.random.Generator, colour: np.ndarray, amount: float) -> np.ndarray:
    """Multiplicative brightness and per-channel jitter (keeps it a plausible colour)."""
    gain = 1.0 + amount * rng.uniform(-1.0, 1.0)
    tint = 1.0 + 0.5 * amount * rng.uniform(-1.0, 1.0, 3)
    return np.minimum(np.maximum(colour * gain * tint, 0.0), 1.0)


# 12 parameters: one leaf's shape, pose and material, each drawn by the generator
def add_leaf(sb: SceneBuilder, rng: np.random.Generator, origin: np.ndarray, azimuth: float, length: float,
             n_leaflets: int, leaflet_len: tuple[float, float], plant: int, name: str,
             petiole_r: float = 0.0025, n_rachis: int = 5, rachis: bool = True) -> None:
    """A compound leaf: a drooping rachis with pairs of flat leaflets and a terminal leaflet."""
    h = np.array([np.cos(azimuth), np.sin(azimuth), 0.0])
    rise = np.deg2rad(rng.uniform(15, 45))
    tip_drop = rng.uniform(0.25, 0.7) * length
    p0 = origin
    p2 = origin + length * 0.9 * h + np.array([0, 0, length * np.sin(rise) * 0.5 - tip_drop])
    p1 = origin + length * 0.5 * (np.cos(rise) * h) + np.array([0, 0, length * np.sin(rise)])
    pts = bezier(p0, p1, p2, n_rachis)
    colour = jitter_colour(rng, GREEN_LEAF, 0.25)
    if rachis:  # (far leaves skip it: 1-2 px wide there, and it costs a ray-cast item per segment)
        sb.chain(f"{name}/rachis", pts, petiole_r, "leaf", colour * 1.3, plant=plant)
    dense = bezier(p0, p1, p2, 40)
    pairs = max(1, (n_leaflets - 1) // 2)
    for j in range(pairs * 2 + 1):
        if j < pairs * 2:
            s = 0.3 + 0.6 * (j // 2) / max(pairs - 1, 1) + rng.uniform(-0.03, 0.03)
            side = 1.0 if j % 2 == 0 else -1.0
        else:
            s, side = 1.0, 0.0
        i = min(max(round(s * 39), 1), 39)
        base, tan = dense[i], dense[i] - dense[i - 1]
        tan /= norm(tan)
        lat = cross((0.0, 0.0, 1.0), tan)
        lat /= max(norm(lat), 1e-9)
        L = rng.uniform(*leaflet_len) * (0.7 if side == 0.0 else 1.0)
        ang = np.deg2rad(rng.uniform(35, 70))
        axis = tan if side == 0.0 else np.cos(ang) * tan + side * np.sin(ang) * lat
        axis = axis + np.array([0, 0, -rng.uniform(0.0, 0.5)])  # leaflets droop
        axis /= norm(axis)
        normal = np.array([0.0, 0.0, 1.0]) + rng.normal(0, 0.35, 3)
        normal -= (normal @ axis) * axis
        normal /= norm(normal)
        R = np.array([axis, cross(normal, axis), normal]).T
        c = base + axis * L / 2
        sb.ellipsoid(f"{name}/leaflet{j}", c, R, (L / 2, L * rng.uniform(0.2, 0.3), 0.0008), "leaf",
                     jitter_colour(rng, colour, 0.12), plant=plant)


class Stem:
    """A leaning, slowly bending stem; dense samples give arc-length lookups."""

    def __init__(self, rng: np.random.Generator, cfg: PlantConfig, x: float, y: float, z_ref: float):
        lean = np.deg2rad(rng.uniform(*cfg.stem_lean_deg))
        th = rng.uniform(-np.pi, np.pi)
        self.lean = np.tan(lean) * np.array([np.cos(th), np.sin(th)])
        self.amp = rng.uniform(*cfg.stem_bend)
        b = rng.uniform(-np.pi, np.pi)
        self.bend_dir = np.array([np.cos(b), np.sin(b)])
        self.wave = rng.uniform(0.6, 1.4)
        self.phase = rng.uniform(0, 2 * np.pi)
        self.x, self.y, self.z_ref = x, y, z_ref
        self.radius = rng.uniform(*cfg.stem_radius)
        self.z = np.arange(cfg.stem_z[0], cfg.stem_z[1] + 1e-9, 0.002)
        self.pts = self.at(self.z)
        self.arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(self.pts, axis=0), axis=1))])

    def at(self, z: np.ndarray | float) -> np.ndarray:
        z = np.atleast_1d(np.asarray(z, float))
        dz = z - self.z_ref
        w = self.amp * (np.sin(2 * np.pi * dz / self.wave + self.phase) - np.sin(self.phase))
        xy = np.array([self.x, self.y]) + dz[:, None] * self.lean + w[:, None] * self.bend_dir
        return np.column_stack([xy, z])

    def above(self, z: float, arc_offset: float) -> np.ndarray:
        """The stem point ``arc_offset`` [m] along the stem above height ``z``."""
        a = np.interp(z, self.z, self.arc) + arc_offset
        return self.at(np.interp(a, self.arc, self.z))[0]

    def on_chain(self, x: np.ndarray, step: float) -> np.ndarray:
        """The point nearest ``x`` (3,) on the capsule chain ``segments(step)`` that models the
        stem: keypoints sit on the modelled axis, not the smooth curve (a bent stem's chords
        are up to a few mm off it)."""
        pts = self.segments(step)
        a, d = pts[:-1], np.diff(pts, axis=0)
        t = np.clip(((x - a) * d).sum(1) / np.maximum((d * d).sum(1), 1e-12), 0, 1)
        q = a + t[:, None] * d
        return q[int(np.argmin(np.linalg.norm(q - x, axis=1)))]

    def segments(self, step: float) -> np.ndarray:
        zs = np.linspace(self.z[0], self.z[-1], max(2, int(np.ceil((self.z[-1] - self.z[0]) / step)) + 1))
        return self.at(zs)


def segment_push(p: np.ndarray, a: np.ndarray, b: np.ndarray, clear: np.ndarray) -> np.ndarray:
    """Displacement (n, 3) moving points p (n, 3) out of capsules a-b (m, 3) by clearance (n, m)."""
    ab = b - a
    t = np.clip(np.einsum("nmk,mk->nm", p[:, None] - a[None], ab) / np.maximum((ab * ab).sum(1), 1e-12), 0, 1)
    q = a[None] + t[..., None] * ab[None]
    d = p[:, None] - q
    dist = np.linalg.norm(d, axis=2)
    pen = np.clip(clear - dist, 0, None)
    return (d / np.maximum(dist, 1e-9)[..., None] * pen[..., None]).sum(1)
