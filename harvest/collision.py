"""The planning collision scene: robot (convex hulls + cutter) against the plant.

Every skeleton becomes inflated primitives in the base frame (``skeleton_primitives``): the
stem as a capsule S1-S2 extended beyond both ends, the peduncle as capsules P3-P4 and P4-P5,
each fruit as a sphere and a thin sub-peduncle capsule up to the rachis. Radii grow by the
safety margin, which is exact for spheres and capsules and lets coal's broad phase (which
ignores per-pair security margins) do the work. Extra exact primitives are inflated the same way
(boxes and cylinders conservatively, ellipsoids per axis). An optional point cloud becomes one
voxel octree, dilated by the margin.

Two pair sets ("modes") share one geometry model:
  - 'transit': every robot link against everything, plus SRDF self-collision;
  - 'approach': the same, except the tool (cutter + fingers) may touch the target bunch's
    peduncle, which is the cutter's final contact with the plant.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import coal
import numpy as np
import pinocchio as pin

from harvest.errors import HarvestError
from harvest.robot import Robot
from harvest.types import FRUIT_NAMES, BunchSkeleton, Primitive

MODES = ("transit", "approach")
SUBPEDUNCLE_RADIUS = 0.0025  # [m]


def segment_pose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(4, 4) pose whose z axis runs from a to b, centred at their midpoint."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    z = b - a
    n = np.linalg.norm(z)
    z = z / n if n > 1e-12 else np.array([0.0, 0.0, 1.0])
    x = np.cross(z, [1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.cross(z, [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    T[:3, 3] = (a + b) / 2
    return T


def _capsule(name: str, a: np.ndarray, b: np.ndarray, r: float, part: str, bunch: int) -> Primitive:
    return Primitive(name, "capsule", segment_pose(a, b), (r, float(np.linalg.norm(np.subtract(b, a)))), part, bunch)


def _sphere(name: str, c: np.ndarray, r: float, part: str, bunch: int) -> Primitive:
    T = np.eye(4)
    T[:3, 3] = c
    return Primitive(name, "sphere", T, (r,), part, bunch)


def closest_on_segment(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ab = b - a
    t = np.clip(np.dot(p - a, ab) / max(np.dot(ab, ab), 1e-12), 0.0, 1.0)
    return a + t * ab


def skeleton_primitives(skel: BunchSkeleton, bunch: int, margin: float, stem_extension: float) -> list[Primitive]:
    """Inflated obstacles of one bunch skeleton (base frame): the stem S1-S2-P3 (P3 lies on the
    stem axis) extended by ``stem_extension`` beyond S1 and below P3, the peduncle P3-P4-P5,
    the fruits and their sub-peduncles."""
    k = {n: np.asarray(v, float) for n, v in skel.keypoints.items()}
    missing = [n for n in ("S1", "S2", "P3", "P4", "P5") if n not in k]
    if missing:
        raise HarvestError(f"skeleton {bunch} lacks keypoints {missing}", field="keypoints")
    out = []
    up = k["S1"] - k["P3"]
    up /= max(np.linalg.norm(up), 1e-9)
    rs = skel.stem_radius + margin
    out.append(_capsule(f"b{bunch}_stem", k["S1"] + up * stem_extension, k["S2"], rs, "stem", bunch))
    out.append(_capsule(f"b{bunch}_stem_low", k["S2"], k["P3"] - up * stem_extension, rs, "stem", bunch))
    r = skel.peduncle_radius + margin
    out.append(_capsule(f"b{bunch}_ped34", k["P3"], k["P4"], r, "peduncle", bunch))
    out.append(_capsule(f"b{bunch}_ped45", k["P4"], k["P5"], r, "peduncle", bunch))
    for f in FRUIT_NAMES:
        if f not in k:
            continue
        rf = float(skel.fruit_radius.get(f, 0.025))
        out.append(_sphere(f"b{bunch}_{f}", k[f], rf + margin, "fruit", bunch))
        # a thin sub-peduncle from the fruit's top to the nearest rachis point
        q = min((closest_on_segment(k[f], k[a], k[b]) for a, b in (("P3", "P4"), ("P4", "P5"))),
                key=lambda p: float(np.linalg.norm(p - k[f])))
        if np.linalg.norm(q - k[f]) > rf:
            top = k[f] + (q - k[f]) / np.linalg.norm(q - k[f]) * rf
            out.append(_capsule(f"b{bunch}_{f}_sub", top, q, SUBPEDUNCLE_RADIUS + margin, "subpeduncle", bunch))
    return out


def stem_links(skeletons: Sequence[BunchSkeleton], margin: float, max_gap: float = 0.4, max_offset: float = 0.05) -> list[Primitive]:
    """Stem capsules joining bunches that share a stem: from one bunch's S1 to the P3 of the
    next one up, when it lies within ``max_gap`` above and ``max_offset`` sideways. Straight
    extensions alone would leave a leaning, bending stem uncovered between bunches."""
    order = sorted(range(len(skeletons)), key=lambda b: float(skeletons[b].keypoints["P3"][2]))
    out = []
    for i in order:
        s1 = np.asarray(skeletons[i].keypoints["S1"], float)
        best, best_d = None, np.inf
        for j in order:
            p3 = np.asarray(skeletons[j].keypoints["P3"], float)
            dz, dxy = p3[2] - s1[2], float(np.linalg.norm(p3[:2] - s1[:2]))
            if j != i and 0 < dz < max_gap and dxy < max_offset and dz < best_d:
                best, best_d = j, dz
        if best is not None:
            r = max(skeletons[i].stem_radius, skeletons[best].stem_radius) + margin
            out.append(_capsule(f"b{i}_stem_to_b{best}", s1, np.asarray(skeletons[best].keypoints["P3"], float), r, "stem", -1))
    return out


def inflate(p: Primitive, margin: float) -> Primitive:
    """Grow a primitive by ``margin`` (conservative for boxes/cylinders, per axis for ellipsoids)."""
    s = p.size
    if p.kind in ("sphere", "capsule"):
        return replace(p, size=(s[0] + margin, *s[1:]))
    if p.kind == "cylinder":
        return replace(p, size=(s[0] + margin, s[1] + 2 * margin))
    if p.kind == "ellipsoid":
        return replace(p, size=tuple(a + margin for a in s))
    if p.kind == "box":
        return replace(p, size=tuple(a + 2 * margin for a in s))
    raise HarvestError(f"unknown primitive kind {p.kind!r}", field="kind")


def bounding_radius(p: Primitive) -> float:
    """Radius of a sphere about the primitive's origin that contains it [m]."""
    s = p.size
    if p.kind == "sphere":
        return s[0]
    if p.kind in ("capsule", "cylinder"):
        return s[0] + s[1] / 2 if p.kind == "capsule" else float(np.hypot(s[0], s[1] / 2))
    if p.kind == "box":
        return float(np.linalg.norm(s)) / 2
    return max(s)


def coal_shape(p: Primitive) -> coal.CollisionGeometry:
    s = p.size
    shapes = {
        "sphere": lambda: coal.Sphere(s[0]),
        "capsule": lambda: coal.Capsule(s[0], s[1]),
        "cylinder": lambda: coal.Cylinder(s[0], s[1]),
        "ellipsoid": lambda: coal.Ellipsoid(s[0], s[1], s[2]),
        "box": lambda: coal.Box(s[0], s[1], s[2]),
    }
    if p.kind not in shapes:
        raise HarvestError(f"unknown primitive kind {p.kind!r} (valid: {', '.join(shapes)})", field="kind")
    return shapes[p.kind]()


def point_octree(points: np.ndarray, voxel: float, margin: float) -> coal.OcTree | None:
    """Voxel octree of a point cloud, dilated by ``margin`` (conservative)."""
    if points is None or len(points) == 0:
        return None
    keys = np.unique(np.floor(points / voxel).astype(np.int64), axis=0)
    k = int(np.ceil(margin / voxel - 1e-9))
    if k > 0:
        r = np.arange(-k, k + 1)
        offsets = np.stack(np.meshgrid(r, r, r, indexing="ij"), -1).reshape(-1, 3)
        keys = np.unique((keys[:, None, :] + offsets[None]).reshape(-1, 3), axis=0)
    return coal.makeOctree((keys + 0.5) * voxel, voxel)


class CollisionScene:
    """Robot + obstacles in one pinocchio GeometryModel, checked with coal's broad phase."""

    def __init__(
        self,
        robot: Robot,
        primitives: Sequence[Primitive],
        target: int = -1,
        octree: coal.OcTree | None = None,
        floor_z: float | None = None,
    ):
        self.robot = robot
        self.primitives = tuple(primitives)
        self.target = target
        gm = robot.collision_model.clone()
        self.n_robot = gm.ngeoms
        obstacle_ids = []
        for p in self.primitives:
            obstacle_ids.append(gm.addGeometryObject(pin.GeometryObject(p.name, 0, 0, pin.SE3(p.T_base_prim), coal_shape(p))))
        if octree is not None:
            obstacle_ids.append(gm.addGeometryObject(pin.GeometryObject("points", 0, 0, pin.SE3.Identity(), octree)))
        floor_id = -1
        if floor_z is not None:
            T = pin.SE3(np.eye(3), np.array([0.0, 0.0, floor_z - 1.0]))
            floor_id = gm.addGeometryObject(pin.GeometryObject("floor", 0, 0, T, coal.Box(20.0, 20.0, 2.0)))
            obstacle_ids.append(floor_id)
        # robot-vs-scene pairs (one boolean map, set in C++); links on the base or the first
        # joint never reach the floor
        pair_map = np.zeros((gm.ngeoms, gm.ngeoms), bool)
        for cp in robot.collision_model.collisionPairs:
            pair_map[min(cp.first, cp.second), max(cp.first, cp.second)] = True
        parents = np.array([gm.geometryObjects[i].parentJoint for i in range(self.n_robot)])
        pair_map[np.flatnonzero(parents > 0)[:, None], np.array(obstacle_ids, int)[None, :]] = True
        if floor_id >= 0:
            pair_map[np.flatnonzero(parents <= 1), floor_id] = False
        gm.setCollisionPairs(pair_map)
        self.geom_model = gm
        self.model = robot.model
        self.data = robot.model.createData()
        tool = set(robot.tool_geometry_ids)
        allowed = {self.n_robot + k for k, p in enumerate(self.primitives) if p.bunch == target and p.part == "peduncle"}
        self._gdata: dict[str, pin.GeometryData] = {}
        self._managers = {}
        for mode in MODES:
            gd = pin.GeometryData(gm)
            if mode == "approach":
                for i in tool:
                    for j in allowed:
                        k = gm.findCollisionPair(pin.CollisionPair(i, j))
                        if k < len(gm.collisionPairs):
                            gd.deactivateCollisionPair(k)
            self._gdata[mode] = gd
            self._managers[mode] = pin.BroadPhaseManager_DynamicAABBTreeCollisionManager(self.model, gm, gd)
        self.n_checks = 0

    def _mode(self, mode: str) -> str:
        if mode not in MODES:
            raise HarvestError(f"unknown collision mode {mode!r} (valid: {', '.join(MODES)})")
        return mode

    def collides(self, q: np.ndarray, mode: str = "transit") -> bool:
        """True if configuration ``q`` touches the (inflated) scene or itself."""
        self.n_checks += 1
        return bool(pin.computeCollisions(self.model, self.data, self._managers[self._mode(mode)], q, True))

    def first_collision(self, qs: np.ndarray, mode: str = "transit") -> int:
        """Index of the first colliding row of ``qs`` (N, nq), or -1 if all are free."""
        manager = self._managers[self._mode(mode)]
        for i, q in enumerate(qs):
            self.n_checks += 1
            if pin.computeCollisions(self.model, self.data, manager, q, True):
                return i
        return -1

    def colliding_pairs(self, q: np.ndarray, mode: str = "transit") -> list[tuple[str, str]]:
        """Names of every colliding pair at ``q`` (slow path, for diagnostics)."""
        gd = self._gdata[self._mode(mode)]
        gm = self.geom_model
        pin.computeCollisions(self.model, self.data, gm, gd, q, False)
        out = []
        for k, cp in enumerate(gm.collisionPairs):
            if gd.activeCollisionPairs[k] and gd.collisionResults[k].isCollision():
                out.append((gm.geometryObjects[cp.first].name, gm.geometryObjects[cp.second].name))
        return out

    def min_distance(self, q: np.ndarray, mode: str = "transit") -> tuple[float, tuple[str, str]]:
        """Smallest signed distance [m] over active pairs at ``q`` (to inflated obstacles)."""
        gd = self._gdata[self._mode(mode)]
        gm = self.geom_model
        pin.computeDistances(self.model, self.data, gm, gd, q)
        best, names = np.inf, ("", "")
        for k, cp in enumerate(gm.collisionPairs):
            if gd.activeCollisionPairs[k]:
                d = gd.distanceResults[k].min_distance
                if d < best:
                    best, names = d, (gm.geometryObjects[cp.first].name, gm.geometryObjects[cp.second].name)
        return float(best), names


def build_scene(
    robot: Robot,
    skeletons: Sequence[BunchSkeleton],
    target: int,
    margin: float,
    stem_extension: float = 0.2,
    obstacles: Sequence[Primitive] = (),
    points: np.ndarray | None = None,
    voxel: float = 0.02,
    floor_z: float | None = None,
    workspace_radius: float = np.inf,
) -> CollisionScene:
    """The planning scene: all skeletons and extra primitives inflated by ``margin``, plus the
    (already filtered) point cloud as a dilated voxel octree. Primitives and points farther
    than ``workspace_radius`` [m] from the base origin (beyond any link's reach) are dropped."""
    prims: list[Primitive] = []
    for b, skel in enumerate(skeletons):
        prims += skeleton_primitives(skel, b, margin, stem_extension)
    prims += stem_links(skeletons, margin)
    prims += [inflate(p, margin) for p in obstacles]
    prims = [p for p in prims if np.linalg.norm(p.T_base_prim[:3, 3]) - bounding_radius(p) < workspace_radius]
    if points is not None:
        points = np.asarray(points, float).reshape(-1, 3)
        points = points[np.linalg.norm(points, axis=1) < workspace_radius + voxel]
    octree = point_octree(points, voxel, margin) if points is not None else None
    return CollisionScene(robot, prims, target, octree, floor_z)
