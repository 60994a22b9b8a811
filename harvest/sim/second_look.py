"""A second, closer look with a wrist camera before the cut (``harvest simulate --views 2``).

After the first frame the target's peduncle root (P3 -> P4) is only roughly known. The robot
moves a D405-like wrist camera to a **look pose** 20-35 cm from it, chosen by ray casting the
current obstacle model (skeleton capsules and fruit spheres) so that P3 -> P4 is seen around
the stem and fruits; the move is planned and densely validated like any other motion. The frame
rendered from there is fused with the first (``harvest.perception.fuse``) and the cut is
planned from the look pose.

The wrist camera is mounted ``WRIST_BACK`` behind and ``WRIST_SIDE`` beside the TCP, looking
along the approach axis (TCP z). Its body is not part of the collision model (a sim caveat).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from harvest.geometry import inv_T, make_T
from harvest.scene.camera import look_at
from harvest.scene.camera_models import CAMERA_MODELS
from harvest.types import CameraIntrinsics, Primitive, Trajectory

WRIST_MODEL = "d405"
WRIST_BACK = 0.10
"""[m] camera behind the TCP along the approach axis."""
WRIST_SIDE = 0.035
"""[m] camera beside the TCP (TCP -x), so the jaws do not fill the view."""
LOOK_DISTANCES = (0.22, 0.28, 0.34)
"""[m] camera to the middle of P3 -> P4 (within the 20-35 cm of the wrist camera's sweet spot)."""
LOOK_AZIMUTHS_DEG = (0.0, -25.0, 25.0, -50.0, 50.0)
LOOK_ELEVATIONS_DEG = (0.0, 20.0, -20.0)


def wrist_intrinsics() -> CameraIntrinsics:
    m = CAMERA_MODELS[WRIST_MODEL]
    return CameraIntrinsics(m.width, m.height, m.fx, m.fx, m.width / 2, m.height / 2)


def T_tcp_camera() -> np.ndarray:
    """Wrist camera in the TCP frame (OpenCV axes; z along the approach)."""
    return make_T(np.eye(3), np.array([-WRIST_SIDE, 0.0, -WRIST_BACK]))


@dataclass(frozen=True)
class LookPose:
    T_base_camera: np.ndarray
    """(4, 4) the wrist camera's pose at the look configuration."""
    q: np.ndarray
    """Joint configuration [rad]."""
    visibility: float
    """Share of P3 -> P4 sample rays free of modelled obstacles, 0..1."""
    trajectory: Trajectory
    """q_start -> q, validated against the planner's model."""


def _ray_blocked(origin: np.ndarray, targets: np.ndarray, prims: list[Primitive]) -> np.ndarray:
    """(n,) whether the segment origin -> target passes through a sphere or capsule in ``prims``
    (sampled every 5 mm, the last 1.5 cm before the target excluded: the peduncle's own parts)."""
    blocked = np.zeros(len(targets), bool)
    for i, t in enumerate(targets):
        d = t - origin
        L = float(np.linalg.norm(d))
        s = np.linspace(0.0, max(L - 0.015, 0.0), max(2, int(L / 0.005)))
        pts = origin + s[:, None] * (d / max(L, 1e-9))
        for p in prims:
            c = p.T_base_prim[:3, 3]
            if p.kind == "sphere":
                inside = np.linalg.norm(pts - c, axis=1) < p.size[0]
            elif p.kind == "capsule":
                ax = p.T_base_prim[:3, 2]
                h = p.size[1] / 2
                tt = np.clip((pts - c) @ ax, -h, h)
                inside = np.linalg.norm(pts - (c + tt[:, None] * ax), axis=1) < p.size[0]
            else:
                continue
            if inside.any():
                blocked[i] = True
                break
    return blocked


def look_candidates(p3: np.ndarray, p4: np.ndarray, prims: list[Primitive]) -> list[tuple[float, np.ndarray]]:
    """(visibility, T_base_camera) of camera poses around the peduncle root, best first. The
    cameras look at the middle of P3 -> P4 from the robot's side (base -x), at the
    LOOK_DISTANCES, azimuths and elevations."""
    mid = (p3 + p4) / 2
    samples = p3 + np.linspace(0.15, 0.85, 5)[:, None] * (p4 - p3)
    out = []
    for d in LOOK_DISTANCES:
        for az in LOOK_AZIMUTHS_DEG:
            for el in LOOK_ELEVATIONS_DEG:
                a, e = np.deg2rad(az), np.deg2rad(el)
                direction = np.array([-np.cos(e) * np.cos(a), -np.cos(e) * np.sin(a), np.sin(e)])
                pos = mid + d * direction
                vis = 1.0 - float(_ray_blocked(pos, samples, prims).mean())
                out.append((vis, look_at(pos, mid)))
    out.sort(key=lambda vt: -vt[0])
    return out


def plan_look(robot, scene, q0: np.ndarray, p3: np.ndarray, p4: np.ndarray, prims: list[Primitive], mcfg,
              max_tries: int = 8) -> LookPose | str:
    """The best reachable look pose and a validated motion there, or the reason there is none."""
    from harvest.motion.ik import ik_solutions, random_seeds
    from harvest.motion.motion import _validate
    from harvest.motion.planning import plan_path
    from harvest.motion.timing import time_path

    rng = np.random.default_rng(mcfg.seed)
    seeds = np.vstack([q0[None], robot.q_home[None], random_seeds(robot, mcfg.ik_random_seeds, rng)])
    T_cam_tcp = inv_T(T_tcp_camera())
    tried = 0
    for vis, T_cam in look_candidates(p3, p4, prims)[:max_tries]:
        tried += 1
        sols = ik_solutions(robot, T_cam @ T_cam_tcp, seeds, valid=lambda q: not scene.collides(q, "transit"),
                            max_solutions=2)
        for q in sols:
            out = plan_path(scene, q0, [q], planner=mcfg.planner, time_limit=mcfg.planner_time,
                            simplify_time=mcfg.simplify_time, plan_resolution=mcfg.plan_resolution,
                            check_resolution=mcfg.check_resolution, planner_range=mcfg.planner_range,
                            repairs=mcfg.repairs, seed=mcfg.seed)
            if out.path is None:
                continue
            stop = np.zeros(len(out.path), bool)
            stop[-1] = True
            timed = time_path(out.path, robot.lower, robot.upper, robot.vmax, robot.amax, robot.jmax, mcfg.dt,
                              robot.joint_names, stop=stop)
            if timed is None:
                continue
            bad, _ = _validate(scene, timed, ["transit"] * (len(out.path) - 1), robot, mcfg.check_resolution)
            if bad >= 0:
                continue
            T_base_tcp = robot.fk_tcp(q)
            return LookPose(T_base_tcp @ T_tcp_camera(), q, vis, timed.trajectory)
    return f"no reachable, collision-free look pose among the {tried} most revealing"


def wrist_render_config(rc):
    m = CAMERA_MODELS[WRIST_MODEL]
    return replace(rc, baseline=m.baseline, stereo_focal=m.stereo_focal, min_depth=m.min_depth)
