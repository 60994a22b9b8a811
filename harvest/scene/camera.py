"""Camera placement and intrinsics for synthetic captures (TPMv2 2.1: 400-600 mm from the fruit)."""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

import numpy as np

from harvest.geometry import make_T
from harvest.scene.camera_models import CAMERA_MODELS
from harvest.types import D435I, CameraIntrinsics

if TYPE_CHECKING:  # annotations only: a plan imports look_at without the generator
    from harvest.scene.plant import Plant
    from harvest.scene.render_config import RenderConfig

UP = np.array([0.0, 0.0, 1.0])


def look_at(position: np.ndarray, target: np.ndarray, up: np.ndarray = UP) -> np.ndarray:
    """T_base_camera of an OpenCV camera (x right, y down, z forward) at ``position`` looking at
    ``target`` with image-up along ``up``."""
    f = np.asarray(target, float) - np.asarray(position, float)
    f /= np.linalg.norm(f)
    right = np.cross(f, up)
    right /= np.linalg.norm(right)
    down = np.cross(f, right)
    return make_T(np.stack([right, down, f], axis=1), np.asarray(position, float))


def _rot(axis: int, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R = np.eye(3)
    R[i, i] = R[j, j] = c
    R[i, j], R[j, i] = -s, s
    return R


def target_bunch(plant: Plant, rng: np.random.Generator, config: RenderConfig) -> int:
    """Index (into plant.bunches) of the target plant's bunch the camera frames."""
    own = [i for i, b in enumerate(plant.bunches) if b.plant == 0]
    if config.target == "lowest":
        return min(own, key=lambda i: plant.bunches[i].keypoints["P3"][2])
    return int(own[rng.integers(len(own))])


def bunch_centre(plant: Plant, index: int) -> np.ndarray:
    return np.mean(np.stack(list(plant.bunches[index].keypoints.values())), axis=0)


def sample_camera_pose(plant: Plant, rng: np.random.Generator, config: RenderConfig) -> np.ndarray:
    """T_base_camera: 400-600 mm in front of a target-plant bunch (base -x side), looking roughly
    along +x at it, with a few degrees of random pan, tilt and roll."""
    centre = bunch_centre(plant, target_bunch(plant, rng, config))
    d = rng.uniform(*config.distance)
    pos = centre + np.array([-d, rng.uniform(*config.lateral_offset), rng.uniform(*config.height_offset)])
    aim = centre + rng.normal(0.0, config.aim_jitter, 3)
    T = look_at(pos, aim)
    pan, tilt, roll = (np.deg2rad(rng.uniform(-a, a)) for a in (config.pan_deg, config.tilt_deg, config.roll_deg))
    # pan about camera y, tilt about camera x, roll about camera z
    T[:3, :3] = T[:3, :3] @ _rot(1, pan) @ _rot(0, tilt) @ _rot(2, roll)
    return T




def sample_close_pose(plant: Plant, rng: np.random.Generator, config: RenderConfig) -> np.ndarray:
    """T_base_camera of a close view (a wrist camera's look): ``close_distance`` from the
    target's P3-P4 midpoint, up to ``close_yaw_deg`` to the side of the aisle direction (-x) and
    ``close_elevation_deg`` above or below it, rolled up to ``close_roll_deg``."""
    kp = plant.bunches[target_bunch(plant, rng, config)].keypoints
    aim = 0.5 * (np.asarray(kp["P3"]) + np.asarray(kp["P4"])) + rng.normal(0.0, 0.01, 3)
    yaw = np.deg2rad(rng.uniform(-config.close_yaw_deg, config.close_yaw_deg))
    el = np.deg2rad(rng.uniform(-config.close_elevation_deg, config.close_elevation_deg))
    d = rng.uniform(*config.close_distance)
    pos = aim + d * np.array([-np.cos(el) * np.cos(yaw), np.cos(el) * np.sin(yaw), np.sin(el)])
    T = look_at(pos, aim)
    T[:3, :3] = T[:3, :3] @ _rot(2, np.deg2rad(rng.uniform(-config.close_roll_deg, config.close_roll_deg)))
    return T


def sample_camera_model(rng: np.random.Generator, config: RenderConfig) -> tuple[CameraIntrinsics, RenderConfig]:
    """Draw one of ``config.cameras``: jittered intrinsics plus ``config`` with that camera's
    stereo baseline, IR focal and minimum range."""
    name = config.cameras[int(rng.integers(len(config.cameras)))]
    m = CAMERA_MODELS[name]
    base = CameraIntrinsics(width=m.width, height=m.height, fx=m.fx, fy=m.fx, cx=m.width / 2, cy=m.height / 2)
    cam = sample_intrinsics(rng, config, base)
    cfg = dataclasses.replace(config, baseline=m.baseline, stereo_focal=m.stereo_focal,
                              min_depth=m.min_depth)
    return cam, cfg


def sample_intrinsics(rng: np.random.Generator, config: RenderConfig, base: CameraIntrinsics = D435I) -> CameraIntrinsics:
    """``base`` intrinsics with the configured focal and principal-point jitter."""
    fj, pj = config.focal_jitter, config.principal_jitter
    f = base.fx * (1 + rng.uniform(-fj, fj))
    return dataclasses.replace(
        base,
        fx=float(f),
        fy=float(f * (1 + rng.uniform(-0.002, 0.002))),
        cx=float(base.cx + rng.uniform(-pj, pj)),
        cy=float(base.cy + rng.uniform(-pj, pj)),
    )
