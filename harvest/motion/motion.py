"""The motion stage: skeletons + joint state -> a densely validated, jerk-limited trajectory.

``plan_motion`` runs: collision scene -> cut poses -> IK (pre-cut goals, each with a straight
Cartesian approach to the cut) -> OMPL path -> Ruckig timing -> dense validation with repair.
The trajectory goes q_start -> pre-cut -> cut (at rest) -> back to pre-cut (the retreat).
Expected failures are statuses; malformed input raises HarvestError.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import replace
from typing import NamedTuple

import numpy as np

from harvest.errors import HarvestError
from harvest.geometry import ball_pairs, rigid_mask
from harvest.motion.collision import CollisionScene, build_scene, skeleton_primitives
from harvest.motion.cut_pose import cut_candidates, cut_point
from harvest.motion.ik import (
    batch_solutions,
    cartesian_path,
    ik_solutions,
    random_seeds,
    select_solutions,
    simplify_chain,
    uses_batch,
)
from harvest.motion.motion_config import MotionConfig, load_motion_config
from harvest.motion.planning import (
    PlanOutcome,
    checkpoints,
    densify,
    path_first_collision,
    path_length,
    plan_path,
)
from harvest.motion.robot import Robot
from harvest.motion.timing import TimedPath, time_path
from harvest.types import BunchSkeleton, CutPose, MotionResult, PlanStatus, Primitive

__all__ = ["MotionConfig", "load_motion_config", "plan_motion", "plan_geometric", "GeometricPlan", "filter_points", "filter_unseen",
           "planning_scene", "rail_shift"]


class _Clock:
    def __init__(self) -> None:
        self.ms: dict[str, float] = {}
        self._t = time.perf_counter()

    def restart(self) -> None:
        self._t = time.perf_counter()

    def lap(self, stage: str) -> None:
        now = time.perf_counter()
        self.ms[stage] = self.ms.get(stage, 0.0) + (now - self._t) * 1e3
        self._t = now


def filter_points(points: np.ndarray, cut: np.ndarray, prims: Sequence[Primitive], config: MotionConfig) -> np.ndarray:
    """Drop cloud points near the cut point that lie on a flat sheet (the cutter pushes leaves
    aside there), keeping the rigid ones: a fruit's curved surface or a line-like stem,
    peduncle or twine, whichever bunch it belongs to (``geometry.rigid_mask``; the target's
    own peduncle is explained by its skeleton upstream), and drop points on already-modelled
    skeleton geometry (spheres/capsules, within ``points_skeleton_clear``)."""
    pts = np.asarray(points, float).reshape(-1, 3)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    keep = np.linalg.norm(pts - cut, axis=1) > config.points_clear_radius
    near = np.flatnonzero(~keep)
    if len(near):
        keep[near] = rigid_mask(pts, near)
    if not len(prims) or not keep.any():
        return pts[keep]
    # all primitives at once: spheres are capsules of zero length along their z
    c = np.stack([p.T_base_prim[:3, 3] for p in prims])
    ax = np.stack([p.T_base_prim[:3, 2] for p in prims])
    half = np.array([0.0 if p.kind == "sphere" else p.size[1] / 2 for p in prims])
    r = np.array([p.size[0] for p in prims]) + config.points_skeleton_clear
    idx = np.flatnonzero(keep)
    # candidate pairs: the point within the primitive's bounding sphere (a grid query, not the
    # dense points x primitives matrix); exact distance on those
    j, i = ball_pairs(pts[idx], c, half + r + 1e-9)
    rel = pts[idx[i]] - c[j]
    z = np.clip((rel * ax[j]).sum(1), -half[j], half[j])
    inside = np.linalg.norm(rel - z[:, None] * ax[j], axis=1) <= r[j]
    keep[idx[i[inside]]] = False
    return pts[keep]


def planning_scene(
    robot: Robot,
    skeletons: Sequence[BunchSkeleton],
    target: int,
    config: MotionConfig,
    obstacles: Sequence[Primitive] = (),
    points: np.ndarray | None = None,
    unseen: np.ndarray | None = None,
) -> tuple[CollisionScene, np.ndarray | None]:
    """The collision scene ``plan_motion`` plans in (the skeletons' inflated obstacles, the extra
    ``obstacles``, the cloud ``points`` after ``filter_points`` around the target's cut point,
    and the ``unseen`` space's cells after ``filter_unseen``) and those filtered points."""
    p_cut, _ = cut_point(skeletons[target], config.cut_distance, config.cut_fraction_range)
    if points is not None:
        prims = [p for b, s in enumerate(skeletons) for p in skeleton_primitives(s, b, 0.0, config.stem_extension)]
        points = filter_points(points, p_cut, prims, config)
    if unseen is not None:
        unseen = filter_unseen(unseen, p_cut, config)
    scene = build_scene(robot, skeletons, target, config.scene, obstacles, points, unseen)
    return scene, points


def filter_unseen(cells: np.ndarray, cut: np.ndarray, config: MotionConfig) -> np.ndarray:
    """The unseen cells (centres (N, 3)) but those reaching within ``points_clear_radius`` of
    the cut point (and, with ``unseen_reach``, those farther than that): the jaws close behind
    the peduncle, where the cameras that see it cannot."""
    c = np.asarray(cells, float).reshape(-1, 3)
    h = config.unseen_voxel * np.sqrt(3.0) / 2
    d = np.linalg.norm(c - cut, axis=1)
    keep = d > config.points_clear_radius + h
    if config.unseen_reach is not None:
        keep &= d - h <= config.unseen_reach
    return c[keep]


def _check_input(robot: Robot, skeletons: Sequence[BunchSkeleton], target: int, q_start: np.ndarray) -> np.ndarray:
    q = np.asarray(q_start, dtype=float)
    if q.shape != (robot.nq,):
        raise HarvestError(f"must have shape ({robot.nq},) for {robot.name} ({', '.join(robot.joint_names)}), got {q.shape}", field="q_start")
    if not np.all(np.isfinite(q)):
        raise HarvestError(f"must be finite, got {q.tolist()}", field="q_start")
    if skeletons and not 0 <= target < len(skeletons):
        raise HarvestError(f"must index the {len(skeletons)} skeletons, got {target}", field="target")
    for b, s in enumerate(skeletons):
        for name, p in s.keypoints.items():
            if np.shape(p) != (3,) or not np.all(np.isfinite(p)):
                raise HarvestError(f"skeleton {b} keypoint {name} must be a finite (3,) point, got {p!r}", field="skeletons")
    return q


def _validate(scene: CollisionScene, timed: TimedPath, modes: list[str], robot: Robot, res: float) -> tuple[int, str]:
    """Dense check of a timed trajectory: (-1, '') or (failing segment, reason)."""
    tr = timed.trajectory
    tol = 1e-6
    if np.any(tr.q < robot.lower - tol) or np.any(tr.q > robot.upper + tol):
        k = int(np.argmax(np.any((tr.q < robot.lower - tol) | (tr.q > robot.upper + tol), axis=1)))
        return int(timed.segment_of_sample[k]), "position limit"
    if np.any(np.abs(tr.qd) > robot.vmax * (1 + 1e-6) + tol) or np.any(np.abs(tr.qdd) > robot.amax * (1 + 1e-6) + tol):
        k = int(np.argmax(np.any((np.abs(tr.qd) > robot.vmax + tol) | (np.abs(tr.qdd) > robot.amax + tol), axis=1)))
        return int(timed.segment_of_sample[k]), "velocity/acceleration limit"
    seg = timed.segment_of_sample
    # mode by mode, check configurations no more than ``res`` apart (see planning.checkpoints)
    N = len(tr.q)
    start = 0
    while start < N - 1:
        mode = modes[seg[start]]
        end = start
        while end + 1 < N and modes[seg[end + 1]] == mode:
            end += 1
        end = min(end + 1, N - 1)
        chunk = checkpoints(tr.q[start : end + 1], res)
        bad = scene.first_collision(chunk, mode)
        if bad >= 0:
            # the failing checkpoint's nearest sample tells the segment
            k = start + int(np.argmin(np.abs(tr.q[start : end + 1] - chunk[bad]).max(1)))
            return int(seg[k]), "collision"
        start = end
    return -1, ""


def _escape(scene: CollisionScene, q0: np.ndarray, targets: Sequence[np.ndarray], max_dq: float, res: float) -> np.ndarray | None:
    """The nearest configuration free of every obstacle on a straight joint line from ``q0``,
    towards one of ``targets`` or along +-each joint, reached within ``max_dq`` [rad] of ``q0``
    while touching nothing but the start overlap ('escape' mode): the shortest way out (ties:
    the targets first, in order); None if there is none."""
    eye = np.eye(len(q0))
    dirs = [np.asarray(t, float) - q0 for t in targets] + [s * e for e in eye for s in (1.0, -1.0)]
    best, best_n = None, np.inf
    for d in dirs:
        n = float(np.abs(d).max())
        if n < 1e-9:
            continue
        line = densify(np.stack([q0, q0 + d * min(1.0, max_dq / n)]), res)
        for q in line[1:]:
            step = float(np.abs(q - q0).max())
            if step >= best_n - 1e-12 or scene.collides(q, "escape"):
                break
            if not scene.collides(q, "transit"):
                best, best_n = q, step
                break
    return best


def rail_shift(robot: Robot, cands: Sequence[CutPose], seeds: np.ndarray, config: MotionConfig) -> float | None:
    """The shortest platform shift s [m] along ``config.rail_axis`` (nearest first, every
    ``rail_step`` up to ``rail_range``) after which one of ``cands`` is kinematically reachable:
    its pre-cut and cut poses both solve. The base moving by s moves the plant by -s in it.
    Collisions are not checked: after the move the robot looks and plans again."""
    axis = np.asarray(config.rail_axis, float)
    axis = axis / np.linalg.norm(axis)
    n = int(np.floor(config.rail_range / config.rail_step + 1e-9))
    for k in range(1, n + 1):
        # both directions, every candidate's pre-cut and cut pose: one batch of IK per step
        shifts = (k * config.rail_step, -k * config.rail_step)
        moved = []
        for s in shifts:
            for cand in cands:
                for T in (cand.T_base_precut, cand.T_base_tcp):
                    T = T.copy()
                    T[:3, 3] -= s * axis
                    moved.append(T)
        # a batched solver solves them all at once; any other stops at the first reachable one
        batch = batch_solutions(robot, np.array(moved), seeds) if uses_batch(robot) else None
        for i, s in enumerate(shifts):
            for c in range(len(cands)):
                j = 2 * (i * len(cands) + c)
                if all(batch[m] if batch is not None else ik_solutions(robot, moved[m], seeds, max_solutions=1)
                       for m in (j, j + 1)):
                    return round(float(s), 4)
    return None


class GeometricPlan(NamedTuple):
    """Everything before timing: the checked polyline and how to check it again."""

    scene: CollisionScene
    path: np.ndarray
    """(K, n) waypoints q_start -> pre-cut -> cut -> pre-cut, densely checked [rad]."""
    modes: list[str]
    """Collision mode of each of the K-1 segments."""
    stop: np.ndarray
    """(K,) waypoints where the robot must be at rest (the cut)."""
    cut: CutPose
    goals: list[np.ndarray]
    """The pre-cut IK solutions that were planned towards."""
    clock: _Clock
    info: dict[str, float | int | str]


# 10 parameters: plan_geometric's state, split out of it (issue 29)
def _start_state(scene: CollisionScene, robot: Robot, skeletons: Sequence[BunchSkeleton], target: int, q0: np.ndarray,
                 config: MotionConfig, obstacles: Sequence[Primitive], points: np.ndarray | None,
                 unseen: np.ndarray | None, info: dict[str, float | int | str]) -> tuple[bool, str]:
    """Whether the plan starts by escaping an overlap at ``q0`` (and builds the scene's
    'escape' check), or the reason q_start is invalid ('' when it is not)."""
    if not scene.collides(q0, "transit"):
        return False, ""
    pairs = scene.colliding_pairs(q0, "transit")
    hard = [pq for pq in pairs if not scene.soft_at_start(pq[1])]
    exact: list[Primitive] = []
    if hard and pairs and config.start_escape > 0:
        # only real contact refuses: a hard obstacle the robot overlaps by the margin alone
        # (not at margin 0) is left like a soft one, its margin-free shape still checked
        bare, _ = planning_scene(robot, skeletons, target, config.with_(margin=0.0, target_fruit_margin=0.0),
                                 obstacles, points, unseen)
        real = {b for _, b in bare.colliding_pairs(q0, "transit")}
        names = {b for _, b in hard}
        exact = [p for p in bare.primitives if p.name in names]
        hard = [pq for pq in hard if pq[1] in real]
        info["start_margin_overlap"] = ", ".join(sorted(names - real))
    if hard or not pairs or config.start_escape <= 0:
        return False, f"q_start is in collision (with the margin): {(hard or pairs)[:3]}"
    scene.set_escape({b for _, b in pairs}, exact)
    if scene.collides(q0, "escape"):
        return False, f"q_start is in collision (with the margin): {pairs[:3]}"
    info["start_overlap"] = ", ".join(scene.escape_ignored)
    return True, ""


def _cut_poses(robot: Robot, skel: BunchSkeleton, target: int, scene: CollisionScene,
               config: MotionConfig) -> tuple[list[CutPose], dict[str, int]]:
    return cut_candidates(robot, skel, target, scene.primitives, config.cut_pose, config.pedicel_brush_diameter)


class _Goals(NamedTuple):
    goals: list[tuple[CutPose, np.ndarray]]
    """(cut pose, its approach chain pre-cut -> cut) with a collision-free pre-cut."""
    direct: int
    """Index of the goal the straight joint line from q_start reaches, or -1."""
    tried: int
    line_ms: float
    solved: int
    """IK solutions found before the collision check (0: nothing within reach)."""


def _ik_goals(robot: Robot, scene: CollisionScene, q0: np.ndarray, cands: Sequence[CutPose], seeds: np.ndarray,
              config: MotionConfig) -> _Goals:
    """Pre-cut goals, each with a straight approach to the cut; stop at the first goal the
    straight joint line reaches (the common case), else collect up to max_goals."""
    goals: list[tuple[CutPose, np.ndarray]] = []
    tried, line_ms, direct = 0, 0.0, -1
    found: list[np.ndarray] = []  # earlier solutions seed the next, nearby cut poses first
    stats: dict[str, int] = {}
    cands = cands[: config.max_cut_candidates]
    # a robot with a batched solver (no closed form) solves every cut pose from every seed in one go
    batched = batch_solutions(robot, np.array([c.T_base_precut for c in cands]), seeds) if uses_batch(robot) else None

    def valid(q: np.ndarray) -> bool:
        return not scene.collides(q, "transit")

    for k, cand in enumerate(cands):
        tried += 1
        if batched is not None:
            sols = select_solutions(batched[k], valid=valid, max_solutions=config.ik_max_solutions, stats=stats)
        else:
            sols = ik_solutions(robot, cand.T_base_precut, np.vstack([*found[-2:], seeds]) if found else seeds,
                                valid=valid, max_solutions=config.ik_max_solutions, stats=stats)
        found += sols
        for qp in sols:
            chain = cartesian_path(robot, qp, cand.T_base_precut, cand.T_base_tcp, config.approach_step)
            if chain is None:
                continue
            chain = simplify_chain(robot, chain, cand.T_base_precut, cand.T_base_tcp, config.approach_tolerance)
            if path_first_collision(scene, chain, config.check_resolution, "approach") >= 0:
                continue
            goals.append((cand, chain))
            t0 = time.perf_counter()
            free = path_first_collision(scene, np.stack([q0, chain[0]]), config.check_resolution) < 0
            line_ms += (time.perf_counter() - t0) * 1e3
            if free:
                direct = len(goals) - 1
                break
        if direct >= 0 or len(goals) >= config.max_goals:
            break
    return _Goals(goals, direct, tried, line_ms, stats.get("solved", 0))


def _polyline(path: np.ndarray, chain: np.ndarray, retreat: bool, escaping: bool) -> tuple[np.ndarray, list[str], np.ndarray]:
    """The full polyline q_start -> pre-cut -> cut (-> pre-cut), its segments' collision modes
    and the waypoints where the robot rests (the cut)."""
    parts = [path, chain[1:]]
    if retreat:
        parts.append(chain[::-1][1:])
    full = np.concatenate(parts)
    n_transit = len(path) - 1  # segments
    modes = ["transit"] * n_transit + ["approach"] * (len(full) - 1 - n_transit)
    if escaping:
        modes[0] = "escape"
    stop = np.zeros(len(full), bool)
    stop[n_transit + len(chain) - 1] = True  # at rest at the cut
    return full, modes, stop


# 8 parameters: the robot, the scene's inputs (skeletons, target, extra obstacles, cloud, unseen cells), start, config
def plan_geometric(
    robot: Robot,
    skeletons: Sequence[BunchSkeleton],
    target: int,
    q_start: np.ndarray,
    config: MotionConfig,
    obstacles: Sequence[Primitive] = (),
    points: np.ndarray | None = None,
    unseen: np.ndarray | None = None,
) -> GeometricPlan | MotionResult:
    """Scene, start state, cut pose, IK and path of ``plan_motion``: a GeometricPlan, or the failure."""
    q0 = _check_input(robot, skeletons, target, q_start)
    clock = _Clock()
    info: dict[str, float | int | str] = {"planner": config.planner.name}

    def fail(status: PlanStatus, reason: str, cut: CutPose | None = None) -> MotionResult:
        return MotionResult(status, reason, None, cut, dict(clock.ms), info)

    if not skeletons:
        return fail(PlanStatus.NO_DETECTION, "no bunch skeleton given")
    if not robot.within_limits(q0):
        bad = [robot.joint_names[j] for j in np.flatnonzero((q0 < robot.lower) | (q0 > robot.upper))]
        return fail(PlanStatus.START_INVALID, f"q_start outside the joint limits at {bad}")
    # --- scene and start state ---
    scene, points = planning_scene(robot, skeletons, target, config, obstacles, points, unseen)
    if points is not None:
        info["n_points"] = int(len(points))
    clock.lap("scene")
    escaping, invalid = _start_state(scene, robot, skeletons, target, q0, config, obstacles, points, unseen, info)
    if invalid:
        return fail(PlanStatus.START_INVALID, invalid)
    # --- cut pose ---
    cands, counts = _cut_poses(robot, skeletons[target], target, scene, config)
    info["n_cut_candidates"] = len(cands)
    clock.lap("cut_pose")
    if not cands:
        return fail(PlanStatus.NO_CUT_POSE, f"no approach in the cone is free: {counts}")
    # --- IK ---
    rng = np.random.default_rng(config.seed)
    seeds = np.vstack([q0[None], robot.q_home[None], random_seeds(robot, config.ik_random_seeds, rng)])
    goals, direct, tried, line_ms, solved = _ik_goals(robot, scene, q0, cands, seeds, config)
    if not goals and solved and config.more_cut_candidates > len(cands):
        # reachable, but every arm pose or approach was blocked: a wider search, its new poses
        more, _ = _cut_poses(robot, skeletons[target], target, scene,
                             config.with_(max_cut_candidates=config.more_cut_candidates))
        new = [c for c in more if not any(np.allclose(c.T_base_tcp, d.T_base_tcp, atol=1e-9) for d in cands)]
        info["n_cut_candidates_more"] = len(new)
        if new:
            again = _ik_goals(robot, scene, q0, new, seeds, config.with_(max_cut_candidates=len(new)))
            goals, direct, line_ms = again.goals, again.direct, line_ms + again.line_ms
            tried, solved = tried + again.tried, solved + again.solved
    info["n_goals"] = len(goals)
    clock.lap("ik")
    clock.ms["ik"] -= line_ms
    if not goals and not solved:
        shift = rail_shift(robot, cands[:4], seeds, config)
        clock.lap("rail")
        where = "none within" if shift is None else f"after a rail shift of {shift:+.2f} m of at most"
        if shift is not None:
            info["rail_shift"] = shift
        return fail(PlanStatus.OUT_OF_REACH, f"none of the {tried} free cut poses is within the arm's reach from this "
                    f"base; {where} {config.rail_range:g} m along the rail", cands[0])
    if not goals:
        return fail(PlanStatus.IK_FAILED, f"no collision-free IK with a free straight approach for {tried} cut poses", cands[0])
    # --- plan (out of the soft start overlap first, when there is one) ---
    q_plan = q0
    if escaping:
        q_esc = _escape(scene, q0, [g[1][0] for g in goals] + [robot.q_home], config.start_escape, config.check_resolution)
        if q_esc is None:
            return fail(PlanStatus.START_INVALID, f"q_start overlaps {scene.escape_ignored[:3]} and no straight motion "
                        f"leaves them within {config.start_escape} rad")
        q_plan = q_esc
    if direct >= 0:
        out = PlanOutcome(np.stack([q0, goals[direct][1][0]]), direct, "straight line", line_ms, 0.0, 0)
    else:
        out = plan_path(scene, q_plan, [g[1][0] for g in goals], config.planner,
                        check_resolution=config.check_resolution, try_straight=escaping)
        out = out._replace(plan_ms=out.plan_ms + line_ms)
        if escaping and out.path is not None:
            out = out._replace(path=np.vstack([q0[None], out.path]))
    clock.ms["plan"] = out.plan_ms
    clock.ms["simplify"] = out.simplify_ms
    clock.restart()
    info["repairs"] = out.repairs
    info["plan_method"] = out.reason
    if out.path is None:
        return fail(PlanStatus.PLANNER_FAILED, out.reason, goals[0][0])
    cut, chain = goals[out.goal_index]
    path, modes, stop = _polyline(out.path, chain, config.retreat, escaping)
    info["path_length"] = path_length(path)
    info["n_waypoints"] = len(path)
    return GeometricPlan(scene, path, modes, stop, cut, [g[1][0] for g in goals], clock, info)


# 8 parameters: the robot, the scene's inputs (skeletons, target, extra obstacles, cloud, unseen cells), start, config
def plan_motion(
    robot: Robot,
    skeletons: Sequence[BunchSkeleton],
    target: int,
    q_start: np.ndarray,
    config: MotionConfig,
    obstacles: Sequence[Primitive] = (),
    points: np.ndarray | None = None,
    unseen: np.ndarray | None = None,
) -> MotionResult:
    """Plan a pick of bunch ``target`` (skeletons, obstacles, points and unseen cells in the
    robot base frame): the trajectory q_start -> pre-cut -> cut (at rest) -> pre-cut, densely
    validated, or a status saying why not. Raises HarvestError for malformed input only."""
    res = _plan_and_time(robot, skeletons, target, q_start, config, obstacles, points, unseen)
    if res.status == PlanStatus.VALIDATION_FAILED and config.margin_repair > 0:
        # repair: the checked polyline grazes something between its 0.01 rad check points;
        # plan again with every obstacle grown a little (the failing path is never returned)
        grown = config.with_(margin=config.margin + config.margin_repair)
        again = _plan_and_time(robot, skeletons, target, q_start, grown, obstacles, points, unseen)
        info = {**again.info, "margin_repair": config.margin_repair}
        ms = {k: res.timings_ms.get(k, 0.0) + again.timings_ms.get(k, 0.0) for k in {*res.timings_ms, *again.timings_ms}}
        return replace(again, info=info, timings_ms=ms)
    return res


# 8 parameters: the robot, the scene's inputs (skeletons, target, extra obstacles, cloud, unseen cells), start, config
def _plan_and_time(
    robot: Robot,
    skeletons: Sequence[BunchSkeleton],
    target: int,
    q_start: np.ndarray,
    config: MotionConfig,
    obstacles: Sequence[Primitive],
    points: np.ndarray | None,
    unseen: np.ndarray | None = None,
) -> MotionResult:
    geo = plan_geometric(robot, skeletons, target, q_start, config, obstacles, points, unseen)
    if isinstance(geo, MotionResult):
        return geo
    scene, path, modes, stop, cut, _, clock, info = geo
    stop = stop.copy()

    def fail(status: PlanStatus, reason: str, cut: CutPose | None = None) -> MotionResult:
        return MotionResult(status, reason, None, cut, dict(clock.ms), info)

    clock.restart()
    # --- time + validate, stopping at the waypoints of failing segments until it passes ---
    timed, why = None, ""
    # a failing segment first gets half the via-speed at its ends, then rest there; the last
    # try is stop-and-go, which stays exactly on the checked polyline
    scale = np.ones(len(path))
    for attempt in range(config.timing_repairs + 1):
        if attempt == config.timing_repairs:
            stop[:] = True
        k = config.speed_scale
        timed = time_path(path, robot.lower, robot.upper, robot.vmax * k, robot.amax * k, robot.jmax * k, config.dt,
                          robot.joint_names, blend=config.blend, stop=stop, scale=scale)
        clock.lap("time")
        if timed is None:
            return fail(PlanStatus.TIMING_FAILED, "Ruckig rejected a segment even at rest", cut)
        bad, why = _validate(scene, timed, modes, robot, config.check_resolution)
        clock.lap("validate")
        if bad < 0:
            info["timing_repairs"] = attempt
            info["duration"] = timed.trajectory.duration
            info["n_collision_checks"] = scene.n_checks
            return MotionResult(PlanStatus.OK, "ok", timed.trajectory, cut, dict(clock.ms), info)
        for w in (bad, bad + 1):
            if scale[w] > 0.5:
                scale[w] = 0.5
            else:
                stop[w] = True
    return fail(PlanStatus.VALIDATION_FAILED, f"the stop-and-go trajectory failed the dense check ({why})", cut)
