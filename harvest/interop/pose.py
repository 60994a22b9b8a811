"""The hand-eye pose ``T_base_camera`` for imported and captured frames.

``T_base_camera`` maps camera coordinates (OpenCV axes: x right, y down, z forward) to robot base
coordinates: ``p_base = T_base_camera @ p_camera``. It comes from a JSON file (a 4x4 row-major
nested list) or from the robot's forward kinematics and its YAML ``camera`` mount.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from harvest.errors import ConfigError, HarvestError
from harvest.io.frame import read_json, rigid_transform


def read_camera_pose(path: str | Path) -> np.ndarray:
    """T.json (a 4x4 row-major nested list, or an object with ``T_base_camera``) -> (4, 4)."""
    data = read_json(Path(path))
    if isinstance(data, dict) and "T_base_camera" in data:  # a camera.json works too
        return rigid_transform(data["T_base_camera"], str(path), "T_base_camera")
    return rigid_transform(data, str(path), "T_base_camera")


def parse_q(text: str, n: int, names: tuple[str, ...]) -> np.ndarray:
    """'0.1,-2.2,...' -> (n,) joint angles [rad]."""
    try:
        q = np.array([float(x) for x in text.replace(" ", "").split(",") if x], dtype=float)
    except ValueError:
        raise HarvestError(f"'{text}' is not a comma-separated list of numbers", field="--q") from None
    if len(q) != n or not np.all(np.isfinite(q)):
        raise HarvestError(f"needs {n} finite values ({', '.join(names)}), got '{text}'", field="--q")
    return q


def camera_pose_from_robot(robot_name: str, q_text: str) -> np.ndarray:
    """T_base_camera = T_base_frame(q) @ T_frame_camera from the robot YAML's ``camera`` mount."""
    import pinocchio as pin

    from harvest.motion.robot import load_robot

    robot = load_robot(robot_name)
    mount = robot.config.camera
    if mount is None:
        raise ConfigError("no camera mount: add `camera: {frame: tool0, pose: {xyz: [..], rpy: [..]}}` "
                          "(T_frame_camera, OpenCV camera axes) or pass --camera-pose T.json",
                          source=robot.source, field="camera")
    if not robot.model.existFrame(mount.frame):
        frames = sorted({f.name for f in robot.model.frames})
        raise ConfigError(f"unknown frame {mount.frame!r} (valid: {', '.join(frames)})", source=robot.source,
                          field="camera.frame")
    q = parse_q(q_text, robot.nq, robot.joint_names)
    pin.framesForwardKinematics(robot.model, robot.data, q)
    return robot.data.oMf[robot.model.getFrameId(mount.frame)].homogeneous @ mount.pose.matrix()
