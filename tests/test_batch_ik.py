"""Batched damped least squares: the numpy chain matches Pinocchio, and solves from many seeds."""

import numpy as np
import pinocchio as pin
import pytest
from scipy.spatial.transform import Rotation

from harvest.motion.batch_ik import SerialChain, _rotvec, solve_batch
from harvest.motion.ik import batch_solutions, pose_error
from harvest.motion.robot import load_robot


@pytest.fixture(params=["ur5", "panda"])
def robot(request):
    return load_robot(request.param)


def test_chain_fk_matches_pinocchio(robot):
    chain = robot.ik_chain
    assert chain is not None
    Q = np.random.default_rng(0).uniform(robot.lower, robot.upper, (40, robot.nq))
    T, origins, axes = chain.fk(Q)
    for i, q in enumerate(Q):
        assert np.abs(T[i] - robot.fk_tcp(q)).max() < 1e-12
    assert np.allclose(np.linalg.norm(axes, axis=2), 1.0)
    # the first joint sits at its placement whatever q is
    assert np.allclose(origins[:, 0], chain.M[0][:3, 3])


def test_rotvec_matches_scipy_also_near_pi():
    R = Rotation.random(300, random_state=2)
    v = R.as_rotvec()
    v[:50] *= (np.pi - 1e-5) / np.linalg.norm(v[:50], axis=1, keepdims=True)  # a half turn
    v[50:60] *= 1e-9  # no turn
    M = Rotation.from_rotvec(v).as_matrix()
    got = _rotvec(M)
    # near pi the axis sign is a convention: compare the rotations, not the vectors
    assert np.abs(Rotation.from_rotvec(got).as_matrix() - M).max() < 1e-3
    assert np.abs(got[60:] - v[60:]).max() < 1e-9


def test_solve_batch_reaches_poses_from_nearby_seeds(robot):
    rng = np.random.default_rng(1)
    Q = rng.uniform(robot.lower, robot.upper, (30, robot.nq))
    targets = np.stack([robot.fk_tcp(q) for q in Q])
    seeds = Q + rng.normal(0, 0.05, Q.shape)
    out, ok = solve_batch(robot.ik_chain, targets, seeds)
    assert ok.mean() > 0.9
    for q, T in zip(out[ok], targets[ok]):
        pe, re = pose_error(robot.fk_tcp(q), T)
        assert pe < 1e-4 and re < 1e-3


def test_batch_solutions_are_in_limits_and_checked(robot):
    rng = np.random.default_rng(2)
    targets = np.stack([robot.fk_tcp(rng.uniform(robot.lower, robot.upper)) for _ in range(10)])
    seeds = rng.uniform(robot.lower, robot.upper, (12, robot.nq))
    sols = batch_solutions(robot, targets, seeds)
    assert sum(bool(s) for s in sols) >= 8
    for T, qs in zip(targets, sols):
        for q in qs:
            assert robot.within_limits(q)
            pe, re = pose_error(robot.fk_tcp(q), T)
            assert pe <= 1.001e-4 and re <= 1.001e-3
    far = np.eye(4)
    far[:3, 3] = [3.0, 0.0, 0.5]  # out of reach: no seed converges
    assert batch_solutions(robot, far[None], seeds) == [[]]


def test_non_serial_or_prismatic_models_have_no_chain():
    model = pin.Model()
    j1 = model.addJoint(0, pin.JointModelRZ(), pin.SE3.Identity(), "a")
    model.addJoint(j1, pin.JointModelPX(), pin.SE3.Identity(), "b")  # prismatic
    fid = model.addFrame(pin.Frame("tcp", 2, 0, pin.SE3.Identity(), pin.FrameType.OP_FRAME))
    assert SerialChain.of(model, fid) is None
    model2 = pin.Model()
    model2.addJoint(0, pin.JointModelRZ(), pin.SE3.Identity(), "a")
    model2.addJoint(0, pin.JointModelRY(), pin.SE3.Identity(), "b")  # a branch, not a chain
    fid2 = model2.addFrame(pin.Frame("tcp", 2, 0, pin.SE3.Identity(), pin.FrameType.OP_FRAME))
    assert SerialChain.of(model2, fid2) is None
