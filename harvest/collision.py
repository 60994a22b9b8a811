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
SUBPEDUNCLE_REACH = 0.025  # [m] longest stalk the skeleton may hide (beyond the fruit radius)
FAN_STEP = 0.006  # [m] spacing of the stalk-cover capsules along the rachis
RACHIS_BOW = 0.005  # [m] how far the real rachis may bow off the straight P4-P5 line


def _rachis_points_within(k: dict[str, np.ndarray], c: np.ndarray, reach: float) -> list[np.ndarray]:
    """Points every FAN_STEP along P3-P4-P5 that lie within ``reach`` of ``c`` (at least the
    nearest one)."""
    pts = []
    for a, b in ((k["P3"], k["P4"]), (k["P4"], k["P5"])):
        n = max(1, int(np.ceil(np.linalg.norm(b - a) / FAN_STEP)))
        pts.append(a + np.linspace(0.0, 1.0, n + 1)[:, None] * (b - a))
    allp = np.unique(np.concatenate(pts), axis=0)
    d = np.linalg.norm(allp - c, axis=1)
    near = allp[d <= reach]
    return list(near) if len(near) else [allp[int(np.argmin(d))]]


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


def skeleton_primitives(
    skel: BunchSkeleton, bunch: int, margin: float, stem_extension: float, fruit_margin: float | None = None
) -> list[Primitive]:
    """Inflated obstacles of one bunch skeleton (base frame): the stem S1-S2-P3 (P3 lies on the
    stem axis) extended by ``stem_extension`` beyond S1 and below P3, the peduncle P3-P4-P5,
    the fruits (spheres of the given radius: they contain the oblate fruit) and their
    sub-peduncles. ``fruit_margin`` (default ``margin``) inflates the fruits and sub-peduncles."""
    fm = margin if fruit_margin is None else fruit_margin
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
        out.append(_sphere(f"b{bunch}_{f}", k[f], rf + fm, "fruit", bunch))
        # the fruit's stalk: it leaves the rachis somewhere within reach (stalk length + the
        # fruit's polar radius) and may hang at a slant, so cover every attachment point
        # that could be with a fan of capsules, one every ``FAN_STEP`` along the rachis
        for q in _rachis_points_within(k, k[f], rf + SUBPEDUNCLE_REACH):
            r_fan = FAN_STEP / 2 + RACHIS_BOW + SUBPEDUNCLE_RADIUS + fm
            out.append(_capsule(f"b{bunch}_{f}_sub{len(out)}", k[f], q, r_fan, "subpeduncle", bunch))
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
    """Robot + obstacles, checked as two coal broad-phase trees (robot vs static scene) plus
    the robot's SRDF self-collision pairs.

    Per check: forward kinematics, the robot's geometry placements, a refit of the small robot
    tree, then one tree-vs-tree query; the static scene tree is built once. (Pinocchio's
    BroadPhaseManager over robot + scene re-fits every static obstacle on each check, which
    costs ~250 us with 300 obstacles against ~15 us here.) Links on the base joint are skipped:
    they never move.
    """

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
        self._octree, self._floor_z = octree, floor_z
        self.model, self.data = robot.model, robot.model.createData()
        gm = robot.collision_model
        self._gd = pin.GeometryData(gm)
        self._self_manager = pin.BroadPhaseManager_DynamicAABBTreeCollisionManager(self.model, gm, self._gd)
        live = self._self_manager.getCollisionObjects()  # updated in place by the manager
        tool = set(robot.tool_geometry_ids)
        self._movers = coal.DynamicAABBTreeCollisionManager()
        self._arm = coal.DynamicAABBTreeCollisionManager()
        for i in range(gm.ngeoms):
            if gm.geometryObjects[i].parentJoint == 0:
                continue
            self._movers.registerObject(live[i])
            if i not in tool:
                self._arm.registerObject(live[i])
        self._live = live  # keep the objects alive with the managers
        # static trees: everything; everything but the target's peduncle; only that peduncle
        self._objects = []
        trees = {"all": coal.DynamicAABBTreeCollisionManager(), "soft": coal.DynamicAABBTreeCollisionManager(),
                 "target": coal.DynamicAABBTreeCollisionManager()}
        for p in self.primitives:
            o = coal.CollisionObject(coal_shape(p), coal.Transform3s(p.T_base_prim[:3, :3], p.T_base_prim[:3, 3]))
            self._objects.append(o)
            trees["all"].registerObject(o)
            trees["target" if (p.bunch == target and p.part == "peduncle") else "soft"].registerObject(o)
        extra = []
        if octree is not None:
            extra.append(coal.CollisionObject(octree, coal.Transform3s()))
        if floor_z is not None:
            extra.append(coal.CollisionObject(coal.Box(20.0, 20.0, 2.0), coal.Transform3s(np.eye(3), np.array([0.0, 0.0, floor_z - 1.0]))))
        for o in extra:
            self._objects.append(o)
            trees["all"].registerObject(o)
            trees["soft"].registerObject(o)
        for t in trees.values():
            t.setup()
        self._trees = trees
        self._cb = coal.CollisionCallBackDefault()
        self.n_checks = 0
        self._pin_scene: tuple[pin.GeometryModel, dict[str, pin.GeometryData]] | None = None

    def _mode(self, mode: str) -> str:
        if mode not in MODES:
            raise HarvestError(f"unknown collision mode {mode!r} (valid: {', '.join(MODES)})")
        return mode

    def _hit(self, tree: coal.DynamicAABBTreeCollisionManager, robot_tree: coal.DynamicAABBTreeCollisionManager) -> bool:
        cb = self._cb
        cb.data.result.clear()
        cb.data.done = False
        tree.collide(robot_tree, cb)
        return cb.data.result.isCollision()

    def collides(self, q: np.ndarray, mode: str = "transit") -> bool:
        """True if configuration ``q`` touches the (inflated) scene or itself."""
        self.n_checks += 1
        model, data = self.model, self.data
        pin.forwardKinematics(model, data, q)
        pin.updateGeometryPlacements(model, data, self.robot.collision_model, self._gd)
        self._self_manager.update(False)
        if pin.computeCollisions(self._self_manager, True):
            return True
        self._movers.update()
        if mode == "transit":
            return self._hit(self._trees["all"], self._movers)
        if mode != "approach":
            self._mode(mode)
        if self._hit(self._trees["soft"], self._movers):
            return True
        self._arm.update()
        return self._hit(self._trees["target"], self._arm)

    def first_collision(self, qs: np.ndarray, mode: str = "transit") -> int:
        """Index of the first colliding row of ``qs`` (N, nq), or -1 if all are free."""
        self._mode(mode)
        for i, q in enumerate(qs):
            if self.collides(q, mode):
                return i
        return -1

    # --- diagnostics (slow path: one pinocchio pair per robot geometry and obstacle) ---------
    def _pin(self) -> tuple[pin.GeometryModel, dict[str, pin.GeometryData]]:
        if self._pin_scene is None:
            gm = self.robot.collision_model.clone()
            n_robot = gm.ngeoms
            names = [p.name for p in self.primitives] + (["points"] if self._octree is not None else [])
            shapes = [coal_shape(p) for p in self.primitives] + ([self._octree] if self._octree is not None else [])
            poses = [pin.SE3(p.T_base_prim) for p in self.primitives] + ([pin.SE3.Identity()] if self._octree is not None else [])
            if self._floor_z is not None:
                names.append("floor")
                shapes.append(coal.Box(20.0, 20.0, 2.0))
                poses.append(pin.SE3(np.eye(3), np.array([0.0, 0.0, self._floor_z - 1.0])))
            for n, g, M in zip(names, shapes, poses):
                gm.addGeometryObject(pin.GeometryObject(n, 0, 0, M, g))
            pair_map = np.zeros((gm.ngeoms, gm.ngeoms), bool)
            for cp in self.robot.collision_model.collisionPairs:
                pair_map[min(cp.first, cp.second), max(cp.first, cp.second)] = True
            movers = [i for i in range(n_robot) if gm.geometryObjects[i].parentJoint > 0]
            pair_map[np.array(movers)[:, None], np.arange(n_robot, gm.ngeoms)[None, :]] = True
            gm.setCollisionPairs(pair_map)
            tool = set(self.robot.tool_geometry_ids)
            allowed = {n_robot + k for k, p in enumerate(self.primitives) if p.bunch == self.target and p.part == "peduncle"}
            gds = {"transit": pin.GeometryData(gm), "approach": pin.GeometryData(gm)}
            for i in tool:
                for j in allowed:
                    k = gm.findCollisionPair(pin.CollisionPair(i, j))
                    if k < len(gm.collisionPairs):
                        gds["approach"].deactivateCollisionPair(k)
            self._pin_scene = (gm, gds)
        return self._pin_scene

    def colliding_pairs(self, q: np.ndarray, mode: str = "transit") -> list[tuple[str, str]]:
        """Names of every colliding pair at ``q``."""
        gm, gds = self._pin()
        gd = gds[self._mode(mode)]
        pin.computeCollisions(self.model, self.data, gm, gd, q, False)
        return [
            (gm.geometryObjects[cp.first].name, gm.geometryObjects[cp.second].name)
            for k, cp in enumerate(gm.collisionPairs)
            if gd.activeCollisionPairs[k] and gd.collisionResults[k].isCollision()
        ]

    def min_distance(self, q: np.ndarray, mode: str = "transit") -> tuple[float, tuple[str, str]]:
        """Smallest signed distance [m] over active pairs at ``q`` (to inflated obstacles)."""
        gm, gds = self._pin()
        gd = gds[self._mode(mode)]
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
    target_fruit_margin: float | None = None,
) -> CollisionScene:
    """The planning scene: all skeletons and extra primitives inflated by ``margin``, plus the
    (already filtered) point cloud as a dilated voxel octree. Primitives and points farther
    than ``workspace_radius`` [m] from the base origin (beyond any link's reach) are dropped.
    ``target_fruit_margin`` (default ``margin``) applies to the target bunch's own fruits."""
    prims: list[Primitive] = []
    for b, skel in enumerate(skeletons):
        prims += skeleton_primitives(skel, b, margin, stem_extension, target_fruit_margin if b == target else None)
    prims += stem_links(skeletons, margin)
    prims += [inflate(p, margin) for p in obstacles]
    prims = [p for p in prims if np.linalg.norm(p.T_base_prim[:3, 3]) - bounding_radius(p) < workspace_radius]
    if points is not None:
        points = np.asarray(points, float).reshape(-1, 3)
        points = points[np.linalg.norm(points, axis=1) < workspace_radius + voxel]
    octree = point_octree(points, voxel, margin) if points is not None else None
    return CollisionScene(robot, prims, target, octree, floor_z)
