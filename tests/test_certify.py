"""Batched collision certificates (``harvest.motion.certify``): the boxes hold the robot, the
grid holds the scene, a certified configuration is free in every mode, and ``first_collision``
answers exactly what the exact check answers."""

from __future__ import annotations

import coal
import numpy as np
import pinocchio as pin
import pytest

from harvest import kernels
from harvest.errors import HarvestError
from harvest.motion import collision
from harvest.motion.certify import _geometry_points, primitive_boxes
from harvest.motion.collision import build_scene
from harvest.motion.motion_config import SceneConfig
from harvest.motion.motion_scenes import motion_scene
from harvest.motion.planning import densify
from harvest.motion.robot import load_robot
from harvest.types import Primitive

ROBOTS = ["ur5", "panda"]


def _inside_boxes(p: np.ndarray, C: np.ndarray, W: np.ndarray) -> np.ndarray:
    """(M,) whether points p (M, 3) lie in any posed box (centres C (K, 3), half axes W (K, 3, 3))."""
    out = np.zeros(len(p), bool)
    for c, w in zip(C, W):
        n2 = (w**2).sum(0)
        t = (p - c) @ w / n2  # coordinates in units of the half extents
        out |= np.all(np.abs(t) <= 1 + 1e-9, axis=1)
    return out


def _frames(robot, q: np.ndarray) -> np.ndarray:
    """(n + 1, 4, 4) the certificates' joint frames at ``q`` (``kernels.chain_frames``)."""
    F = np.empty((robot.nq + 1, 4, 4))
    kernels.chain_frames(q, robot.ik_chain.M, np.asarray(robot.ik_chain.axes, np.int64), F)
    return F


@pytest.mark.parametrize("name", ROBOTS)
def test_the_certificates_joint_frames_match_pinocchio(name):
    robot = load_robot(name)
    rng = np.random.default_rng(0)
    data = robot.model.createData()
    for q in rng.uniform(robot.lower, robot.upper, (20, robot.nq)):
        F = _frames(robot, q)
        pin.forwardKinematics(robot.model, data, q)
        for j in range(robot.model.njoints):
            np.testing.assert_allclose(F[j], data.oMi[j].homogeneous, atol=1e-12)


@pytest.mark.parametrize("name", ROBOTS)
def test_every_geometry_lies_in_its_boxes_and_its_capsule(name):
    """Points inside each collision geometry (random convex combinations of its hull's points),
    posed by Pinocchio, lie in the union of that geometry's posed boxes and in its capsule."""
    robot = load_robot(name)
    boxes = robot.collision_boxes
    gm = robot.collision_model
    gd = pin.GeometryData(gm)
    rng = np.random.default_rng(1)
    for q in rng.uniform(robot.lower, robot.upper, (5, robot.nq)):
        frames = _frames(robot, q)
        pin.forwardKinematics(robot.model, robot.data, q)
        pin.updateGeometryPlacements(robot.model, robot.data, gm, gd)
        for g, obj in enumerate(gm.geometryObjects):
            v = _geometry_points(obj.geometry)
            w = rng.dirichlet(np.full(len(v), 0.3), 400)
            local = np.vstack([v, w @ v])
            p = local @ gd.oMg[g].rotation.T + gd.oMg[g].translation
            k = slice(boxes.first_box[g], boxes.first_box[g + 1])
            T = frames[boxes.joint[k]]
            C = np.einsum("kab,kb->ka", T[:, :3, :3], boxes.centre[k]) + T[:, :3, 3]
            W = T[:, :3, :3] @ boxes.half_axes[k]
            assert _inside_boxes(p, C, W).all(), obj.name
            Tc = frames[boxes.capsule_joint[g]]
            a, b = Tc[:3, :3] @ boxes.capsules[g, :3] + Tc[:3, 3], Tc[:3, :3] @ boxes.capsules[g, 3:6] + Tc[:3, 3]
            t = np.clip((p - a) @ (b - a) / max((b - a) @ (b - a), 1e-12), 0.0, 1.0)
            assert (np.linalg.norm(p - a - t[:, None] * (b - a), axis=1) <= boxes.capsules[g, 6]).all(), obj.name


@pytest.mark.parametrize("kind,size", [("sphere", (0.03,)), ("capsule", (0.01, 0.3)), ("cylinder", (0.02, 0.15)),
                                       ("ellipsoid", (0.04, 0.02, 0.01)), ("box", (0.05, 0.02, 0.1))])
def test_primitive_boxes_hold_the_primitive(kind, size):
    rng = np.random.default_rng(2)
    for _ in range(5):
        R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R * np.sign(np.linalg.det(R)), rng.uniform(-0.5, 0.5, 3)
        p = Primitive("p", kind, T, size, "stem")
        lo, hi = primitive_boxes([p])
        shape = collision.coal_shape(p)
        obj = coal.CollisionObject(shape, coal.Transform3s(T[:3, :3], T[:3, 3]))
        obj.computeAABB()
        box = obj.getAABB()
        probe = coal.Sphere(1e-6)
        inside = 0
        for x in rng.uniform(np.asarray(box.min_), np.asarray(box.max_), (1500, 3)):
            res = coal.CollisionResult()
            if coal.collide(shape, obj.getTransform(), probe, coal.Transform3s(np.eye(3), x), coal.CollisionRequest(), res):
                inside += 1
                assert np.any(np.all((lo <= x) & (x <= hi), axis=1)), (kind, x)
        assert inside > 10


def _cloudy_scene(robot):
    """The generator's plant with a margin, a floor, a leaf-like cloud near the cut zone (its
    voxels keep the margin exactly) and the escape check built."""
    ms = motion_scene(3)
    target = ms.targets[0]
    cfg = SceneConfig(margin=0.005, target_fruit_margin=0.0, stem_extension=0.3, floor_z=-0.05, workspace_radius=1.3,
                      pedicel_brush_diameter=0.006, points_dilation="exact")
    rng = np.random.default_rng(4)
    p3 = np.asarray(ms.skeletons[target].keypoints["P3"], float)
    cloud = p3 + rng.normal(0.0, 0.08, (400, 3)) + [0.0, 0.0, 0.15]
    sc = build_scene(robot, ms.skeletons, target, cfg, ms.obstacles(), points=cloud)
    sc.set_escape(["points"])
    return sc


@pytest.mark.parametrize("name", ROBOTS)
def test_a_certified_configuration_is_free_in_every_mode(name):
    robot = load_robot(name)
    sc = _cloudy_scene(robot)
    rng = np.random.default_rng(5)
    qs = np.vstack([rng.uniform(robot.lower, robot.upper, (150, robot.nq)),
                    robot.q_home + rng.normal(0.0, 0.5, (150, robot.nq))])
    cert = sc.certificates(qs)
    assert cert is not None
    env_ok, self_ok = cert
    for q, e, s in zip(qs, env_ok, self_ok):
        self_hit = sc._self_collides(q)
        assert not (s and self_hit)
        if e:
            for mode in collision.MODES:
                assert sc.collides(q, mode) == self_hit, mode
    hits = np.array([sc.collides(q) for q in qs])
    assert hits.any() and (env_ok & self_ok).mean() > 0.2  # both sides exercised
    assert not (env_ok & self_ok).all()


@pytest.mark.parametrize("name", ROBOTS)
def test_first_collision_is_the_exact_answer(name, monkeypatch):
    """On joint-space lines through the plant, the certified search returns the exact search's
    first colliding row and counts the same checks."""
    robot = load_robot(name)
    sc = _cloudy_scene(robot)
    rng = np.random.default_rng(6)
    answers = []
    for _ in range(30):
        a, b = robot.q_home + rng.normal(0.0, 0.3, robot.nq), rng.uniform(robot.lower, robot.upper)
        line = densify(np.stack([a, b]), 0.01)
        got = []
        for batch in (collision.CERTIFY_BATCH, 10**9):
            monkeypatch.setattr(collision, "CERTIFY_BATCH", batch)
            for mode in ("transit", "approach"):
                n0 = sc.n_checks
                got.append((sc.first_collision(line, mode), sc.n_checks - n0))
        assert got[:2] == got[2:]
        answers.append(got[0][0])
    assert -1 in answers and any(i > 0 for i in answers)


@pytest.mark.parametrize("name", ROBOTS)
def test_single_checks_after_the_grid_answer_as_the_exact_check(name):
    """Once a scene has its grid, ``collides`` certifies single configurations first: the same
    answers as coal's exact check, in every mode, and an unknown mode still raises."""
    robot = load_robot(name)
    sc = _cloudy_scene(robot)
    rng = np.random.default_rng(7)
    qs = np.vstack([rng.uniform(robot.lower, robot.upper, (100, robot.nq)),
                    robot.q_home + rng.normal(0.0, 0.5, (100, robot.nq))])
    sc.certificates(qs[:1])  # builds the grid
    for q in qs:
        for mode in collision.MODES:
            n0 = sc.n_checks
            assert sc.collides(q, mode) == sc._exact(q, mode), mode
            assert sc.n_checks == n0 + 1
    with pytest.raises(HarvestError, match="unknown collision mode"):
        sc.collides(robot.q_home, "sideways")
