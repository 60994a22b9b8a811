"""Independent check of a trajectory against the exact ground-truth scene geometry.

The scene's primitives are used as they are (spheres, capsules, cylinders, ellipsoids, boxes;
no inflation), the robot as its convex-hull collision model (slightly conservative), and the
trajectory is checked at every sample plus linear in-between points so that no joint moves
more than ``resolution`` [rad] between checks. The only contacts allowed are the tool (cutter and
fingers) touching the target bunch's peduncle while the TCP is within ``CONTACT_WINDOW`` of the
cut (where the cutter closes on it), and, with ``brush_diameter``, the back of the tool brushing
the target's thin fruit stalks (the pedicel rule).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from harvest.motion.collision_shapes import brushable, coal_shape
from harvest.motion.planning import densify
from harvest.motion.robot import Robot
from harvest.types import SceneGeometry, Trajectory

CONTACT_WINDOW = 0.03  # [m] TCP distance from the cut inside which the tool may touch the target peduncle
CUT_TOLERANCE = 0.005  # [m]
FAILURES = ("bad_trajectory", "start_mismatch", "limits", "velocity", "acceleration", "self_collision", "collision", "missed_cut")
"""Failure taxonomy, in the order checks run."""


@dataclass(frozen=True)
class VerifyReport:
    ok: bool
    failures: tuple[str, ...]
    """Subset of FAILURES."""
    min_distance: float
    """[m] smallest robot-to-scene distance over the checked samples (negative: penetration
    depth as coal reports it), ignoring the allowed contact; inf for an empty scene."""
    cut_error: float
    """[m] closest TCP approach to the true cut point (nan when none was given)."""
    max_velocity_ratio: float
    """max |qd| / vmax over samples and finite differences."""
    max_acceleration_ratio: float
    """max |qdd| / amax over samples and finite differences."""
    start_error: float
    """[rad] max |q[0] - q_start| (nan when no q_start was given)."""
    n_checks: int
    """Configurations collision-checked."""
    collisions: tuple[str, ...] = ()
    """Up to 5 'robot_geom|scene_primitive@t' entries, first hits first."""
    details: dict[str, float] = field(default_factory=dict)


def _scene_model(robot: Robot, scene: SceneGeometry, margin: float) -> tuple[pin.GeometryModel, list[int]]:
    gm = robot.collision_model.clone()
    n_robot = gm.ngeoms
    n_self = len(gm.collisionPairs)
    for p in scene.primitives:
        gm.addGeometryObject(pin.GeometryObject(p.name, 0, 0, pin.SE3(np.asarray(p.T_base_prim, float)), coal_shape(p)))
    for i in range(n_robot):
        if gm.geometryObjects[i].parentJoint == 0:
            continue
        for j in range(n_robot, gm.ngeoms):
            gm.addCollisionPair(pin.CollisionPair(i, j))
    return gm, [n_self, n_robot]


PRUNE_SLACK = 1e-3
"""[m] a robot-scene pair is skipped in the clearance only when its boxes are this much farther
apart than the closest pair found: far above coal's distance tolerance (its GJK is warm-started,
so one pair's distance varies by ~1e-6 m with what was computed before), so the minimum is the
one over every pair."""


class _AabbBounds:
    """Lower bounds on every robot-scene pair's distance (their world AABBs' distance), so that
    the clearance computes exact distances only for the few pairs that can be the closest: the
    same minimum as every pair's, at a fraction of the cost (hundreds of scene primitives)."""

    def __init__(self, gm: pin.GeometryModel, n_robot: int):
        self.gm = gm
        c, h = [], []
        for g in gm.geometryObjects:
            g.geometry.computeLocalAABB()
            lo, hi = np.asarray(g.geometry.aabb_local.min_, float), np.asarray(g.geometry.aabb_local.max_, float)
            c.append((lo + hi) / 2)
            h.append((hi - lo) / 2 + float(g.geometry.getSweptSphereRadius()))
        self.centre, self.half = np.array(c), np.array(h)
        self.pairs = np.array([(cp.first, cp.second) for cp in gm.collisionPairs], np.int64).reshape(-1, 2)
        off = np.array([g.disableCollision for g in gm.geometryObjects], bool)
        self.enabled = ~(off[self.pairs[:, 0]] | off[self.pairs[:, 1]]) if len(self.pairs) else np.zeros(0, bool)
        self.n_robot = n_robot
        self._fixed: dict[int, tuple[np.ndarray, ...]] = {}  # per GeometryData

    def _boxes(self, gd: pin.GeometryData, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World AABBs (centres, half extents) of geometries ``ids`` at ``gd``'s placements."""
        R = np.array([gd.oMg[int(i)].rotation for i in ids])
        t = np.array([gd.oMg[int(i)].translation for i in ids])
        return np.einsum("kij,kj->ki", R, self.centre[ids]) + t, np.einsum("kij,kj->ki", np.abs(R), self.half[ids])

    def min_distance(self, model: pin.Model, data: pin.Data, gd: pin.GeometryData, q: np.ndarray, n_self: int) -> float:
        """The smallest distance over ``gd``'s active robot-scene pairs (those from ``n_self``
        on) at configuration ``q``: what ``pin.computeDistances`` would give (within coal's
        tolerance), computing only the pairs whose boxes could be the closest."""
        pin.updateGeometryPlacements(model, data, self.gm, gd, q)
        if id(gd) not in self._fixed:  # what does not move: the active pairs, their scene side's boxes
            mask = np.array(gd.activeCollisionPairs, bool)[n_self:] & self.enabled[n_self:]
            active = np.flatnonzero(mask) + n_self
            first, second = self.pairs[active, 0], self.pairs[active, 1]
            robot = np.unique(first)
            sc, sh = self._boxes(gd, np.arange(self.n_robot, self.gm.ngeoms))  # each scene geometry once
            self._fixed[id(gd)] = (active, robot, np.searchsorted(robot, first), sc[second - self.n_robot],
                                   sh[second - self.n_robot])
        active, robot, at, sc, sh = self._fixed[id(gd)]
        if not len(active):
            return float("inf")
        rc, rh = self._boxes(gd, robot)
        gap = np.maximum(np.abs(rc[at] - sc) - rh[at] - sh, 0.0)
        bound = np.sqrt((gap * gap).sum(1))
        best = float("inf")
        for j in np.argsort(bound, kind="stable"):
            if bound[j] > best + PRUNE_SLACK:
                break
            best = min(best, pin.computeDistance(self.gm, gd, int(active[j])).min_distance)
        return best


# 10 parameters: the trajectory, the ground truth and each check's tolerance, all keyword options
def verify_trajectory(
    robot: Robot,
    trajectory: Trajectory,
    scene: SceneGeometry,
    target_bunch: int,
    cut_point_true: np.ndarray | None,
    margin: float = 0.0,
    *,
    q_start: np.ndarray | None = None,
    resolution: float = 0.01,
    distance_samples: int = 40,
    brush_diameter: float = 0.0,
) -> VerifyReport:
    """Check ``trajectory`` against the exact ``scene`` (base frame); ``margin`` [m] > 0 also
    fails any approach closer than that. ``brush_diameter`` > 0 applies the pedicel rule
    (:func:`harvest.motion.collision.brushable`, with each stalk's true thickness): the back of
    the tool may touch the target bunch's stalks that thin, at any time; its jaws may not."""
    tr = trajectory
    q = np.asarray(tr.q, float)
    failures: list[str] = []
    nan = float("nan")
    if q.ndim != 2 or q.shape[1] != robot.nq or len(q) < 2 or not np.all(np.isfinite(q)) or tr.dt <= 0:
        return VerifyReport(False, ("bad_trajectory",), nan, nan, nan, nan, nan, 0)
    start_error = nan if q_start is None else float(np.abs(q[0] - np.asarray(q_start, float)).max())
    if start_error > 1e-6:
        failures.append("start_mismatch")
    tol = 1e-6
    if np.any(q < robot.lower - tol) or np.any(q > robot.upper + tol):
        failures.append("limits")
    fd_v = np.diff(q, axis=0) / tr.dt
    fd_a = np.diff(q, 2, axis=0) / tr.dt**2
    v_ratio = float((np.abs(tr.qd) / robot.vmax).max()) if len(tr.qd) else 0.0
    v_ratio = max(v_ratio, float((np.abs(fd_v) / robot.vmax).max()))
    a_ratio = float((np.abs(tr.qdd) / robot.amax).max()) if len(tr.qdd) else 0.0
    a_ratio = max(a_ratio, float((np.abs(fd_a) / robot.amax).max(initial=0.0)))
    if v_ratio > 1 + 1e-6:
        failures.append("velocity")
    if a_ratio > 1 + 1e-6:
        failures.append("acceleration")

    gm, (n_self, n_robot) = _scene_model(robot, scene, margin)
    model, data = robot.model, robot.model.createData()
    tool = set(robot.tool_geometry_ids)
    allowed = {n_robot + k for k, p in enumerate(scene.primitives) if p.bunch == target_bunch and p.part == "peduncle"}
    back = tool - set(robot.jaw_geometry_ids)
    brushed = {n_robot + k for k, p in enumerate(scene.primitives)
               if p.kind == "capsule" and brushable(p, target_bunch, brush_diameter, 2 * float(p.size[0]))}
    strict, lenient = pin.GeometryData(gm), pin.GeometryData(gm)
    for k, cp in enumerate(gm.collisionPairs):
        if (cp.first in tool and cp.second in allowed) or (cp.second in tool and cp.first in allowed):
            lenient.deactivateCollisionPair(k)
        if (cp.first in back and cp.second in brushed) or (cp.second in back and cp.first in brushed):
            lenient.deactivateCollisionPair(k)
            strict.deactivateCollisionPair(k)
    if margin > 0:
        for gd in (strict, lenient):
            for k in range(n_self, len(gm.collisionPairs)):
                gd.collisionRequests[k].security_margin = margin
    use_broadphase = margin <= 0
    managers = {
        id(gd): pin.BroadPhaseManager_DynamicAABBTreeCollisionManager(model, gm, gd) for gd in (strict, lenient)
    } if use_broadphase else {}

    dense = densify(q, resolution)
    # TCP track, and which dense samples may touch the target peduncle
    tcp = np.empty((len(dense), 3))
    for k, qk in enumerate(dense):
        pin.framesForwardKinematics(model, data, qk)
        tcp[k] = data.oMf[robot.tcp_id].translation
    if cut_point_true is not None:
        d_cut = np.linalg.norm(tcp - np.asarray(cut_point_true, float), axis=1)
        cut_error = float(d_cut.min())
        near = d_cut <= CONTACT_WINDOW
        if cut_error > CUT_TOLERANCE:
            failures.append("missed_cut")
    else:
        cut_error, near = nan, np.zeros(len(dense), bool)

    hits: list[str] = []
    self_hit = scene_hit = False
    for k, qk in enumerate(dense):
        gd = lenient if near[k] else strict
        if use_broadphase:
            hit = pin.computeCollisions(model, data, managers[id(gd)], qk, False)
        else:
            hit = pin.computeCollisions(model, data, gm, gd, qk, False)
        if not hit:
            continue
        for i, cp in enumerate(gm.collisionPairs):
            if gd.activeCollisionPairs[i] and gd.collisionResults[i].isCollision():
                if i < n_self:
                    self_hit = True
                else:
                    scene_hit = True
                if len(hits) < 5:
                    t = k / max(len(dense) - 1, 1) * tr.duration
                    hits.append(f"{gm.geometryObjects[cp.first].name}|{gm.geometryObjects[cp.second].name}@{t:.3f}s")
    if self_hit:
        failures.append("self_collision")
    if scene_hit:
        failures.append("collision")

    # clearance at evenly spaced samples (distance queries are ~10x dearer than yes/no checks)
    min_d = float("inf")
    if len(scene.primitives) and distance_samples > 0:
        boxes = _AabbBounds(gm, n_robot)
        for k in np.unique(np.linspace(0, len(dense) - 1, distance_samples).astype(int)):
            min_d = min(min_d, boxes.min_distance(model, data, lenient if near[k] else strict, dense[k], n_self))
    order = [f for f in FAILURES if f in failures]
    return VerifyReport(
        ok=not order, failures=tuple(order), min_distance=float(min_d), cut_error=cut_error,
        max_velocity_ratio=v_ratio, max_acceleration_ratio=a_ratio, start_error=start_error,
        n_checks=len(dense), collisions=tuple(hits),
        details={"duration": tr.duration, "n_samples": float(len(q))},
    )
