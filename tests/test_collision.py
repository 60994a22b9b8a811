"""Planning collision scene: skeleton obstacles, fast check == exact pair check, modes, points."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from harvest.errors import HarvestError
from harvest.motion.collision import (
    build_scene,
    inflate,
    linked_extensions,
    point_octree,
    skeleton_primitives,
    stem_links,
)
from harvest.motion.cut_pose import cut_candidates, cut_point
from harvest.motion.motion_config import SceneConfig, load_motion_config
from harvest.motion.motion_scenes import motion_scene, simple_plant
from harvest.motion.robot import load_robot
from harvest.types import BunchSkeleton, Primitive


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


def _bunch(p3, s1_dir, out):
    """A bare skeleton (no fruits) at ``p3``: stem up along ``s1_dir``, peduncle along ``out``."""
    p3, up, out = (np.asarray(v, float) for v in (p3, s1_dir, out))
    up = up / np.linalg.norm(up)
    kp = {"S1": p3 + 0.09 * up, "S2": p3 + 0.03 * up, "P3": p3, "P4": p3 + 0.05 * out,
          "P5": p3 + 0.05 * out + np.array([0.0, 0.0, -0.1])}
    return BunchSkeleton(kp, {}, 0.007, 0.004)


def test_a_bending_stem_extension_ends_at_its_link_not_beside_the_next_cut_zone():
    """A stem bends between two bunches: the upper one leans 12 deg, so its straight 0.6 m
    extension down would pass 2-3 cm from the lower bunch's cut zone. Between linked bunches the
    link models the stem; each extension ends half way along it, above the lower cut zone, and
    the lower bunch is cut."""
    lower = _bunch([0.6, 0.0, 0.30], [0.0, 0.0, 1.0], [-0.6, 0.8, 0.0])
    lean = np.radians(12.0)
    upper = _bunch(lower.keypoints["S1"] + [0.02, 0.0, 0.12], [np.sin(lean), 0.0, np.cos(lean)], [-1.0, 0.0, 0.0])
    sks = [lower, upper]
    assert len(stem_links(sks, 0.0)) == 1
    link = float(np.linalg.norm(upper.keypoints["P3"] - lower.keypoints["S1"]))
    clipped = linked_extensions(sks, 0.6)
    assert clipped[0].stem_extension == pytest.approx((link / 2, 0.6))
    assert clipped[1].stem_extension == pytest.approx((0.6, link / 2))
    # the straight continuation would have run past the lower cut zone: check it did
    cut, _ = cut_point(lower, 0.03, (0.05, 0.95))
    down = upper.keypoints["P3"] - upper.keypoints["S1"]
    down /= np.linalg.norm(down)
    s = np.linspace(0.0, 0.6, 601)
    phantom = upper.keypoints["P3"] + s[:, None] * down
    assert np.linalg.norm(phantom - cut, axis=1).min() < 0.03
    cfg = load_motion_config()
    robot = load_robot("ur5")
    scene = build_scene(robot, sks, 0, cfg.scene)
    cands, _ = cut_candidates(robot, lower, 0, scene.primitives, cfg.cut_pose, cfg.pedicel_brush_diameter)
    assert cands  # the lower bunch is cut
    for p in scene.primitives:  # and no stem piece of the upper bunch reaches below the link's middle
        if p.part == "stem" and p.bunch == 1:
            ends = p.T_base_prim[:3, 3] + np.outer([-0.5, 0.5], p.T_base_prim[:3, 2] * p.size[1])
            assert ends[:, 2].min() >= lower.keypoints["S1"][2] + 0.5 * (upper.keypoints["P3"][2] - lower.keypoints["S1"][2]) - 0.02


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
    assert point_octree(np.zeros((0, 3)), 0.02) is None


@pytest.mark.parametrize("name", ["ur5", "panda"])
def test_a_cloud_voxel_keeps_exactly_the_margin(name):
    """With ``points_dilation: exact`` a cloud point's voxel collides with the robot iff the
    voxel's box lies within the margin of a robot geometry, in every mode and in the
    diagnostics; ``voxel`` blocks all of that and more: the voxels within ceil(margin / voxel)
    cells too (at 2 cm voxels a 5 mm margin is 2 cm)."""
    import coal
    import pinocchio as pin

    robot = load_robot(name)
    q = robot.q_home
    voxel, margin = 0.02, 0.005
    gm = robot.collision_model
    gd = pin.GeometryData(gm)
    pin.forwardKinematics(robot.model, robot.data, q)
    pin.updateGeometryPlacements(robot.model, robot.data, gm, gd)
    movers = [coal.CollisionObject(gm.geometryObjects[i].geometry, coal.Transform3s(gd.oMg[i].rotation, gd.oMg[i].translation))
              for i in range(gm.ngeoms) if gm.geometryObjects[i].parentJoint > 0]
    tcp = robot.fk_tcp(q)[:3, 3]
    rng = np.random.default_rng(3)
    outcomes = {"hit": 0, "free within a voxel of the margin": 0}
    voxel_only = 0
    for _ in range(60):
        p = tcp + rng.normal(0.0, 0.06, 3)
        cell = (np.floor(p / voxel) + 0.5) * voxel
        box = coal.CollisionObject(coal.Box(voxel, voxel, voxel), coal.Transform3s(np.eye(3), cell))
        d = min(coal.distance(box, m, coal.DistanceRequest(), coal.DistanceResult()) for m in movers)
        if abs(d - margin) < 2e-4:
            continue  # numerically on the boundary
        sc = build_scene(robot, [], -1, _cfg(margin=margin, points_dilation="exact"), points=p[None])
        want = d < margin
        assert sc.collides(q, "transit") == want and sc.collides(q, "approach") == want, d
        assert bool(sc.colliding_pairs(q)) == want, d
        assert (sc.min_distance(q)[0] < 0) == want, d
        grown = build_scene(robot, [], -1, _cfg(margin=margin, points_dilation="voxel"), points=p[None]).collides(q, "transit")
        assert grown or not want, d  # the whole-voxel dilation contains the exact margin
        outcomes["hit"] += want
        outcomes["free within a voxel of the margin"] += not want and d < margin + voxel
        voxel_only += grown and not want
    assert min(outcomes.values()) > 0, outcomes  # both sides of the margin were exercised
    assert voxel_only > 0  # and the dilation blocks more


def test_sparse_voxels_grow_and_dense_ones_keep_the_margin():
    """``points_dilation: sparse``: a voxel with few occupied neighbours (a twine's scattered
    returns) gets the whole-voxel clearance, a densely measured block the exact margin;
    ``vertical`` grows only the sparse voxels on a vertical line or alone."""
    from harvest.motion.collision_shapes import sparse_voxels

    voxel, margin = 0.02, 0.005
    line = np.stack([np.zeros(12), np.zeros(12), np.arange(12) * voxel], 1) + 0.003
    r = np.arange(3) * voxel
    block = np.stack(np.meshgrid(r, r, r, indexing="ij"), -1).reshape(-1, 3) + [0.303, 0.003, 0.003]
    across = np.stack([np.arange(12) * voxel, np.full(12, 0.1), np.zeros(12)], 1) + 0.003  # a stalk seen across
    mask = sparse_voxels(np.concatenate([line, block, across]), voxel)
    assert mask[:12].all() and not mask[12:39].any() and mask[39:].all()
    upright = sparse_voxels(np.concatenate([line, block, across, [[0.5, 0.5, 0.5]]]), voxel, vertical=True)
    assert upright[:12].all() and not upright[12:51].any() and upright[51]  # a lone return stays grown
    robot = load_robot("ur5")
    q = robot.q_home
    tcp = robot.fk_tcp(q)[:3, 3]
    rng = np.random.default_rng(5)
    differ = {"single": 0, "block": 0}
    for _ in range(40):
        p = tcp + rng.normal(0.0, 0.05, 3)
        for kind, pts in (("single", p[None]), ("block", p + np.stack(np.meshgrid(*[np.arange(-1, 2) * voxel] * 3,
                                                                                     indexing="ij"), -1).reshape(-1, 3))):
            got = {m: build_scene(robot, [], -1, _cfg(margin=margin, points_dilation=m), points=pts).collides(q)
                   for m in ("voxel", "exact", "sparse")}
            assert got["sparse"] == got["voxel" if kind == "single" else "exact"], (kind, got)
            differ[kind] += got["voxel"] != got["exact"]
    assert min(differ.values()) > 0, differ  # the two rules disagreed on both kinds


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
