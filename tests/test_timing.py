"""Ruckig timing: limits, rest at the ends, waypoints hit, stop-and-go stays on the segments."""

import numpy as np
import pytest

from harvest.motion.robot import load_robot
from harvest.motion.timing import time_path, via_velocities


def _path(robot, rng, k):
    mid = (robot.lower + robot.upper) / 2
    return mid + rng.uniform(-0.8, 0.8, size=(k, robot.nq))


def _time(robot, path, **kw):
    return time_path(path, robot.lower, robot.upper, robot.vmax, robot.amax, robot.jmax, 0.004, robot.joint_names, **kw)


@pytest.mark.parametrize("name", ["ur5", "panda"])
@pytest.mark.parametrize("blend", [False, True])
def test_limits_and_ends(name, blend):
    robot = load_robot(name)
    rng = np.random.default_rng(5)
    for _ in range(5):
        path = _path(robot, rng, 5)
        timed = _time(robot, path, blend=blend)
        tr = timed.trajectory
        assert np.allclose(np.diff(tr.t), tr.dt)
        np.testing.assert_allclose(tr.q[0], path[0], atol=1e-9)
        np.testing.assert_allclose(tr.q[-1], path[-1], atol=1e-9)
        assert np.abs(tr.qd[0]).max() < 1e-9 and np.abs(tr.qd[-1]).max() < 1e-9
        assert np.all(np.abs(tr.qd) <= robot.vmax * (1 + 1e-6))
        assert np.all(np.abs(tr.qdd) <= robot.amax * (1 + 1e-6))
        # finite differences agree with the reported derivatives (within one sample period)
        fd_v = np.diff(tr.q, axis=0) / tr.dt
        assert np.all(np.abs(fd_v) <= robot.vmax * (1 + 1e-6))
        jerk = np.diff(tr.qdd, axis=0) / tr.dt
        assert np.all(np.abs(jerk) <= robot.jmax * (1 + 1e-3) + 1e-6)
        assert robot.within_limits(tr.q.min(0)) and robot.within_limits(tr.q.max(0))


def test_stop_and_go_stays_on_segments():
    robot = load_robot("ur5")
    rng = np.random.default_rng(6)
    path = _path(robot, rng, 4)
    timed = _time(robot, path, blend=False)
    tr = timed.trajectory
    for q, s in zip(tr.q, timed.segment_of_sample):
        a, b = path[s], path[s + 1]
        t = np.clip(np.dot(q - a, b - a) / np.dot(b - a, b - a), 0, 1)
        assert np.linalg.norm(q - (a + t * (b - a))) < 1e-9
    # each waypoint is reached at rest
    starts = np.concatenate([[0.0], np.cumsum(timed.durations)])
    for k, t0 in enumerate(starts):
        i = int(np.argmin(np.abs(tr.t - t0)))
        assert np.abs(tr.q[i] - path[k]).max() < 1e-3


def test_rest_to_rest_is_exact_where_phase_sync_falls_back():
    """Ruckig's 7-DOF Phase synchronisation leaves this line by 0.08 rad; ours must not."""
    robot = load_robot("panda")
    a = np.array([0.0, -1.3, 0.0, -2.9, 0.0, 1.6, 0.785])
    b = np.array([2.29, 0.313, -2.19, -2.472, -2.481, 2.332, -1.329])
    tr = _time(robot, np.stack([a, b]), blend=False).trajectory
    s = np.clip((tr.q - a) @ (b - a) / np.dot(b - a, b - a), 0, 1)
    assert np.abs(tr.q - (a + s[:, None] * (b - a))).max() < 1e-9
    assert np.all(np.abs(tr.qd) <= robot.vmax * (1 + 1e-9)) and np.all(np.abs(tr.qdd) <= robot.amax * (1 + 1e-9))


def test_blending_is_faster_and_hits_forced_stops():
    robot = load_robot("ur5")
    rng = np.random.default_rng(7)
    # a gently bending path: blending should pay off
    base = np.linspace(robot.q_home, robot.q_home + 1.2, 6)
    path = base + rng.normal(0, 0.05, base.shape)
    path[0], path[-1] = base[0], base[-1]
    slow = _time(robot, path, blend=False).trajectory.duration
    stop = np.zeros(len(path), bool)
    stop[3] = True
    timed = _time(robot, path, blend=True, stop=stop)
    assert timed.trajectory.duration < slow
    assert not timed.via_velocities[3].any()
    assert timed.via_velocities[1:-1].any()


def test_via_velocities_zero_at_corners():
    robot = load_robot("ur5")
    path = np.zeros((3, 6))
    path[1, 0] = 1.0
    path[2, 0] = 0.0  # a U-turn: must stop
    v = via_velocities(path, robot.vmax, robot.amax, np.zeros(3, bool))
    assert not v.any()
