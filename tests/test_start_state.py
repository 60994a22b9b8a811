"""Start-state policy of plan_motion: soft or perceived obstacles overlapping the robot at
q_start are left along a bounded straight first motion; hard geometry there is start_invalid,
with the pair named. Checked against the exact scene."""

from dataclasses import replace

import numpy as np
import pytest

from harvest.geometry import capsule_between
from harvest.motion.motion import load_motion_config, plan_motion
from harvest.motion.robot import load_robot
from harvest.motion.verify import verify_trajectory
from harvest.scene.plant import generate_plant, load_plant_config
from harvest.types import PlanStatus, Primitive, SceneGeometry

CFG = load_motion_config()


@pytest.fixture(scope="module")
def ur5():
    return load_robot("ur5")


def _leaf_at_tcp(robot, q):
    """A leaflet (flat ellipsoid, part 'leaf') through the TCP at ``q``."""
    T = robot.fk_tcp(q).copy()
    return Primitive("leaf_at_home", "ellipsoid", T, (0.05, 0.03, 0.001), "leaf")


def _first_ok_plant(robot, obstacles_of, seeds=range(30)):
    pc = load_plant_config()
    for s in seeds:
        plant = generate_plant(s, pc)
        obs = obstacles_of(plant)
        structure = [p for p in plant.scene.primitives if p.part in ("stem", "wire")]
        res = plan_motion(robot, plant.skeletons(), 0, robot.q_home, CFG, obstacles=[*structure, *obs])
        if res.status == PlanStatus.OK:
            return plant, obs, res
    pytest.fail("no seed gave an OK plan")


def test_leaf_touching_the_home_pose_is_left_along_a_bounded_motion(ur5):
    leaf = _leaf_at_tcp(ur5, ur5.q_home)
    plant, obs, res = _first_ok_plant(ur5, lambda p: [leaf])
    assert "leaf_at_home" in res.info["start_overlap"]
    traj = res.trajectory
    assert np.allclose(traj.q[0], ur5.q_home)
    # exact ground truth (the plant's rigid parts) is never touched
    rigid = SceneGeometry(tuple(p for p in plant.scene.primitives if p.part != "leaf"))
    t = plant.bunches[0].keypoints
    a, b = t["P3"], t["P4"]
    s = np.clip((res.cut.point - a) @ (b - a) / ((b - a) @ (b - a)), 0, 1)
    assert verify_trajectory(ur5, traj, rigid, 0, a + s * (b - a), q_start=ur5.q_home).ok
    # the leaf is touched only near the start, within the escape bound
    rep = verify_trajectory(ur5, traj, SceneGeometry((leaf,)), -1, None)
    assert "collision" in rep.failures  # it does start inside the leaf
    far = np.abs(traj.q - ur5.q_home).max(axis=1) > CFG.start_escape + 1e-9
    far_traj = replace(traj, q=traj.q[far], qd=traj.qd[far], qdd=traj.qdd[far], t=traj.t[far])
    if len(far_traj.q) >= 2:
        assert "collision" not in verify_trajectory(ur5, far_traj, SceneGeometry((leaf,)), -1, None).failures


def test_hard_geometry_at_the_start_is_start_invalid_with_the_pair_named(ur5):
    T = ur5.fk_tcp(ur5.q_home)
    post = capsule_between("post_at_home", T[:3, 3] - [0, 0, 0.2], T[:3, 3] + [0, 0, 0.2], 0.01, "structure")
    plant = generate_plant(0, load_plant_config())
    res = plan_motion(ur5, plant.skeletons(), 0, ur5.q_home, CFG, obstacles=[post])
    assert res.status == PlanStatus.START_INVALID and "post_at_home" in res.reason


def test_no_escape_when_disabled(ur5):
    leaf = _leaf_at_tcp(ur5, ur5.q_home)
    plant = generate_plant(0, load_plant_config())
    res = plan_motion(ur5, plant.skeletons(), 0, ur5.q_home, CFG.with_(start_escape=0.0), obstacles=[leaf])
    assert res.status == PlanStatus.START_INVALID and "leaf_at_home" in res.reason


def test_a_start_inside_a_hard_obstacle_only_by_the_margin_escapes(ur5):
    """A short post 3 mm from the tool at q_start overlaps it only by the 5 mm margin: the plan leaves
    the margin (never entering the post itself) and is verified on the exact geometry; the same
    post through the tool is real contact and refuses."""
    import pinocchio as pin

    gm = ur5.collision_model
    data, gd = ur5.model.createData(), pin.GeometryData(gm)
    pin.updateGeometryPlacements(ur5.model, data, gm, gd, ur5.q_home)
    import coal

    i = next(j for j in ur5.tool_geometry_ids if gm.geometryObjects[j].name == "cutter_arm")
    M = gd.oMg[i]
    # a vertical post beside the cutter arm: the offset (horizontal, across the jaws) where it clears by 3 mm
    x = ur5.fk_tcp(ur5.q_home)[:3, 1] * [1.0, 1.0, 0.0]
    x /= np.linalg.norm(x)
    req, res = coal.DistanceRequest(), coal.DistanceResult()
    for off in np.linspace(0.0, 0.05, 501):
        c = M.translation + off * x
        post = capsule_between("post_near_home", c - [0, 0, 0.04], c + [0, 0, 0.04], 0.004, "structure")
        res.clear()
        d = coal.distance(gm.geometryObjects[i].geometry, coal.Transform3s(M.rotation, M.translation), coal.Capsule(0.004, 0.08),
                          coal.Transform3s(post.T_base_prim[:3, :3], post.T_base_prim[:3, 3]), req, res)
        if d > 0.003:
            break
    plant, obs, res_ok = _first_ok_plant(ur5, lambda p: [post])
    assert "post_near_home" in res_ok.info["start_margin_overlap"]
    rigid = SceneGeometry(tuple(p for p in plant.scene.primitives if p.part != "leaf") + (post,))
    t = plant.bunches[0].keypoints
    a, b = t["P3"], t["P4"]
    s = np.clip((res_ok.cut.point - a) @ (b - a) / ((b - a) @ (b - a)), 0, 1)
    assert verify_trajectory(ur5, res_ok.trajectory, rigid, 0, a + s * (b - a), q_start=ur5.q_home).ok
    through = capsule_between("post_at_home", M.translation - [0, 0, 0.04], M.translation + [0, 0, 0.04], 0.004, "structure")
    res_bad = plan_motion(ur5, plant.skeletons(), 0, ur5.q_home, CFG, obstacles=[through])
    assert res_bad.status == PlanStatus.START_INVALID and "post_at_home" in res_bad.reason
