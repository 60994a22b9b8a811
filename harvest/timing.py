"""Jerk-limited timing of a joint polyline with Ruckig (community 0.19, no offline waypoints).

Each polyline segment is one Ruckig trajectory from (p_i, v_i, 0) to (p_{i+1}, v_{i+1}, 0).
With zero via-velocities and ``Synchronization.Phase`` a segment stays exactly on its straight
line (stop-and-go; safe but slow). Blending gives interior waypoints a via-velocity along the
bisector of the adjacent segments, scaled down at sharp corners; the segment then bends a
little off the polyline, so the caller re-checks the sampled trajectory and calls
``time_path`` again with ``stop`` set at the waypoints whose segments failed.
"""

from __future__ import annotations

from typing import NamedTuple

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


def via_velocities(path: np.ndarray, vmax: np.ndarray, amax: np.ndarray, stop: np.ndarray, scale: float = 1.0) -> np.ndarray:
    """(K, n) via-velocities: zero at the ends and where ``stop`` (K,) is set; elsewhere along
    the bisector of the adjacent segment directions, at a speed that (a) respects vmax,
    (b) could be reached or shed within half of the shorter adjacent segment at amax, and
    (c) falls to zero as the corner angle reaches 90 degrees."""
    K, n = path.shape
    v = np.zeros((K, n))
    for i in range(1, K - 1):
        if stop[i]:
            continue
        d_in, d_out = path[i] - path[i - 1], path[i + 1] - path[i]
        l_in, l_out = np.linalg.norm(d_in), np.linalg.norm(d_out)
        if l_in < 1e-9 or l_out < 1e-9:
            continue
        u_in, u_out = d_in / l_in, d_out / l_out
        cos = float(np.dot(u_in, u_out))
        if cos <= 0.0:
            continue
        b = u_in + u_out
        b /= np.linalg.norm(b)
        # speed s along b: s * |b_j| <= vmax_j and (s b_j)^2 <= amax_j * |dq_j| over half a segment
        L = min(l_in, l_out) / 2
        with np.errstate(divide="ignore"):
            s_v = np.min(vmax / np.abs(b))
            s_a = np.min(np.sqrt(amax * L * np.abs(b)) / np.abs(b))
        v[i] = scale * cos * min(s_v, s_a) * b
    return v


def _segment(otg: Ruckig, inp: InputParameter, p0, v0, p1, v1, exact: bool) -> RuckigTrajectory | None:
    inp.current_position, inp.current_velocity, inp.current_acceleration = p0, v0, np.zeros(len(p0))
    inp.target_position, inp.target_velocity, inp.target_acceleration = p1, v1, np.zeros(len(p0))
    inp.synchronization = Synchronization.Phase if exact else Synchronization.Time
    traj = RuckigTrajectory(len(p0))
    res = otg.calculate(inp, traj)
    return traj if res == Result.Working else None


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
    scale: float = 1.0,
) -> TimedPath | None:
    """Time the polyline ``path`` (K, n); ``stop`` (K,) forces rest at those waypoints.
    Returns None if Ruckig rejects a segment even at rest."""
    path = np.asarray(path, float)
    K, n = path.shape
    stop = np.zeros(K, bool) if stop is None else np.asarray(stop, bool).copy()
    v = via_velocities(path, vmax, amax, stop, scale) if blend else np.zeros((K, n))
    otg = Ruckig(n)
    inp = InputParameter(n)
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = vmax, amax, jmax
    inp.min_position, inp.max_position = lower, upper
    segs = []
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
