"""Cut pose: point on P3-P4, cutter frame perpendicular to the tangent, cone, corridor."""

import numpy as np
import pytest

from harvest.motion.collision import skeleton_primitives
from harvest.motion.grasp import _box_distance2, _obstacle_samples, cut_candidates, cut_point, tool_boxes
from harvest.motion.motion_scenes import motion_scene, simple_plant
from harvest.motion.robot import load_robot
from harvest.types import BunchSkeleton, Primitive

KW = dict(cut_distance=0.03, fraction_range=(0.2, 0.8), cone_deg=90.0, n_angles=24, backoff=0.1,
          tilts_deg=(0.0, 15.0, 30.0), distance_offsets=(0.0, -0.008, 0.008))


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
    cands, counts = cut_candidates(robot, sk, 0, prims, max_candidates=50, **KW)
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
    best, _ = cut_candidates(robot, sk, 0, prims, max_candidates=1, **KW)
    # a fruit of another bunch right on the best approach corridor, 6 cm before the cut
    c = best[0].point - 0.06 * best[0].approach
    T = np.eye(4)
    T[:3, 3] = c
    fruit = Primitive("f", "sphere", T, (0.02,), "fruit", 1)
    cands, counts = cut_candidates(robot, sk, 0, prims + [fruit], max_candidates=200, **KW)
    assert counts["corridor_blocked"] > 0
    for cand in cands:
        assert np.linalg.norm(cand.point - 0.06 * cand.approach - c) > 0.01 or np.dot(cand.approach, best[0].approach) < 0.999


def test_free_candidates_have_free_swept_tool_boxes():
    """Independent re-check of the corridor with brute-force sampling of the sweep."""
    robot = load_robot("ur5")
    ms = motion_scene(1)
    tg = ms.targets[0]
    prims = [p for b, s in enumerate(ms.skeletons) for p in skeleton_primitives(s, b, 0.005, 0.12)]
    cands, _ = cut_candidates(robot, ms.skeletons[tg], tg, prims, max_candidates=6, **KW)
    boxes = tool_boxes(robot)
    blockers = [p for p in prims if not (p.bunch == tg and p.part == "peduncle")]
    for cand in cands:
        cs, rs = _obstacle_samples(blockers, cand.point, 0.5, step=0.001)
        for s in np.linspace(0.0, 0.1, 21):  # the tool at 21 stations from the cut back to the pre-cut
            T = cand.T_base_tcp.copy()
            T[:3, 3] = cand.point - s * cand.approach
            local = (cs - T[:3, 3]) @ T[:3, :3]
            d2 = _box_distance2(local[:, None, :], boxes[None, :, 0], boxes[None, :, 1])
            assert np.all(d2 >= (rs**2)[:, None] - 1e-12)


def test_simple_plant_has_candidates():
    robot = load_robot("panda")
    n = 0
    for seed in range(6):
        ms = simple_plant(seed)
        prims = [p for b, s in enumerate(ms.skeletons) for p in skeleton_primitives(s, b, 0.005, 0.12)]
        cands, _ = cut_candidates(robot, ms.skeletons[0], 0, prims, **KW)
        n += bool(cands)
    assert n >= 3
