"""Inverse kinematics of the TCP: closed form where the robot has a solver
(``Robot.analytic_ik``), else damped least squares on SE(3) log error, many seeds.

Joint limits are not clamped inside the loop (that stalls it, see LIBRARY_NOTES); instead
joints whose range spans 2*pi are wrapped into range after convergence, and out-of-range
solutions are dropped and the next seed is tried.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator, Sequence
from typing import NamedTuple

import numpy as np
import pinocchio as pin

from harvest.motion.batch_ik import (
    DLS_DAMPING,
    DLS_MAX_ITER,
    DLS_MAX_STEP,
    DLS_TOL_POS,
    DLS_TOL_ROT,
    dls_error,
    solve_batch,
)
from harvest.motion.robot import Robot


class IKResult(NamedTuple):
    q: np.ndarray
    """(nq,) [rad] last iterate (wrapped into limits where possible)."""
    success: bool
    """Converged within tolerance and inside the joint limits."""
    iterations: int
    pos_error: float
    """[m]"""
    rot_error: float
    """[rad]"""


def wrap_into_limits(robot: Robot, q: np.ndarray) -> np.ndarray:
    """Shift joints by multiples of 2*pi to land inside [lower, upper] where that is possible
    (``q`` (nq,) or (k, nq): elementwise)."""
    q = np.array(q, dtype=float)
    two_pi = 2 * np.pi
    k = np.ceil((robot.lower - q) / two_pi - 1e-12)  # smallest shift that reaches the lower bound
    shifted = q + k * two_pi
    ok = shifted <= robot.upper + 1e-12
    q[ok] = shifted[ok]
    return q


def pose_error(T_a: np.ndarray, T_b: np.ndarray) -> tuple[float, float]:
    """(position [m], rotation [rad]) distance between two poses."""
    dp = float(np.linalg.norm(T_a[:3, 3] - T_b[:3, 3]))
    c = (np.trace(T_a[:3, :3].T @ T_b[:3, :3]) - 1.0) / 2.0
    return dp, float(np.arccos(np.clip(c, -1.0, 1.0)))


# 8 parameters: the target and the damped least squares' settings, keyword options
def solve_ik(
    robot: Robot,
    T_target: np.ndarray,
    q0: np.ndarray,
    *,
    max_iter: int = DLS_MAX_ITER,
    tol_pos: float = DLS_TOL_POS,
    tol_rot: float = DLS_TOL_ROT,
    damping: float = DLS_DAMPING,
    max_step: float = DLS_MAX_STEP,
) -> IKResult:
    """One DLS solve from seed ``q0`` to the base-frame TCP pose ``T_target`` (4, 4)."""
    model, data, fid = robot.model, robot.data, robot.tcp_id
    target = pin.SE3(np.asarray(T_target, float))
    q = np.array(q0, dtype=float)
    eye6 = np.eye(6)
    checkpoint = np.inf  # error norm 10 iterations ago
    for it in range(max_iter + 1):
        pin.forwardKinematics(model, data, q)
        dM = pin.updateFramePlacement(model, data, fid).actInv(target)
        err = pin.log6(dM).vector  # LOCAL-frame twist taking the TCP onto the target
        pe, re = float(np.linalg.norm(err[:3])), float(np.linalg.norm(err[3:]))
        if pe < tol_pos and re < tol_rot:
            qw = wrap_into_limits(robot, q)
            return IKResult(qw, robot.within_limits(qw), it, pe, re)
        if it == max_iter:
            break
        if it % 10 == 0:  # a seed that stopped converging (out of reach, at a singularity) gives up
            e = dls_error(pe, re)
            if it and e > 0.9 * checkpoint:
                break
            checkpoint = e
        J = pin.computeFrameJacobian(model, data, q, fid, pin.LOCAL)
        J = pin.Jlog6(dM.inverse()) @ J  # d(err)/dq = -this (pinocchio IK example)
        lam = damping + 0.1 * dls_error(pe, re) ** 2  # more damping far from the goal
        dq = J.T @ np.linalg.solve(J @ J.T + lam * eye6, err)
        n = np.abs(dq).max()
        if n > max_step:
            dq *= max_step / n
        q = q + dq
    return IKResult(wrap_into_limits(robot, q), False, it, pe, re)


# 8 parameters: the target, the seeds and keyword options passed on to solve_ik
def ik_solutions(
    robot: Robot,
    T_target: np.ndarray,
    seeds: Sequence[np.ndarray] | np.ndarray,
    *,
    valid: Callable[[np.ndarray], bool] | None = None,
    max_solutions: int = 4,
    distinct_tol: float = 0.1,
    stats: dict[str, int] | None = None,
    **solve_kwargs,
) -> list[np.ndarray]:
    """Distinct solutions (max |dq| > ``distinct_tol`` [rad] apart) that pass ``valid``
    (e.g. a collision check), in seed order, at most ``max_solutions``. ``stats['solved']``
    counts the seeds that reached the pose before ``valid`` (kinematic reach)."""
    candidates: Iterable[np.ndarray]
    if robot.analytic_ik is not None:
        candidates = analytic_solutions(robot, T_target, np.asarray(seeds, float)[0])
    elif robot.ik_chain is not None:
        candidates = batch_solutions(robot, np.asarray(T_target, float)[None], seeds, **solve_kwargs)[0]
    else:
        candidates = (res.q for res in (solve_ik(robot, T_target, seed, **solve_kwargs) for seed in seeds)
                      if res.success)
    return select_solutions(candidates, valid=valid, max_solutions=max_solutions, distinct_tol=distinct_tol,
                            stats=stats)


def select_solutions(candidates: Iterable[np.ndarray], *, valid: Callable[[np.ndarray], bool] | None = None,
                     max_solutions: int = 4, distinct_tol: float = 0.1,
                     stats: dict[str, int] | None = None) -> list[np.ndarray]:
    """The first ``max_solutions`` of ``candidates`` (IK solutions in order) that are distinct
    and pass ``valid``; ``stats['solved']`` counts the candidates looked at."""
    out: list[np.ndarray] = []
    for q in candidates:
        if stats is not None:
            stats["solved"] = stats.get("solved", 0) + 1
        if any(np.abs(q - s).max() < distinct_tol for s in out):
            continue
        if valid is not None and not valid(q):
            continue
        out.append(q)
        if len(out) >= max_solutions:
            break
    return out


# 8 parameters: the targets, the seeds and the damped least squares' settings
def batch_solutions(robot: Robot, T_targets: np.ndarray, seeds: Sequence[np.ndarray] | np.ndarray, *,
                    max_iter: int = DLS_MAX_ITER, tol_pos: float = DLS_TOL_POS, tol_rot: float = DLS_TOL_ROT,
                    damping: float = DLS_DAMPING, max_step: float = DLS_MAX_STEP) -> list[list[np.ndarray]]:
    """Per TCP pose of ``T_targets`` (K, 4, 4), the seeds' converged solutions in seed order,
    wrapped into the joint limits, inside them and checked with Pinocchio FK: damped least
    squares from all K x S seeds at once (``Robot.ik_chain``, numpy over the seeds)."""
    assert robot.ik_chain is not None
    S = np.asarray(seeds, float).reshape(-1, robot.nq)
    K = len(T_targets)
    Q, ok = solve_batch(robot.ik_chain, np.repeat(np.asarray(T_targets, float), len(S), axis=0), np.tile(S, (K, 1)),
                        max_iter=max_iter, tol_pos=tol_pos, tol_rot=tol_rot, damping=damping, max_step=max_step)
    out: list[list[np.ndarray]] = [[] for _ in range(K)]
    for i in np.flatnonzero(ok):
        k = i // len(S)
        q = wrap_into_limits(robot, Q[i])
        if not robot.within_limits(q):
            continue
        pe, re = pose_error(robot.fk_tcp(q), T_targets[k])
        if pe <= tol_pos * 1.001 and re <= tol_rot * 1.001:
            out[k].append(q)
    return out


def uses_batch(robot: Robot) -> bool:
    """Whether the robot solves IK as one batched damped least squares (``batch_solutions``):
    a serial chain without a closed form."""
    return robot.analytic_ik is None and robot.ik_chain is not None


def analytic_solutions(robot: Robot, T_target: np.ndarray, near: np.ndarray,
                       tol_pos: float = 1e-5, tol_rot: float = 1e-4, limit: int | None = None) -> list[np.ndarray]:
    """Every closed-form solution for the TCP pose ``T_target`` inside the joint limits, checked
    with Pinocchio FK, nearest to ``near`` first (max |dq|), as the seeded search would find them;
    the first ``limit`` only, where given (the rest are not FK-checked)."""
    assert robot.analytic_ik is not None
    raw = robot.analytic_ik.flange_solutions(np.asarray(T_target, float) @ np.linalg.inv(robot.T_flange_tcp))
    Q = wrap_into_limits(robot, raw)  # elementwise: every solution at once
    Q = Q[np.all((Q >= robot.lower - 1e-9) & (Q <= robot.upper + 1e-9), axis=1)]  # robot.within_limits, row-wise
    if len(Q) == 0:
        return []
    order = np.argsort(np.abs(Q - near).max(axis=1), kind="stable")
    out = []
    for q in Q[order]:
        pe, re = pose_error(robot.fk_tcp(q), T_target)
        if pe <= tol_pos and re <= tol_rot:
            out.append(q)
            if len(out) == limit:
                break
    return out


def random_seeds(robot: Robot, n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, nq) seeds uniform within the joint limits."""
    return rng.uniform(robot.lower, robot.upper, size=(n, robot.nq))


def cartesian_path(
    robot: Robot, q0: np.ndarray, T_from: np.ndarray, T_to: np.ndarray, step: float, max_joint_step: float = 0.2
) -> np.ndarray | None:
    """Joint waypoints (K, nq) that move the TCP on the straight line T_from -> T_to (fixed
    orientation), each IK warm-started from the previous; None if IK fails or the arm would
    jump (a branch switch) by more than ``max_joint_step`` [rad] between waypoints."""
    n = max(1, int(np.ceil(np.linalg.norm(T_to[:3, 3] - T_from[:3, 3]) / step - 1e-9)))
    out = [np.asarray(q0, float)]
    for s in np.linspace(0.0, 1.0, n + 1)[1:]:
        T = T_to.copy()
        T[:3, 3] = (1 - s) * T_from[:3, 3] + s * T_to[:3, 3]
        if robot.analytic_ik is not None:
            sols = analytic_solutions(robot, T, out[-1], limit=1)  # the nearest is the one taken
            if not sols or np.abs(sols[0] - out[-1]).max() > max_joint_step:
                return None
            out.append(sols[0])
            continue
        res = solve_ik(robot, T, out[-1], max_iter=30)
        if not res.success or np.abs(res.q - out[-1]).max() > max_joint_step:
            return None
        out.append(res.q)
    return np.array(out)


def _line_samples(robot: Robot, q_a: np.ndarray, q_b: np.ndarray, p0: np.ndarray, p1: np.ndarray, R: np.ndarray,
                  n: int) -> Iterator[tuple[float, float]]:
    """(distance [m] from the segment p0-p1, rotation [rad] from R) of the TCP at the ``n``
    inner points of the joint-space line q_a -> q_b, the middle ones first (they stray most)."""
    d = p1 - p0
    L2 = max(float(d @ d), 1e-12)
    s_all = np.linspace(0.0, 1.0, n + 2)[1:-1]
    for k in np.argsort(np.abs(s_all - 0.5), kind="stable"):
        T = robot.fk_tcp(q_a + s_all[k] * (q_b - q_a))
        p = T[:3, 3]
        t = np.clip((p - p0) @ d / L2, 0.0, 1.0)
        # pose_error's rotation angle against R, without building a (4, 4) pose for it
        c = (np.trace(T[:3, :3].T @ R) - 1.0) / 2.0
        yield float(np.linalg.norm(p - (p0 + t * d))), float(np.arccos(np.clip(c, -1.0, 1.0)))


LINE_SAMPLES = 6
"""Inner points at which a joint-space line's TCP is held to the Cartesian line."""


def line_error(robot: Robot, q_a: np.ndarray, q_b: np.ndarray, p0: np.ndarray, p1: np.ndarray, R: np.ndarray,
               n: int = LINE_SAMPLES) -> tuple[float, float]:
    """Worst (distance [m] from the segment p0-p1, rotation [rad] from R) of the TCP along the
    joint-space line q_a -> q_b, sampled at ``n`` inner points."""
    worst_p = worst_r = 0.0
    for pe, re in _line_samples(robot, q_a, q_b, p0, p1, R, n):
        worst_p, worst_r = max(worst_p, pe), max(worst_r, re)
    return worst_p, worst_r


# 8 parameters: line_error's, and the two tolerances it is held to
def _line_within(robot: Robot, q_a: np.ndarray, q_b: np.ndarray, p0: np.ndarray, p1: np.ndarray, R: np.ndarray,
                 tol: float, tol_rot: float) -> bool:
    """Whether :func:`line_error` is within (``tol``, ``tol_rot``); stops at the first sample that is not."""
    return all(pe <= tol and re <= tol_rot for pe, re in _line_samples(robot, q_a, q_b, p0, p1, R, LINE_SAMPLES))


def simplify_chain(
    robot: Robot, chain: np.ndarray, T_from: np.ndarray, T_to: np.ndarray, tol: float = 0.001, tol_rot: float = 0.01
) -> np.ndarray:
    """Fewest waypoints of a Cartesian chain such that the joint-space lines between them keep
    the TCP within ``tol`` [m] of the straight line and ``tol_rot`` [rad] of the orientation
    (greedy, farthest reach first). Fewer, longer segments time much better."""
    p0, p1, R = T_from[:3, 3], T_to[:3, 3], T_to[:3, :3]
    keep = [0]
    i = 0
    while i < len(chain) - 1:
        j = len(chain) - 1
        while j > i + 1:
            if _line_within(robot, chain[i], chain[j], p0, p1, R, tol, tol_rot):
                break
            j -= 1
        keep.append(j)
        i = j
    return chain[keep]
