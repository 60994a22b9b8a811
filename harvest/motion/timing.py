"""Jerk-limited timing of a joint polyline with Ruckig (community 0.19, no offline waypoints).

Each polyline segment is one Ruckig trajectory from (p_i, v_i, 0) to (p_{i+1}, v_{i+1}, 0).
With zero via-velocities a segment is timed as a single path parameter along the line, so it
stays exactly on it (stop-and-go; safe but slow). Blending gives interior waypoints a via-velocity along the
bisector of the adjacent segments, scaled down at sharp corners; the segment then bends a
little off the polyline, so the caller re-checks the sampled trajectory and calls
``time_path`` again with ``stop`` set at the waypoints whose segments failed.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
from ruckig import InputParameter, Result, Ruckig, Synchronization
from ruckig import Trajectory as RuckigTrajectory

from harvest.types import Trajectory


class TimedPath(NamedTuple):
    trajectory: Trajectory
    """Sampled at fixed dt, ends at rest."""
    segment_of_sample: np.ndarray
    """(N,) index of the polyline segment each sample lies on."""
    durations: np.ndarray
    """(K-1,) [s] per segment."""
    via_velocities: np.ndarray
    """(K, n) [rad/s] used at the waypoints."""


def via_velocities(
    path: np.ndarray, vmax: np.ndarray, amax: np.ndarray, stop: np.ndarray, scale: float | np.ndarray = 1.0,
    accel_share: float = 0.5,
) -> np.ndarray:
    """(K, n) via-velocities: zero at the ends and where ``stop`` (K,) is set; elsewhere along
    the bisector of the adjacent segment directions. The speed respects vmax, falls to zero as
    the corner angle reaches 90 degrees, and a forward-backward pass keeps every waypoint's
    speed reachable from its neighbours' within the segment between them, using
    ``accel_share`` of the acceleration available along it (the rest goes to jerk ramps and
    to turning the velocity at corners). ``scale`` (scalar or (K,)) shrinks the speeds."""
    K, n = path.shape
    speed = np.zeros(K)
    dirs = np.zeros((K, n))
    scale = np.broadcast_to(np.asarray(scale, float), (K,))
    seg = np.diff(path, axis=0)
    lengths = np.linalg.norm(seg, axis=1)
    units = seg / np.maximum(lengths, 1e-12)[:, None]
    with np.errstate(divide="ignore"):
        a_path = np.array([np.min(amax / np.abs(u)) for u in units]) * accel_share  # along each segment
    for i in range(1, K - 1):
        if stop[i] or lengths[i - 1] < 1e-9 or lengths[i] < 1e-9:
            continue
        cos = float(np.dot(units[i - 1], units[i]))
        if cos <= 0.0:
            continue
        b = units[i - 1] + units[i]
        b /= np.linalg.norm(b)
        dirs[i] = b
        with np.errstate(divide="ignore"):
            speed[i] = scale[i] * cos * float(np.min(vmax / np.abs(b)))
    for i in range(1, K):  # forward: reachable from the previous waypoint
        speed[i] = min(speed[i], np.sqrt(speed[i - 1] ** 2 + 2 * a_path[i - 1] * lengths[i - 1]))
    for i in range(K - 2, -1, -1):  # backward: able to slow down for the next one
        speed[i] = min(speed[i], np.sqrt(speed[i + 1] ** 2 + 2 * a_path[i] * lengths[i]))
    return speed[:, None] * dirs


class _LineSegment:
    """A rest-to-rest straight joint segment timed as one path parameter s in [0, 1] with the
    tightest per-joint limits mapped onto s: exactly on the line, every joint within its own
    limits. (Ruckig's multi-DOF Phase synchronisation silently falls back to Time
    synchronisation when the joints' limit ratios differ, and then leaves the line.)"""

    def __init__(self, traj: RuckigTrajectory, a: np.ndarray, b: np.ndarray):
        self._traj, self._a, self._d = traj, a, b - a
        self.duration = traj.duration

    def at_time(self, t: float):
        s, sd, sdd = (x[0] for x in self._traj.at_time(t))
        return self._a + s * self._d, sd * self._d, sdd * self._d


def _line(p0: np.ndarray, p1: np.ndarray, vmax: np.ndarray, amax: np.ndarray, jmax: np.ndarray) -> _LineSegment | None:
    d = np.abs(p1 - p0)
    if d.max() < 1e-12:
        d = np.full_like(d, 1e-12)
    with np.errstate(divide="ignore"):
        lim = [float(np.min(x / d)) for x in (vmax, amax, jmax)]
    otg, inp = Ruckig(1), InputParameter(1)
    inp.current_position, inp.current_velocity, inp.current_acceleration = [0.0], [0.0], [0.0]
    inp.target_position, inp.target_velocity, inp.target_acceleration = [1.0], [0.0], [0.0]
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = [lim[0]], [lim[1]], [lim[2]]
    traj = RuckigTrajectory(1)
    return _LineSegment(traj, p0, p1) if otg.calculate(inp, traj) == Result.Working else None


def _segment(otg: Ruckig, inp: InputParameter, p0, v0, p1, v1, exact: bool):
    if exact:  # at rest at both ends: exactly on the line
        return _line(p0, p1, inp.max_velocity, inp.max_acceleration, inp.max_jerk)
    inp.current_position, inp.current_velocity, inp.current_acceleration = p0, v0, np.zeros(len(p0))
    inp.target_position, inp.target_velocity, inp.target_acceleration = p1, v1, np.zeros(len(p0))
    inp.synchronization = Synchronization.Time
    traj = RuckigTrajectory(len(p0))
    res = otg.calculate(inp, traj)
    return traj if res == Result.Working else None


# 11 parameters: the joint limits as arrays (any robot, any speed scale), then keyword options
def time_path(
    path: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    vmax: np.ndarray,
    amax: np.ndarray,
    jmax: np.ndarray,
    dt: float,
    joint_names: tuple[str, ...],
    *,
    blend: bool = True,
    stop: np.ndarray | None = None,
    scale: float | np.ndarray = 1.0,
) -> TimedPath | None:
    """Time the polyline ``path`` (K, n); ``stop`` (K,) forces rest at those waypoints and
    ``scale`` (scalar or (K,)) shrinks the via-velocities.
    Returns None if Ruckig rejects a segment even at rest."""
    path = np.asarray(path, float)
    K, n = path.shape
    stop = np.zeros(K, bool) if stop is None else np.asarray(stop, bool).copy()
    v = via_velocities(path, vmax, amax, stop, scale) if blend else np.zeros((K, n))
    otg = Ruckig(n)
    inp = InputParameter(n)
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = vmax, amax, jmax
    inp.min_position, inp.max_position = lower, upper
    segs: list[Any] = []
    for i in range(K - 1):
        exact = not v[i].any() and not v[i + 1].any()
        traj = _segment(otg, inp, path[i], v[i], path[i + 1], v[i + 1], exact)
        if traj is None and not exact:  # fall back to rest at both ends of this segment
            v[i] = v[i + 1] = 0.0
            if i > 0:  # the previous segment must now end at rest too
                segs[-1] = _segment(otg, inp, path[i - 1], v[i - 1], path[i], v[i], not v[i - 1].any())
                if segs[-1] is None:
                    return None
            traj = _segment(otg, inp, path[i], v[i], path[i + 1], v[i + 1], True)
        if traj is None:
            return None
        segs.append(traj)
    durations = np.array([s.duration for s in segs])
    starts = np.concatenate([[0.0], np.cumsum(durations)])
    total = starts[-1]
    N = int(np.ceil(total / dt - 1e-9)) + 1
    t = np.arange(N) * dt
    q, qd, qdd = np.empty((N, n)), np.zeros((N, n)), np.zeros((N, n))
    seg_idx = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, K - 2)
    for k in range(N):
        s = seg_idx[k]
        tl = min(t[k] - starts[s], durations[s])
        p, vel, acc = segs[s].at_time(tl)
        q[k], qd[k], qdd[k] = p, vel, acc
    q[-1], qd[-1], qdd[-1] = path[-1], 0.0, 0.0  # rest at the end (held until the next sample)
    return TimedPath(Trajectory(tuple(joint_names), dt, t, q, qd, qdd), seg_idx, durations, v)
