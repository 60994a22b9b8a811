"""verify_trajectory against exact geometry: each failure kind is caught, allowed contact passes."""

import numpy as np
import pytest

from harvest.motion.robot import load_robot
from harvest.motion.timing import time_path
from harvest.motion.verify import FAILURES, verify_trajectory
from harvest.types import Primitive, SceneGeometry, Trajectory


@pytest.fixture(scope="module")
def robot():
    return load_robot("ur5")


def _traj(robot, path):
    return time_path(np.asarray(path), robot.lower, robot.upper, robot.vmax, robot.amax, robot.jmax, 0.004,
                     robot.joint_names, blend=False).trajectory


def _at(p):
    T = np.eye(4)
    T[:3, 3] = p
    return T


def _goal(robot):
    return robot.q_home + np.array([0.3, 0.2, -0.2, 0.1, 0.2, 0.1])


def test_clean_motion_passes(robot):
    tr = _traj(robot, [robot.q_home, _goal(robot)])
    cut = robot.fk_tcp(_goal(robot))[:3, 3]
    far = Primitive("far", "ellipsoid", _at([1.5, 0.0, 0.3]), (0.03, 0.03, 0.025), "fruit", 0)
    rep = verify_trajectory(robot, tr, SceneGeometry((far,)), 0, cut, q_start=robot.q_home)
    assert rep.ok, rep
    assert rep.cut_error < 1e-4 and rep.min_distance > 0.5
    assert rep.max_velocity_ratio <= 1 and rep.max_acceleration_ratio <= 1 + 1e-6


@pytest.mark.parametrize("kind,size", [("ellipsoid", (0.03, 0.03, 0.025)), ("box", (0.05, 0.05, 0.05)),
                                       ("cylinder", (0.01, 0.2)), ("capsule", (0.01, 0.1)), ("sphere", (0.02,))])
def test_collision_with_every_kind(robot, kind, size):
    mid = robot.fk_tcp((robot.q_home + _goal(robot)) / 2)[:3, 3]
    fruit = Primitive("x", kind, _at(mid), size, "fruit", 3)
    tr = _traj(robot, [robot.q_home, _goal(robot)])
    rep = verify_trajectory(robot, tr, SceneGeometry((fruit,)), 0, None)
    assert not rep.ok and "collision" in rep.failures and rep.collisions
    assert rep.min_distance <= 0.0 or rep.collisions


def test_tool_on_target_peduncle_only_near_the_cut(robot):
    g = _goal(robot)
    T = robot.fk_tcp(g)
    x = T[:3, 0]
    # a peduncle through the lower blade at the end of the motion
    c = T[:3, :3] @ [0.0, 0.012, -0.005] + T[:3, 3]
    from harvest.motion.collision import segment_pose

    ped = Primitive("ped", "capsule", segment_pose(c - 0.03 * x, c + 0.03 * x), (0.004, 0.06), "peduncle", 2)
    scene = SceneGeometry((ped,))
    tr = _traj(robot, [robot.q_home, g])
    assert verify_trajectory(robot, tr, scene, 2, T[:3, 3]).ok
    assert "collision" in verify_trajectory(robot, tr, scene, 1, T[:3, 3]).failures  # not the target
    # the true cut far away: the contact is not the final cut any more
    assert "collision" in verify_trajectory(robot, tr, scene, 2, T[:3, 3] + [0, 0, 0.3]).failures


def test_limits_start_and_cut(robot):
    tr = _traj(robot, [robot.q_home, _goal(robot)])
    cut = robot.fk_tcp(_goal(robot))[:3, 3]
    empty = SceneGeometry(())
    assert "start_mismatch" in verify_trajectory(robot, tr, empty, 0, cut, q_start=robot.q_home + 0.01).failures
    assert "missed_cut" in verify_trajectory(robot, tr, empty, 0, cut + [0.0, 0.0, 0.006]).failures
    fast = Trajectory(tr.joint_names, tr.dt / 3, tr.t / 3, tr.q, tr.qd * 3, tr.qdd * 9)
    rep = verify_trajectory(robot, fast, empty, 0, cut)
    assert "velocity" in rep.failures and "acceleration" in rep.failures
    q = tr.q.copy()
    q[:, 0] = robot.upper[0] + 0.1
    out = Trajectory(tr.joint_names, tr.dt, tr.t, q, tr.qd, tr.qdd)
    assert "limits" in verify_trajectory(robot, out, empty, 0, None).failures
    nan = Trajectory(tr.joint_names, tr.dt, tr.t, tr.q * np.nan, tr.qd, tr.qdd)
    assert verify_trajectory(robot, nan, empty, 0, None).failures == ("bad_trajectory",)
    assert set(FAILURES) >= {"collision", "limits", "missed_cut"}


def test_margin_flags_near_misses(robot):
    g = _goal(robot)
    T = robot.fk_tcp(g)
    ball = Primitive("b", "sphere", _at(T[:3, 3] + T[:3, 2] * 0.05), (0.02,), "leaf")  # 3 cm past the jaws
    tr = _traj(robot, [robot.q_home, g])
    assert verify_trajectory(robot, tr, SceneGeometry((ball,)), 0, None).ok
    assert "collision" in verify_trajectory(robot, tr, SceneGeometry((ball,)), 0, None, margin=0.04).failures


def test_self_collision(robot):
    q_bad = robot.q_home.copy()
    q_bad[2] = 3.0  # elbow folded into the upper arm
    tr = _traj(robot, [robot.q_home, q_bad])
    assert "self_collision" in verify_trajectory(robot, tr, SceneGeometry(()), 0, None).failures


def test_pedicel_rule(robot):
    """The back of the tool may touch the target bunch's stalks no thicker than the rule's
    limit (their true thickness); the jaws may not, nor another bunch's, nor thicker ones."""
    import pinocchio as pin

    from harvest.geometry import capsule_between

    g = _goal(robot)
    gm = robot.collision_model
    data, gd = robot.model.createData(), pin.GeometryData(gm)
    pin.updateGeometryPlacements(robot.model, data, gm, gd, g)
    x = robot.fk_tcp(g)[:3, 0]

    def stalk(piece, bunch=2, r=0.0018):
        i = next(j for j in robot.tool_geometry_ids if gm.geometryObjects[j].name == piece)
        c = gd.oMg[i].translation
        return SceneGeometry((capsule_between("s", c - 0.015 * x, c + 0.015 * x, r, "subpeduncle", bunch),))

    tr = _traj(robot, [robot.q_home, g])
    cut = robot.fk_tcp(g)[:3, 3]
    assert verify_trajectory(robot, tr, stalk("cutter_arm"), 2, cut, brush_diameter=0.006).ok
    assert "collision" in verify_trajectory(robot, tr, stalk("cutter_arm"), 2, cut).failures
    assert "collision" in verify_trajectory(robot, tr, stalk("cutter_arm", bunch=1), 2, cut, brush_diameter=0.006).failures
    assert "collision" in verify_trajectory(robot, tr, stalk("cutter_arm", r=0.004), 2, cut, brush_diameter=0.006).failures
    assert "collision" in verify_trajectory(robot, tr, stalk("cutter_blade_a"), 2, cut, brush_diameter=0.006).failures


@pytest.mark.parametrize("name", ["ur5", "panda"])
def test_clearance_is_every_pairs_minimum(name):
    """The clearance prunes pairs by their boxes' distance: its minimum must be the one over
    every active pair (``pin.computeDistances``), within coal's tolerance (its GJK is
    warm-started: the same pair varies by ~1e-6 m with history), near and far from a plant."""
    import pinocchio as pin

    from harvest.motion.verify import _AabbBounds, _scene_model
    from harvest.scene.dataset import make_scene

    robot = load_robot(name)
    plant, _ = make_scene(100001, split="heldout")
    prims = tuple(p for p in plant.scene.primitives if p.part != "leaf")[:300]
    gm, (n_self, n_robot) = _scene_model(robot, SceneGeometry(prims), 0.0)
    bounds = _AabbBounds(gm, n_robot)
    model, data = robot.model, robot.model.createData()
    rng = np.random.default_rng(7)
    gd, full = pin.GeometryData(gm), pin.GeometryData(gm)
    for k in range(0, len(gm.collisionPairs), 3):  # some pairs off, as the pedicel rule turns them off
        gd.deactivateCollisionPair(k)
        full.deactivateCollisionPair(k)
    for _ in range(12):
        q = rng.uniform(robot.lower, robot.upper)
        pin.computeDistances(model, data, gm, full, q)
        want = min((full.distanceResults[i].min_distance for i in range(n_self, len(gm.collisionPairs))
                    if full.activeCollisionPairs[i]), default=float("inf"))
        assert abs(bounds.min_distance(model, data, gd, q, n_self) - want) < 1e-5
