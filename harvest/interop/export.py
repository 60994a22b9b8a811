"""plan.json -> what a controller runs: :func:`export_plan` and :func:`cut_pose_stamped`.

- ``joint-trajectory``: a dict shaped like ``trajectory_msgs/JointTrajectory`` (ready for a
  FollowJointTrajectory goal); the plan's own samples, or resampled at ``rate`` [Hz].
- ``csv``: one row per sample, ``t, q..., qd...`` (UR / Franka scripts).

Resampling evaluates the plan's own samples (see :func:`resample`): positions from the quintic
Hermite interpolant of (q, qd, qdd), velocities and accelerations as convex combinations of the
neighbouring samples, so they stay within the robot's limits; the result is checked against
robots/<robot>.yaml's velocity and acceleration limits.
"""

from __future__ import annotations

import io
import math
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import numpy as np

from harvest.errors import HarvestError
from harvest.io.frame import read_json

FORMATS = ("joint-trajectory", "csv")
LIMIT_TOLERANCE = 1e-9
"""Relative slack on the limits when checking a resampled trajectory (plan.json rounds to 1e-9)."""


def load_plan(path: str | Path) -> dict[str, Any]:
    """Read and check plan.json's trajectory fields. ``trajectory`` may be None (no plan)."""
    src = str(path)
    data = read_json(Path(path))
    if not isinstance(data, dict):
        raise HarvestError("must be a JSON object (a harvest plan.json)", source=src)
    names = data.get("joint_names")
    if not isinstance(names, list) or not names or not all(isinstance(n, str) for n in names):
        raise HarvestError("must be a non-empty list of joint names", source=src, field="joint_names")
    tr = data.get("trajectory")
    if tr is None:
        return data
    if not isinstance(tr, dict):
        raise HarvestError("must be an object with dt, t, q, qd, qdd", source=src, field="trajectory")
    n = len(names)
    try:
        t = np.asarray(tr["t"], dtype=float)
        arrays = {k: np.asarray(tr[k], dtype=float) for k in ("q", "qd", "qdd")}
    except KeyError as e:
        raise HarvestError("missing", source=src, field=f"trajectory.{e.args[0]}") from None
    except (TypeError, ValueError):
        raise HarvestError("t, q, qd, qdd must be numeric arrays", source=src, field="trajectory") from None
    if t.ndim != 1 or len(t) < 2 or not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise HarvestError("must be >= 2 increasing finite times [s]", source=src, field="trajectory.t")
    for k, a in arrays.items():
        if a.shape != (len(t), n) or not np.all(np.isfinite(a)):
            raise HarvestError(f"must be {len(t)}x{n} finite numbers, got shape {list(a.shape)}", source=src,
                               field=f"trajectory.{k}")
    data["trajectory"] = {"dt": tr.get("dt"), "t": t, **arrays}
    return data


def robot_limits(plan: dict[str, Any], src: str) -> tuple[np.ndarray, np.ndarray]:
    """(velocity [rad/s], acceleration [rad/s^2]) limits from robots/<plan robot>.yaml."""
    from harvest.motion.robot import load_robot_config

    cfg, source = load_robot_config(str(plan.get("robot")))
    if tuple(cfg.joint_names) != tuple(plan["joint_names"]):
        raise HarvestError(f"{list(plan['joint_names'])} do not match {source}'s {list(cfg.joint_names)}",
                           source=src, field="joint_names")
    return np.array(cfg.limits.velocity), np.array(cfg.limits.acceleration)


def base_frame(plan: dict[str, Any], src: str) -> str:
    """The robot base frame: the root link of the plan's URDF, followed down fixed identity joints
    (UR5's ``world`` -> ``base_link``)."""
    from harvest.motion.robot import erd_robots

    urdf = erd_robots() / str(plan.get("urdf"))
    try:
        root = ET.parse(urdf).getroot()
    except (OSError, ET.ParseError) as e:
        raise HarvestError(f"cannot read the URDF {urdf}: {e}", source=src, field="urdf") from None
    joints = [j for j in root.iter("joint") if j.find("parent") is not None and j.find("child") is not None]

    def link(j: ET.Element, end: str) -> str:
        e = j.find(end)
        return "" if e is None else str(e.get("link"))

    children = {link(j, "child") for j in joints}
    roots = [link.get("name") for link in root.iter("link") if link.get("name") not in children]
    frame = roots[0] if roots else "base_link"
    while True:
        below = [j for j in joints if link(j, "parent") == frame]
        origin = below[0].find("origin") if len(below) == 1 else None
        zero = origin is None or all(float(v) == 0.0 for k in ("xyz", "rpy") for v in origin.get(k, "0 0 0").split())
        if len(below) != 1 or below[0].get("type") != "fixed" or not zero:
            return str(frame)
        frame = link(below[0], "child")


def quintic_resample(t: np.ndarray, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray, times: np.ndarray):
    """Evaluate the piecewise quintic Hermite interpolant of (q, qd, qdd) samples at ``times``.

    Args:
        t: (N,) sample times [s]; q, qd, qdd: (N, n).
        times: (M,) query times within [t[0], t[-1]].

    Returns:
        (q, qd, qdd) of the interpolant at ``times``, each (M, n).
    """
    i, s, h = _interval(t, times)
    p0, v0, a0 = q[i], qd[i] * h, qdd[i] * h * h
    p1, v1, a1 = q[i + 1], qd[i + 1] * h, qdd[i + 1] * h * h
    # coefficients of p(s) = sum c_k s^k matching p, p', p'' at s = 0 and 1
    c3 = 10 * (p1 - p0) - 6 * v0 - 4 * v1 - 1.5 * a0 + 0.5 * a1
    c4 = -15 * (p1 - p0) + 8 * v0 + 7 * v1 + 1.5 * a0 - a1
    c5 = 6 * (p1 - p0) - 3 * v0 - 3 * v1 - 0.5 * a0 + 0.5 * a1
    pos = p0 + s * (v0 + s * (0.5 * a0 + s * (c3 + s * (c4 + s * c5))))
    vel = v0 + s * (a0 + s * (3 * c3 + s * (4 * c4 + s * 5 * c5)))
    acc = a0 + s * (6 * c3 + s * (12 * c4 + s * 20 * c5))
    return pos, vel / h, acc / (h * h)


def _interval(t: np.ndarray, times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sample interval index, fraction in [0, 1] and length [s] of each query time."""
    i = np.clip(np.searchsorted(t, times, side="right") - 1, 0, len(t) - 2)
    h = (t[i + 1] - t[i])[:, None]
    return i, ((times - t[i])[:, None] / h).clip(0.0, 1.0), h


def resample(t: np.ndarray, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray, times: np.ndarray):
    """Trajectory samples at ``times`` that never exceed the plan's own |qd| and |qdd|.

    Positions come from the quintic Hermite interpolant (equal to the plan at its samples, C2
    between them). Velocities and accelerations are the linear interpolation of the two
    neighbouring samples: a convex combination, so each stays within the limits whenever the
    plan's samples do. (The quintic's own qdd overshoots by up to ~1 % where the jerk switches
    between two samples; the linear values differ from the quintic's derivatives by about
    jerk * dt / 4.)
    """
    pos = quintic_resample(t, q, qd, qdd, times)[0]
    i, s, _h = _interval(t, times)
    vel = (1 - s) * qd[i] + s * qd[i + 1]
    acc = (1 - s) * qdd[i] + s * qdd[i + 1]
    return pos, vel, acc


def samples(plan: dict[str, Any], rate: float | None, src: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(t, q, qd, qdd): the plan's own samples, or resampled at ``rate`` [Hz] and limit-checked."""
    tr = plan["trajectory"]
    t, q, qd, qdd = tr["t"], tr["q"], tr["qd"], tr["qdd"]
    if rate is None:
        return t, q, qd, qdd
    if isinstance(rate, bool) or not isinstance(rate, (int, float)) or not math.isfinite(rate) or rate <= 0:
        raise HarvestError(f"must be a positive number [Hz], got {rate!r}", field="rate")
    n = int(math.floor((t[-1] - t[0]) * rate + 1e-9))
    times = t[0] + np.arange(n + 1) / rate
    if t[-1] - times[-1] > 1e-9:
        times = np.append(times, t[-1])  # end exactly where the plan ends, at rest
    rq, rqd, rqdd = resample(t, q, qd, qdd, times)
    vmax, amax = robot_limits(plan, src)
    for name, a, lim in (("velocity", rqd, vmax), ("acceleration", rqdd, amax)):
        ratio = float(np.max(np.abs(a) / lim))
        if ratio > 1 + LIMIT_TOLERANCE:
            raise HarvestError(f"resampling at {rate} Hz would exceed the {name} limit ({ratio:.4f} x)", source=src,
                               field="trajectory")
    return times, rq, rqd, rqdd


def _duration(t: float) -> dict[str, int]:
    ns = int(round(t * 1e9))
    return {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}


def export_plan(plan_json: str | Path, fmt: str, rate: float | None = None) -> dict[str, Any] | str:
    """plan.json -> a JointTrajectory-shaped dict (``fmt='joint-trajectory'``) or CSV text (``'csv'``).

    Raises:
        HarvestError: unknown format, a plan with no trajectory, or an invalid plan.json.
    """
    src = str(plan_json)
    if fmt not in FORMATS:
        raise HarvestError(f"'{fmt}' is not valid (valid: {', '.join(FORMATS)})", field="format")
    plan = load_plan(plan_json)
    if plan["trajectory"] is None:
        raise HarvestError(f"the plan has no trajectory (status {plan.get('status')}: {plan.get('reason')})",
                           source=src, field="trajectory")
    t, q, qd, qdd = samples(plan, rate, src)
    names = list(plan["joint_names"])
    if fmt == "csv":
        buf = io.StringIO()
        buf.write(",".join(["t", *(f"q_{n}" for n in names), *(f"qd_{n}" for n in names)]) + "\n")
        for k in range(len(t)):
            buf.write(",".join(repr(float(x)) for x in (t[k], *q[k], *qd[k])) + "\n")
        return buf.getvalue()
    return {
        "header": {"stamp": {"sec": 0, "nanosec": 0}, "frame_id": base_frame(plan, src)},
        "joint_names": names,
        "points": [
            {"positions": q[k].tolist(), "velocities": qd[k].tolist(), "accelerations": qdd[k].tolist(),
             "effort": [], "time_from_start": _duration(float(t[k] - t[0]))}
            for k in range(len(t))
        ],
    }


def cut_pose_stamped(plan_json: str | Path) -> dict[str, Any] | None:
    """The cut pose (TCP at the cut) as a ``geometry_msgs/PoseStamped``-shaped dict in the robot
    base frame; None when the plan has none."""
    from scipy.spatial.transform import Rotation

    src = str(plan_json)
    plan = load_plan(plan_json)
    cut = plan.get("cut")
    if not cut:
        return None
    try:
        T = np.asarray(cut["T_base_tcp"], dtype=float)
    except (KeyError, TypeError, ValueError):
        raise HarvestError("must be a 4x4 matrix", source=src, field="cut.T_base_tcp") from None
    if T.shape != (4, 4):
        raise HarvestError("must be a 4x4 matrix", source=src, field="cut.T_base_tcp")
    x, y, z, w = Rotation.from_matrix(T[:3, :3]).as_quat()
    if w < 0:
        x, y, z, w = -x, -y, -z, -w
    return {
        "header": {"stamp": {"sec": 0, "nanosec": 0}, "frame_id": base_frame(plan, src)},
        "pose": {
            "position": {"x": float(T[0, 3]), "y": float(T[1, 3]), "z": float(T[2, 3])},
            "orientation": {"x": float(x), "y": float(y), "z": float(z), "w": float(w)},
        },
    }
