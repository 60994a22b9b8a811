"""The harvest cycle: every ripe truss in turn, never one twice; a cut truss leaves the scene."""

import dataclasses

import numpy as np
import pytest

from harvest.motion.robot import load_robot
from harvest.pick.cycle import HarvestCycle
from harvest.pick.pipeline import PICKED_RADIUS, load_pipeline_config, to_base
from harvest.scene.dataset import scene_camera
from harvest.scene.plant import TRUSS_PARTS, remove_bunch
from harvest.scene.render import render_frame
from harvest.types import PlanStatus

SEED = 200001


@pytest.fixture(scope="module")
def scene():
    return scene_camera(SEED, "heldout")


def test_removing_a_truss_leaves_the_rest_of_the_plant(scene):
    plant, T, cam, rc = scene
    k = 1
    after = remove_bunch(plant, k)
    assert len(after.bunches) == len(plant.bunches) - 1
    assert after.bunches[k].keypoints["P3"] is not None
    assert np.allclose(after.bunches[k].keypoints["P3"], plant.bunches[k + 1].keypoints["P3"])
    gone = [p for p in plant.scene.primitives if p.bunch == k and p.part in TRUSS_PARTS]
    assert gone and len(after.scene.primitives) == len(plant.scene.primitives) - len(gone)
    assert len(after.albedo) == len(after.scene.primitives)
    assert all(p.bunch < len(after.bunches) for p in after.scene.primitives)
    # owners still point at each bunch's own primitives: a re-render labels the others as before
    f0, f1 = render_frame(plant, T, cam, rc, 5).frame, render_frame(after, T, cam, rc, 5).frame
    assert len(f1.labels.bunches) == len(f0.labels.bunches) - 1
    for j, b in enumerate(after.bunches):
        for name, owners in b.owners.items():
            assert all(after.scene.primitives[o].bunch in (j, -1) for o in owners), name
    with pytest.raises(ValueError):
        remove_bunch(plant, len(plant.bunches))


def test_a_cycle_never_targets_a_truss_twice(scene):
    plant, T, cam, rc = scene
    robot = load_robot("ur5")
    cfg = dataclasses.replace(load_pipeline_config(), look=dataclasses.replace(load_pipeline_config().look, mode="never"))
    cycle = HarvestCycle(robot, cfg, use_labels=True)
    frame = render_frame(plant, T, cam, rc, SEED).frame
    targets = []
    for _ in range(3):
        plan = cycle.plan(frame)
        if plan.status != PlanStatus.OK:
            break
        p3 = to_base(plan.T_base_camera, plan.detections[plan.target].kpts3d["P3"])
        assert all(np.linalg.norm(p3 - q) >= PICKED_RADIUS for q in targets)  # never a truss twice
        targets.append(p3)
        # even on the same frame (the truss not yet gone), the memory keeps it from being chosen
        cycle.cut_done(plan)
    assert len(targets) >= 2, plan.reason
    assert len(cycle.picked) == len(targets)
    with pytest.raises(ValueError):
        cycle.cut_done(dataclasses.replace(plan, status=PlanStatus.NO_CUT_POSE))


def test_cycle_simulation_reports_ripe_recall_and_no_unripe_cut(tmp_path):
    from harvest.sim.batch import SimOptions, simulate

    s = simulate(SimOptions(scenes=1, seed=SEED, robot="ur5", out=tmp_path / "c", workers=1, use_labels=True,
                            split="heldout", looks=0, cycle=True))
    c = s["cycle"]
    assert c["plants"] == 1 and c["unripe_cut"] == 0 and c["contacts"] == 0
    assert c["ripe_picked"] <= c["ripe_present"]
    import json

    (row,) = [json.loads(p.read_text()) for p in (tmp_path / "c" / "scenes").glob("*.json")]
    assert len(set(row["cut"])) == len(row["cut"]) and len(row["steps"]) >= len(row["cut"])
    assert all(st["failure"] in ("none",) for st in row["steps"][: len(row["cut"])])


def test_report_of_cycle_rows(tmp_path):
    from harvest.sim.report import summarise

    rows = {1: {"seed": 1, "cycle": True, "failure": "none", "status": "ok", "ripe_present": 2, "ripe_picked": 2,
                "unripe_cut": 0, "contacts": 0, "cycle_s": 4.0, "steps": []},
            2: {"seed": 2, "cycle": True, "failure": "ik", "status": "no_cut_pose", "ripe_present": 2, "ripe_picked": 1,
                "unripe_cut": 0, "contacts": 0, "cycle_s": 2.0, "steps": []}}
    s = summarise(rows, tmp_path)
    assert s["cycle"]["ripe_recall"] == 0.75 and s["cycle"]["cycle_s_median"] == 3.0
    assert "3/4 ripe trusses" in s["table"] and (tmp_path / "summary.md").exists()
