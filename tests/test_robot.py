"""Robot YAMLs and the loader: validation on load, frames, limits, collision model."""

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
import yaml

from harvest.config import ROBOTS_DIR
from harvest.errors import ConfigError
from harvest.motion.robot import erd_robots, load_robot, robot_names


@pytest.fixture(params=["ur5", "panda"])
def robot(request):
    return load_robot(request.param)


def test_names_and_cache():
    assert {"ur5", "panda"} <= set(robot_names())
    assert load_robot("ur5") is load_robot("ur5")
    assert load_robot(str(ROBOTS_DIR / "ur5.yaml")) is load_robot(str(ROBOTS_DIR / "ur5.yaml"))


def test_unknown_name_lists_valid():
    with pytest.raises(ConfigError, match="ur5.*panda|panda.*ur5"):
        load_robot("kuka")


def test_attributes(robot):
    n = robot.nq
    assert n == len(robot.joint_names) == robot.model.nq
    for a in ("lower", "upper", "vmax", "amax", "jmax", "q_home"):
        assert getattr(robot, a).shape == (n,), a
    assert np.all(robot.lower < robot.upper)
    assert np.all(robot.vmax > 0) and np.all(robot.amax > 0) and np.all(robot.jmax > 0)
    assert robot.within_limits(robot.q_home)
    assert (erd_robots() / robot.urdf_relpath).is_file()
    assert robot.T_world_base.shape == robot.T_flange_tcp.shape == (4, 4)
    assert robot.tool_geometry_ids, "the tool must have collision geometry"


def test_panda_fingers_locked():
    r = load_robot("panda")
    assert set(r.locked_joints) == {"panda_finger_joint1", "panda_finger_joint2"}
    assert r.nq == 7 and "panda_finger_joint1" not in r.joint_names


def test_tcp_is_flange_times_offset(robot):
    rng = np.random.default_rng(0)
    for _ in range(5):
        q = rng.uniform(robot.lower, robot.upper)
        T = robot.fk_tcp(q)
        pin.framesForwardKinematics(robot.model, robot.data, q)
        T_flange = robot.data.oMf[robot.flange_id].homogeneous
        np.testing.assert_allclose(T, T_flange @ robot.T_flange_tcp, atol=1e-12)
        np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-12)


def test_home_is_free_of_self_collision(robot):
    gd = pin.GeometryData(robot.collision_model)
    assert not pin.computeCollisions(robot.model, robot.data, robot.collision_model, gd, robot.q_home, False)


def _write(tmp_path: Path, mutate) -> Path:
    data = yaml.safe_load((ROBOTS_DIR / "ur5.yaml").read_text())
    mutate(data)
    p = tmp_path / "bad.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


@pytest.mark.parametrize(
    "mutate, key",
    [
        (lambda d: d.pop("flange_frame"), "flange_frame"),
        (lambda d: d.update(bogus=1), "bogus"),
        (lambda d: d["limits"].update(velocity=[1.0, 2.0]), "limits.velocity"),
        (lambda d: d["limits"].update(jerk=[0.0] * 6), "limits.jerk"),
        (lambda d: d.update(q_home=[9.0] * 6), "q_home"),
        (lambda d: d.update(flange_frame="nowhere"), "flange_frame"),
        (lambda d: d.update(joint_names=list(reversed(d["joint_names"]))), "joint_names"),
        (lambda d: d["cutter"][0].update(kind="torus"), "cutter.kind"),
        (lambda d: d["cutter"][0].update(size=[0.01]), "cutter.size"),
        (lambda d: d.update(urdf="nope/none.urdf"), "urdf"),
        (lambda d: d.update(tool_geometries=["ghost"]), "tool_geometries"),
        (lambda d: d.update(analytic_ik="ur99"), "analytic_ik"),
        (lambda d: d.update(analytic_ik="ur10"), "analytic_ik"),  # another arm's kinematics
    ],
)
def test_bad_yaml_names_the_key(tmp_path, mutate, key):
    path = _write(tmp_path, mutate)
    with pytest.raises(ConfigError) as e:
        load_robot(str(path))
    assert key in str(e.value) and "bad.yaml" in str(e.value)


def test_shipped_convex_hulls_are_scipys_hulls_of_todays_meshes():
    """load_robot takes each link mesh's hull from harvest/motion/convex_hulls.npz (no scipy on
    the plan path): every mesh of both robots must be in it, equal to scipy's ConvexHull. When
    example-robot-data changes its meshes, `python -m harvest.motion.robot --write-hulls` regenerates it."""
    from harvest.motion import hulls
    from harvest.motion.robot import Robot, load_robot_config

    with hulls.recorded_meshes() as meshes:
        for name in ("ur5", "panda"):
            Robot(*load_robot_config(name))  # a fresh build, not load_robot's cached one
    assert len(meshes) >= 10
    shipped = hulls._shipped()
    for v in meshes:
        key = hulls.vertices_key(v)
        assert key in shipped, "a mesh without a shipped hull: run python -m harvest.motion.robot --write-hulls"
        for got, want in zip(shipped[key], hulls.scipy_hull(v)):
            np.testing.assert_array_equal(got, want)
