"""plan_pick: frame -> verified plan, on seeded synthetic scenes."""

from dataclasses import replace

import numpy as np
import pytest

from harvest.errors import HarvestError
from harvest.io.plan import plan_to_json
from harvest.motion.robot import load_robot
from harvest.motion.verify import verify_trajectory
from harvest.pick.pipeline import (
    labels_as_detections,
    load_pipeline_config,
    plan_pick,
    rank_targets,
    skeleton_of,
)
from harvest.scene.dataset import make_scene
from harvest.types import CameraIntrinsics, Frame, PlanStatus


@pytest.fixture(scope="module")
def ur5():
    return load_robot("ur5")


def _first_ok(robot, seeds, use_labels=True):
    for s in seeds:
        plant, rf = make_scene(s)
        plan = plan_pick(rf.frame, robot, use_labels=use_labels)
        if plan.status == PlanStatus.OK:
            return plant, rf, plan
    pytest.fail(f"no scene among seeds {list(seeds)} gave a plan")


def test_plan_from_labels_is_verified_on_ground_truth(ur5):
    plant, rf, plan = _first_ok(ur5, range(20, 30))
    traj = plan.motion.trajectory
    assert np.allclose(traj.q[0], ur5.q_home)
    det = plan.detections[plan.target]
    # the chosen detection is a real bunch: labels are ground truth here
    truth = plant.bunches[plan.target].keypoints
    T = rf.frame.T_base_camera
    assert np.linalg.norm(T[:3, :3] @ det.kpts3d["P3"] + T[:3, 3] - truth["P3"]) < 1e-6
    # the cut point lies on the true peduncle between P3 and P4
    a, b, c = truth["P3"], truth["P4"], plan.motion.cut.point
    t = np.clip((c - a) @ (b - a) / ((b - a) @ (b - a)), 0, 1)
    assert np.linalg.norm(a + t * (b - a) - c) < 0.005
    rigid = type(plant.scene)(tuple(p for p in plant.scene.primitives if p.part != "leaf"))
    rep = verify_trajectory(ur5, traj, rigid, plan.target, c, q_start=ur5.q_home)
    assert rep.ok, rep.failures
    js = plan_to_json(plan, ur5)
    assert js["status"] == "ok" and len(js["trajectory"]["q"]) == len(traj.t)
    assert js["joint_names"] == list(ur5.joint_names) and js["target"]["index"] == plan.target


def test_empty_frame_is_no_detection(ur5):
    cam = CameraIntrinsics(640, 480, 615.0, 615.0, 320.0, 240.0)
    frame = Frame(np.zeros((480, 640, 3), np.uint8), np.zeros((480, 640), np.float32), cam, np.eye(4))
    plan = plan_pick(frame, ur5, config=load_pipeline_config())
    assert plan.status == PlanStatus.NO_DETECTION and plan.reason
    assert plan.motion is None


def test_use_labels_needs_labels(ur5):
    cam = CameraIntrinsics(64, 48, 60.0, 60.0, 32.0, 24.0)
    frame = Frame(np.zeros((48, 64, 3), np.uint8), np.zeros((48, 64), np.float32), cam, np.eye(4))
    with pytest.raises(HarvestError, match="labels.json"):
        plan_pick(frame, ur5, use_labels=True)


def test_rank_targets_skips_far_and_incomplete():
    cfg = load_pipeline_config()
    _, rf = make_scene(3)
    dets = labels_as_detections(rf.frame).detections
    sks = [skeleton_of(d, rf.frame.T_base_camera, cfg) for d in dets]
    order = rank_targets(dets, sks, cfg)
    for i in order:
        assert np.linalg.norm(sks[i].keypoints["P3"]) <= cfg.reach
        assert all(k in sks[i].keypoints for k in ("S1", "S2", "P3", "P4", "P5"))
    assert len(set(order)) == len(order)


def test_rank_targets_with_a_rail_takes_what_a_platform_move_brings_within_reach():
    cfg = load_pipeline_config()
    _, rf = make_scene(3)
    det = labels_as_detections(rf.frame).detections[0]
    sk0 = skeleton_of(det, rf.frame.T_base_camera, cfg)

    def at(p3):  # the same truss moved so that its P3 lies at p3 (base frame)
        shift = np.asarray(p3, float) - sk0.keypoints["P3"]
        return type(sk0)({k: v + shift for k, v in sk0.keypoints.items()}, sk0.fruit_radius)

    ripe = replace(det, ripeness=0.9, ripeness_sigma=0.05, fruit_ripeness={}, score=0.9)
    sks = [at([0.6, 0.0, 0.3]), at([0.6, -0.9, 0.3]), at([0.6, 1.6, 0.3]), at([1.2, 0.0, 0.3])]
    dets = (ripe,) * len(sks)
    rail = (np.array([0.0, 1.0, 0.0]), 0.6)
    assert rank_targets(dets, sks, cfg) == [0]  # within reach from this base
    # 1.08 m away, 0.6 m along the row: a move of -0.6 m brings it within reach; 1.7 m along the
    # row is beyond the rail's range, 1.2 m straight ahead is beyond reach wherever the platform is
    assert rank_targets(dets, sks, cfg, rail=rail) == [1]


def test_a_ripe_truss_beyond_reach_answers_with_the_rail_shift(ur5):
    # held-out scene 200000: from this base nothing ripe is within reach; two ripe trusses are
    # 0.85-0.9 m along the row
    _, rf = make_scene(200000, split="heldout")
    plan = plan_pick(rf.frame, ur5, use_labels=True)
    assert plan.status == PlanStatus.OUT_OF_REACH, plan.reason
    shift = plan.motion.info["rail_shift"]
    assert 0.05 <= abs(shift) <= 0.6 and "after a rail shift" in plan.reason
    from harvest.motion.motion_config import load_motion_config

    fixed = plan_pick(rf.frame, ur5, use_labels=True, motion_config=load_motion_config().with_(rail_range=0.0))
    assert fixed.status == PlanStatus.NO_RIPE_TARGET


def test_leaves_are_pushed_at_reduced_speed_only_when_there_is_no_other_way():
    """A labelled held-out frame whose cloud (leaves) leaves no collision-free IK: with the
    leaves pushed aside the plan is OK, says so, keeps to the leaf speed, and touches no rigid
    part of the true plant; with pushing off it is ik_failed."""
    from dataclasses import replace as _replace

    from harvest.motion.motion import load_motion_config
    from harvest.motion.robot import load_robot
    from harvest.motion.verify import verify_trajectory
    from harvest.pick.pipeline import load_pipeline_config, plan_pick
    from harvest.scene.dataset import make_scene
    from harvest.types import PlanStatus, SceneGeometry

    robot = load_robot("ur5")
    plant, rendered = make_scene(200030, split="heldout")
    cfg = load_pipeline_config()
    cfg = _replace(cfg, look=_replace(cfg.look, max_looks=0, mode="never"))
    off = plan_pick(rendered.frame, robot, robot.q_home, _replace(cfg, push_leaves=False), use_labels=True)
    assert off.status == PlanStatus.IK_FAILED
    plan = plan_pick(rendered.frame, robot, robot.q_home, cfg, use_labels=True)
    assert plan.status == PlanStatus.OK, plan.reason
    info = plan.motion.info
    assert info["speed_scale"] == cfg.leaf_speed and info["leaf_voxels"] > 0 and "pushes_leaves" in info
    tr = plan.motion.trajectory
    assert np.all(np.abs(tr.qd) <= cfg.leaf_speed * robot.vmax * (1 + 1e-6) + 1e-9)
    rigid = SceneGeometry(tuple(p for p in plant.scene.primitives if p.part != "leaf"))
    d = [np.linalg.norm(b.keypoints["P3"] - plan.motion.cut.point) for b in plant.bunches]
    t = int(np.argmin(d))
    a, b = plant.bunches[t].keypoints["P3"], plant.bunches[t].keypoints["P4"]
    s = np.clip((plan.motion.cut.point - a) @ (b - a) / ((b - a) @ (b - a)), 0, 1)
    rep = verify_trajectory(robot, tr, rigid, t, a + s * (b - a), q_start=robot.q_home,
                            brush_diameter=load_motion_config().pedicel_brush_diameter)
    assert rep.ok, rep


def test_a_stem_extension_ends_before_the_robots_body(ur5):
    """A skeleton whose straight 0.6 m stem extension below P3 would run through the robot
    where it stands (q_start): the extension ends before the robot's body, the other one stays,
    and the scene's stem capsule of it keeps clear of the robot at q_start."""
    from harvest.motion.collision import points_in_robot, skeleton_primitives
    from harvest.pick.pipeline import _bounded_extensions, _free_space
    from harvest.types import BunchSkeleton

    q = ur5.q_home
    shoulder = np.array([0.0, 0.0, 0.09])  # the UR5 shoulder, above its base
    p3 = np.array([0.35, 0.0, 0.45])
    up = (p3 - shoulder) / np.linalg.norm(p3 - shoulder)  # leaning away from the robot's base
    sk = BunchSkeleton({"P3": p3, "S2": p3 + 0.03 * up, "S1": p3 + 0.09 * up, "P4": p3 + [0.05, 0.0, -0.01],
                        "P5": p3 + [0.1, 0.0, -0.05]}, {})

    def stem_low_in_robot(s: BunchSkeleton) -> bool:
        low = next(p for p in skeleton_primitives(s, 0, 0.0, 0.6) if p.name == "b0_stem_low")
        a = low.T_base_prim[:3, 3] - low.size[1] / 2 * low.T_base_prim[:3, 2]
        b = low.T_base_prim[:3, 3] + low.size[1] / 2 * low.T_base_prim[:3, 2]
        return bool(points_in_robot(ur5, q, np.linspace(a, b, 120), s.stem_radius).any())

    assert stem_low_in_robot(sk)
    bounded = _bounded_extensions([sk], 0.6, _free_space(ur5, q))[0]
    assert bounded.stem_extension is not None and bounded.stem_extension[0] == pytest.approx(0.6)
    assert 0.0 < bounded.stem_extension[1] < 0.6
    assert not stem_low_in_robot(bounded)
    assert _bounded_extensions([sk], 0.6, lambda c, r: np.zeros(len(c), bool))[0] is sk  # nothing known: unchanged


def test_labels_plans_keep_the_voxel_clearance_for_twine_only(tmp_path):
    """--use-labels plans against cloud voxels that keep the margin alone except sparse ones on
    vertical lines (the labelled skeletons that explain the other points away are exact); from
    frames the motion config's rule holds; an unknown rule is refused naming the field."""
    from dataclasses import replace

    from harvest.errors import ConfigError
    from harvest.motion.motion import load_motion_config
    from harvest.pick import pipeline as pp

    cfg = load_pipeline_config()
    mcfg = load_motion_config()
    frame = make_scene(200001, split="heldout")[1].frame
    robot = load_robot("ur5")
    sc = pp._scene([frame], labels_as_detections(frame).detections, cfg, robot, robot.q_home)
    target = rank_targets(sc.dets, sc.skeletons, cfg)[0]
    for use_labels, want in ((True, "vertical"), (False, "sparse")):
        assert pp._target_config(sc, target, mcfg, cfg, 0, use_labels).points_dilation == want
    assert (cfg.labels_points_dilation, mcfg.points_dilation) == ("vertical", "sparse")
    with pytest.raises(ValueError, match="labels_points_dilation"):
        replace(cfg, labels_points_dilation="sphere").validate()
    bad = tmp_path / "p.yaml"
    bad.write_text("labels_points_dilation: sphere\n")
    with pytest.raises(ConfigError, match="labels_points_dilation"):
        load_pipeline_config(bad)


def test_the_modelled_stem_axis_runs_as_far_as_the_stem_capsules():
    from harvest.pick.pipeline import _stem_axis

    cfg = load_pipeline_config()
    _, rf = make_scene(3)
    sk = skeleton_of(labels_as_detections(rf.frame).detections[0], rf.frame.T_base_camera, cfg)
    k = sk.keypoints
    up = (k["S1"] - k["P3"]) / np.linalg.norm(k["S1"] - k["P3"])
    axis = _stem_axis(sk, 0.6)
    assert np.allclose(axis[0], k["P3"] - 0.6 * up) and np.allclose(axis[-1], k["S1"] + 0.6 * up)
    assert np.linalg.norm(np.diff(axis, axis=0), axis=1).max() <= 0.01 + 1e-9
    short = _stem_axis(replace(sk, stem_extension=(0.1, 0.2)), 0.6)  # ends before the robot's body
    assert np.allclose(short[0], k["P3"] - 0.2 * up) and np.allclose(short[-1], k["S1"] + 0.1 * up)


def test_a_second_round_of_cut_poses_reaches_a_truss_the_first_could_not(ur5):
    # held-out 200008: IK reaches the best truss's first 16 cut poses, but each arm pose or
    # approach is blocked; the wider search's new poses include a free one
    from harvest.motion.motion_config import load_motion_config

    plant, rf = make_scene(200008, split="heldout")
    mcfg = load_motion_config()
    assert mcfg.more_cut_candidates > mcfg.max_cut_candidates
    one = plan_pick(rf.frame, ur5, use_labels=True, motion_config=mcfg.with_(more_cut_candidates=0))
    assert one.status != PlanStatus.OK
    plan = plan_pick(rf.frame, ur5, use_labels=True, motion_config=mcfg)
    assert plan.status == PlanStatus.OK, plan.reason
    assert plan.motion.info["n_cut_candidates_more"] > 0
    rigid = type(plant.scene)(tuple(p for p in plant.scene.primitives if p.part != "leaf"))
    rep = verify_trajectory(ur5, plan.motion.trajectory, rigid, plan.target, plan.motion.cut.point, q_start=ur5.q_home)
    assert rep.ok, rep.failures


def test_a_second_round_of_64_reaches_a_truss_that_32_could_not(ur5):
    # held-out 100032 (labels): IK reaches poses of the first 16 but every arm pose is blocked;
    # 32 more poses hold no way in, 64 do (configs/motion.yaml more_cut_candidates)
    from harvest.motion.motion_config import load_motion_config

    plant, rf = make_scene(100032, split="heldout")
    mcfg = load_motion_config()
    assert mcfg.more_cut_candidates >= 64
    fewer = plan_pick(rf.frame, ur5, use_labels=True, motion_config=mcfg.with_(more_cut_candidates=32))
    assert fewer.status == PlanStatus.IK_FAILED, fewer.reason
    plan = plan_pick(rf.frame, ur5, use_labels=True, motion_config=mcfg)
    assert plan.status == PlanStatus.OK, plan.reason
    rigid = type(plant.scene)(tuple(p for p in plant.scene.primitives if p.part != "leaf"))
    rep = verify_trajectory(ur5, plan.motion.trajectory, rigid, plan.target, plan.motion.cut.point, q_start=ur5.q_home)
    assert rep.ok, rep.failures
