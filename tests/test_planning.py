"""OMPL planning: straight line when free, a planner when blocked, dense checks, repair."""

import numpy as np
import pytest

from harvest.errors import HarvestError
from harvest.motion.collision import build_scene
from harvest.motion.motion_config import PlannerConfig, SceneConfig
from harvest.motion.planning import (
    PLANNERS,
    checkpoints,
    densify,
    path_first_collision,
    path_length,
    plan_path,
)
from harvest.motion.robot import load_robot
from harvest.types import Primitive


def test_densify_steps():
    rng = np.random.default_rng(0)
    path = rng.uniform(-2, 2, (5, 6))
    d = densify(path, 0.01)
    assert np.abs(np.diff(d, axis=0)).max() <= 0.01 + 1e-12
    for w in path:
        assert np.min(np.abs(d - w).max(1)) < 1e-12


def test_checkpoints_cover_every_sample():
    rng = np.random.default_rng(1)
    qs = np.cumsum(rng.normal(0, 0.004, (500, 6)), axis=0)
    qs[200:260] = qs[200]  # a rest
    cp = checkpoints(qs, 0.01)
    assert len(cp) < len(qs)
    np.testing.assert_allclose(cp[0], qs[0])
    np.testing.assert_allclose(cp[-1], qs[-1])
    assert np.abs(np.diff(cp, axis=0)).max() <= 0.01 + 1e-12
    for q in qs:  # every sample lies within 0.01 rad of a checked configuration
        assert np.abs(cp - q).max(1).min() <= 0.01 + 1e-12


def _checkpoints_reference(qs, resolution):
    """The Python loop ``checkpoints`` was until its kernel (the fourteenth session's)."""
    out, last, prev = [qs[0]], qs[0], None
    for q in qs[1:]:
        if np.abs(q - last).max() <= resolution:
            prev = q
            continue
        if prev is not None:
            out.append(prev)
            last, prev = prev, None
        if np.abs(q - last).max() > resolution:
            out.extend(densify(np.stack([last, q]), resolution)[1:])
            last = q
        else:
            prev = q
    if prev is not None:
        out.append(prev)
    return np.array(out)


@pytest.mark.parametrize("seed", range(6))
def test_checkpoints_kernel_gives_the_python_loops_bits(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 400))
    qs = np.cumsum(rng.normal(0, rng.choice([0.002, 0.01, 0.05]), (n, 7)), axis=0)
    if n > 50:
        qs[20:40] = qs[20]  # a rest
        qs[45:] += 0.3  # a jump: linear fill-ins
    for res in (0.01, 0.003):
        got, want = checkpoints(qs, res), _checkpoints_reference(qs, res)
        assert got.shape == want.shape
        assert got.tobytes() == want.tobytes()


def test_checkpoints_refuses_an_empty_motion():
    with pytest.raises(HarvestError, match="checkpoints"):
        checkpoints(np.zeros((0, 6)), 0.01)


def _blocked_problem(robot):
    """Home, a goal 1.2 rad away, and a ball on the straight joint line between them."""
    goal = robot.q_home + np.array([0.9, 0.3, -0.4, 0.3, 0.4, 0.2])[: robot.nq]
    mid = robot.fk_tcp((robot.q_home + goal) / 2)[:3, 3]
    T = np.eye(4)
    T[:3, 3] = mid
    ball = Primitive("ball", "sphere", T, (0.06,), "background")
    sc = build_scene(robot, [], -1, SceneConfig(margin=0.0, target_fruit_margin=0.0, floor_z=-0.05, workspace_radius=np.inf), obstacles=[ball])
    assert not sc.collides(robot.q_home) and not sc.collides(goal)
    return sc, [goal]


@pytest.mark.parametrize("planner", ["RRTConnect", "BKPIECE1"])
def test_plans_around_a_wall(planner):
    robot = load_robot("ur5")
    sc, goals = _blocked_problem(robot)
    assert all(path_first_collision(sc, np.stack([robot.q_home, g]), 0.01) >= 0 for g in goals), "line must be blocked"
    out = plan_path(sc, robot.q_home, goals, PlannerConfig(name=planner, planner_time=2.0, seed=1))
    assert out.path is not None, out.reason
    np.testing.assert_allclose(out.path[0], robot.q_home)
    np.testing.assert_allclose(out.path[-1], goals[out.goal_index])
    assert path_first_collision(sc, out.path, 0.01) < 0
    assert path_length(out.path) > np.linalg.norm(goals[out.goal_index] - robot.q_home) - 1e-9


def test_straight_line_when_free():
    robot = load_robot("ur5")
    sc = build_scene(robot, [], -1, SceneConfig(margin=0.0, target_fruit_margin=0.0, floor_z=None, workspace_radius=np.inf))
    goal = robot.q_home + 0.2
    out = plan_path(sc, robot.q_home, [goal])
    assert out.reason == "straight line" and len(out.path) == 2


def test_unknown_planner():
    robot = load_robot("ur5")
    sc, goals = _blocked_problem(robot)
    with pytest.raises(ValueError, match="RRTConnect"):
        plan_path(sc, robot.q_home, goals, PlannerConfig(name="Dijkstra"))
    assert "RRTConnect" in PLANNERS


def test_planning_silences_ompl_only_while_it_runs():
    from ompl import util as ou

    robot = load_robot("ur5")
    sc, goals = _blocked_problem(robot)
    before = ou.getLogLevel()
    ou.setLogLevel(ou.LOG_WARN)
    try:
        assert plan_path(sc, robot.q_home, goals, PlannerConfig(planner_time=2.0, seed=1)).path is not None
        assert ou.getLogLevel() == ou.LOG_WARN
    finally:
        ou.setLogLevel(before)


def test_the_iteration_limit_ends_a_search_the_same_way_under_any_load():
    """A search ends after planner_iterations loop iterations, not after a wall-clock time, so
    a seeded run repeats exactly on a busy machine (the time limit is only a guard); 0 leaves
    the time limit alone. RRT*, which refines until told to stop, shows where the search ends."""
    robot = load_robot("ur5")
    sc, goals = _blocked_problem(robot)
    capped = PlannerConfig(name="RRTstar", planner_time=60.0, planner_iterations=300, seed=1)
    a, b = (plan_path(sc, robot.q_home, goals, capped) for _ in range(2))
    assert a.path is None and "300 iterations" in a.reason and a.plan_ms < 20_000  # not the 60 s guard
    assert b.path is None and b.reason == a.reason
    timed = plan_path(sc, robot.q_home, goals, PlannerConfig(planner_time=1e-6, planner_iterations=0, seed=1))
    assert timed.path is None and "0.00 s" in timed.reason


def test_batched_segment_checks_give_ompls_own_answers(monkeypatch):
    """RRTConnect's motion checks go through one batch per segment: the same path, and the
    same number of validity checks, as OMPL's own validator calling once per state."""
    import harvest.motion.planning as planning

    robot = load_robot("ur5")
    runs = []
    for batched in (("RRTConnect",), ()):
        monkeypatch.setattr(planning, "BATCHED_MOTIONS", batched)
        sc, goals = _blocked_problem(robot)
        out = plan_path(sc, robot.q_home, goals, PlannerConfig(seed=3), try_straight=False)
        assert out.path is not None
        runs.append((out.path.tobytes(), sc.n_checks))
    assert runs[0] == runs[1]
    assert runs[0][1] > 100  # OMPL did search (checks counted through both validators)
