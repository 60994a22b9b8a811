"""Look, then cut: the decision, the look pose and move, the protocol through the CLI, and a cut
planned from the close frame verified against ground truth."""

import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest

from harvest.motion.robot import load_robot
from harvest.motion.verify import verify_trajectory
from harvest.pick.look import LookConfig, cut_sigma, needs_look
from harvest.pick.pipeline import labels_as_detections, load_pipeline_config, plan_pick
from harvest.scene.dataset import make_scene, write_rendered
from harvest.sim.look_frame import render_look_frame
from harvest.sim.scene import CUT_CAPTURE, SOFT_PARTS
from harvest.types import PlanStatus, SceneGeometry

SEED = 200001  # held-out scene whose ripe target is cut from the look configuration (labels)


@pytest.fixture(scope="module")
def ur5():
    return load_robot("ur5")


@pytest.fixture(scope="module")
def scene():
    return make_scene(SEED, split="heldout")


@pytest.fixture(scope="module")
def look_plan(ur5, scene):
    plan = plan_pick(scene[1].frame, ur5, use_labels=True, look="always")
    assert plan.status == PlanStatus.LOOK, plan.reason
    return plan


def _rigid(plant):
    return SceneGeometry(tuple(p for p in plant.scene.primitives if p.part not in SOFT_PARTS))


def test_decision_rule_both_ways(scene):
    det = labels_as_detections(scene[1].frame).detections[0]
    perceived = dataclasses.replace(det, source="geometric")
    sure = dataclasses.replace(perceived, sigma3d={"P3": 0.002, "P4": 0.003})
    unsure = dataclasses.replace(perceived, sigma3d={"P3": 0.002, "P4": 0.02})
    auto = LookConfig()
    assert cut_sigma(sure) == 0.003 and cut_sigma(det) == 0.0
    assert not needs_look(sure, 0, auto) and needs_look(unsure, 0, auto)
    assert needs_look(dataclasses.replace(perceived, sigma3d={}), 0, auto)  # unknown is unsure
    assert not needs_look(det, 0, auto)  # labels are exact
    assert needs_look(unsure, 1, auto) and not needs_look(unsure, auto.max_looks, auto)
    always, never = dataclasses.replace(auto, mode="always"), dataclasses.replace(auto, mode="never")
    assert needs_look(sure, 0, always) and not needs_look(sure, 1, always)
    assert not needs_look(unsure, 0, never)
    # the threshold comes from the jaws' capture width
    assert auto.sigma_max == pytest.approx(auto.cut_capture / auto.sigma_k)
    close = dataclasses.replace(perceived, method3d={"P3": "cut_fit", "P4": "cut_fit"}, sigma3d={"P3": 0.025, "P4": 0.025})
    from harvest.perception.refine import look_view_sigma

    assert needs_look(close, 1, auto) and not needs_look(look_view_sigma(close), 1, auto)  # a look frame's fit is trusted


def test_look_pose_sees_the_cut_zone(ur5, scene, look_plan):
    lk = look_plan.look
    assert np.allclose(lk.T_base_camera, ur5.fk_camera(lk.q), atol=1e-9)
    cam = ur5.config.wrist_camera
    T_cam_base = np.linalg.inv(lk.T_base_camera)
    for k in ("P3", "P4"):
        p = T_cam_base[:3, :3] @ lk.target[k] + T_cam_base[:3, 3]
        assert cam.min_depth < p[2] < cam.max_depth
        u, v = cam.fx * p[0] / p[2] + cam.cx, cam.fy * p[1] / p[2] + cam.cy
        assert 0 <= u < cam.width and 0 <= v < cam.height
    assert 0.15 <= lk.distance <= 0.35
    # rendered there, the true cut zone is in view
    plant = scene[0]
    f2 = render_look_frame(plant, ur5, lk.q, 1).frame
    target = look_plan.detections[look_plan.target]
    true = min(f2.labels.bunches, key=lambda b: np.linalg.norm(
        (lk.T_base_camera[:3, :3] @ b.kpts3d["P3"] + lk.T_base_camera[:3, 3]) - lk.target["P3"]))
    assert true.visibility["P3"] != "out_of_view" and true.visibility["P4"] != "out_of_view"
    assert target.source == "labels"


def test_look_move_is_validated_and_ends_at_rest(ur5, scene, look_plan):
    tr = look_plan.motion.trajectory
    lk = look_plan.look
    assert np.allclose(tr.q[0], ur5.q_home) and np.allclose(tr.q[-1], lk.q)
    assert np.allclose(tr.qd[-1], 0.0, atol=1e-9)
    assert np.all(tr.q >= ur5.lower - 1e-9) and np.all(tr.q <= ur5.upper + 1e-9)
    assert np.all(np.abs(tr.qd) <= ur5.vmax + 1e-6)
    rep = verify_trajectory(ur5, tr, _rigid(scene[0]), -10**6, None, q_start=ur5.q_home)
    assert "collision" not in rep.failures and "self_collision" not in rep.failures


def test_cut_from_the_close_frame_is_verified_on_ground_truth(ur5, scene, look_plan):
    plant, rf = scene
    f2 = render_look_frame(plant, ur5, look_plan.look.q, 1).frame
    plan = plan_pick([rf.frame, f2], ur5, look_plan.look.q, use_labels=True, look_frame=True)
    assert plan.status == PlanStatus.OK, plan.reason
    assert plan.attempts[0]["status"] == "look_frame"
    traj = plan.motion.trajectory
    assert np.allclose(traj.q[0], look_plan.look.q)
    det = plan.detections[plan.target]
    true_idx = int(np.argmin([np.linalg.norm(b.kpts3d["P3"] - det.kpts3d["P3"]) for b in rf.frame.labels.bunches]))
    truth = plant.bunches[true_idx].keypoints
    from harvest.geometry import closest_on_segment

    cut_true = closest_on_segment(plan.motion.cut.point, truth["P3"], truth["P4"])
    rep = verify_trajectory(ur5, traj, _rigid(plant), true_idx, cut_true, q_start=look_plan.look.q)
    assert rep.ok, rep.failures
    assert rep.cut_error <= CUT_CAPTURE
    assert plant.bunches[true_idx].ripeness >= 0.5


def _lost_look(ur5, scene, look_plan):
    """The look frame with the looked-at truss removed from its labels: the target is lost."""
    plant, rf = scene
    f2 = render_look_frame(plant, ur5, look_plan.look.q, 1).frame
    lk = look_plan.look
    T = np.linalg.inv(lk.T_base_camera)
    p3 = T[:3, :3] @ lk.target["P3"] + T[:3, 3]
    kept = tuple(b for b in f2.labels.bunches if np.linalg.norm(b.kpts3d["P3"] - p3) > 0.01)
    assert len(kept) == len(f2.labels.bunches) - 1
    return dataclasses.replace(f2, labels=dataclasses.replace(f2.labels, bunches=kept))


def test_lost_target_answers_a_reason_not_a_cut(ur5, scene, look_plan):
    """Without a next target (``next_after_lost: false``), a look that does not find its target
    again answers why, and nothing is cut."""
    cfg = load_pipeline_config()
    cfg = dataclasses.replace(cfg, look=dataclasses.replace(cfg.look, next_after_lost=False))
    f2 = _lost_look(ur5, scene, look_plan)
    plan = plan_pick([scene[1].frame, f2], ur5, look_plan.look.q, cfg, use_labels=True, look_frame=True)
    assert plan.status == PlanStatus.NO_DETECTION and plan.motion is None
    assert "not found again in the look frame" in plan.reason


def test_a_second_look_that_loses_the_target_leaves_the_first_looks_measurement(ur5, scene, look_plan):
    """Two looks at one target, the second not finding it again: the first look's close view
    still decides the cut zone (not the far frame), and the cut holds against ground truth."""
    cfg = load_pipeline_config()
    cfg = dataclasses.replace(cfg, look=dataclasses.replace(cfg.look, next_after_lost=False))
    plant, rf = scene
    f2 = render_look_frame(plant, ur5, look_plan.look.q, 1).frame
    lost = _lost_look(ur5, scene, look_plan)
    alone = plan_pick([rf.frame, lost], ur5, look_plan.look.q, cfg, use_labels=True, look_frame=True)
    assert alone.status == PlanStatus.NO_DETECTION  # the lost look alone: no cut
    plan = plan_pick([rf.frame, f2, lost], ur5, look_plan.look.q, cfg, use_labels=True, look_frame=True)
    assert plan.status == PlanStatus.OK, plan.reason
    assert "found again in look frame 1 of 2, not in the last" in plan.attempts[0]["reason"]
    det = plan.detections[plan.target]
    true_idx = int(np.argmin([np.linalg.norm(b.kpts3d["P3"] - det.kpts3d["P3"]) for b in rf.frame.labels.bunches]))
    from harvest.geometry import closest_on_segment

    truth = plant.bunches[true_idx].keypoints
    cut_true = closest_on_segment(plan.motion.cut.point, truth["P3"], truth["P4"])
    rep = verify_trajectory(ur5, plan.motion.trajectory, _rigid(plant), true_idx, cut_true, q_start=look_plan.look.q)
    assert rep.ok, rep.failures


def test_a_target_the_far_model_leaves_no_way_in_to_is_looked_at(ur5):
    """Held-out 100020 (UR5, from frames): IK finds no collision-free arm pose for any target
    in the far frame's model, whose fruits stand centimetres off; the close view then frees
    one (the simulation picks it). So the best target with a look pose is looked at, and the
    look move is verified on ground truth; with ``look_past_blocked: false`` the plan gives up."""
    plant, rf = make_scene(100020, split="heldout")
    plan = plan_pick(rf.frame, ur5)
    assert plan.status == PlanStatus.LOOK, plan.reason
    assert "leaves no way in (ik_failed)" in plan.reason
    probes = [a for a in plan.attempts if a["status"] == "look_probe"]
    assert probes and all(a["reason"].startswith("ik_failed") for a in probes)
    rep = verify_trajectory(ur5, plan.motion.trajectory, _rigid(plant), -10**6, None, q_start=plan.q_start)
    assert rep.ok, rep.failures
    cfg = load_pipeline_config()
    cfg = dataclasses.replace(cfg, look=dataclasses.replace(cfg.look, look_past_blocked=False))
    assert plan_pick(rf.frame, ur5, config=cfg).status == PlanStatus.IK_FAILED


def test_a_truss_to_look_at_that_a_rail_move_brings_within_reach_answers_the_shift(ur5):
    """Held-out 100027 (UR5, from frames): the ripe trusses' cut zones are unsure, so each is
    probed for a look; the one left to look at is out of the arm's reach here but not after a
    5 cm rail move: the answer is out_of_reach with that shift (a platform move, then the look),
    not a failure. (200035 showed this until its neighbour's phantom stem went: its look is now
    planned from here.)"""
    from harvest.motion.motion import load_motion_config

    plant, rf = make_scene(100027, split="heldout")
    plan = plan_pick(rf.frame, ur5)
    assert plan.status == PlanStatus.OUT_OF_REACH, plan.reason
    shift = plan.motion.info["rail_shift"]
    assert shift is not None and 0 < abs(shift) <= load_motion_config().rail_range
    assert any(a["status"] == "look_probe" and a["reason"].startswith("out_of_reach") for a in plan.attempts)
def test_a_lost_target_gives_way_to_the_far_frames_next_one(ur5, scene, look_plan):
    """The default: the far frame's next ripe target is cut (or looked at) from the look pose,
    never the lost one, and the cut is verified on ground truth."""
    plant, rf = scene
    f2 = _lost_look(ur5, scene, look_plan)
    plan = plan_pick([rf.frame, f2], ur5, look_plan.look.q, use_labels=True, look_frame=True)
    assert plan.attempts[0]["status"] == "look_frame" and "not found again" in plan.attempts[0]["reason"]
    lost = plan.attempts[0]["index"]
    assert plan.status == PlanStatus.OK, plan.reason
    assert plan.target != lost
    det = plan.detections[plan.target]
    assert np.linalg.norm(det.kpts3d["P3"] - plan.detections[lost].kpts3d["P3"]) > 0.05
    traj = plan.motion.trajectory
    assert np.allclose(traj.q[0], look_plan.look.q)
    true_idx = int(np.argmin([np.linalg.norm(b.kpts3d["P3"] - det.kpts3d["P3"]) for b in rf.frame.labels.bunches]))
    truth = plant.bunches[true_idx].keypoints
    from harvest.geometry import closest_on_segment

    cut_true = closest_on_segment(plan.motion.cut.point, truth["P3"], truth["P4"])
    rep = verify_trajectory(ur5, traj, _rigid(plant), true_idx, cut_true, q_start=look_plan.look.q)
    assert rep.ok, rep.failures
    assert plant.bunches[true_idx].ripeness >= 0.5


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "harvest.cli", *map(str, args)], capture_output=True, text=True,
                          timeout=600)


def test_protocol_through_the_cli_with_frames_the_renderer_writes(tmp_path, scene):
    far = write_rendered(tmp_path / "far", scene[1])
    p1 = tmp_path / "look.json"
    r = _cli("plan", far, "--robot", "ur5", "--use-labels", "--look", "always", "--out", p1)
    assert r.returncode == 3, r.stdout + r.stderr
    data = json.loads(p1.read_text())
    assert data["status"] == "look" and data["trajectory"] is not None
    lk = data["look"]
    assert np.allclose(data["trajectory"]["q"][-1], lk["q"], atol=1e-8)
    assert {"model", "width", "height", "fx", "fy", "cx", "cy", "depth_scale", "min_depth", "max_depth"} <= set(lk["camera"])
    assert set(lk["target"]) == {"P3", "P4"} and np.shape(lk["T_flange_camera"]) == (4, 4)
    # the look frame comes from plan.json alone: FK(look.q) @ look.T_flange_camera
    r = _cli("render", "--seed", SEED, "--split", "heldout", "--look", p1, "--out", tmp_path)
    assert r.returncode == 0, r.stderr
    close = tmp_path / f"frame_{SEED:06d}_look1"
    q = ",".join(repr(x) for x in lk["q"])
    p2 = tmp_path / "cut.json"
    r = _cli("plan", far, close, "--robot", "ur5", "--use-labels", "--q-start", q, "--out", p2)  # '-0.3,...' parses
    assert r.returncode == 0, r.stdout + r.stderr
    cut = json.loads(p2.read_text())
    assert cut["status"] == "ok" and np.allclose(cut["q_start"], lk["q"])
    assert np.allclose(cut["trajectory"]["q"][0], lk["q"], atol=1e-8)
    # a q_start that is not the look's is invalid input naming the field
    wrong = ",".join(repr(x + 0.2) for x in lk["q"])
    r = _cli("plan", far, close, "--robot", "ur5", "--use-labels", f"--q-start={wrong}", "--out", tmp_path / "x.json")
    assert r.returncode == 2 and "--q-start" in r.stderr and "does not match the look" in r.stderr


def test_render_look_needs_a_look_plan(tmp_path, scene):
    far = write_rendered(tmp_path / "far", scene[1])
    p = tmp_path / "p.json"
    _cli("plan", far, "--robot", "ur5", "--use-labels", "--look", "never", "--out", p)
    r = _cli("render", "--seed", SEED, "--look", p, "--out", tmp_path)
    assert r.returncode == 2 and "field 'look'" in r.stderr


@pytest.mark.parametrize("look", ["auto", "always"])
def test_simulation_runs_the_protocol_and_verifies_every_move(tmp_path, look):
    from harvest.sim.batch import SimOptions, simulate

    s = simulate(SimOptions(scenes=1, seed=SEED, robot="ur5", out=tmp_path / "sim", workers=1, use_labels=True,
                            split="heldout", look=look))
    (row,) = [json.loads(p.read_text()) for p in sorted((tmp_path / "sim" / "scenes").glob("*.json"))]
    assert row["max_looks"] == 2 and row["look_collisions"] == []
    assert row["failure"] == "none" and s["success_rate"] == 1.0
    if look == "auto":  # labels are exact: no look, and the cycle is the cut alone
        assert row["looks"] == 0 and row["cycle_s"] == row["duration_s"]
    else:  # one look, verified on ground truth; the cycle is both moves
        assert row["looks"] == 1 and row["cycle_s"] == pytest.approx(row["duration_s"] + row["look_moves"][0]["duration_s"],
                                                                    abs=1e-3)


def test_a_target_no_proposal_found_in_the_look_frame_is_looked_for_where_the_far_frame_puts_it(
        ur5, scene, look_plan, monkeypatch):
    """The close frame's detector proposes nothing; the keypoint head is then run on the box
    where the far frame puts the target, and what it finds there is associated like any
    detection (here the head is stood in for by the close frame's labels of that bunch)."""
    import harvest.perception.tpmv2 as tpmv2
    import harvest.pick.pipeline as pipeline
    from harvest.types import DetectionResult, DetectStatus

    plant, rf = scene
    f2 = render_look_frame(plant, ur5, look_plan.look.q, 1).frame
    calls, boxes = [], []

    def fake(frame, method, model, use_labels):  # far: the labels; close: nothing at all
        calls.append(frame)
        if len(calls) == 1:
            return labels_as_detections(frame)
        return DetectionResult(DetectStatus.NO_BUNCH, "no proposal", ())

    truth = labels_as_detections(f2).detections
    lk = look_plan.look
    T = np.linalg.inv(lk.T_base_camera)
    p3 = T[:3, :3] @ lk.target["P3"] + T[:3, 3]
    target = min(truth, key=lambda d: np.linalg.norm(d.kpts3d["P3"] - p3))

    def head(frame, bbox2d, bbox3d, model=None):
        boxes.append((np.asarray(bbox2d), np.asarray(bbox3d)))
        return target

    monkeypatch.setattr(pipeline, "_detect", fake)
    monkeypatch.setattr(tpmv2, "detect_at", head)
    plan = plan_pick([rf.frame, f2], ur5, lk.q, look_frame=True)
    assert len(boxes) == 1
    bb2, bb3 = boxes[0]
    uv = f2.camera.project(p3)
    assert np.all(np.abs(uv - bb2[:2]) <= bb2[2:] / 2 + 2.0)  # the box covers the predicted cut zone
    assert np.all(np.abs(p3 - bb3[:3]) <= bb3[3:] / 2 + 1e-3)
    assert plan.attempts[0]["reason"] == "found again in the look frame", plan.attempts[0]
    det = plan.detections[plan.target]
    far_truth = min((b.kpts3d["P3"] for b in rf.frame.labels.bunches), key=lambda p: np.linalg.norm(p - det.kpts3d["P3"]))
    assert np.linalg.norm(det.kpts3d["P3"] - far_truth) < 0.003


def test_the_close_views_fruit_surfaces_around_the_cut_zone_are_hard(ur5, scene, look_plan):
    from harvest.geometry import closest_on_segment

    plant, rf = scene
    f2 = render_look_frame(plant, ur5, look_plan.look.q, 1).frame
    plan = plan_pick([rf.frame, f2], ur5, look_plan.look.q, use_labels=True, look_frame=True)
    assert plan.status == PlanStatus.OK, plan.reason
    surface = [o for o in plan.obstacles if o.name.startswith("look_surface_")]
    assert surface and all(o.part == "fruit" for o in surface)
    det = plan.detections[-1]  # the looked-at target, its cut zone the close view's
    T = rf.frame.T_base_camera
    p3, p4 = (T[:3, :3] @ det.kpts3d[k] + T[:3, 3] for k in ("P3", "P4"))
    lc = LookConfig()
    d = [float(np.linalg.norm(o.T_base_prim[:3, 3] - closest_on_segment(o.T_base_prim[:3, 3], p3, p4))) for o in surface]
    assert min(d) > lc.surface_peduncle and max(d) < lc.surface_reach  # around the cut zone, never on the peduncle
    # they stand on real fruit surfaces: each within a few mm of a true fruit of some bunch
    fruits = [p for p in plant.scene.primitives if p.part == "fruit"]
    near = [min(np.linalg.norm(o.T_base_prim[:3, 3] - f.T_base_prim[:3, 3]) - max(f.size) for f in fruits) for o in surface]
    assert np.median(near) < 0.01


def test_a_robot_that_can_look_does_not_cut_an_unmeasured_cut_zone(ur5, scene, monkeypatch):
    """No look left (max_looks 0) and the cut zone known to 5 cm only: no cut, a reason; with
    look mode 'never' the user takes that risk and the same frame plans."""
    import harvest.pick.pipeline as pipeline
    from harvest.pick.pipeline import load_pipeline_config

    plant, rf = scene
    res = labels_as_detections(rf.frame)
    unsure = dataclasses.replace(res, detections=tuple(
        dataclasses.replace(d, sigma3d={k: 0.05 for k in d.kpts3d}, source="tpmv2") for d in res.detections))
    monkeypatch.setattr(pipeline, "_detect", lambda f, m, mo, u: unsure)
    cfg = load_pipeline_config()
    no_looks = dataclasses.replace(cfg, look=dataclasses.replace(cfg.look, max_looks=0))
    plan = plan_pick(rf.frame, ur5, config=no_looks)
    assert plan.status == PlanStatus.NO_DETECTION and "no look can measure it" in plan.reason
    assert any(a["status"] == "unsure_cut_zone" for a in plan.attempts)
    never = plan_pick(rf.frame, ur5, config=no_looks, look="never")
    assert not any(a["status"] == "unsure_cut_zone" for a in never.attempts)


def test_lines_of_sight_are_blocked_by_what_they_cross():
    """The look's visibility test: a sight line through a sphere, a capsule or past a cloud point
    is blocked, one beside them is free, and every origin-target pair is answered."""
    from harvest.geometry import capsule_between, sphere_at
    from harvest.pick.look import _blocked

    target = np.array([0.0, 0.0, 0.0])
    origins = np.array([[0.3, 0.0, 0.0], [0.0, 0.3, 0.0], [0.0, 0.0, 0.3], [-0.3, 0.0, 0.0]])
    prims = [sphere_at("ball", [0.15, 0.0, 0.0], 0.02, "fruit"),  # on the +x line
             capsule_between("rod", [-0.05, 0.15, 0.0], [0.05, 0.15, 0.0], 0.005, "stem")]  # crosses the +y line
    cloud = np.array([[0.0, 0.0, 0.15]])  # on the +z line
    got = _blocked(origins, np.stack([target, target + [0.0, 0.0, -0.05]]), prims, cloud, clearance=0.01)
    assert got.shape == (4, 2)
    assert got[:, 0].tolist() == [True, True, True, False]
    # the -x line is free to both targets; moving the rod off the +y line frees it
    assert not got[3].any()
    moved = [prims[0], capsule_between("rod", [-0.05, 0.15, 0.05], [0.05, 0.15, 0.05], 0.005, "stem")]
    assert not _blocked(origins[1:2], target[None], moved, None, 0.01).any()


def test_the_close_views_fruits_replace_the_far_frames_copies_of_them():
    """After a look, a fruit the close view measured in depth stands in the target's model where
    the close view put it (one-to-one with the nearest far fruit, letters differ between views);
    one with no far counterpart within the gate stays an extra sphere, and a regressed (not
    depth-measured) close fruit changes nothing."""
    from harvest.pick.pipeline import _close_fruit_matches, _close_fruits, _with_cut_zone
    from harvest.types import Detection

    cfg = load_pipeline_config()
    far = Detection(bbox2d=np.zeros(4), bbox3d=np.zeros(6), kpts2d={}, visibility={}, score=1.0,
                    kpts3d={"P3": np.zeros(3), "P4": np.array([0.03, 0.0, 0.0]),
                            "OA": np.array([0.05, 0.03, 0.0]), "OB": np.array([0.10, 0.04, 0.0])},
                    fruit_radius={"OA": 0.03, "OB": 0.03}, sigma3d={"OA": 0.05, "OB": 0.05, "P3": 0.03, "P4": 0.03})
    close = Detection(bbox2d=np.zeros(4), bbox3d=np.zeros(6), kpts2d={}, visibility={}, score=1.0,
                      kpts3d={"P3": np.array([0.001, 0.0, 0.0]), "P4": np.array([0.031, 0.0, 0.0]),
                              "OA": np.array([0.113, 0.045, 0.0]),   # far OB, 1.4 cm off
                              "OB": np.array([0.062, 0.03, 0.0]),    # far OA, 1.2 cm off
                              "OC": np.array([0.05, 0.12, 0.0]),     # no far fruit near it
                              "OD": np.array([0.10, 0.04, 0.01])},   # regressed: not a measurement
                      method3d={"OA": "dp", "OB": "dp", "OC": "dp", "OD": "dc", "P3": "cut_fit", "P4": "cut_fit"},
                      fruit_radius={"OA": 0.028, "OB": 0.031, "OC": 0.03, "OD": 0.03},
                      sigma3d={"OA": 0.005, "OB": 0.005, "OC": 0.005, "P3": 0.006, "P4": 0.006})
    m = _close_fruit_matches(far, close, cfg)
    assert m == {"OA": "OB", "OB": "OA"}
    det = _with_cut_zone(far, close, m)
    assert np.allclose(det.kpts3d["OA"], close.kpts3d["OB"]) and np.allclose(det.kpts3d["OB"], close.kpts3d["OA"])
    assert det.fruit_radius == {"OA": 0.031, "OB": 0.028} and det.sigma3d["OA"] == 0.005
    assert det.method3d["OA"] == "look:dp" and np.allclose(det.kpts3d["P3"], close.kpts3d["P3"])
    extra = _close_fruits(close, np.eye(4), 0, cfg, skip=tuple(m.values()))
    assert [p.name for p in extra] == ["look_b0_OC"]


def test_a_truss_the_far_frame_cannot_call_green_is_looked_at_and_the_close_view_decides(ur5, scene, monkeypatch):
    """No truss ripe for sure in the far frame, but the ripe ones read 0.45 +- 0.10 (their upper
    bound reaches 0.5): the planner looks at one instead of giving up, and the close view's
    reading is the harvest rule's; a close view that reads it green gets no cut."""
    import harvest.pick.pipeline as pipeline

    plant, rf = scene
    far = rf.frame

    def perceived(res, ripeness=None):
        return dataclasses.replace(res, detections=tuple(dataclasses.replace(
            d, source="tpmv2", sigma3d={k: 0.002 for k in d.kpts3d},
            **({} if ripeness is None else ripeness(d))) for d in res.detections))

    def unsure(d):  # the truly ripe ones cannot be told from green far away; the green ones can
        return {"ripeness": 0.45, "ripeness_sigma": 0.10} if d.ripeness >= 0.5 else {"ripeness_sigma": 0.0}

    far_res = perceived(labels_as_detections(far), unsure)
    close_ripeness: dict = {}
    monkeypatch.setattr(pipeline, "_detect", lambda f, m, mo, u: far_res if f is far else perceived(
        labels_as_detections(f), close_ripeness.get("rule")))
    first = plan_pick(far, ur5)
    assert first.status == PlanStatus.LOOK, first.reason
    assert "no truss is ripe for sure" in first.reason
    looked = first.target
    assert far_res.detections[looked].ripeness == 0.45  # one of the unsure (truly ripe) trusses
    f2 = render_look_frame(plant, ur5, first.look.q, 1).frame
    cut = plan_pick([far, f2], ur5, first.look.q, look_frame=True)
    assert cut.status == PlanStatus.OK, cut.reason
    assert cut.detections[cut.target].ripeness >= 0.5  # the close view's reading, not the far 0.45
    close_ripeness["rule"] = lambda d: {"ripeness": 0.1, "ripeness_sigma": 0.02}
    green = plan_pick([far, f2], ur5, first.look.q, look_frame=True)
    assert green.status == PlanStatus.NO_RIPE_TARGET and green.motion is None
    assert "the look read the target's ripeness 0.10" in green.reason
