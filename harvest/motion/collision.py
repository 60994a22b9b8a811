"""The planning collision scene: robot (convex hulls + cutter) against the plant.

Every skeleton becomes inflated primitives in the base frame (``collision_shapes``): the
stem S1-S2-P3 extended beyond both ends (and joined to the next bunch up on the same stem),
the peduncle P3-P4-P5, each fruit as a sphere plus a cover for its hidden stalk. Radii grow
by the safety margin, which is exact for spheres and capsules and lets coal's broad phase
(which ignores per-pair security margins) do the work. Extra exact primitives are inflated the
same way. An optional point cloud becomes one voxel octree whose cells keep the margin, grown
by whole voxels or exactly (coal's security margin on the octree's pairs, its bounding box grown
by it for the broad phase); the optional unseen space another, of its own cells.

Two checks ("modes"):
  - 'transit': every moving robot link against everything, plus SRDF self-collision;
  - 'approach': the same, except the tool (cutter + fingers) may touch the target bunch's
    peduncle, which is the cutter's final contact with the plant;
  - 'escape': 'transit' without the soft obstacles the robot already overlaps at q_start
    (see ``set_escape``); used only on the bounded first motion out of the start.
In 'transit' and 'approach', the back of the tool (all but its jaws) may brush the target's thin
fruit stalks (the pedicel rule, ``brushable``); the arm and the jaws may not.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import coal
import numpy as np
import pinocchio as pin

from harvest.errors import HarvestError
from harvest.geometry import closest_on_segment, cross3, segment_pose  # noqa: F401  (re-exported)
from harvest.motion.certify import (
    OccupancyGrid,
    certify,
    occupancy_grid,
    octree_boxes,
    primitive_boxes,
)
from harvest.motion.collision_shapes import (  # noqa: F401  (re-exported: the scene's building blocks)
    bounding_radius,
    brushable,
    coal_shape,
    inflate,
    linked_extensions,
    point_octree,
    skeleton_primitives,
    sparse_voxels,
    stem_links,
)
from harvest.motion.motion_config import SceneConfig
from harvest.motion.robot import Robot
from harvest.types import BunchSkeleton, Primitive

MODES = ("transit", "approach", "escape")
CERTIFY_BATCH = 16
"""``first_collision`` certifies batches at least this long at once."""
CERTIFY_AFTER = 200
"""``collides`` certifies single configurations once a scene has run this many checks (the
grid costs 2-8 ms to build; a certificate ~5 us, an exact check 30-90 us)."""
SOFT_START_PARTS = ("leaf", "fruit", "subpeduncle")
"""Parts of non-target bunches (and leaves) that may overlap the robot at q_start: soft or
perceived, so the robot may move out of them (see ``CollisionScene.set_escape``)."""


def _coal_object(p: Primitive) -> coal.CollisionObject:
    """A static obstacle for coal's broad phase, placed in the base frame."""
    return coal.CollisionObject(coal_shape(p), coal.Transform3s(p.T_base_prim[:3, :3], p.T_base_prim[:3, 3]))


class CollisionScene:
    """Robot + obstacles, checked as two coal broad-phase trees (robot vs static scene) plus
    the robot's SRDF self-collision pairs.

    Per check: forward kinematics, the robot's geometry placements, a refit of the small robot
    tree, then one tree-vs-tree query; the static scene tree is built once. (Pinocchio's
    BroadPhaseManager over robot + scene re-fits every static obstacle on each check, which
    costs ~250 us with 300 obstacles against ~15 us here.) Links on the base joint are skipped:
    they never move.
    """

    # 9 parameters: the robot, each kind of obstacle (primitives, the cloud's two octrees, the unseen cells, the floor) and the rules (target, pedicel brush, the cloud's margin)
    def __init__(
        self,
        robot: Robot,
        primitives: Sequence[Primitive],
        target: int = -1,
        octree: coal.OcTree | None = None,
        floor_z: float | None = None,
        brush_diameter: float = 0.0,
        unseen: coal.OcTree | None = None,
        octree_margin: float = 0.0,
        octree_grown: coal.OcTree | None = None,
    ):
        self.robot = robot
        self.primitives = tuple(primitives)
        self.target = target
        self.brush = tuple(brushable(p, target, brush_diameter) for p in self.primitives)
        """Per primitive: whether the tool's back may brush it (the pedicel rule)."""
        self._octree, self._floor_z, self._unseen, self._grown = octree, floor_z, unseen, octree_grown
        self.octree_margin = float(octree_margin)
        """[m] clearance every cloud voxel keeps (the octree is not dilated: its pairs carry it)."""
        self.model, self.data = robot.model, robot.model.createData()
        gm = robot.collision_model
        self._gd = pin.GeometryData(gm)
        self._self_manager = pin.BroadPhaseManager_DynamicAABBTreeCollisionManager(self.model, gm, self._gd)
        live = self._self_manager.getCollisionObjects()  # updated in place by the manager
        tool = set(robot.tool_geometry_ids)
        back = tool - set(robot.jaw_geometry_ids)
        self._movers = coal.DynamicAABBTreeCollisionManager()
        self._arm = coal.DynamicAABBTreeCollisionManager()
        self._rigid = coal.DynamicAABBTreeCollisionManager()  # everything but the tool's back
        for i in range(gm.ngeoms):
            if gm.geometryObjects[i].parentJoint == 0:
                continue
            self._movers.registerObject(live[i])
            if i not in tool:
                self._arm.registerObject(live[i])
            if i not in back:
                self._rigid.registerObject(live[i])
        self._live = live  # keep the objects alive with the managers
        # static trees: everything; everything but the target's peduncle; only that peduncle
        self._objects = []
        # "all" and "soft" (all but the target peduncle) hold no brushable stalk: those are in
        # "brush", which only the rigid movers (arm + jaws) are checked against
        trees = {"all": coal.DynamicAABBTreeCollisionManager(), "soft": coal.DynamicAABBTreeCollisionManager(),
                 "target": coal.DynamicAABBTreeCollisionManager(), "brush": coal.DynamicAABBTreeCollisionManager()}
        for p, soft in zip(self.primitives, self.brush):
            o = _coal_object(p)
            self._objects.append(o)
            if soft:
                trees["brush"].registerObject(o)
                continue
            trees["all"].registerObject(o)
            trees["target" if (p.bunch == target and p.part == "peduncle") else "soft"].registerObject(o)
        extra = []
        # ``octree`` keeps ``octree_margin`` exactly: its own tree, queried with the margin as
        # coal's security margin (a voxel grown by the margin, where whole voxels grew 5 mm into
        # 20 mm); the broad phase ignores security margins, so its box grows. ``octree_grown``
        # holds voxels already grown by whole voxels: an obstacle like any other.
        self._points_tree: coal.DynamicAABBTreeCollisionManager | None = None
        self._cb_points = coal.CollisionCallBackDefault()
        self._cb_points.data.request.security_margin = self.octree_margin
        self._escape_points = octree is not None
        if octree is not None:
            o = coal.CollisionObject(octree, coal.Transform3s())
            o.computeAABB()
            box = o.getAABB()
            box.min_ = np.asarray(box.min_) - self.octree_margin
            box.max_ = np.asarray(box.max_) + self.octree_margin
            self._points_tree = coal.DynamicAABBTreeCollisionManager()
            self._points_tree.registerObject(o)
            self._points_tree.setup()
            self._points_object = o
        if unseen is not None:
            extra.append(coal.CollisionObject(unseen, coal.Transform3s()))
        if octree_grown is not None:  # cloud voxels grown by whole voxels: no margin of their own
            extra.append(coal.CollisionObject(octree_grown, coal.Transform3s()))
        if floor_z is not None:
            extra.append(coal.CollisionObject(coal.Box(20.0, 20.0, 2.0), coal.Transform3s(np.eye(3), np.array([0.0, 0.0, floor_z - 1.0]))))
        if octree is not None:
            self._objects.append(self._points_object)  # in _names' order; queried in its own tree
        for o in extra:
            self._objects.append(o)
            trees["all"].registerObject(o)
            trees["soft"].registerObject(o)
        for t in trees.values():
            t.setup()
        self._trees = trees
        self._has_brush = any(self.brush)
        self._names = [p.name for p in self.primitives] + (["points"] if octree is not None else []) + (
            ["unseen"] if unseen is not None else []) + (["points"] if octree_grown is not None else []) + (
            ["floor"] if floor_z is not None else [])
        self.escape_ignored: tuple[str, ...] = ()
        self._cb = coal.CollisionCallBackDefault()
        self.n_checks = 0
        self._pin_scene: tuple[pin.GeometryModel, dict[str, pin.GeometryData]] | None = None
        self._grid: OccupancyGrid | None = None  # the certificates' obstacle grid, built on first use
        self._escape_exact: tuple[Primitive, ...] = ()
        self._margin_pairs = np.zeros(0, bool)

    def _mode(self, mode: str) -> str:
        if mode not in MODES:
            raise HarvestError(f"unknown collision mode {mode!r} (valid: {', '.join(MODES)})")
        return mode

    def _hit(self, tree: coal.DynamicAABBTreeCollisionManager, robot_tree: coal.DynamicAABBTreeCollisionManager,
             cb: coal.CollisionCallBackDefault | None = None) -> bool:
        cb = self._cb if cb is None else cb
        cb.data.result.clear()
        cb.data.done = False
        tree.collide(robot_tree, cb)
        return cb.data.result.isCollision()

    def _self_collides(self, q: np.ndarray) -> bool:
        """Poses the robot's geometry at ``q`` (for the scene queries that follow) and checks
        its SRDF self-collision pairs."""
        pin.forwardKinematics(self.model, self.data, q)
        pin.updateGeometryPlacements(self.model, self.data, self.robot.collision_model, self._gd)
        self._self_manager.update(False)
        return pin.computeCollisions(self._self_manager, True)

    def collides(self, q: np.ndarray, mode: str = "transit") -> bool:
        """True if configuration ``q`` touches the (inflated) scene or itself. Once the scene
        has its certificates' grid (a batch built it, or ``CERTIFY_AFTER`` checks have run), a
        configuration certified free skips the exact check: the answer is the same."""
        self.n_checks += 1
        if self._grid is not None or self.n_checks > CERTIFY_AFTER:
            self._mode(mode)
            cert = self.certificates(q)
            if cert is not None:
                return self._settle(q, mode, cert[0][0], cert[1][0])
        return self._exact(q, mode)

    def _settle(self, q: np.ndarray, mode: str, free: bool, self_free: bool) -> bool:
        """Whether ``q`` collides, given its certificates (``certificates``): one certified free
        of obstacles needs at most the self-collision check, any other coal's exact check."""
        if free:
            return not self_free and self._self_collides(q)
        return self._exact(q, mode)

    def _exact(self, q: np.ndarray, mode: str) -> bool:
        """Coal's check of ``q`` (self-collision, then the scene in ``mode``), uncounted."""
        if self._self_collides(q):
            return True
        self._movers.update()
        points = self._points_tree
        if mode == "escape" and "escape" in self._trees:
            if self._hit(self._trees["escape"], self._movers):
                return True
            return points is not None and self._escape_points and self._hit(points, self._movers, self._cb_points)
        if mode in ("transit", "escape"):
            if self._hit(self._trees["all"], self._movers):
                return True
        else:
            if mode != "approach":
                self._mode(mode)
            if self._hit(self._trees["soft"], self._movers):
                return True
            self._arm.update()
            if self._hit(self._trees["target"], self._arm):
                return True
        if points is not None and self._hit(points, self._movers, self._cb_points):
            return True
        if not self._has_brush:
            return False
        self._rigid.update()
        return self._hit(self._trees["brush"], self._rigid)

    def soft_at_start(self, name: str) -> bool:
        """Whether obstacle ``name`` is soft or perceived: cloud voxels, unseen space, leaves,
        and fruits (with their stalks) of bunches other than the target. Stems, peduncles, the
        structure, the floor and the target bunch are hard."""
        if name in ("points", "unseen"):
            return True
        for p in self.primitives:
            if p.name == name:
                return p.part in SOFT_START_PARTS and (p.bunch != self.target or p.part == "leaf")
        return False

    def set_escape(self, ignored: Iterable[str], exact: Sequence[Primitive] = ()) -> None:
        """Build the 'escape' check: 'transit' without the obstacles named in ``ignored``, plus
        ``exact`` (the margin-free shapes of obstacles the robot overlaps only by the margin: it
        leaves their margin but never enters them)."""
        tree = coal.DynamicAABBTreeCollisionManager()
        skip = set(ignored)
        points = self._points_object if self._points_tree is not None else None
        for name, o in zip(self._names, self._objects):
            if name not in skip and o is not points:  # the margin-keeping cloud has its own tree
                tree.registerObject(o)
        self._escape_points = "points" not in skip
        self._escape_exact = tuple(exact)
        for p in exact:
            o = _coal_object(p)
            self._objects.append(o)  # kept alive with the scene
            tree.registerObject(o)
        tree.setup()
        self._trees["escape"] = tree
        self._grid = None  # the certificates see every object
        self.escape_ignored = tuple(sorted(skip))

    def first_collision(self, qs: np.ndarray, mode: str = "transit") -> int:
        """Index of the first colliding row of ``qs`` (N, nq), or -1 if all are free. Batches of
        ``CERTIFY_BATCH`` or more are certified first (``harvest.motion.certify``): the rows
        certified free skip the exact check (and count as checks), so the answer is the same."""
        self._mode(mode)
        cert = self.certificates(qs) if len(qs) >= CERTIFY_BATCH else None
        for i, q in enumerate(qs):
            if cert is None:
                if self.collides(q, mode):
                    return i
                continue
            self.n_checks += 1
            if self._settle(q, mode, cert[0][i], cert[1][i]):
                return i
        return -1

    def certificates(self, qs: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """(N,) bools for configurations ``qs`` (N, nq) (or one, (nq,)): certified free of every obstacle in
        every mode, and (where that holds) certified free of self-collision
        (``harvest.motion.certify``); a False is not a collision, only no certificate. None
        where the robot has no boxes."""
        boxes, chain = self.robot.collision_boxes, self.robot.ik_chain
        if boxes is None or chain is None:
            return None
        if self._grid is None:
            boxes_lo, boxes_hi = zip(*[primitive_boxes(list(self.primitives) + list(self._escape_exact))] + [
                octree_boxes(t, m) for t, m in ((self._octree, self.octree_margin), (self._unseen, 0.0), (self._grown, 0.0))
                if t is not None])
            self._grid = occupancy_grid(np.concatenate(boxes_lo), np.concatenate(boxes_hi), boxes.reach, self._floor_z)
            gm = self.robot.collision_model
            pairs = [(cp.first, cp.second) for k, cp in enumerate(gm.collisionPairs) if self._gd.activeCollisionPairs[k]]
            self._self_pairs = np.array(pairs, np.int64).reshape(-1, 2).T.copy()
        out = certify(boxes, chain, self._grid, self._self_pairs, qs)
        return out[:, 0], out[:, 1]

    # --- diagnostics (slow path: one pinocchio pair per robot geometry and obstacle) ---------
    def _pin(self) -> tuple[pin.GeometryModel, dict[str, pin.GeometryData]]:
        if self._pin_scene is None:
            gm = self.robot.collision_model.clone()
            n_robot = gm.ngeoms
            trees = [(n, t) for n, t in (("points", self._octree), ("unseen", self._unseen), ("points", self._grown))
                     if t is not None]
            names = [p.name for p in self.primitives] + [n for n, _ in trees]
            shapes = [coal_shape(p) for p in self.primitives] + [t for _, t in trees]
            poses = [pin.SE3(p.T_base_prim) for p in self.primitives] + [pin.SE3.Identity() for _ in trees]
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
            brushed = {n_robot + k for k, b in enumerate(self.brush) if b}
            gds = {"transit": pin.GeometryData(gm), "approach": pin.GeometryData(gm)}
            gds["escape"] = gds["transit"]

            def off(gd: pin.GeometryData, robot_ids: set[int], scene_ids: set[int]) -> None:
                for i in robot_ids:
                    for j in scene_ids:
                        k = gm.findCollisionPair(pin.CollisionPair(i, j))
                        if k < len(gm.collisionPairs):
                            gd.deactivateCollisionPair(k)

            off(gds["approach"], tool, allowed)
            back = tool - set(self.robot.jaw_geometry_ids)
            for gd in (gds["transit"], gds["approach"]):
                off(gd, back, brushed)
            self._margin_pairs = np.zeros(len(gm.collisionPairs), bool)  # pairs with the cloud keep its margin
            if self._octree is not None:
                pid = n_robot + len(self.primitives)
                for k, cp in enumerate(gm.collisionPairs):
                    if pid in (cp.first, cp.second):
                        self._margin_pairs[k] = True
                        for gd in (gds["transit"], gds["approach"]):
                            gd.collisionRequests[k].security_margin = self.octree_margin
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
                d = gd.distanceResults[k].min_distance - (self.octree_margin if self._margin_pairs[k] else 0.0)
                if d < best:
                    best, names = d, (gm.geometryObjects[cp.first].name, gm.geometryObjects[cp.second].name)
        return float(best), names


def build_scene(
    robot: Robot,
    skeletons: Sequence[BunchSkeleton],
    target: int,
    config: SceneConfig,
    obstacles: Sequence[Primitive] = (),
    points: np.ndarray | None = None,
    unseen: np.ndarray | None = None,
) -> CollisionScene:
    """The planning scene: all skeletons and extra primitives inflated by ``config.margin``
    (the target bunch's own fruits by ``target_fruit_margin``), plus the (already filtered)
    point cloud as a voxel octree (``points_voxel``) whose voxels keep the margin
    (``points_dilation``: by whole voxels, exactly, or by whole voxels only where the cloud is
    sparse), the ``unseen``
    space's cell centres as an octree of ``unseen_voxel`` cells (not dilated: a cell is unseen
    unless wholly seen empty, ``harvest.pick.unseen``), the floor slab
    (``floor_z``), and the pedicel rule (``pedicel_brush_diameter`` > 0, :func:`brushable`).
    Primitives and points farther than ``workspace_radius`` [m] from the base origin (beyond any
    link's reach) are dropped; stems run ``stem_extension`` beyond their keypoints."""
    margin, stem_extension, voxel = config.margin, config.stem_extension, config.points_voxel
    floor_z, workspace_radius = config.floor_z, config.workspace_radius
    target_fruit_margin, brush_diameter = config.target_fruit_margin, config.pedicel_brush_diameter
    prims: list[Primitive] = []
    for b, skel in enumerate(linked_extensions(skeletons, stem_extension)):
        prims += skeleton_primitives(skel, b, margin, stem_extension, target_fruit_margin if b == target else None,
                                     fine_stalks=b == target)
    prims += stem_links(skeletons, margin)

    def within(p: Primitive, grow: float = 0.0) -> bool:
        return float(np.linalg.norm(p.T_base_prim[:3, 3])) - bounding_radius(p) - grow < workspace_radius

    prims = [p for p in prims if within(p)] + [inflate(p, margin) for p in obstacles if within(p, 2 * margin)]
    if points is not None:
        points = np.asarray(points, float).reshape(-1, 3)
        points = points[np.linalg.norm(points, axis=1) < workspace_radius + voxel]
    octree = grown = None
    if points is not None:
        # the voxels that grow by whole voxels (barely resolved), the rest keep the margin alone
        mode = config.points_dilation
        thin = (np.full(len(points), mode == "voxel") if mode in ("voxel", "exact")
                else sparse_voxels(points, voxel, vertical=mode == "vertical"))
        octree = point_octree(points[~thin], voxel)
        grown = point_octree(points[thin], voxel, int(np.ceil(margin / voxel - 1e-9)))
    cells = None
    if unseen is not None:
        unseen = np.asarray(unseen, float).reshape(-1, 3)
        cells = point_octree(unseen[np.linalg.norm(unseen, axis=1) < workspace_radius + config.unseen_voxel],
                             config.unseen_voxel)
    return CollisionScene(robot, prims, target, octree, floor_z, brush_diameter, cells, octree_margin=margin,
                          octree_grown=grown)


def points_in_robot(robot: Robot, q: np.ndarray, points: np.ndarray, pad: float | np.ndarray) -> np.ndarray:
    """(N,) mask of the ``points`` (N, 3) base frame that lie inside the robot's collision body
    at ``q``, grown by ``pad`` [m] (one value, or one per point): the self-filter of a
    perceived cloud (the camera sees the arm, and the robot cannot collide with itself), and
    the known free space where a stem cannot run. Each moving geometry's box at ``q`` picks the
    candidate points; an exact sphere-vs-hull distance decides."""
    pts = np.asarray(points, float).reshape(-1, 3)
    inside = np.zeros(len(pts), bool)
    if not len(pts):
        return inside
    pads = np.broadcast_to(np.asarray(pad, float), (len(pts),))
    gm = robot.collision_model
    data, gd = robot.model.createData(), pin.GeometryData(gm)
    pin.updateGeometryPlacements(robot.model, data, gm, gd, np.asarray(q, float))
    probes = {r: coal.Sphere(r) for r in np.unique(pads).tolist()}
    req, res = coal.DistanceRequest(), coal.DistanceResult()
    for i, go in enumerate(gm.geometryObjects):
        if go.parentJoint == 0:
            continue
        M = gd.oMg[i]
        geom = go.geometry
        geom.computeLocalAABB()
        box = geom.aabb_local
        lo, hi = np.asarray(box.min_), np.asarray(box.max_)
        local = (pts - M.translation) @ M.rotation  # points in the geometry's frame
        cand = np.flatnonzero(np.all((local >= lo - pads[:, None]) & (local <= hi + pads[:, None]), axis=1) & ~inside)
        tf = coal.Transform3s(M.rotation, M.translation)
        for k in cand:
            res.clear()
            d = coal.distance(geom, tf, probes[float(pads[k])], coal.Transform3s(np.eye(3), pts[k]), req, res)
            inside[k] = d <= 0.0
    return inside
