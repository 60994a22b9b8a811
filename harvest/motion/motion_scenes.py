"""Seeded plant scenes for the motion tests and benchmark.

``motion_scene(seed)`` uses the synthetic-plant generator (harvest.scene.plant) when it is
importable and falls back to ``simple_plant``: a self-contained row of vertical stems in front
of the robot with bunches whose exact geometry (slightly curved stem pieces as cylinders,
oblate ellipsoid fruits, calyx spheres, sub-peduncles, a few leaves as boxes) differs from the
skeleton capsules, as real ground truth would.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from harvest.motion.collision import segment_pose
from harvest.types import FRUIT_NAMES, BunchSkeleton, Primitive, SceneGeometry

BUNCH_PARTS = ("peduncle", "subpeduncle", "fruit", "calyx")


class MotionScene(NamedTuple):
    skeletons: tuple[BunchSkeleton, ...]
    """Ground-truth skeletons, base frame."""
    scene: SceneGeometry
    """Exact geometry, base frame."""
    source: str
    """'generator' or 'simple'."""
    targets: tuple[int, ...] = ()
    """Skeleton indices on the target plant (the pickable ones)."""

    def obstacles(self) -> tuple[Primitive, ...]:
        """The exact primitives no skeleton describes (stems, leaves, wires, background): what
        a perception stage would hand over as extra obstacles or points."""
        return tuple(p for p in self.scene.primitives if p.part not in BUNCH_PARTS)


def _cyl(name: str, a: np.ndarray, b: np.ndarray, r: float, part: str, bunch: int, plant: int = 0) -> Primitive:
    return Primitive(name, "cylinder", segment_pose(a, b), (r, float(np.linalg.norm(b - a))), part, bunch, plant)


def _at(c: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = c
    return T


def simple_plant(seed: int, n_bunches: int | None = None) -> MotionScene:
    """A seeded plant ~0.55-0.75 m in front of the robot (+x), z up, bunches at z 0.2-0.7 m."""
    rng = np.random.default_rng(seed)
    x0, y0 = rng.uniform(0.55, 0.75), rng.uniform(-0.2, 0.2)
    stem_r = rng.uniform(0.004, 0.008)
    prims: list[Primitive] = []
    # a slightly curved stem from the floor up to 1.1 m, in 10 cm pieces
    zs = np.arange(-0.3, 1.11, 0.1)
    bend = rng.normal(0, 0.01, size=(len(zs), 2)).cumsum(0) * 0.5
    stem = np.column_stack([x0 + bend[:, 0], y0 + bend[:, 1], zs])
    for i in range(len(zs) - 1):
        prims.append(_cyl(f"stem{i}", stem[i], stem[i + 1], stem_r, "stem", -1))

    def stem_at(z: float) -> np.ndarray:
        return np.array([np.interp(z, zs, stem[:, 0]), np.interp(z, zs, stem[:, 1]), z])

    n = int(n_bunches if n_bunches is not None else rng.integers(1, 4))
    heights = np.sort(rng.uniform(0.2, 0.7, size=n))
    for k in range(1, n):  # keep bunches >= 12 cm apart along the stem
        heights[k] = max(heights[k], heights[k - 1] + 0.12)
    skels = []
    for b, zj in enumerate(heights):
        p3 = stem_at(zj)
        az = rng.uniform(-np.pi, np.pi)  # bunch pose: left, right, front, back and between
        out = np.array([np.cos(az), np.sin(az), 0.0])
        p4 = p3 + out * rng.uniform(0.04, 0.06) + np.array([0, 0, rng.uniform(-0.005, 0.02)])
        turn = az + rng.uniform(-0.6, 0.6)
        p5 = p4 + np.array([np.cos(turn), np.sin(turn), 0.0]) * rng.uniform(0.06, 0.10) + [0, 0, -rng.uniform(0.02, 0.05)]
        s2, s1 = stem_at(zj + 0.03), stem_at(zj + 0.09)
        kp = {"S1": s1, "S2": s2, "P3": p3, "P4": p4, "P5": p5}
        radii = {}
        n_fruit = int(rng.integers(4, 7))
        present = [f for i, f in enumerate(FRUIT_NAMES[:n_fruit]) if not (i > 0 and rng.random() < 0.12)]
        for i, f in enumerate(present):
            s = (i + 0.5) / len(present)
            on = p4 + s * (p5 - p4)
            r = rng.uniform(0.015, 0.03)
            side = np.cross(p5 - p4, [0, 0, 1.0])
            side /= np.linalg.norm(side)
            c = on + side * rng.uniform(-1, 1) * r * 0.8 + np.array([0, 0, -(r + rng.uniform(0.008, 0.02))])
            kp[f], radii[f] = c, r
            T = _at(c)
            prims.append(Primitive(f"b{b}_{f}", "ellipsoid", T, (r, r, 0.85 * r), "fruit", b))
            prims.append(Primitive(f"b{b}_{f}_calyx", "sphere", _at(c + [0, 0, 0.85 * r]), (0.006,), "calyx", b))
            prims.append(_cyl(f"b{b}_{f}_sub", c + [0, 0, 0.85 * r], on, 0.0015, "subpeduncle", b))
        ped_r = rng.uniform(0.003, 0.0045)
        # the true peduncle bows a little between the keypoints
        mid = (p3 + p4) / 2 + rng.normal(0, 0.002, 3)
        for i, (a, c) in enumerate(((p3, mid), (mid, p4), (p4, p5))):
            prims.append(_cyl(f"b{b}_ped{i}", a, c, ped_r, "peduncle", b))
        skels.append(BunchSkeleton(kp, radii, stem_radius=stem_r, peduncle_radius=ped_r))
    # leaves: thin boxes on the far side of the stem, away from the bunches
    for i in range(int(rng.integers(1, 4))):
        c = stem_at(rng.uniform(0.1, 0.9)) + [rng.uniform(0.08, 0.15), rng.uniform(-0.15, 0.15), 0]
        T = _at(c)
        prims.append(Primitive(f"leaf{i}", "box", T, (0.06, 0.12, 0.003), "leaf", -1))
    return MotionScene(tuple(skels), SceneGeometry(tuple(prims)), "simple", tuple(range(len(skels))))


def surface_points(prims: tuple[Primitive, ...] | list[Primitive], spacing: float, rng: np.random.Generator) -> np.ndarray:
    """Random points on the primitives' surfaces, about one per ``spacing``^2 [m^2] (base frame):
    a stand-in for the depth points of things perception does not name."""
    out = []
    for p in prims:
        T, s = p.T_base_prim, p.size
        if p.kind in ("sphere", "ellipsoid"):
            axes = np.array([s[0]] * 3 if p.kind == "sphere" else s)
            area = 4 * np.pi * (np.prod(axes) ** (2 / 3))
            u = rng.normal(size=(max(1, int(area / spacing**2)), 3))
            local = u / np.linalg.norm(u, axis=1, keepdims=True) * axes
        elif p.kind in ("capsule", "cylinder"):
            r, length = s
            n = max(1, int(2 * np.pi * r * (length + 2 * r) / spacing**2))
            th, z = rng.uniform(0, 2 * np.pi, n), rng.uniform(-length / 2, length / 2, n)
            local = np.column_stack([r * np.cos(th), r * np.sin(th), z])
        else:  # box faces
            h = np.asarray(s) / 2
            n = max(1, int(2 * (s[0] * s[1] + s[1] * s[2] + s[0] * s[2]) / spacing**2))
            local = rng.uniform(-h, h, (n, 3))
            face = rng.integers(0, 3, n)
            local[np.arange(n), face] = np.sign(rng.uniform(-1, 1, n)) * h[face]
        out.append(local @ T[:3, :3].T + T[:3, 3])
    return np.concatenate(out) if out else np.zeros((0, 3))


def motion_scene(seed: int) -> MotionScene:
    """The plant generator's scene if available, else ``simple_plant(seed)``."""
    try:
        from harvest.scene.plant import generate_plant
    except ImportError:
        return simple_plant(seed)
    plant = generate_plant(seed)
    targets = tuple(i for i, b in enumerate(plant.bunches) if b.plant == 0)
    return MotionScene(tuple(plant.skeletons()), plant.scene, "generator", targets)
