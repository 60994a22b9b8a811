"""pyroboplan's RRT on harvest's planning problems; runs in its own venv (it pins other pin/coal).

    /tmp/pyroboplan-venv/bin/python benchmarks/peers/pyroboplan_peer.py problems.json results.json

``problems.json`` (written by bench_motion.py): the robot (URDF, locked joints, its convex
collision geometries and self-collision pairs as harvest builds them), the inflated obstacles
(base frame) and (q_start, q_goal) pairs. Writes per problem: path (or null), plan and shortcut
ms. bench_motion.py re-checks every path with harvest's own dense checker.
"""

from __future__ import annotations

import json
import sys
import time

import coal
import numpy as np
import pinocchio as pin
from pyroboplan.planning.path_shortcutting import shortcut_path
from pyroboplan.planning.rrt import RRTPlanner, RRTPlannerOptions


def _shape(g: dict):
    if g["kind"] == "convex":
        v = coal.StdVec_Vec3s()
        for p in np.asarray(g["points"], float):
            v.append(p)
        return coal.Convex.convexHull(v, False, None)
    s = g["size"]
    return {
        "box": lambda: coal.Box(*s),
        "sphere": lambda: coal.Sphere(s[0]),
        "capsule": lambda: coal.Capsule(s[0], s[1]),
        "cylinder": lambda: coal.Cylinder(s[0], s[1]),
        "ellipsoid": lambda: coal.Ellipsoid(*s),
    }[g["kind"]]()


def main() -> None:
    prob = json.loads(open(sys.argv[1]).read())
    model = pin.buildModelFromUrdf(prob["urdf"])
    if prob["locked"]:
        q_ref = pin.neutral(model)
        ids = []
        for j, v in prob["locked"].items():
            jid = model.getJointId(j)
            q_ref[model.joints[jid].idx_q] = v
            ids.append(jid)
        model = pin.buildReducedModel(model, ids, q_ref)
    cm = pin.GeometryModel()
    robot_ids = []
    for g in prob["geoms"]:
        jid = model.getJointId(g["joint"]) if g["joint"] != "universe" else 0
        go = pin.GeometryObject(g["name"], jid, pin.SE3(np.asarray(g["placement"], float)), _shape(g))
        gid = cm.addGeometryObject(go)
        if g["moving"]:
            robot_ids.append(gid)
    names = [g["name"] for g in prob["geoms"]]
    for a, b in prob["self_pairs"]:
        cm.addCollisionPair(pin.CollisionPair(names.index(a), names.index(b)))
    results = []
    for pr in prob["problems"]:
        # obstacles of this problem (base frame = the model's root)
        c = cm.copy()
        obs = [c.addGeometryObject(pin.GeometryObject(o["name"], 0, pin.SE3(np.asarray(o["T"], float)), _shape(o)))
               for o in pr["obstacles"]]
        for r in robot_ids:
            for o in obs:
                c.addCollisionPair(pin.CollisionPair(r, o))
        opts = RRTPlannerOptions(max_step_size=prob["step"], rrt_connect=True, bidirectional_rrt=True,
                                 max_planning_time=prob["time_limit"], rng_seed=prob["seed"], fast_return=True,
                                 goal_biasing_probability=0.15)
        planner = RRTPlanner(model, c, opts)
        t0 = time.perf_counter()
        path = planner.plan(np.asarray(pr["q_start"], float), np.asarray(pr["q_goal"], float))
        t1 = time.perf_counter()
        if path is not None:
            path = shortcut_path(model, c, path, max_iters=50, max_step_size=prob["step"])
        t2 = time.perf_counter()
        results.append({"path": None if path is None else np.asarray(path).tolist(),
                        "plan_ms": 1e3 * (t1 - t0), "shortcut_ms": 1e3 * (t2 - t1)})
    open(sys.argv[2], "w").write(json.dumps(results))


if __name__ == "__main__":
    main()
