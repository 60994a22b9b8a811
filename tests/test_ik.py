"""IK: FK(IK(x)) == x within 1 mm / 1 deg, Jacobian vs finite differences, Cartesian lines."""

import numpy as np
import pinocchio as pin
import pytest

from harvest.motion.ik import (
    analytic_solutions,
    cartesian_path,
    ik_solutions,
    line_error,
    pose_error,
    random_seeds,
    simplify_chain,
    solve_ik,
    wrap_into_limits,
)
from harvest.motion.robot import load_robot


@pytest.fixture(params=["ur5", "panda"])
def robot(request):
    return load_robot(request.param)


def test_fk_of_ik_matches(robot):
    rng = np.random.default_rng(1)
    solved = 0
    for _ in range(30):
        T = robot.fk_tcp(rng.uniform(robot.lower, robot.upper))  # a reachable target
        sols = ik_solutions(robot, T, random_seeds(robot, 8, rng), max_solutions=3)
        for q in sols:
            pe, re = pose_error(robot.fk_tcp(q), T)
            assert pe < 1e-3 and re < np.radians(1.0)
            assert robot.within_limits(q)
        solved += bool(sols)
    assert solved >= 27  # random seeds find nearly every reachable pose


def test_distinct_solutions(robot):
    rng = np.random.default_rng(2)
    T = robot.fk_tcp(robot.q_home)
    sols = ik_solutions(robot, T, random_seeds(robot, 30, rng), max_solutions=6, distinct_tol=0.1)
    assert len(sols) >= 2
    for i in range(len(sols)):
        for j in range(i):
            assert np.abs(sols[i] - sols[j]).max() > 0.1


def test_validity_filter_is_applied(robot):
    rng = np.random.default_rng(3)
    T = robot.fk_tcp(robot.q_home)
    assert ik_solutions(robot, T, random_seeds(robot, 5, rng), valid=lambda q: False) == []


def test_jacobian_matches_finite_differences(robot):
    rng = np.random.default_rng(4)
    eps = 1e-6
    for _ in range(5):
        q = rng.uniform(robot.lower, robot.upper)
        J = robot.tcp_jacobian(q)
        M0 = pin.SE3(robot.fk_tcp(q))
        num = np.empty_like(J)
        for j in range(robot.nq):
            dq = np.zeros(robot.nq)
            dq[j] = eps
            num[:, j] = pin.log6(M0.actInv(pin.SE3(robot.fk_tcp(q + dq)))).vector / eps
        np.testing.assert_allclose(J, num, atol=1e-5)


def test_wrap_into_limits():
    r = load_robot("ur5")
    q = r.q_home.copy()
    q[0] += 2 * np.pi
    w = wrap_into_limits(r, q)
    assert r.within_limits(w)
    np.testing.assert_allclose(w, r.q_home, atol=1e-12)


def test_unreachable_fails(robot):
    T = np.eye(4)
    T[:3, 3] = [3.0, 0.0, 0.0]
    assert not solve_ik(robot, T, robot.q_home).success


WORK = {"ur5": [0.0, -2.2, 2.0, 0.2, 1.5708, 0.0], "panda": [0.0, -0.6, 0.0, -2.4, 0.0, 1.8, 0.785]}


def test_cartesian_path_is_straight(robot):
    q0 = np.array(WORK[robot.name])
    T0 = robot.fk_tcp(q0)
    T1 = T0.copy()
    T1[:3, 3] += T0[:3, 2] * 0.1  # 10 cm along the approach (TCP z)
    chain = cartesian_path(robot, q0, T0, T1, step=0.01)
    assert chain is not None and len(chain) == 11
    a, b = T0[:3, 3], T1[:3, 3]
    for q in chain:
        T = robot.fk_tcp(q)
        p = T[:3, 3]
        off_line = np.linalg.norm(np.cross(p - a, b - a)) / np.linalg.norm(b - a)
        assert off_line < 1e-3
        assert pose_error(T, T1)[1] < np.radians(1.0)
    np.testing.assert_allclose(robot.fk_tcp(chain[-1])[:3, 3], b, atol=1e-3)
    # merged into fewer joint-space segments that still keep the TCP on the line
    short = simplify_chain(robot, chain, T0, T1, tol=0.001)
    assert 2 <= len(short) < len(chain)
    np.testing.assert_allclose(short[0], chain[0])
    np.testing.assert_allclose(short[-1], chain[-1])
    for qa, qb in zip(short[:-1], short[1:]):
        pe, re = line_error(robot, qa, qb, a, b, T1[:3, :3], n=20)
        assert pe <= 0.0012 and re <= 0.012


def test_analytic_ik_finds_every_branch_and_checks_it():
    """The UR5's closed-form IK returns the configuration a pose came from, first when asked for
    the solutions near it, and every solution it returns reaches the pose by Pinocchio FK."""
    robot = load_robot("ur5")
    assert robot.analytic_ik is not None
    rng = np.random.default_rng(5)
    counts = []
    for _ in range(50):
        q = rng.uniform(robot.lower, robot.upper)
        T = robot.fk_tcp(q)
        sols = analytic_solutions(robot, T, q)
        assert sols and np.abs(sols[0] - q).max() < 1e-4
        for s in sols:
            pe, re = pose_error(robot.fk_tcp(s), T)
            assert pe < 1e-5 and re < 1e-4 and robot.within_limits(s)
        counts.append(len(sols))
    assert max(counts) == 8  # a generic pose has 8 branches within +-pi
    far = np.eye(4)
    far[:3, 3] = [2.0, 0.0, 0.5]  # beyond the 0.85 m reach
    assert analytic_solutions(robot, far, robot.q_home) == []


def test_analytic_ik_finds_what_the_seeded_search_finds():
    """Over random reachable poses, closed form finds at least every branch that 24 damped
    least squares seeds find (the batched solver of the UR5's serial chain)."""
    robot = load_robot("ur5")
    rng = np.random.default_rng(6)
    solver = robot.analytic_ik
    for _ in range(20):
        T = robot.fk_tcp(rng.uniform(robot.lower, robot.upper))
        seeds = random_seeds(robot, 24, rng)
        closed = analytic_solutions(robot, T, seeds[0])  # every branch (ik_solutions merges near-equal ones)
        try:
            robot.analytic_ik = None
            dls = ik_solutions(robot, T, seeds, max_solutions=8)
        finally:
            robot.analytic_ik = solver
        for q in dls:
            assert any(np.abs(q - c).max() < 0.05 for c in closed)  # DLS stops within 0.1 mm: ~1e-2 rad
