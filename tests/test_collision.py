"""Planning collision scene: skeleton obstacles, fast check == exact pair check, modes, points."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from harvest.errors import HarvestError
from harvest.motion.collision import build_scene, inflate, point_octree, skeleton_primitives, stem_links
from harvest.motion.motion_config import SceneConfig
from harvest.motion.motion_scenes import motion_scene, simple_plant
from harvest.motion.robot import load_robot
from harvest.types import Primitive


def _cfg(**kw):
    """A scene config with build_scene's old keyword defaults (margin 0, no floor, no workspace
    cut, stems 0.2 m past their keypoints, every stalk hard), changed by ``kw``."""
    base = dict(margin=0.0, stem_extension=0.2, floor_z=None, workspace_radius=np.inf, pedicel_brush_diameter=0.0)
    base.update(kw)
    base.setdefault("target_fruit_margin", base["margin"])
    return SceneConfig(**base)



@pytest.fixture(scope="module")
def scene_ur5():
    ms = motion_scene(0)
    return ms, build_scene(load_robot("ur5"), ms.skeletons, ms.targets[0],
                         _cfg(margin=0.005, stem_extension=0.12, floor_z=-0.05, workspace_radius=1.3), ms.obstacles())


def test_skeleton_primitives_cover_keypoints():
    ms = simple_plant(3)
    sk = ms.skeletons[0]
    prims = skeleton_primitives(sk, 0, 0.01, 0.1)
    parts = [p.part for p in prims]
    assert parts.count("stem") == 2 and parts.count("peduncle") == 2
    assert parts.count("fruit") == len(sk.fruit_radius)
    for p in prims:
        assert p.bunch == 0
        if p.part == "fruit":
            f = p.name.split("_")[-1]
            assert p.size[0] == pytest.approx(sk.fruit_radius[f] + 0.01)
            np.testing.assert_allclose(p.T_base_prim[:3, 3], sk.keypoints[f])
        if p.part == "peduncle":
            assert p.size[0] == pytest.approx(sk.peduncle_radius + 0.01)


def test_missing_keypoint_raises():
    sk = simple_plant(0).skeletons[0]
    kp = dict(sk.keypoints)
    del kp["P4"]
    with pytest.raises(HarvestError, match="P4"):
        skeleton_primitives(type(sk)(kp, sk.fruit_radius), 0, 0.0, 0.1)


def test_stem_links_join_bunches_on_one_stem():
    ms = simple_plant(2, n_bunches=3)
    links = stem_links(ms.skeletons, 0.0)
    assert len(links) == 2  # lowest -> middle -> top


@settings(max_examples=60, deadline=None)
@given(
    kind=st.sampled_from(["sphere", "capsule", "cylinder", "box"]),
    size=st.tuples(st.floats(0.01, 0.1), st.floats(0.01, 0.2), st.floats(0.01, 0.1)),
    margin=st.floats(0.0, 0.02),
    u=st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1)),
)
def test_inflate_contains_the_margin_shell(kind, size, margin, u):
    """Every point within ``margin`` of the primitive lies inside the inflated primitive."""
    import coal

    from harvest.motion.collision import coal_shape

    n = {"sphere": 1, "capsule": 2, "cylinder": 2, "box": 3}[kind]
    p = Primitive("p", kind, np.eye(4), tuple(size[:n]), "leaf")
    big = inflate(p, margin)
    # a point at distance <= margin outside the original
    d = np.asarray(u) / max(np.linalg.norm(u), 1e-9)
    probe = coal.Sphere(1e-6)
    req, res = coal.DistanceRequest(), coal.DistanceResult()
    # find the surface along d by bisection on the original's signed distance
    lo, hi = 0.0, 1.0
    for _ in range(50):
        mid = (lo + hi) / 2
        res.clear()
        coal.distance(coal_shape(p), coal.Transform3s(), probe, coal.Transform3s(np.eye(3), d * mid), req, res)
        lo, hi = (mid, hi) if res.min_distance <= 0 else (lo, mid)
    point = d * (hi + margin * 0.999)
    res.clear()
    coal.distance(coal_shape(big), coal.Transform3s(), probe, coal.Transform3s(np.eye(3), point), req, res)
    assert res.min_distance <= 1e-6


def test_fast_check_matches_exact_pairs(scene_ur5):
    ms, sc = scene_ur5
    robot = sc.robot
    rng = np.random.default_rng(0)
    qs = np.vstack([rng.uniform(robot.lower, robot.upper, (40, robot.nq)), robot.q_home + rng.normal(0, 0.4, (40, robot.nq))])
    for mode in ("transit", "approach"):
        fast = np.array([sc.collides(q, mode) for q in qs])
        slow = np.array([bool(sc.colliding_pairs(q, mode)) for q in qs])
        assert (fast == slow).all()
        assert fast.any() and not fast.all()


def _peduncle_through(robot, q, p_local_tcp=None, p_world=None):
    """A one-bunch skeleton whose peduncle P4-P5 runs along TCP x through a given point; the
    stem and P3 stand 0.4 m off to the side, clear of the arm."""
    from harvest.types import BunchSkeleton

    T = robot.fk_tcp(q)
    c = T[:3, :3] @ p_local_tcp + T[:3, 3] if p_world is None else p_world
    x = T[:3, 0]
    p4, p5 = c - 0.05 * x, c + 0.05 * x
    p3 = p4 + np.array([0.0, 0.4, 0.0])
    kp = {"P3": p3, "P4": p4, "P5": p5, "S2": p3 + [0, 0, 0.03], "S1": p3 + [0, 0, 0.09]}
    return BunchSkeleton(kp, {}, 0.006, 0.004)


def test_approach_mode_allows_only_the_tool_on_the_target_peduncle():
    robot = load_robot("ur5")
    q = robot.q_home
    # through a blade (blades sit at y = +-12 mm in the TCP frame)
    skel = _peduncle_through(robot, q, np.array([0.0, 0.012, -0.005]))
    sc = build_scene(robot, [skel], 0, _cfg(stem_extension=0.0))
    assert sc.collides(q, "transit")
    assert not sc.collides(q, "approach")
    tool = {robot.collision_model.geometryObjects[i].name for i in robot.tool_geometry_ids}
    assert {a for a, _ in sc.colliding_pairs(q, "transit")} <= tool
    # the same peduncle as another bunch's is never allowed
    other = build_scene(robot, [skel], -1, _cfg(stem_extension=0.0))
    assert other.collides(q, "approach")
    # through the wrist: an arm link on the target peduncle is a collision in both modes
    import pinocchio as pin

    pin.framesForwardKinematics(robot.model, robot.data, q)
    wrist = robot.data.oMi[robot.model.njoints - 2].translation
    sc2 = build_scene(robot, [_peduncle_through(robot, q, p_world=wrist)], 0, _cfg(stem_extension=0.0))
    assert sc2.collides(q, "transit") and sc2.collides(q, "approach")


def test_points_block_like_obstacles():
    robot = load_robot("ur5")
    T = robot.fk_tcp(robot.q_home)
    blob = T[:3, 3] + np.random.default_rng(0).normal(0, 0.01, (200, 3))
    sc = build_scene(robot, [], -1, _cfg(margin=0.005), points=blob)
    assert sc.collides(robot.q_home)
    far = build_scene(robot, [], -1, _cfg(margin=0.005), points=blob + [0.0, 0.0, 0.5])
    assert not far.collides(robot.q_home)
    assert point_octree(np.zeros((0, 3)), 0.02, 0.0) is None


def test_min_distance_is_positive_when_free(scene_ur5):
    _, sc = scene_ur5
    assert not sc.collides(sc.robot.q_home)
    d, names = sc.min_distance(sc.robot.q_home)
    assert d > 0 and all(names)


def test_unknown_mode_raises(scene_ur5):
    _, sc = scene_ur5
    with pytest.raises(HarvestError, match="transit"):
        sc.collides(sc.robot.q_home, "sideways")


def _stalk_through(robot, q, piece, bunch=0, r=0.0018):
    """A thin stalk (capsule along the TCP x axis) through the centre of tool piece ``piece`` at ``q``."""
    from harvest.geometry import capsule_between

    gm = robot.collision_model
    i = next(j for j in robot.tool_geometry_ids if gm.geometryObjects[j].name == piece)
    import pinocchio as pin

    data, gd = robot.model.createData(), pin.GeometryData(gm)
    pin.updateGeometryPlacements(robot.model, data, gm, gd, q)
    c = gd.oMg[i].translation
    x = robot.fk_tcp(q)[:3, 0]
    return capsule_between("stalk", c - 0.015 * x, c + 0.015 * x, r, "subpeduncle", bunch)


@pytest.mark.parametrize("name", ["ur5", "panda"])
def test_pedicel_rule_in_the_scene(name):
    """The target's thin stalk through the cutter's back is no collision under the rule (in
    transit and approach), one without it; through a jaw it is one always, and so is another
    bunch's stalk, and the arm links never brush."""
    robot = load_robot(name)
    q = robot.q_home
    back = _stalk_through(robot, q, "cutter_arm")
    for mode in ("transit", "approach"):
        assert not build_scene(robot, [], 0, _cfg(pedicel_brush_diameter=0.006), obstacles=[back]).collides(q, mode)
        assert build_scene(robot, [], 0, _cfg(pedicel_brush_diameter=0.0), obstacles=[back]).collides(q, mode)
        assert build_scene(robot, [], 1, _cfg(pedicel_brush_diameter=0.006), obstacles=[back]).collides(q, mode)
        jaw = _stalk_through(robot, q, "cutter_blade_a")
        assert build_scene(robot, [], 0, _cfg(pedicel_brush_diameter=0.006), obstacles=[jaw]).collides(q, mode)
    sc = build_scene(robot, [], 0, _cfg(pedicel_brush_diameter=0.006), obstacles=[back])
    assert sc.colliding_pairs(q, "transit") == []  # the diagnostics apply the same rule
    assert build_scene(robot, [], 0, _cfg(), obstacles=[back]).colliding_pairs(q, "transit")
