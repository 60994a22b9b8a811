"""The wrist camera's frame at a look configuration, rendered as a real robot would capture it.

The pose comes from forward kinematics of the look's ``q`` composed with the robot YAML's
``T_flange_camera`` (never from the planner's state), the intrinsics and the D405-like depth
noise from the robot YAML's ``wrist_camera``.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from harvest.scene.render_config import RenderConfig, load_render_config


def wrist_render_config(robot, rc: RenderConfig | None = None) -> RenderConfig:
    """``rc`` (the renderer's randomisation) with the wrist camera's stereo and depth range."""
    cam = robot.config.wrist_camera
    rc = rc if rc is not None else load_render_config()
    return replace(rc, baseline=cam.baseline, stereo_focal=cam.stereo_focal, min_depth=cam.min_depth,
                   max_depth=cam.max_depth, disparity_noise=tuple(cam.disparity_noise))


def render_look_frame(plant, robot, q: np.ndarray, seed: int, rc: RenderConfig | None = None):
    """RenderedFrame of ``plant`` from the wrist camera at ``q`` (deterministic in ``seed``)."""
    from harvest.pick.look import wrist_intrinsics
    from harvest.scene.render import render_frame

    return render_frame(plant, robot.fk_camera(np.asarray(q, float)), wrist_intrinsics(robot),
                        wrist_render_config(robot, rc), seed)


def render_look_from_plan(plan_path: Path, seed: int, split: str, out: Path) -> Path:
    """``harvest render --look plan.json``: the frame a robot would capture at the plan's look.

    Only plan.json is read: its ``look.q`` through the robot's forward kinematics composed with
    its ``look.T_flange_camera``, its ``look.camera`` intrinsics; scene ``seed`` of ``split`` is
    the plant (the one the plan's far frame shows). Written to
    ``out/frame_{seed:06d}_look{index}``."""
    from harvest.errors import HarvestError
    from harvest.io.frame import read_json
    from harvest.motion.robot import load_robot
    from harvest.scene.dataset import make_scene, write_rendered
    from harvest.scene.render import render_frame
    from harvest.types import CameraIntrinsics

    src = str(plan_path)
    data = read_json(Path(plan_path))
    look = data.get("look") if isinstance(data, dict) else None
    if not isinstance(look, dict):
        raise HarvestError(f"has no look (status {data.get('status')!r}; only a 'look' plan has one)", source=src,
                           field="look")
    robot = load_robot(str(data.get("robot", "")))
    try:
        q = np.asarray(look["q"], float)
        T_fc = np.asarray(look["T_flange_camera"], float)
        c = look["camera"]
        cam = CameraIntrinsics(int(c["width"]), int(c["height"]), float(c["fx"]), float(c["fy"]), float(c["cx"]),
                               float(c["cy"]), float(c["depth_scale"]))
    except (KeyError, TypeError, ValueError) as e:
        raise HarvestError(f"is incomplete or malformed ({e})", source=src, field="look") from None
    if q.shape != (robot.nq,) or T_fc.shape != (4, 4):
        raise HarvestError(f"needs q with {robot.nq} values and a 4x4 T_flange_camera", source=src, field="look")
    plant, _ = make_scene(seed, split=split)
    rc = replace(wrist_render_config(robot), min_depth=float(c.get("min_depth", 0.07)),
                 max_depth=float(c.get("max_depth", 0.5)))
    index = int(look.get("index", 1))
    rf = render_frame(plant, robot.fk_flange(q) @ T_fc, cam, rc, seed * 7 + index)
    folder = Path(out) / f"frame_{seed:06d}_look{index}"
    write_rendered(folder, rf)
    return folder
