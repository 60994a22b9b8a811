"""The safety invariant, as a property: for any generated scene and start, a plan returned with
status ok is collision-free at dense sampling (ground truth, and the margin around every other
bunch) and within all limits; anything else comes back with a status that is not ok.

The motion stage is given what the pipeline gives it: the bunch skeletons and the modelled
structure (stems and support twine, here exact, from the pipeline the evidence-based stem fit).
Skeletons alone do not describe a leaning, bending stem far from its bunches, nor the twine
(a straight line beside a bending stem): plans that were blind to them touched ground truth
in 8 of 45 OK plans, whatever the machine load (the failing plans were straight lines, no
planner time budget involved)."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from harvest.motion.collision import linked_extensions, skeleton_primitives
from harvest.motion.motion import load_motion_config, plan_motion
from harvest.motion.robot import load_robot
from harvest.motion.verify import verify_trajectory
from harvest.scene.plant import generate_plant, load_plant_config
from harvest.types import PlanStatus, SceneGeometry

CFG = load_motion_config()
PLANT_CFG = load_plant_config()


@pytest.mark.slow
@settings(max_examples=12, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(
    robot_name=st.sampled_from(["ur5", "panda"]),
    seed=st.integers(0, 10**6),
    target_pick=st.integers(0, 3),
    dq=st.lists(st.floats(-0.3, 0.3), min_size=7, max_size=7),
)
def test_ok_plans_are_safe(robot_name, seed, target_pick, dq):
    robot = load_robot(robot_name)
    plant = generate_plant(seed, PLANT_CFG)
    skeletons = plant.skeletons()
    target = target_pick % len(skeletons)
    q0 = np.clip(robot.q_home + np.array(dq[: robot.nq]), robot.lower, robot.upper)
    structure = [p for p in plant.scene.primitives if p.part in ("stem", "wire")]
    res = plan_motion(robot, skeletons, target, q0, CFG, obstacles=structure)
    if res.status != PlanStatus.OK:
        assert res.trajectory is None and res.reason
        return
    traj = res.trajectory
    rigid = SceneGeometry(tuple(p for p in plant.scene.primitives if p.part != "leaf"))
    truth = plant.bunches[target].keypoints
    a, b = truth["P3"], truth["P4"]
    t = np.clip((res.cut.point - a) @ (b - a) / ((b - a) @ (b - a)), 0, 1)
    rep = verify_trajectory(robot, traj, rigid, target, a + t * (b - a), q_start=q0)
    assert rep.ok, (rep.failures, rep.collisions)
    # the other bunches as the planner models them (a stem's extensions end half way along its
    # link to the next bunch on it, where the link models the stem)
    modelled = linked_extensions(skeletons, CFG.stem_extension)
    others = SceneGeometry(
        tuple(p for i, sk in enumerate(modelled) if i != target for p in skeleton_primitives(sk, i, 0.0, CFG.stem_extension))
    )
    if others.primitives:
        rep = verify_trajectory(robot, traj, others, -1, None, margin=0.9 * CFG.margin)
        assert rep.ok, (rep.failures, rep.collisions, rep.min_distance)
    assert np.all(np.abs(traj.qd) <= robot.vmax + 1e-6) and np.all(np.abs(traj.qdd) <= robot.amax + 1e-6)
