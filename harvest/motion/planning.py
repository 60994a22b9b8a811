"""Joint-space planning with OMPL (2.0.1 nanobind bindings) and dense path checks.

``plan_path`` first tries the straight joint-space line to each goal (checked densely), then
runs the configured OMPL planner towards all goals at once (``GoalStates``) and simplifies.
OMPL's own motion checks run at ``plan_resolution``; every returned path is re-checked at
``check_resolution`` (0.01 rad). When that dense check fails, the planner is run again with a
finer motion resolution (the repair), and a failing path is never returned.
"""

from __future__ import annotations

import collections
import functools
import time
from collections.abc import Callable, Sequence
from typing import NamedTuple, ParamSpec, TypeVar

import numpy as np
from ompl import base as ob
from ompl import geometric as og
from ompl import util as ou

from harvest import kernels
from harvest.errors import HarvestError
from harvest.motion.collision import CollisionScene
from harvest.motion.motion_config import PLANNERS, PlannerConfig

__all__ = ["PLANNERS", "PlanOutcome", "checkpoints", "densify", "path_first_collision", "path_length", "plan_path"]

_P = ParamSpec("_P")
_R = TypeVar("_R")


def _quiet_ompl(fn: Callable[_P, _R]) -> Callable[_P, _R]:
    """Run ``fn`` with OMPL's console log off (it reports every failed attempt), then restore
    the level: importing this module leaves the process's OMPL logging alone."""

    @functools.wraps(fn)
    def quiet(*args: _P.args, **kwargs: _P.kwargs) -> _R:
        level = ou.getLogLevel()
        ou.setLogLevel(ou.LOG_NONE)
        try:
            return fn(*args, **kwargs)
        finally:
            ou.setLogLevel(level)

    return quiet


def densify(path: np.ndarray, resolution: float) -> np.ndarray:
    """Configurations along the polyline ``path`` (K, n) with max |dq| <= ``resolution``
    between neighbours (the waypoints included)."""
    path = np.asarray(path, float)
    out = [path[:1]]
    for a, b in zip(path[:-1], path[1:]):
        n = max(1, int(np.ceil(np.abs(b - a).max() / resolution - 1e-9)))
        s = np.arange(1, n + 1)[:, None] / n
        out.append(a + s * (b - a))
    return np.concatenate(out)


def checkpoints(qs: np.ndarray, resolution: float) -> np.ndarray:
    """Configurations to collision-check along a finely sampled motion ``qs`` (N, n): a
    subsequence (first and last included) in which every skipped sample lies within
    ``resolution`` (max |dq|) of the last kept one, plus linear fill-ins (as :func:`densify`'s)
    where two samples are farther apart than that. Near rest, most samples are skipped. One
    compiled loop (``harvest.kernels.checkpoints``)."""
    qs = np.ascontiguousarray(qs, float)
    if qs.ndim != 2 or len(qs) == 0:
        raise HarvestError(f"checkpoints needs a (N >= 1, n) motion, got shape {qs.shape}")
    return kernels.checkpoints(qs, float(resolution))


def path_first_collision(scene: CollisionScene, path: np.ndarray, resolution: float, mode: str = "transit") -> int:
    """Index of the first colliding polyline segment of ``path`` at ``resolution``, or -1."""
    path = np.asarray(path, float)
    if scene.collides(path[0], mode):
        return 0
    for k, (a, b) in enumerate(zip(path[:-1], path[1:])):
        if scene.first_collision(densify(np.stack([a, b]), resolution)[1:], mode) >= 0:
            return k
    return -1


def path_length(path: np.ndarray) -> float:
    """Sum of joint-space Euclidean segment lengths [rad]."""
    path = np.asarray(path, float)
    return float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum()) if len(path) > 1 else 0.0


class PlanOutcome(NamedTuple):
    path: np.ndarray | None
    """(K, n) waypoints from q_start to one goal, densely checked; None on failure."""
    goal_index: int
    """Which goal was reached (-1 on failure)."""
    reason: str
    plan_ms: float
    simplify_ms: float
    repairs: int
    """How many times a path failed the dense check and was replanned."""


def _termination(iterations: int, seconds: float) -> tuple[ob.PlannerTerminationCondition, list[int]]:
    """Stop after ``iterations`` planner loop iterations (0: no such limit) or ``seconds``: the
    iterations end a search on any machine at the same point, so a run repeats exactly whatever
    the load; the seconds only guard against a very slow machine. Also the iteration counter."""
    spent = [0]

    def out_of_iterations() -> bool:
        spent[0] += 1
        return 0 < iterations < spent[0]

    return ob.plannerOrTerminationCondition(ob.PlannerTerminationCondition(out_of_iterations),
                                            ob.timedPlannerTerminationCondition(seconds)), spent


@functools.lru_cache(maxsize=256)
def _bisection(nd: int) -> np.ndarray:
    """The inner states 1 .. nd-1 of a segment in OMPL's DiscreteMotionValidator order: the
    middle, then the middles of each half, breadth first."""
    out, queue = [], collections.deque([(1, nd - 1)] if nd >= 2 else [])
    while queue:
        lo, hi = queue.popleft()
        mid = (lo + hi) // 2
        out.append(mid)
        if lo < mid:
            queue.append((lo, mid - 1))
        if hi > mid:
            queue.append((mid + 1, hi))
    return np.array(out, float)


BATCHED_MOTIONS = ("RRTConnect",)
"""Planners whose motion checks go through :class:`_SegmentValidator` (they, and the path
simplifier, only ask whether a whole segment is free; KPIECE and others also ask where a
segment stops being free, which that validator does not answer)."""


class _SegmentValidator(ob.MotionValidator):
    """OMPL's DiscreteMotionValidator with each segment's states checked as one batch
    (``CollisionScene.first_collision``, which certifies them at once): the end first, then the
    inner states in the same bisection order, stopping at the first collision, so the answers,
    the exact checks and their count are the ones one validity call per state would give."""

    def __init__(self, si, space, scene: CollisionScene, n: int):
        super().__init__(si)
        self._space, self._scene, self._n = space, scene, n

    def checkMotion(self, s1, s2) -> bool:  # noqa: N802 - OMPL's name
        n = self._n
        a = np.fromiter((s1[i] for i in range(n)), float, n)
        b = np.fromiter((s2[i] for i in range(n)), float, n)
        nd = int(self._space.validSegmentCount(s1, s2))
        inner = a + (b - a) * (_bisection(nd) / nd)[:, None]  # OMPL's interpolate, at mid / nd
        return self._scene.first_collision(np.concatenate([b[None], inner]), "transit") < 0


def _make_setup(scene: CollisionScene, lower: np.ndarray, upper: np.ndarray, resolution: float, planner: str, rng_range: float):
    n = len(lower)
    space = ob.RealVectorStateSpace(n)
    bounds = ob.RealVectorBounds(n)
    for i in range(n):
        bounds.setLow(i, float(lower[i]))
        bounds.setHigh(i, float(upper[i]))
    space.setBounds(bounds)
    ss = og.SimpleSetup(space)
    buf = np.empty(n)

    def valid(state) -> bool:
        for i in range(n):
            buf[i] = state[i]
        return not scene.collides(buf, "transit")

    ss.setStateValidityChecker(valid)
    si = ss.getSpaceInformation()
    si.setStateValidityCheckingResolution(resolution / space.getMaximumExtent())
    if planner in BATCHED_MOTIONS:
        si.setMotionValidator(_SegmentValidator(si, space, scene, n))
    if planner not in PLANNERS:
        raise ValueError(f"unknown planner {planner!r} (valid: {', '.join(PLANNERS)})")
    p = getattr(og, planner)(si)
    if rng_range > 0 and hasattr(p, "setRange"):
        p.setRange(rng_range)
    ss.setPlanner(p)
    return ss, space, si, valid


def _state(space, q: np.ndarray):
    s = space.allocState()
    for i, v in enumerate(q):
        s[i] = float(v)
    return s


@_quiet_ompl
def plan_path(
    scene: CollisionScene,
    q_start: np.ndarray,
    goals: Sequence[np.ndarray],
    config: PlannerConfig | None = None,
    *,
    check_resolution: float = 0.01,
    try_straight: bool = True,
) -> PlanOutcome:
    """A collision-free (transit mode) joint path from ``q_start`` to one of ``goals``: the
    straight line if it is free (``try_straight``), else ``config.name`` (OMPL) within
    ``config.planner_time``; every path re-checked at ``check_resolution`` [rad]."""
    cfg = config if config is not None else PlannerConfig()
    planner, time_limit, simplify_time, planner_range = cfg.name, cfg.planner_time, cfg.simplify_time, cfg.planner_range
    iterations = cfg.planner_iterations
    plan_resolution, repairs, seed = cfg.plan_resolution, cfg.repairs, cfg.seed
    robot = scene.robot
    q_start = np.asarray(q_start, float)
    t0 = time.perf_counter()
    # 1) the straight line, shortest goals first
    order = sorted(range(len(goals)), key=lambda i: float(np.abs(goals[i] - q_start).max()))
    for i in order if try_straight else ():
        line = np.stack([q_start, goals[i]])
        if path_first_collision(scene, line, check_resolution) < 0:
            return PlanOutcome(line, i, "straight line", (time.perf_counter() - t0) * 1e3, 0.0, 0)
    plan_ms = simplify_ms = 0.0
    plan_ms += (time.perf_counter() - t0) * 1e3
    resolution = plan_resolution
    for attempt in range(repairs + 1):
        ou.RNG.setSeed(seed + attempt + 1)  # reproducible runs
        t0 = time.perf_counter()
        ss, space, si, _ = _make_setup(scene, robot.lower, robot.upper, resolution, planner, planner_range)
        ss.setStartState(_state(space, q_start))
        goal = ob.GoalStates(si)
        for g in goals:
            goal.addState(_state(space, g))
        ss.setGoal(goal)
        ptc, spent = _termination(iterations, time_limit)
        solved = ss.solve(ptc)
        plan_ms += (time.perf_counter() - t0) * 1e3
        if not solved or not ss.haveExactSolutionPath():
            budget = f"{iterations} iterations" if 0 < iterations < spent[0] else f"{time_limit:.2f} s"
            return PlanOutcome(None, -1, f"{planner} found no path in {budget}", plan_ms, simplify_ms, attempt)
        t0 = time.perf_counter()
        sol = ss.getSolutionPath()
        if simplify_time > 0:
            # Fixed-work shortcutting, not simplifySolution(seconds): a time budget makes the
            # result depend on machine load, and runs must repeat exactly for the same seed.
            ps = og.PathSimplifier(si)
            ps.reduceVertices(sol)
            ps.collapseCloseVertices(sol)
            ps.reduceVertices(sol)
        states = sol.getStates()
        path = np.array([[s[i] for i in range(robot.nq)] for s in states])
        simplify_ms += (time.perf_counter() - t0) * 1e3
        # which goal did it reach?
        gi = int(np.argmin([np.abs(path[-1] - g).max() for g in goals]))
        path[-1] = goals[gi]
        path[0] = q_start
        t0 = time.perf_counter()
        bad = path_first_collision(scene, path, check_resolution)
        plan_ms += (time.perf_counter() - t0) * 1e3
        if bad < 0:
            return PlanOutcome(path, gi, "planned", plan_ms, simplify_ms, attempt)
        resolution = max(check_resolution, resolution / 3)  # repair: finer motion checks
    return PlanOutcome(None, -1, f"every path failed the dense check after {repairs} repairs", plan_ms, simplify_ms, repairs)
