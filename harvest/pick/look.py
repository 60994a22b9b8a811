"""Look, then cut: the wrist camera's close look at the target's cut zone.

A far frame says which bunch is the target; its cut zone (P3 -> P4) is seldom known to the few
millimetres the jaws need. When it is not (``needs_look``), the pick becomes a **look**: a
wrist-camera pose 15-35 cm from the predicted P3 -> P4, inside the camera's depth range, with
the most free lines of sight to it (``look_candidates``), reached by a move that is planned and
densely validated like any trajectory (``plan_look``). The robot moves there, captures a frame,
and plans again from both frames: the close one decides the cut zone (``associate`` finds the
target in it), the far one and the close one together are the obstacle model.

The protocol (README "Formats", plan.json ``look``) is stateless: each call re-derives the
target from the far frame, so an outside program only passes frames and ``--q-start``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from harvest.errors import HarvestError
from harvest.geometry import ball_pairs, inv_T
from harvest.scene.camera import look_at
from harvest.types import CameraIntrinsics, Detection, Frame, Primitive, Trajectory


@dataclass(frozen=True)
class LookConfig:
    """configs/pipeline.yaml ``look:`` (harvest.pick.pipeline_config.PipelineConfig.look)."""

    mode: str = "auto"
    """auto: look when the cut zone is unsure; always: at least one look; never: cut from the far frame."""
    cut_capture: float = 0.010
    """[m] how far off the true peduncle the open jaws still close on it (harvest.sim.scene.CUT_CAPTURE)."""
    sigma_k: float = 1.5
    """Cut when max sigma3d(P3, P4) <= cut_capture / sigma_k (the jaws capture 1.5 sigma; a look
    frame's fitted cut zone, sigma 6 mm, has its p90 at 6.4 mm), else look."""
    max_looks: int = 2
    """Looks per pick; after them the cut is planned from what was seen ..."""
    look_past_blocked: bool = True
    """When the far frame's model leaves no way in to any target, look at the first whose probe
    (without perception margins) found free approaches but no collision-free IK: its cut zone
    and fruits, centimetres off in the far view, may leave an arm pose in the close view
    (pipeline._LOOK_PAST; a crowded cut zone, no_cut_pose, is not looked into)."""
    next_after_lost: bool = True
    """When a look does not find its target again (the far frame put it where the close view
    sees no bunch) and a look is left: the far frame's next target is looked at or cut, instead
    of giving up (no_detection)."""
    max_cut_sigma: float = 0.03
    """[m] ... if its cut zone is known this well (max sigma3d of P3, P4; a fitted cut zone is
    25 mm, a prior's 50): a robot with a wrist camera does not cut where no view measured it
    (``mode: never`` and labels do)."""
    distances: tuple[float, ...] = (0.28, 0.32, 0.24)
    """[m] camera to the middle of P3 -> P4 (15-35 cm, inside the wrist camera's depth range),
    preferred in this order at equal lines of sight (the whole truss should stay in view)."""
    azimuths_deg: tuple[float, ...] = (0.0, -25.0, 25.0, -50.0, 50.0)
    """About the horizontal direction from the cut zone to the robot base."""
    elevations_deg: tuple[float, ...] = (0.0, 20.0, -20.0)
    max_tries: int = 8
    """Look poses (best lines of sight first) tried for IK and a validated move."""
    gate_k: float = 3.0
    """The close frame's target is the detection whose P3 lies within gate_k * sigma(far P3) ..."""
    gate_min: float = 0.03
    """... but at least this [m] ..."""
    gate_max: float = 0.05
    """... and at most this [m] from the far prediction (0.08 let a look fit a cut zone on another
    structure 4 cm from any truss on held-out 200029, and the jaws met a fruit)."""
    ray_clearance: float = 0.008
    """[m] a cloud point this close to a line of sight blocks it."""
    cloud_clear: float = 0.02
    """[m] look frames' cloud points this close to the target truss's modelled fruits, rachis and
    stalks are its own, already modelled (0: keep them all as obstacles)."""
    surface_voxel: float = 0.006
    """[m] grid of the look frame's fruit-surface points kept hard around the cut zone (0: off;
    harvest.pick.pipeline._fruit_surface) ..."""
    surface_reach: float = 0.05
    """... within this [m] of the close view's P3-P4 ..."""
    surface_pad: float = 0.02
    """... within this [m] of a modelled fruit sphere of the target (their centres are 1-2 cm off) ..."""
    surface_peduncle: float = 0.008
    """... and not on the peduncle the jaws close on (this [m] of P3-P4)."""
    pose_tol: float = 0.01
    """[m] a look frame's camera pose must match the wrist camera at q_start this well (and 2 deg)."""

    def validate(self) -> None:
        if self.mode not in LOOK_MODES:
            raise ValueError(f"look.mode '{self.mode}' is not valid (valid: {', '.join(LOOK_MODES)})")
        if self.cut_capture <= 0 or self.sigma_k <= 0:
            raise ValueError("look.cut_capture and look.sigma_k must be > 0")
        if self.max_cut_sigma <= 0:
            raise ValueError(f"look.max_cut_sigma must be > 0 [m], got {self.max_cut_sigma}")
        if self.surface_voxel < 0 or self.surface_reach <= 0 or self.surface_pad < 0 or self.surface_peduncle < 0:
            raise ValueError("look.surface_voxel, surface_pad, surface_peduncle must be >= 0 and surface_reach > 0")
        if self.max_looks < 0:
            raise ValueError(f"look.max_looks must be >= 0, got {self.max_looks}")
        if not self.distances or min(self.distances) <= 0:
            raise ValueError("look.distances needs values > 0")
        if not 0 < self.gate_min <= self.gate_max:
            raise ValueError("needs 0 < look.gate_min <= look.gate_max")

    @property
    def sigma_max(self) -> float:
        """[m] the largest cut-zone sigma the pipeline cuts with (no look needed)."""
        return self.cut_capture / self.sigma_k


LOOK_MODES = ("auto", "always", "never")


@dataclass(frozen=True)
class Look:
    """Where the wrist camera should look from: the answer of a ``look`` plan."""

    q: np.ndarray
    """(n,) [rad] the look configuration (robot.joint_names order): the look move's last sample."""
    T_flange_camera: np.ndarray
    """(4, 4) the wrist camera's optical frame (OpenCV axes) in the flange frame."""
    T_base_camera: np.ndarray
    """(4, 4) the camera pose at ``q``: FK(q) @ T_flange_camera."""
    camera: dict
    """camera.json's intrinsics and depth fields of the wrist camera (robot YAML)."""
    target: dict[str, np.ndarray]
    """'P3', 'P4': the predicted cut zone, base frame [m]."""
    visibility: float
    """Share of the lines of sight to P3 -> P4 free of modelled obstacles and cloud points."""
    distance: float
    """[m] camera to the middle of P3 -> P4."""
    trajectory: Trajectory
    """q_start -> q, densely validated against the planning scene."""
    index: int = 1
    """1 for the first look of a pick, 2 for the second."""
    info: dict = field(default_factory=dict)


def cut_sigma(det: Detection) -> float:
    """[m] the cut zone's uncertainty: the larger sigma3d of P3 and P4 (0 for labels; inf if unknown)."""
    if det.source == "labels":
        return 0.0
    s = [float(det.sigma3d[k]) for k in ("P3", "P4") if k in det.sigma3d]
    return max(s) if len(s) == 2 else float("inf")


def needs_look(det: Detection, looks_taken: int, cfg: LookConfig) -> bool:
    """The look-or-cut decision for the chosen target."""
    if cfg.mode == "never" or looks_taken >= cfg.max_looks:
        return False
    if cfg.mode == "always" and looks_taken == 0:
        return True
    return cut_sigma(det) > cfg.sigma_max


def _blocked(origins: np.ndarray, targets: np.ndarray, prims: Sequence[Primitive], points: np.ndarray | None,
             clearance: float) -> np.ndarray:
    """(m, n) whether the segment origins[i] -> targets[j] passes through a sphere or capsule of
    ``prims`` or within ``clearance`` of a cloud point (the last 1.5 cm before the target are the
    peduncle's own surroundings and are not tested). Every segment is sampled every 5 mm; each
    primitive is tested on the samples of all segments near it."""
    origins, targets = np.atleast_2d(origins), np.atleast_2d(targets)
    m, n = len(origins), len(targets)
    pts, owner, units, lengths = [], [], [], []
    for i, origin in enumerate(origins):
        for j, t in enumerate(targets):
            d = t - origin
            L = float(np.linalg.norm(d))
            u = d / max(L, 1e-9)
            s = np.linspace(0.0, max(L - 0.015, 0.0), max(2, int(L / 0.005)))
            pts.append(origin + s[:, None] * u)
            owner.append(np.full(len(s), i * n + j))
            units.append(u)
            lengths.append(L)
    P, seg = np.concatenate(pts), np.concatenate(owner)
    hit = np.zeros(len(P), bool)
    shapes = [p for p in prims if p.kind in ("sphere", "capsule")]
    if shapes:
        # each primitive is tested on the samples within its bounding sphere only
        centres = np.array([p.T_base_prim[:3, 3] for p in shapes])
        reach = np.array([p.size[0] + (p.size[1] / 2 if p.kind == "capsule" else 0.0) for p in shapes]) + 1e-9
        qi, pi = ball_pairs(P, centres, reach)
        ends = np.cumsum(np.bincount(qi, minlength=len(shapes)))
        for i, (p, c) in enumerate(zip(shapes, centres)):
            idx = pi[(int(ends[i - 1]) if i else 0) : int(ends[i])]
            if not len(idx):
                continue
            Q = P[idx]
            if p.kind == "sphere":
                inside = np.linalg.norm(Q - c, axis=1) < p.size[0]
            else:
                ax = p.T_base_prim[:3, 2]
                h = p.size[1] / 2
                tt = np.clip((Q - c) @ ax, -h, h)
                inside = np.linalg.norm(Q - (c + tt[:, None] * ax), axis=1) < p.size[0]
            hit[idx[inside]] = True
    out = np.bincount(seg[hit], minlength=m * n) > 0
    if points is not None and len(points):
        for k in np.flatnonzero(~out):
            origin, u, L = origins[k // n], units[k], lengths[k]
            v = points - origin
            along = v @ u
            near = (along > 0.0) & (along < L - 0.015)
            if near.any():
                out[k] = bool(np.any(np.linalg.norm(v[near] - along[near, None] * u, axis=1) < clearance))
    return out.reshape(m, n)


def look_candidates(p3: np.ndarray, p4: np.ndarray, prims: Sequence[Primitive], points: np.ndarray | None,
                    cfg: LookConfig, min_depth: float, max_depth: float) -> list[tuple[float, float, np.ndarray]]:
    """(visibility, distance, T_base_camera) of camera poses around the cut zone, best first: at
    ``cfg.distances`` (within the camera's depth range) along directions about the horizontal
    line from the cut zone to the robot base."""
    mid = (p3 + p4) / 2
    samples = p3 + np.linspace(0.15, 0.85, 5)[:, None] * (p4 - p3)
    home = -mid.copy()
    home[2] = 0.0
    base_az = float(np.arctan2(home[1], home[0])) if np.linalg.norm(home) > 1e-6 else np.pi
    if points is not None and len(points):
        points = points[np.linalg.norm(points - mid, axis=1) < max(cfg.distances) + 0.05]
    poses = []
    for rank, d in enumerate(cfg.distances):
        if not min_depth + 0.02 <= d <= max_depth - 0.02:
            continue
        for az in cfg.azimuths_deg:
            for el in cfg.elevations_deg:
                a, e = base_az + np.deg2rad(az), np.deg2rad(el)
                poses.append((rank, d, mid + d * np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])))
    if not poses:
        return []
    blocked = _blocked(np.array([pos for _, _, pos in poses]), samples, prims, points, cfg.ray_clearance)
    out = [(1.0 - float(b.mean()), rank, d, look_at(pos, mid)) for b, (rank, d, pos) in zip(blocked, poses)]
    out.sort(key=lambda x: (-x[0], x[1]))
    return [(v, d, T) for v, _, d, T in out]


# 10 parameters: the scene, the far prediction and both configs of the look, from plan_pick
def plan_look(robot, scene, q0: np.ndarray, p3: np.ndarray, p4: np.ndarray, prims: Sequence[Primitive],
              points: np.ndarray | None, mcfg, cfg: LookConfig, index: int = 1) -> Look | str:
    """The best reachable look pose and a validated move there, or the reason there is none."""
    from harvest.motion.ik import ik_solutions, random_seeds
    from harvest.motion.motion import _validate
    from harvest.motion.planning import plan_path
    from harvest.motion.timing import time_path

    cam = robot.config.wrist_camera
    if cam is None:
        return f"{robot.name} has no wrist camera (robot YAML `wrist_camera`)"
    if scene.collides(q0, "transit"):
        return "q_start touches the perceived scene: no look move from there"
    rng = np.random.default_rng(mcfg.seed)
    seeds = np.vstack([q0[None], robot.q_home[None], random_seeds(robot, mcfg.ik_random_seeds, rng)])
    T_camera_tcp = inv_T(robot.T_flange_camera) @ robot.T_flange_tcp
    tried = 0
    cands = look_candidates(p3, p4, prims, points, cfg, cam.min_depth, cam.max_depth)
    for vis, dist, T_cam in cands[: cfg.max_tries]:
        tried += 1
        sols = ik_solutions(robot, T_cam @ T_camera_tcp, seeds, valid=lambda q: not scene.collides(q, "transit"),
                            max_solutions=2)
        for q in sols:
            out = plan_path(scene, q0, [q], mcfg.planner, check_resolution=mcfg.check_resolution)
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
            q_end = np.asarray(timed.trajectory.q[-1], float)  # the move ends at rest, exactly at q
            return Look(q=q_end, T_flange_camera=robot.T_flange_camera.copy(), T_base_camera=robot.fk_camera(q_end),
                        camera=cam.camera_json(), target={"P3": np.asarray(p3, float), "P4": np.asarray(p4, float)},
                        visibility=vis, distance=dist, trajectory=timed.trajectory, index=index,
                        info={"candidates": len(cands), "tried": tried})
    return f"no reachable, collision-free look pose among the {tried} with the best lines of sight"


def wrist_intrinsics(robot) -> CameraIntrinsics:
    cam = robot.config.wrist_camera
    return CameraIntrinsics(cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy, cam.depth_scale)


def is_look_frame(frame: Frame, robot, q: np.ndarray, tol: float) -> tuple[bool, float, float]:
    """(matches, position error [m], angle error [deg]) of ``frame``'s camera pose against the
    wrist camera at ``q``."""
    if robot.T_flange_camera is None:
        return False, float("inf"), float("inf")
    T = robot.fk_camera(q)
    F = np.asarray(frame.T_base_camera, float)
    dp = float(np.linalg.norm(T[:3, 3] - F[:3, 3]))
    c = np.clip((np.trace(T[:3, :3].T @ F[:3, :3]) - 1) / 2, -1.0, 1.0)
    da = float(np.degrees(np.arccos(c)))
    return (dp <= tol and da <= 2.0), dp, da


def check_look_frame(frame: Frame, robot, q: np.ndarray, cfg: LookConfig) -> None:
    """Raise (field ``--q-start``) when ``frame`` is not what the wrist camera sees at ``q``."""
    ok, dp, da = is_look_frame(frame, robot, q, cfg.pose_tol)
    if not ok:
        src = f"{frame.path}/camera.json" if frame.path else "camera.json"
        raise HarvestError(
            f"does not match the look: the wrist camera at q_start is {dp * 1e3:.0f} mm and {da:.1f} deg from "
            f"{src}'s T_base_camera (pass the look's q, and capture the look frame there)", field="--q-start")


def gate(sigma: float, cfg: LookConfig) -> float:
    """[m] how far from the far prediction the target may be found in a look frame."""
    return float(np.clip(cfg.gate_k * (sigma if np.isfinite(sigma) else cfg.gate_max), cfg.gate_min, cfg.gate_max))


def associate(pred_p3: np.ndarray, sigma: float, close: Sequence[Detection], T_base_close: np.ndarray,
              camera: CameraIntrinsics, cfg: LookConfig) -> tuple[int | None, str]:
    """The close frame's detection of the target predicted at ``pred_p3`` (base frame) with
    uncertainty ``sigma`` [m]: the nearest P3 (else box centre) within the gate; or (None, why)."""
    T_close_base = inv_T(np.asarray(T_base_close, float))
    p = T_close_base[:3, :3] @ np.asarray(pred_p3, float) + T_close_base[:3, 3]
    if p[2] <= 0:
        return None, "the predicted cut zone is behind the look camera"
    u, v = camera.project(p)
    if not (0 <= u < camera.width and 0 <= v < camera.height):
        return None, f"the predicted cut zone projects outside the look frame ({u:.0f}, {v:.0f} px)"
    gate_m = gate(sigma, cfg)
    best, best_d = None, np.inf
    for i, d in enumerate(close):
        q = np.asarray(d.kpts3d["P3"] if "P3" in d.kpts3d else d.bbox3d[:3], float)
        dist = float(np.linalg.norm(q - p))
        if dist < best_d:
            best, best_d = i, dist
    if best is None:
        return None, "no bunch detected in the look frame"
    if best_d > gate_m:
        return None, (f"the target was not found again in the look frame: the nearest detection is "
                      f"{best_d * 1e3:.0f} mm from the predicted cut zone (gate {gate_m * 1e3:.0f} mm)")
    return best, ""
