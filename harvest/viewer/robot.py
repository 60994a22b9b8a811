"""The robot of a plan.json for the viewer: its URDF's visual model with the locked joints fixed.

URDFs resolve against example-robot-data's ``robots/`` folder, then the project, or are absolute.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import pinocchio as pin

from harvest.config import PROJECT_ROOT
from harvest.errors import HarvestError
from harvest.motion.robot_config import erd_robots, erd_share


def urdf_path(urdf: str, source: str) -> Path:
    tried = [Path(urdf)] if Path(urdf).is_absolute() else [erd_robots() / urdf, PROJECT_ROOT / urdf]
    for p in tried:
        if p.is_file():
            return p
    raise HarvestError(f"URDF {urdf!r} not found (looked for {', '.join(map(str, tried))})", source=source, field="urdf")


class ViewerRobot:
    """A plan's URDF with its locked joints fixed; ``q`` vectors in the plan's joint_names order.
    ``source`` (the plan.json path) and the plan's field names go into error messages."""

    def __init__(self, urdf_name: str, joint_names: Sequence[str], locked_joints: Mapping[str, float],
                 flange_frame: str, source: str):
        src = source
        urdf = urdf_path(urdf_name, src)
        package_dirs = [str(erd_share()), str(urdf.parent), str(PROJECT_ROOT)]
        try:
            model = pin.buildModelFromUrdf(str(urdf))
            vmodel = pin.buildGeomFromUrdf(model, str(urdf), pin.GeometryType.VISUAL, package_dirs=package_dirs)
        except (RuntimeError, ValueError, OSError) as e:
            raise HarvestError(f"cannot load {urdf}: {e}", source=src, field="urdf") from None
        valid = [model.names[i] for i in range(1, model.njoints)]
        for i in range(1, model.njoints):
            if model.joints[i].nq not in (1, 2):
                raise HarvestError(f"joint {model.names[i]!r} of {urdf.name} has {model.joints[i].nq} coordinates; "
                                   "the viewer shows revolute, continuous and prismatic joints", source=src, field="urdf")
        q_ref = pin.neutral(model)
        lock_ids = []
        for name, value in locked_joints.items():
            if not model.existJointName(name):
                raise HarvestError(f"unknown joint {name!r} (URDF joints: {', '.join(valid)})", source=src,
                                   field="locked_joints")
            jid = model.getJointId(name)
            _set(q_ref, model.joints[jid].idx_q, model.joints[jid].nq, value)
            lock_ids.append(jid)
        if lock_ids:
            model, vmodel = pin.buildReducedModel(model, vmodel, lock_ids, q_ref)
        self.model, self.vmodel = model, vmodel
        self.slots: list[tuple[int, int]] = []
        for i, name in enumerate(joint_names):
            if name in locked_joints or name in joint_names[:i]:
                why = "also in locked_joints" if name in locked_joints else "listed twice"
                raise HarvestError(f"{name!r} is {why}", source=src, field=f"joint_names[{i}]")
            if not model.existJointName(name):
                raise HarvestError(f"{name!r} is not a joint of {urdf.name} (valid: {', '.join(valid)})",
                                   source=src, field=f"joint_names[{i}]")
            j = model.joints[model.getJointId(name)]
            self.slots.append((j.idx_q, j.nq))
        free = sorted(set(model.names[i] for i in range(1, model.njoints)) - set(joint_names))
        if free:
            raise HarvestError(f"URDF joints {free} are neither planned nor in locked_joints", source=src,
                               field="joint_names")
        if not model.existFrame(flange_frame):
            names = [f.name for f in model.frames]
            raise HarvestError(f"no frame {flange_frame!r} in {urdf.name} (frames: {', '.join(names)})",
                               source=src, field="flange_frame")
        self.flange = model.getFrameId(flange_frame)
        self.data, self.vdata = model.createData(), pin.GeometryData(vmodel)

    def q(self, q_plan: np.ndarray) -> np.ndarray:
        """The model's configuration for planned joint values [rad or m]."""
        q = pin.neutral(self.model)
        for (iq, nq), v in zip(self.slots, q_plan):
            _set(q, iq, nq, float(v))
        return q

    def poses(self, q_plan: np.ndarray) -> tuple[list[np.ndarray], np.ndarray]:
        """Base-frame poses of every visual geometry (scale included) and of the flange."""
        pin.forwardKinematics(self.model, self.data, self.q(q_plan))
        pin.updateGeometryPlacements(self.model, self.data, self.vmodel, self.vdata)
        T_geom = []
        for g, M in zip(self.vmodel.geometryObjects, self.vdata.oMg):
            T = M.homogeneous.copy()
            T[:3, :3] *= np.asarray(g.meshScale)[None, :]
            T_geom.append(T)
        return T_geom, pin.updateFramePlacement(self.model, self.data, self.flange).homogeneous


def _set(q: np.ndarray, iq: int, nq: int, value: float) -> None:
    q[iq : iq + nq] = [np.cos(value), np.sin(value)] if nq == 2 else value  # continuous joints are (cos, sin)
