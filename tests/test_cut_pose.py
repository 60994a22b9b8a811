"""Cut pose: point on P3-P4, cutter frame perpendicular to the tangent, cone, corridor."""

from dataclasses import replace

import coal
import numpy as np
import pytest

from harvest.motion.collision import skeleton_primitives
from harvest.motion.collision_shapes import coal_shape
from harvest.motion.cut_pose import cut_candidates, cut_point, tool_boxes
from harvest.motion.motion_config import CutPoseConfig
from harvest.motion.motion_scenes import motion_scene, simple_plant
from harvest.motion.robot import load_robot
from harvest.types import BunchSkeleton, Primitive

CP = CutPoseConfig(cut_distance=0.03, cut_fraction_range=(0.2, 0.8), approach_cone_deg=90.0, approach_angles=24,
                   backoff=0.1, approach_tilts_deg=(0.0, 15.0, 30.0), cut_distance_offsets=(0.0, -0.008, 0.008))


def _lone_skeleton():
    """A horizontal peduncle pointing sideways at a bare stem 0.6 m in front of the robot."""
    p3 = np.array([0.6, 0.0, 0.4])
    kp = {"S1": p3 + [0, 0, 0.09], "S2": p3 + [0, 0, 0.025], "P3": p3, "P4": p3 + [0, 0.05, 0], "P5": p3 + [0, 0.13, -0.03]}
    return BunchSkeleton(kp, {}, 0.006, 0.004)


def test_cut_point_distance_and_clamp():
    sk = _lone_skeleton()
    p, t = cut_point(sk, 0.03, (0.2, 0.8))
    np.testing.assert_allclose(p, sk.keypoints["P3"] + [0, 0.03, 0])
    np.testing.assert_allclose(t, [0, 1, 0])
    p, _ = cut_point(sk, 0.5, (0.2, 0.8))
    np.testing.assert_allclose(p, sk.keypoints["P3"] + [0, 0.04, 0])


@pytest.mark.parametrize("name", ["ur5", "panda"])
def test_candidate_frames(name):
    robot = load_robot(name)
    sk = _lone_skeleton()
    prims = skeleton_primitives(sk, 0, 0.005, 0.1)
    cands, counts = cut_candidates(robot, sk, 0, prims, replace(CP, max_cut_candidates=50))
    assert cands
    t = np.array([0.0, 1.0, 0.0])
    for c in cands:
        R = c.T_base_tcp[:3, :3]
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-9)
        assert np.linalg.det(R) == pytest.approx(1.0)
        np.testing.assert_allclose(R[:, 2], c.approach, atol=1e-12)
        # the blades close in a plane within the allowed tilt of perpendicular to the tangent
        assert abs(np.dot(R[:, 0], t)) >= np.cos(np.radians(30.0)) - 1e-9
        assert abs(np.dot(R[:, 2], t)) <= np.sin(np.radians(30.0)) + 1e-9
        # inside the cone (a hemisphere facing away from the robot)
        assert np.dot(c.approach, [1.0, 0.0, 0.0]) >= -1e-9
        np.testing.assert_allclose(c.T_base_precut[:3, 3], c.point - 0.1 * c.approach, atol=1e-12)
        np.testing.assert_allclose(c.T_base_precut[:3, :3], R)
    # best first: the first one comes straight from the robot side, untilted
    assert np.dot(cands[0].approach, [1.0, 0.0, 0.0]) > 0.99


def test_corridor_rejects_a_blocking_fruit():
    robot = load_robot("ur5")
    sk = _lone_skeleton()
    prims = skeleton_primitives(sk, 0, 0.005, 0.1)
    best, _ = cut_candidates(robot, sk, 0, prims, replace(CP, max_cut_candidates=1))
    # a fruit of another bunch right on the best approach corridor, 6 cm before the cut
    c = best[0].point - 0.06 * best[0].approach
    T = np.eye(4)
    T[:3, 3] = c
    fruit = Primitive("f", "sphere", T, (0.02,), "fruit", 1)
    cands, counts = cut_candidates(robot, sk, 0, prims + [fruit], replace(CP, max_cut_candidates=200))
    assert counts["corridor_blocked"] > 0
    for cand in cands:
        assert np.linalg.norm(cand.point - 0.06 * cand.approach - c) > 0.01 or np.dot(cand.approach, best[0].approach) < 0.999


# ---------------------------------------------------------------------------------------------
# an independent re-check of the corridor, from the robot's own tool boxes and plain geometry

AXIS_STEP = 0.001  # [m] spacing of the sample points on each obstacle's axis
STATIONS = 101  # tool poses from the cut back to the pre-cut (1 mm apart for a 0.1 m backoff)
BACKOFF = CP.backoff


def _tool_pieces(robot):
    """The tool's collision boxes as (T_tcp_box (4, 4), half sides (3,)), read from the robot
    model (every tool piece of both robots is a box)."""
    T_tcp_joint = robot.model.frames[robot.tcp_id].placement.inverse()
    out = []
    for i in robot.tool_geometry_ids:
        g = robot.collision_model.geometryObjects[i]
        assert type(g.geometry).__name__ == "Box", g.name
        out.append(((T_tcp_joint * g.placement).homogeneous, np.asarray(g.geometry.halfSide, float)))
    return out


def _axis_points(prims):
    """Points on each primitive's axis and its radius, (N, 3) and (N,): a sphere is its centre;
    a capsule (size radius, length) the segment of that length along its z axis, every
    AXIS_STEP. Sampled distances are >= the true ones and at most AXIS_STEP / 2 larger."""
    pts, rad = [], []
    for p in prims:
        c, r = p.T_base_prim[:3, 3], p.size[0]
        if p.kind == "sphere":
            z = np.zeros(1)
        else:
            assert p.kind == "capsule", p.kind
            half = p.size[1] / 2
            z = np.linspace(-half, half, max(2, int(np.ceil(2 * half / AXIS_STEP)) + 1))
        pts.append(c + z[:, None] * p.T_base_prim[:3, 2])
        rad.append(np.full(len(z), r))
    return np.concatenate(pts), np.concatenate(rad)


def _sweep_clearance(cand, pieces, obstacles):
    """Smallest distance [m] between the tool and the obstacles (negative: overlap) over the
    sweep from the cut back to the pre-cut: point-to-oriented-box distance, less the radius."""
    pts, rad = obstacles
    reach = max(np.linalg.norm(T[:3, 3]) + np.linalg.norm(h) for T, h in pieces) + BACKOFF  # of the TCP [m]
    near = np.linalg.norm(pts - cand.point, axis=1) - rad < reach  # the rest cannot touch the tool
    pts, rad = pts[near], rad[near]
    best = np.inf
    for s in np.linspace(0.0, BACKOFF, STATIONS):
        T_base_tcp = cand.T_base_tcp.copy()
        T_base_tcp[:3, 3] = cand.point - s * cand.approach
        for T_tcp_box, half in pieces:
            T = T_base_tcp @ T_tcp_box
            local = np.abs((pts - T[:3, 3]) @ T[:3, :3]) - half
            outside = np.linalg.norm(np.maximum(local, 0.0), axis=1)
            inside = np.minimum(local.max(axis=1), 0.0)  # <= 0: depth inside the box
            best = min(best, float((outside + inside - rad).min(initial=np.inf)))
    return best


@pytest.mark.parametrize("robot_name, scene, seed, tg", [("ur5", motion_scene, 6, 0), ("ur5", motion_scene, 3, 0),
                                                         ("panda", simple_plant, 6, 2), ("ur5", simple_plant, 7, 1)])
def test_free_candidates_have_free_swept_tool_boxes(robot_name, scene, seed, tg):
    """Every cut pose offered is free all the way from the cut back to the pre-cut: each of the
    robot's tool boxes, at 101 stations, is clear of every obstacle but the target peduncle.
    The scenes are crowded ones, where most approaches are blocked."""
    robot = load_robot(robot_name)
    ms = scene(seed)
    prims = [p for b, s in enumerate(ms.skeletons) for p in skeleton_primitives(s, b, 0.005, 0.12)]
    cands, counts = cut_candidates(robot, ms.skeletons[tg], tg, prims, replace(CP, max_cut_candidates=6))
    assert len(cands) >= 4 and counts["corridor_blocked"] > 100, (len(cands), counts)
    pieces = _tool_pieces(robot)
    obstacles = _axis_points([p for p in prims if not (p.bunch == tg and p.part == "peduncle")])
    clear = [_sweep_clearance(c, pieces, obstacles) for c in cands]
    assert min(clear) >= 0.0, clear  # sampled >= 0: no overlap deeper than AXIS_STEP / 2
    assert min(clear) < 0.05  # the check is not vacuous: the tool passes close to the plant


def test_the_recheck_sees_a_blocked_corridor():
    """The re-check above can fail: with a fruit on the best corridor it reports the overlap."""
    robot = load_robot("ur5")
    sk = _lone_skeleton()
    prims = skeleton_primitives(sk, 0, 0.005, 0.1)
    (best, *_), _ = cut_candidates(robot, sk, 0, prims, replace(CP, max_cut_candidates=1))
    pieces = _tool_pieces(robot)
    others = [p for p in prims if p.part != "peduncle"]
    assert _sweep_clearance(best, pieces, _axis_points(others)) >= 0.0
    T = np.eye(4)
    T[:3, 3] = best.point - 0.06 * best.approach
    fruit = Primitive("f", "sphere", T, (0.02,), "fruit", 1)
    assert _sweep_clearance(best, pieces, _axis_points([*others, fruit])) < -0.01


def test_simple_plant_has_candidates():
    robot = load_robot("panda")
    n = 0
    for seed in range(6):
        ms = simple_plant(seed)
        prims = [p for b, s in enumerate(ms.skeletons) for p in skeleton_primitives(s, b, 0.005, 0.12)]
        cands, _ = cut_candidates(robot, ms.skeletons[0], 0, prims, CP)
        n += bool(cands)
    assert n >= 3


# ---------------------------------------------------------------------------------------------
# the pedicel rule and crowded approaches

def _capsule(name, a, b, r, part, bunch):
    from harvest.geometry import capsule_between

    return capsule_between(name, np.asarray(a, float), np.asarray(b, float), r, part, bunch)


def _through_piece(robot, cand, piece, offset=(0.0, 0.0, 0.0)):
    """A short capsule across the tool piece ``piece`` at the cut pose ``cand`` (base frame)."""
    i = [robot.collision_model.geometryObjects[j].name for j in robot.tool_geometry_ids].index(piece)
    lo, hi = tool_boxes(robot)[i]
    c = cand.T_base_tcp @ np.r_[(lo + hi) / 2 + np.asarray(offset), 1.0]
    x = cand.T_base_tcp[:3, 0]
    return c[:3] - 0.02 * x, c[:3] + 0.02 * x


@pytest.mark.parametrize("name", ["ur5", "panda"])
def test_pedicel_rule_back_may_brush_jaws_never(name):
    """The target's thin stalk across the cutter's back leaves that cut pose free under the
    rule and blocks it without; across a jaw it blocks always, and so does a stalk of another
    bunch or a neighbour's peduncle there; a rule thinner than the stalk makes it hard."""
    robot = load_robot(name)
    sk = _lone_skeleton()
    prims = skeleton_primitives(sk, 0, 0.005, 0.1)
    cp = replace(CP, max_cut_candidates=400)
    base, _ = cut_candidates(robot, sk, 0, prims, cp)
    best = base[0]

    def offered(extra, brush):
        cands, _ = cut_candidates(robot, sk, 0, prims + extra, cp, brush_diameter=brush)
        return any(np.allclose(c.T_base_tcp, best.T_base_tcp) for c in cands)

    a, b = _through_piece(robot, best, "cutter_arm")
    stalk = _capsule("stalk", a, b, 0.0018, "subpeduncle", 0)
    assert offered([stalk], 0.006)
    assert not offered([stalk], 0.0)
    assert not offered([stalk], 0.004)  # the rule's limit below the stalk prior (5 mm): hard
    assert not offered([replace(stalk, bunch=1)], 0.006)  # another bunch's stalk
    a, b = _through_piece(robot, best, "cutter_blade_a")
    assert not offered([_capsule("stalk", a, b, 0.0018, "subpeduncle", 0)], 0.006)
    assert not offered([_capsule("ped", a, b, 0.004, "peduncle", 1)], 0.006)


def _walled(sk, below: bool):
    """Boxes around the lone skeleton's cut zone: a slab over it (no approach from above or
    from the front at its height) and, with ``below``, a post right under it (no straight
    approach from below)."""
    p, _ = cut_point(sk, CP.cut_distance, CP.cut_fraction_range)
    out = []
    T = np.eye(4)
    T[:3, 3] = p + [-0.075, 0.0, 0.03]  # a 1 cm plate 3 cm over the cut, out to 20 cm in front
    out.append(Primitive("plate", "box", T, (0.25, 0.5, 0.01), "background", -1))
    if below:
        T = np.eye(4)
        T[:3, 3] = p + [0.0, 0.0, -0.06 - 0.1]  # a 2 cm post from 6 cm under the cut down
        out.append(Primitive("post", "box", T, (0.02, 0.02, 0.2), "background", -1))
    return out


@pytest.mark.parametrize("below", [False, True])
def test_a_peduncle_reachable_only_from_below_or_rolled_is_cut(below):
    """With the front and the top walled off, the cut comes from below (the approach points up);
    with a post under the cut too, only the cutter rolled about the peduncle (a slanted approach
    from below-front) is free. Either way the plan is OK and verified on that geometry."""
    from harvest.motion.motion import load_motion_config, plan_motion
    from harvest.motion.verify import verify_trajectory
    from harvest.types import PlanStatus, SceneGeometry

    robot = load_robot("ur5")
    sk = _lone_skeleton()
    walls = _walled(sk, below)
    prims = skeleton_primitives(sk, 0, 0.005, 0.1) + walls
    cands, _ = cut_candidates(robot, sk, 0, prims, replace(CP, approach_tilts_deg=(0.0,), max_cut_candidates=400))
    assert cands
    for c in cands:
        assert c.approach[2] > 0.2  # moving up: from below
        if below:
            assert c.approach[0] > 0.3  # and rolled towards the robot side: not straight up
    assert any(c.approach[2] > 0.9 for c in cands) != below  # straight up is free without the post only
    cfg = load_motion_config()
    res = plan_motion(robot, [sk], 0, robot.q_home, cfg, obstacles=walls)
    assert res.status == PlanStatus.OK, res.reason
    assert res.cut.approach[2] > 0.2
    scene = SceneGeometry(tuple(skeleton_primitives(sk, 0, 0.0, 0.1)) + tuple(walls))
    rep = verify_trajectory(robot, res.trajectory, scene, 0, res.cut.point, q_start=robot.q_home)
    assert rep.ok, rep


def test_out_of_reach_gives_the_shortest_rail_shift():
    """A truss 1 m to the side of the UR5 answers out_of_reach with the shortest rail shift
    after which one of its free cut poses is reachable; moved by it (the truss by minus the
    shift), the plan is OK."""
    from harvest.motion.motion import load_motion_config, plan_motion
    from harvest.types import PlanStatus

    robot = load_robot("ur5")
    sk = _lone_skeleton()
    side = np.array([-0.15, 0.95, 0.0])
    far = BunchSkeleton({k: v + side for k, v in sk.keypoints.items()}, {}, 0.006, 0.004)
    cfg = load_motion_config()
    res = plan_motion(robot, [far], 0, robot.q_home, cfg)
    assert res.status == PlanStatus.OUT_OF_REACH, res.reason
    shift = res.info["rail_shift"]
    assert 0.0 < shift <= cfg.rail_range
    moved = BunchSkeleton({k: v - shift * np.asarray(cfg.rail_axis) for k, v in far.keypoints.items()}, {}, 0.006, 0.004)
    again = plan_motion(robot, [moved], 0, robot.q_home, cfg)
    assert again.status == PlanStatus.OK, again.reason
    # the shortest: searched no farther than one step less, there is none
    if shift > cfg.rail_step:
        short = plan_motion(robot, [far], 0, robot.q_home, cfg.with_(rail_range=shift - cfg.rail_step))
        assert short.status == PlanStatus.OUT_OF_REACH and "rail_shift" not in short.info


def _ring(name: str, y: float, centre: np.ndarray, radius: float = 0.08, n: int = 32) -> list[Primitive]:
    """A hard ring of thin capsules (1 mm) about the peduncle (along y) in the plane at ``y``,
    ``radius`` [m] from its axis: every approach crosses it with the back of the tool."""
    from harvest.geometry import capsule_between

    a = np.linspace(0.0, 2 * np.pi, n + 1)
    pts = centre[None] + radius * np.column_stack([np.cos(a), np.zeros(n + 1), np.sin(a)])
    pts[:, 1] = y
    return [capsule_between(f"{name}{i}", pts[i], pts[i + 1], 0.001, "stem", 1) for i in range(n)]


def test_refinement_finds_a_pocket_between_grid_points():
    """Two rings about the peduncle leave the tool room only between the grid's cut points and
    tilts: the grid finds nothing, the local search about its least-blocked poses finds a way
    in, and every pose it returns clears both rings' planes with the pieces that reach them."""
    robot = load_robot("ur5")
    sk = _lone_skeleton()
    boxes = tool_boxes(robot)
    far = boxes[:, 0, 2] < -0.06  # the pieces that reach the ring, 8 cm behind the cut
    e = float(np.abs(boxes[far][:, :, 0]).max())  # their half-extent along the tangent (untilted)
    p, _ = cut_point(sk, 0.03, (0.05, 0.95))
    pocket, half = 0.006, 0.0015  # untilted, the tool fits only 6 +- 1.5 mm from the preferred cut
    ya, yb = p[1] + pocket - half - e - 0.001, p[1] + pocket + half + e + 0.001
    walls = _ring("a", ya, p) + _ring("b", yb, p)
    cfg = replace(CP, cut_fraction_range=(0.05, 0.95), cut_distance_offsets=(0.0, 0.012), approach_tilts_deg=(0.0,),
                  max_cut_candidates=8, refine_seeds=0)
    none, counts = cut_candidates(robot, sk, 0, walls, cfg)
    assert none == [] and counts["corridor_blocked"] > 0 and "refined" not in counts
    cands, counts = cut_candidates(robot, sk, 0, walls, replace(cfg, refine_seeds=4))
    assert cands and counts["refined"] > 0
    for c in cands:
        R = c.T_base_tcp[:3, :3]
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-9)
        for lo, hi in boxes:  # each piece's box along the straight sweep, every 2 mm, exactly (coal)
            box = coal.Box(*(hi - lo))
            for s in np.linspace(0.0, 1.0, 51):
                T = c.T_base_tcp.copy()
                T[:3, 3] = (1 - s) * c.T_base_tcp[:3, 3] + s * c.T_base_precut[:3, 3] + R @ ((lo + hi) / 2)
                for w in walls:
                    res = coal.CollisionResult()
                    coal.collide(box, coal.Transform3s(T[:3, :3], T[:3, 3]), coal_shape(w),
                                 coal.Transform3s(w.T_base_prim[:3, :3], w.T_base_prim[:3, 3]), coal.CollisionRequest(), res)
                    assert not res.isCollision()


def _penetration_numpy(P, A, X, Y, centres, radii, swept, hull, reach):
    """The numpy passes ``_penetration`` ran until its kernel (the fourteenth session's)."""
    P = np.asarray(P, float)
    p = P if P.ndim == 1 else P.mean(axis=0)
    spread = 0.0 if P.ndim == 1 else float(np.linalg.norm(P - p, axis=1).max())
    near = np.einsum("ij,ij->i", centres - p, centres - p) < (reach + spread + radii) ** 2
    c0, r = centres[near] - p, radii[near]
    pen = np.zeros(len(A))
    if not len(r):
        return pen
    x, y, z = c0 @ X.T, c0 @ Y.T, c0 @ A.T
    if P.ndim == 2:
        d = P - p
        x, y, z = (x - np.einsum("ij,ij->i", d, X), y - np.einsum("ij,ij->i", d, Y), z - np.einsum("ij,ij->i", d, A))
    lo, hi = hull
    d2 = (np.maximum(np.maximum(lo[0] - x, x - hi[0]), 0.0) ** 2 + np.maximum(np.maximum(lo[1] - y, y - hi[1]), 0.0) ** 2
          + np.maximum(np.maximum(lo[2] - z, z - hi[2]), 0.0) ** 2)
    n, b = np.nonzero(d2 < (r**2)[:, None])
    c = np.stack([x[n, b], y[n, b], z[n, b]], axis=1)[:, None, :]
    d2p = sum(np.maximum(np.maximum(swept[None, :, 0, i] - c[..., i], c[..., i] - swept[None, :, 1, i]), 0.0) ** 2
              for i in range(3))
    hit = d2p < (r[n] ** 2)[:, None]
    rows = hit.any(axis=1)
    depth = np.where(hit, r[n][:, None] - np.sqrt(d2p), 0.0).max(axis=1)
    np.maximum.at(pen, b[rows], np.maximum(depth[rows], 1e-12))
    return pen


@pytest.mark.parametrize("shared_point", [True, False])
def test_penetration_kernel_matches_the_numpy_passes(shared_point):
    """The compiled corridor test finds the same blocked candidates, as deep, as numpy did, on
    random tools and crowds of spheres around the cut point (one for all, or one each)."""
    from harvest.motion.cut_pose import _penetration, _swept

    rng = np.random.default_rng(3)
    boxes = tool_boxes(load_robot("ur5"))
    swept, hull = _swept(boxes, 0.1)
    B = 300
    A = rng.normal(size=(B, 3))
    A /= np.linalg.norm(A, axis=1, keepdims=True)
    X = np.cross(A, rng.normal(size=3))
    X /= np.linalg.norm(X, axis=1, keepdims=True)
    Y = np.cross(A, X)
    P = np.array([0.5, 0.1, 0.4]) if shared_point else np.array([0.5, 0.1, 0.4]) + rng.normal(0, 0.01, (B, 3))
    centres = np.array([0.5, 0.1, 0.4]) + rng.normal(0, 0.15, (60, 3))
    radii = rng.uniform(0.002, 0.02, 60)
    got = _penetration(P, A, X, Y, centres, radii, swept, hull, 0.3)
    want = _penetration_numpy(P, A, X, Y, centres, radii, swept, hull, 0.3)
    assert 0 < (want > 0).sum() < B  # some blocked, some free: the test can tell
    np.testing.assert_array_equal(got > 0, want > 0)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
