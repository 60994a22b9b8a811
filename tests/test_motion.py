"""plan_motion: input errors, expected-failure statuses, and the seeded scene sweep that checks
every returned trajectory against the exact ground truth."""


import numpy as np
import pytest

from harvest.errors import ConfigError, HarvestError
from harvest.motion.motion import load_motion_config, plan_motion
from harvest.motion.motion_scenes import motion_scene, surface_points
from harvest.motion.robot import load_robot
from harvest.motion.verify import CUT_TOLERANCE, verify_trajectory
from harvest.types import PlanStatus, Primitive

N_SCENES = 50


@pytest.fixture(scope="module")
def cfg():
    return load_motion_config()


def test_config_loads_and_validates(tmp_path, cfg):
    assert cfg.planner.name == "RRTConnect" and cfg.check_resolution == 0.01
    bad = tmp_path / "m.yaml"
    for text, names in (
        ("planner: Dijkstra", "planner.*RRTConnect"),
        ("margin: -1", "margin"),
        ("marginn: 0.1", "marginn"),
        ("planner: {name: Dijkstra}", "planner.name.*RRTConnect"),
        ("scene: {margin: -1}", "scene.margin"),
        ("scene: {unseen_voxel: 0}", "scene.unseen_voxel"),
        ("scene: {unseen_reach: -0.1}", "scene.unseen_reach"),
        ("scene: {points_dilation: sphere}", "scene.points_dilation.*voxel, exact"),
        ("planner: {plan_resolution: 0.001}", "plan_resolution"),
        ("cut_pose: {refine_seeds: -1}", "cut_pose.refine_seeds"),
        ("cut_pose: {more_cut_candidates: -1}", "cut_pose.more_cut_candidates"),
    ):
        bad.write_text(text + "\n")
        with pytest.raises(ConfigError, match=names):
            load_motion_config(bad)


def test_sections_and_the_flat_names_of_earlier_releases(tmp_path, cfg):
    assert cfg.margin == cfg.scene.margin and cfg.ik_random_seeds == cfg.ik.ik_random_seeds
    moved = cfg.with_(margin=0.02, planner_time=0.1, planner="BITstar")
    assert (moved.scene.margin, moved.planner.planner_time, moved.planner.name) == (0.02, 0.1, "BITstar")
    assert moved.cut_pose == cfg.cut_pose
    flat = tmp_path / "flat.yaml"
    flat.write_text("margin: 0.007\nplanner: RRT\nik_random_seeds: 3\n")
    with pytest.warns(UserWarning, match="flat motion keys"):
        old = load_motion_config(flat)
    assert (old.scene.margin, old.planner.name, old.ik.ik_random_seeds) == (0.007, "RRT", 3)
    with pytest.raises(ConfigError, match="unknown motion field"):
        cfg.with_(marginn=1.0)


def test_bad_input_raises(cfg):
    robot = load_robot("ur5")
    ms = motion_scene(0)
    with pytest.raises(HarvestError, match="q_start"):
        plan_motion(robot, ms.skeletons, 0, np.zeros(5), cfg)
    with pytest.raises(HarvestError, match="finite"):
        plan_motion(robot, ms.skeletons, 0, robot.q_home * np.nan, cfg)
    with pytest.raises(HarvestError, match="target"):
        plan_motion(robot, ms.skeletons, len(ms.skeletons), robot.q_home, cfg)


def test_expected_failures_are_statuses(cfg):
    robot = load_robot("ur5")
    ms = motion_scene(0)
    assert plan_motion(robot, [], 0, robot.q_home, cfg).status == PlanStatus.NO_DETECTION
    q = robot.q_home.copy()
    q[0] = robot.upper[0] + 0.5
    res = plan_motion(robot, ms.skeletons, ms.targets[0], q, cfg)
    assert res.status == PlanStatus.START_INVALID and res.trajectory is None
    # an obstacle around the start: in collision
    T = np.eye(4)
    T[:3, 3] = robot.fk_tcp(robot.q_home)[:3, 3]
    blob = Primitive("blob", "sphere", T, (0.05,), "background")
    res = plan_motion(robot, ms.skeletons, ms.targets[0], robot.q_home, cfg, obstacles=[blob])
    assert res.status == PlanStatus.START_INVALID and "collision" in res.reason
    # a bunch far out of reach
    far = type(ms.skeletons[0])({k: v + [2.0, 0, 0] for k, v in ms.skeletons[0].keypoints.items()},
                                ms.skeletons[0].fruit_radius)
    res = plan_motion(robot, [far], 0, robot.q_home, cfg)
    # 2 m out along x: no shift along the rail (base y) brings it within reach
    assert res.status == PlanStatus.OUT_OF_REACH and "none within" in res.reason and "rail_shift" not in res.info
    # a planner with no time: a failure status (or a straight line), never an exception
    tight = cfg.with_(planner_time=1e-4)
    res = plan_motion(robot, ms.skeletons, ms.targets[0], robot.q_home, tight)
    assert res.status in set(PlanStatus)


@pytest.fixture(scope="module")
def scenes():
    return [motion_scene(seed) for seed in range(N_SCENES)]


@pytest.mark.slow
@pytest.mark.parametrize("name", ["ur5", "panda"])
def test_sweep_every_trajectory_is_verified(name, cfg, scenes):
    """Over 50 seeded plant scenes: every returned trajectory is collision-free against the
    exact ground truth (the back of the tool may brush the target's thin stalks), within position/velocity/acceleration limits, starts at q_start and
    puts the TCP within 5 mm of the cut point (which lies on the true peduncle)."""
    robot = load_robot(name)
    statuses, bad = {}, []
    for seed, ms in enumerate(scenes):
        target = ms.targets[seed % len(ms.targets)]
        res = plan_motion(robot, ms.skeletons, target, robot.q_home, cfg, obstacles=ms.obstacles())
        statuses[res.status.value] = statuses.get(res.status.value, 0) + 1
        if res.status != PlanStatus.OK:
            assert res.trajectory is None and res.reason
            continue
        # the pedicel rule holds in both: the tool's back may brush the target's thin stalks
        rep = verify_trajectory(robot, res.trajectory, ms.scene, target, res.cut.point, q_start=robot.q_home,
                                brush_diameter=cfg.pedicel_brush_diameter)
        if not rep.ok:
            bad.append((seed, rep.failures, rep.collisions))
        assert rep.cut_error <= CUT_TOLERANCE
        # the planned cut lies on the true (bowed) peduncle
        peds = [p for p in ms.scene.primitives if p.bunch == target and p.part == "peduncle"]
        d = min(_capsule_axis_distance(p, res.cut.point) - p.size[0] for p in peds)
        assert d < 0.003
    n_ok = statuses.get("ok", 0)
    print(f"\n{name}: {statuses}; success {n_ok}/{N_SCENES}; verified failures among returned: {len(bad)}")
    assert not bad, bad
    assert n_ok >= 10, statuses  # the sweep must exercise real plans


def _capsule_axis_distance(p, x):
    T = p.T_base_prim
    z = np.clip(np.dot(x - T[:3, 3], T[:3, 2]), -p.size[1] / 2, p.size[1] / 2)
    return float(np.linalg.norm(x - (T[:3, 3] + z * T[:3, 2])))


@pytest.mark.slow
def test_points_instead_of_primitives(cfg, scenes):
    """The unnamed geometry handed over as a point cloud (voxelised) instead of primitives."""
    robot = load_robot("ur5")
    rng = np.random.default_rng(0)
    n_ok = 0
    for ms in scenes[:30]:  # the generator's denser plants leave ~15 % of first targets pickable
        target = ms.targets[0]
        pts = surface_points([p for p in ms.obstacles() if np.linalg.norm(p.T_base_prim[:3, 3]) < 1.5], 0.01, rng)
        res = plan_motion(robot, ms.skeletons, target, robot.q_home, cfg, points=pts)
        if res.status == PlanStatus.OK:
            n_ok += 1
            rep = verify_trajectory(robot, res.trajectory, ms.scene, target, res.cut.point, q_start=robot.q_home)
            # leaves within points_clear_radius of the cut are deliberately ignored by the
            # planner; only allow those (tool vs leaf near the cut) to differ
            assert rep.ok or set(rep.failures) == {"collision"}, rep
            if not rep.ok:
                assert all("leaf" in c or "twine" in c for c in rep.collisions), rep.collisions
    assert n_ok >= 3


def test_points_near_the_cut_stay_where_they_are_rigid(cfg):
    """The cut's clear zone drops a leaf's flat sheet but keeps a fruit's curved surface and a
    line (a neighbour's peduncle, a twine): what no skeleton models is rigid however close to
    the cut, unless it is a leaf."""
    from harvest.motion.motion import filter_points

    rng = np.random.default_rng(2)
    cut = np.array([0.6, 0.0, 0.4])
    # a fruit cap (radius 3 cm) whose surface passes 1.5 cm from the cut, a flat leaf, a line
    d = rng.normal(size=(400, 3))
    d = d[d[:, 0] < -0.2] / np.linalg.norm(d[d[:, 0] < -0.2], axis=1, keepdims=True)
    fruit = cut + [0.045, 0.0, 0.0] + 0.03 * d
    uv = rng.uniform(-0.04, 0.04, (300, 2))
    leaf = cut + np.column_stack([-0.02 + 0 * uv[:, 0], uv[:, 0], uv[:, 1]])
    # a peduncle's depth returns: the camera-facing half of a 4 mm wide stalk, 0.5 mm noise
    phi = rng.uniform(0.0, np.pi, 120)
    line = cut + np.column_stack([-0.002 * np.sin(phi), np.linspace(-0.04, 0.04, 120), 0.002 * np.cos(phi) - 0.03])
    line += rng.normal(0.0, 0.0005, line.shape)
    # one at a time: a neighbourhood (5 cm) of one shape only
    near = [np.linalg.norm(filter_points(x, cut, [], cfg) - cut, axis=1) <= cfg.points_clear_radius
            for x in (fruit, leaf, line)]
    n_fruit = int((np.linalg.norm(fruit - cut, axis=1) <= cfg.points_clear_radius).sum())
    assert near[0].sum() >= 0.9 * n_fruit > 0
    n_line = int((np.linalg.norm(line - cut, axis=1) <= cfg.points_clear_radius).sum())
    assert not near[1].any()
    assert near[2].sum() >= 0.9 * n_line > 0
