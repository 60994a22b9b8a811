"""Motion-stage benchmark: per-stage latency, success, path length and duration over seeded
plant scenes per robot; OMPL planners side by side; Ruckig against TOPP-RA on the same paths.

    python benchmarks/bench_motion.py [--scenes 100] [--robots ur5 panda] [--planners ...]

Goal (issue 3): median total planning <= 50 ms per pick (IK + plan + simplify + time +
validate), p95 <= 150 ms, >= 98 % success on reachable targets; Ruckig duration within 10 %
of TOPP-RA's on the same path. Peers on the same problems: OMPL's planners, TOPP-RA, and
pyroboplan's RRTConnect when $PYROBOPLAN_VENV (default /tmp/pyroboplan-venv) has it installed.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from collections import Counter
from dataclasses import replace
from pathlib import Path

import numpy as np

from harvest.motion.motion import GeometricPlan, load_motion_config, plan_geometric, plan_motion
from harvest.motion.motion_scenes import motion_scene
from harvest.motion.planning import checkpoints, path_first_collision, path_length, plan_path
from harvest.motion.robot import load_robot
from harvest.motion.timing import time_path
from harvest.motion.verify import verify_trajectory
from harvest.types import PlanStatus

STAGES = ("scene", "cut_pose", "ik", "plan", "simplify", "time", "validate")
GOAL = {"median_ms": 50.0, "p95_ms": 150.0, "success": 0.98, "duration_ratio": 1.10}


def pct(x, q):
    return float(np.percentile(x, q)) if len(x) else float("nan")


def row(name, values, unit="ms", goal=None):
    v = np.asarray(values, float)
    g = f"   goal {goal}" if goal else ""
    print(f"  {name:<28} median {pct(v, 50):8.2f} {unit}   p95 {pct(v, 95):8.2f} {unit}   n={len(v)}{g}")


def toppra_duration(path, stop, robot, scene):
    """TOPP-RA on the same waypoints, split at the rest points (the cut) like ours: summed
    duration, whether any piece's samples collide, and the worst acceleration overshoot."""
    cuts = [0, *np.flatnonzero(stop[1:-1]) + 1, len(path) - 1]
    total, hit, over = 0.0, False, 0.0
    for a, b in zip(cuts[:-1], cuts[1:]):
        d, h, o = _toppra_piece(path[a : b + 1], robot, scene)
        total, hit, over = total + d, hit or h, max(over, o)
    return total, hit, over


def _toppra_piece(path, robot, scene):
    """TOPP-RA (velocity + acceleration limits, from rest to rest) on a cubic spline through
    the waypoints: its duration, whether its samples leave the checked path into a collision,
    and its worst acceleration overshoot measured by finite differences at 4 ms."""
    import toppra as ta
    import toppra.algorithm as algo
    import toppra.constraint as constraint

    ta.setup_logging("WARNING")
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
    keep = np.concatenate([[True], np.diff(s) > 1e-9])
    spline = ta.SplineInterpolator(s[keep] / s[-1], path[keep], bc_type="clamped")
    vel = constraint.JointVelocityConstraint(np.column_stack([-robot.vmax, robot.vmax]))
    acc = constraint.JointAccelerationConstraint(np.column_stack([-robot.amax, robot.amax]))
    traj = algo.TOPPRA([vel, acc], spline, parametrizer="ParametrizeConstAccel").compute_trajectory()
    if traj is None:
        return float("nan"), False, float("nan")
    t = np.arange(0.0, traj.duration, 0.004)
    q = traj(t)
    a = np.diff(q, 2, axis=0) / 0.004**2
    over = float((np.abs(a) / robot.amax).max()) if len(a) else 0.0
    collides = scene.first_collision(checkpoints(q, 0.01), "approach") >= 0
    return float(traj.duration), collides, over


def bench_robot(name, n_scenes, planners, cfg):
    robot = load_robot(name)
    print(f"\n=== {name}: {n_scenes} scenes (plant generator; target = a plant-0 bunch by seed) ===")
    statuses = Counter()
    stage_ms = {k: [] for k in STAGES}
    totals, walls, lengths, durations, verified, ratio = [], [], [], [], [], []
    geos: list[tuple[GeometricPlan, np.ndarray]] = []
    for seed in range(n_scenes):
        ms = motion_scene(seed)
        target = ms.targets[seed % len(ms.targets)]
        obstacles = ms.obstacles()
        t0 = time.perf_counter()
        res = plan_motion(robot, ms.skeletons, target, robot.q_home, cfg, obstacles=obstacles)
        wall = (time.perf_counter() - t0) * 1e3
        statuses[res.status.value] += 1
        if res.status != PlanStatus.OK:
            continue
        walls.append(wall)
        totals.append(sum(res.timings_ms.get(k, 0.0) for k in STAGES))
        for k in STAGES:
            stage_ms[k].append(res.timings_ms.get(k, 0.0))
        lengths.append(res.info["path_length"])
        durations.append(res.trajectory.duration)
        rep = verify_trajectory(robot, res.trajectory, ms.scene, target, res.cut.point, q_start=robot.q_home)
        verified.append(rep.ok)
        geo = plan_geometric(robot, ms.skeletons, target, robot.q_home, cfg, obstacles=obstacles)
        if isinstance(geo, GeometricPlan):
            geos.append((geo, robot.q_home))
            ratio.append(res.trajectory.duration / toppra_duration(geo.path, geo.stop, robot, geo.scene)[0])
    n_ok = statuses["ok"]
    unreachable = statuses["no_cut_pose"] + statuses["ik_failed"] + statuses["start_invalid"]
    print(f"  statuses: {dict(statuses)}")
    print(f"  success {n_ok}/{n_scenes} = {n_ok / n_scenes:.0%}; on reachable targets (a free cut pose with IK): "
          f"{n_ok}/{n_scenes - unreachable} = {n_ok / max(n_scenes - unreachable, 1):.1%}   goal >= {GOAL['success']:.0%}")
    print(f"  verified against the exact scene: {sum(verified)}/{len(verified)} returned trajectories")
    print("  per-pick latency of successful picks:")
    for k in STAGES:
        row(k, stage_ms[k])
    row("total (sum of stages)", totals, goal=f"median <= {GOAL['median_ms']:.0f}, p95 <= {GOAL['p95_ms']:.0f}")
    row("wall (plan_motion call)", walls)
    row("path length", lengths, "rad")
    row("trajectory duration", durations, "s")
    row("returned duration / TOPP-RA", ratio, "x", goal=f"<= {GOAL['duration_ratio']:.2f}")
    compare_planners(robot, geos, planners, cfg)
    pyroboplan_peer(robot, geos, cfg)
    print(f"    {VAMP_NOTE}")
    compare_timing(robot, geos, cfg)


def compare_planners(robot, geos, planners, cfg):
    print(f"  OMPL planners on the same {len(geos)} problems (q_start -> the pre-cut goals, planner forced, no straight-line shortcut):")
    print(f"    {'planner':<14} {'success':>8} {'plan+simp median':>17} {'p95':>8} {'path len':>9} {'dense-check fails before repair':>32}")
    for planner in planners:
        ok, ms_, lens, raw_fail = 0, [], [], 0
        for geo, q0 in geos:
            out = plan_path(geo.scene, q0, geo.goals, replace(cfg.planner, name=planner),
                            check_resolution=cfg.check_resolution, try_straight=False)
            ms_.append(out.plan_ms + out.simplify_ms)
            raw_fail += out.repairs > 0
            if out.path is not None:
                ok += 1
                lens.append(path_length(out.path))
        n = max(len(geos), 1)
        print(f"    {planner:<14} {ok / n:>8.0%} {pct(ms_, 50):>14.1f} ms {pct(ms_, 95):>6.1f} ms {pct(lens, 50):>7.2f} rad {raw_fail:>20d}/{len(geos)}")


def compare_timing(robot, geos, cfg):
    print(f"  timing the same {len(geos)} checked paths (stop at the cut; durations in s):")
    stop_go, blended, topp, topp_hit, topp_over, blend_ok = [], [], [], 0, [], 0
    for geo, _ in geos:
        args = (geo.path, robot.lower, robot.upper, robot.vmax, robot.amax, robot.jmax, cfg.dt, robot.joint_names)
        s = time_path(*args, blend=False)
        b = time_path(*args, blend=True, stop=geo.stop)
        if s is None or b is None:
            continue
        stop_go.append(s.trajectory.duration)
        blended.append(b.trajectory.duration)
        blend_ok += path_first_collision(geo.scene, b.trajectory.q, 0.01, "approach") < 0
        d, hit, over = toppra_duration(geo.path, geo.stop, robot, geo.scene)
        topp.append(d)
        topp_hit += hit
        topp_over.append(over)
    stop_go, blended, topp = map(np.asarray, (stop_go, blended, topp))
    row("Ruckig stop-and-go", stop_go, "s")
    row("Ruckig blended (first try)", blended, "s")
    row("TOPP-RA (spline, v+a only)", topp, "s")
    row("blended / TOPP-RA", blended / topp, "x", goal=f"<= {GOAL['duration_ratio']:.2f}")
    row("stop-and-go / TOPP-RA", stop_go / topp, "x")
    print(f"    blended first try collision-free (re-check): {blend_ok}/{len(blended)};"
          f" TOPP-RA spline collides: {topp_hit}/{len(topp)}; TOPP-RA max |a|/amax median {pct(topp_over, 50):.2f}")


PEER_VENV = Path(os.environ.get("PYROBOPLAN_VENV", "/tmp/pyroboplan-venv"))
VAMP_NOTE = ("VAMP (vamp-planner 0.6.4, an sdist) does not build here: its CMake downloads CPM.cmake and its C++ "
             "dependencies from GitHub at build time, and this machine reaches only the package registries")


def _peer_problems(robot, geos, cfg) -> dict:
    """harvest's planning problems for an outside planner: the robot as harvest models it (URDF,
    locked joints, convex collision geometries, self pairs) and, per problem, the inflated
    obstacles, q_start and the first pre-cut goal."""
    from harvest.motion.robot import erd_robots

    gm = robot.collision_model
    geoms = []
    for g in gm.geometryObjects:
        geo = g.geometry
        rec = {"name": g.name, "joint": robot.model.names[g.parentJoint], "placement": g.placement.homogeneous.tolist(),
               "moving": g.parentJoint != 0}
        if hasattr(geo, "points") and hasattr(geo, "num_points"):
            rec.update(kind="convex", points=np.asarray(geo.points()).tolist())
        else:
            rec.update(kind="box", size=(2 * np.asarray(geo.halfSide)).tolist())
        geoms.append(rec)
    pairs = [(gm.geometryObjects[cp.first].name, gm.geometryObjects[cp.second].name) for cp in gm.collisionPairs]
    problems = []
    for geo, q0 in geos:
        obs = [{"name": p.name, "kind": p.kind, "size": list(p.size), "T": p.T_base_prim.tolist()} for p in geo.scene.primitives]
        if cfg.floor_z is not None:
            T = np.eye(4)
            T[2, 3] = cfg.floor_z - 1.0
            obs.append({"name": "floor", "kind": "box", "size": [20.0, 20.0, 2.0], "T": T.tolist()})
        problems.append({"q_start": np.asarray(q0).tolist(), "q_goal": np.asarray(geo.goals[0]).tolist(), "obstacles": obs})
    return {"urdf": str(erd_robots() / robot.urdf_relpath), "locked": robot.locked_joints, "geoms": geoms,
            "self_pairs": pairs, "problems": problems, "step": 0.05, "time_limit": 1.0, "seed": cfg.seed}


def pyroboplan_peer(robot, geos, cfg):
    """pyroboplan's RRTConnect + shortcutting on the same problems, in its own venv (it brings other
    pin/coal versions and drake); every path it returns is re-checked by harvest's dense checker."""
    import json
    import tempfile

    py = PEER_VENV / "bin" / "python"
    if not py.exists():
        print(f"  pyroboplan peer: skipped ({PEER_VENV} missing; python3.11 -m venv {PEER_VENV} && "
              f"{PEER_VENV}/bin/pip install pyroboplan)")
        return
    with tempfile.TemporaryDirectory() as tmp:
        src, dst = Path(tmp) / "problems.json", Path(tmp) / "results.json"
        src.write_text(json.dumps(_peer_problems(robot, geos, cfg)))
        script = Path(__file__).with_name("peers") / "pyroboplan_peer.py"
        run = subprocess.run([str(py), str(script), str(src), str(dst)], capture_output=True, text=True, check=False)
        if run.returncode != 0:
            print(f"  pyroboplan peer failed: {run.stderr.strip().splitlines()[-1:]}")
            return
        res = json.loads(dst.read_text())
    ok = [r for r in res if r["path"]]  # None or [] when it found nothing
    valid = sum(path_first_collision(geo.scene, np.asarray(r["path"]), cfg.check_resolution) < 0
                for (geo, _), r in zip(geos, res) if r["path"])
    ms_ = [r["plan_ms"] + r["shortcut_ms"] for r in res]
    lens = [path_length(np.asarray(r["path"])) for r in ok]
    n = max(len(res), 1)
    print(f"    {'pyroboplan RRTConnect':<14} {len(ok) / n:>8.0%} {pct(ms_, 50):>14.1f} ms {pct(ms_, 95):>6.1f} ms "
          f"{pct(lens, 50):>7.2f} rad   collision-free under harvest's 0.01 rad check: {valid}/{len(ok)} "
          "(pyroboplan checks edges every 0.05 rad)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=100)
    ap.add_argument("--robots", nargs="+", default=["ur5", "panda"])
    ap.add_argument("--planners", nargs="+", default=["RRTConnect", "RRT", "BKPIECE1", "LBKPIECE1", "KPIECE1", "BITstar"])
    args = ap.parse_args()
    cfg = load_motion_config()
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores (shared machine: read timings as upper bounds)")
    for name in args.robots:
        bench_robot(name, args.scenes, args.planners, cfg)
    sys.stdout.flush()


if __name__ == "__main__":
    main()
