"""Robot models: a YAML in robots/ + a URDF/SRDF from example-robot-data -> a ``Robot``.

The collision model uses convex hulls of the URDF meshes (10-15x faster than meshes in coal and
slightly conservative), the URDF's primitive shapes as they are, and the cutter's primitives
from the YAML. Self-collision pairs are all pairs on different joints minus the SRDF's
disabled ones.
"""

from __future__ import annotations

import functools
from pathlib import Path

import coal
import numpy as np
import pinocchio as pin

from harvest.errors import ConfigError
from harvest.motion.analytic_ik import AnalyticIK
from harvest.motion.batch_ik import SerialChain
from harvest.motion.certify import RobotBoxes, robot_boxes
from harvest.motion.hulls import convex_hull
from harvest.motion.robot_config import (
    CutterPrimitive,
    RobotConfig,
    erd_robots,
    erd_share,
    load_robot_config,
    robot_names,
)

__all__ = ["TCP_FRAME", "Robot", "cutter_shape", "erd_robots", "erd_share", "load_robot", "load_robot_config", "robot_names"]

WRIST_CAMERA_GEOMETRY = "wrist_camera"
"""Name of the wrist camera housing in the collision model."""
TCP_FRAME = "harvest_tcp"


def _convex_hull(geom: coal.BVHModelBase) -> tuple[coal.Convex, np.ndarray]:
    """Convex hull of a mesh (coal here lacks qhull: ``harvest.motion.hulls``) and its triangles
    (T, 3) as indices into the hull's points."""
    v = np.asarray(geom.vertices(), dtype=float)
    hull_vertices, simplices = convex_hull(v)
    index = {int(k): i for i, k in enumerate(hull_vertices)}
    pts = coal.StdVec_Vec3s()
    for p in v[hull_vertices]:
        pts.append(p)
    tris = coal.StdVec_Triangle()
    local = np.array([[index[int(k)] for k in t] for t in simplices], np.int64).reshape(-1, 3)
    for a, b, c in local:
        tris.append(coal.Triangle(int(a), int(b), int(c)))
    return coal.Convex(pts, tris), local


def cutter_shape(prim: CutterPrimitive) -> coal.CollisionGeometry:
    s = prim.size
    if prim.kind == "sphere":
        return coal.Sphere(s[0])
    if prim.kind == "capsule":
        return coal.Capsule(s[0], s[1])
    if prim.kind == "cylinder":
        return coal.Cylinder(s[0], s[1])
    return coal.Box(s[0], s[1], s[2])


class Robot:
    """A loaded robot: config, reduced pinocchio model, convex collision model and TCP frame.

    ``q`` vectors are ordered as ``joint_names``; the model's root is the robot base frame.
    """

    def __init__(self, config: RobotConfig, source: str = "<robot>"):
        self.config = config
        self.name = config.name
        self.source = source
        share = erd_share()
        urdf, srdf = erd_robots() / config.urdf, erd_robots() / config.srdf
        for key, path in (("urdf", urdf), ("srdf", srdf)):
            if not path.is_file():
                raise ConfigError(f"{path} does not exist in example-robot-data", source=source, field=key)
        model, cmodel = self._build(urdf, share)
        model, cmodel = self._lock(model, cmodel, source)
        names = tuple(model.names[i] for i in range(1, model.njoints))
        if names != config.joint_names or model.nq != model.nv:
            raise ConfigError(
                f"must list the model's joints in order: {list(names)}", source=source, field="joint_names"
            )
        if not model.existFrame(config.flange_frame):
            frames = [f.name for f in model.frames]
            raise ConfigError(f"unknown frame {config.flange_frame!r} (valid: {frames})", source=source, field="flange_frame")
        self.model = model
        self.flange_frame = config.flange_frame
        self.flange_id = model.getFrameId(config.flange_frame)
        flange = model.frames[self.flange_id]
        self.T_flange_tcp = config.tcp.matrix()
        self.T_world_base = config.mount.matrix()
        tcp_placement = flange.placement * pin.SE3(self.T_flange_tcp)
        self.T_flange_camera = None if config.wrist_camera is None else config.wrist_camera.mount.matrix()
        """(4, 4) the wrist camera's optical frame (OpenCV axes) on the flange, or None."""
        self.tcp_id = model.addFrame(pin.Frame(TCP_FRAME, flange.parentJoint, self.flange_id, tcp_placement, pin.FrameType.OP_FRAME))
        self.data = model.createData()

        self.hull_triangles: dict[int, np.ndarray] = {}
        """Collision geometry index -> its convex hull's triangles (T, 3), indices into its points."""
        self.collision_model = self._collision_model(cmodel, tcp_placement, flange.parentJoint, srdf, source)
        self.tool_geometry_ids = tuple(
            i for i, g in enumerate(self.collision_model.geometryObjects)
            if g.name in set(config.tool_geometries) | {c.name for c in config.cutter}
        )
        """Indices (in ``collision_model``) of the tool: cutter primitives + gripper fingers."""
        jaws = set(config.jaws)
        self.jaw_geometry_ids = tuple(i for i in self.tool_geometry_ids
                                      if not jaws or self.collision_model.geometryObjects[i].name in jaws)
        """The tool's jaws (blades), which may close on the target peduncle and nothing else;
        the rest of the tool may brush the target's thin fruit stalks. All of the tool when
        the robot YAML names no ``jaws``."""

        self.joint_names: tuple[str, ...] = config.joint_names
        self.locked_joints: dict[str, float] = dict(config.locked_joints)
        self.urdf_relpath: str = config.urdf
        lim = config.limits
        self.lower = np.array(lim.lower)
        self.upper = np.array(lim.upper)
        self.vmax = np.array(lim.velocity)
        self.amax = np.array(lim.acceleration)
        self.jmax = np.array(lim.jerk)
        self.q_home = np.array(config.q_home)
        self.nq = model.nq
        self.ik_chain = SerialChain.of(model, self.tcp_id)
        """The serial chain for batched damped least squares (harvest.motion.batch_ik), or None."""
        self.analytic_ik: AnalyticIK | None = None
        """All closed-form IK solutions of the flange (``RobotConfig.analytic_ik``), or None."""
        if config.analytic_ik:
            self.analytic_ik = AnalyticIK(config.analytic_ik, self.fk_flange, self.nq, source)

    # --- construction -------------------------------------------------------------------
    @staticmethod
    def _build(urdf: Path, share: Path) -> tuple[pin.Model, pin.GeometryModel]:
        model = pin.buildModelFromUrdf(str(urdf))
        cmodel = pin.buildGeomFromUrdf(model, str(urdf), pin.GeometryType.COLLISION, package_dirs=[str(share)])
        return model, cmodel

    def _lock(self, model: pin.Model, cmodel: pin.GeometryModel, source: str) -> tuple[pin.Model, pin.GeometryModel]:
        locked = self.config.locked_joints
        if not locked:
            return model, cmodel
        unknown = [j for j in locked if not model.existJointName(j)]
        if unknown:
            valid = [model.names[i] for i in range(1, model.njoints)]
            raise ConfigError(f"unknown joints {unknown} (valid: {valid})", source=source, field="locked_joints")
        q_ref = pin.neutral(model)
        ids = []
        for j, v in locked.items():
            jid = model.getJointId(j)
            q_ref[model.joints[jid].idx_q] = v
            ids.append(jid)
        reduced, (cm,) = pin.buildReducedModel(model, [cmodel], ids, q_ref)
        return reduced, cm

    def _collision_model(
        self, cmodel: pin.GeometryModel, tcp_placement: pin.SE3, joint: int, srdf: Path, source: str
    ) -> pin.GeometryModel:
        out = pin.GeometryModel()
        for g in cmodel.geometryObjects:
            geom = g.geometry
            if isinstance(geom, coal.BVHModelBase):
                geom, self.hull_triangles[out.ngeoms] = _convex_hull(geom)
            out.addGeometryObject(pin.GeometryObject(g.name, g.parentJoint, g.parentFrame, g.placement, geom))
        link = self.config.cutter_link or self.config.flange_frame
        if not self.model.existFrame(link):
            raise ConfigError(f"unknown frame {link!r}", source=source, field="cutter_link")
        link_id = self.model.getFrameId(link)
        for prim in self.config.cutter:
            placement = tcp_placement * pin.SE3(prim.pose.matrix())
            out.addGeometryObject(pin.GeometryObject(prim.name, joint, link_id, placement, cutter_shape(prim)))
        cam = self.config.wrist_camera
        if cam is not None:  # the housing is checked like any link (it is not part of the tool)
            flange = tcp_placement * pin.SE3(np.linalg.inv(self.T_flange_tcp))
            placement = flange * pin.SE3(cam.mount.matrix() @ cam.body_pose.matrix())
            out.addGeometryObject(pin.GeometryObject(WRIST_CAMERA_GEOMETRY, joint, link_id, placement,
                                                     coal.Box(*cam.body_size)))
        missing = set(self.config.tool_geometries) - {g.name for g in out.geometryObjects}
        if missing:
            raise ConfigError(f"unknown collision objects {sorted(missing)}", source=source, field="tool_geometries")
        out.addAllCollisionPairs()
        pin.removeCollisionPairs(self.model, out, str(srdf))
        return out

    # --- kinematics ---------------------------------------------------------------------
    def fk_tcp(self, q: np.ndarray) -> np.ndarray:
        """(4, 4) T_base_tcp at configuration ``q``."""
        return self._fk_frame(q, self.tcp_id)

    def fk_flange(self, q: np.ndarray) -> np.ndarray:
        """(4, 4) T_base_flange at configuration ``q``."""
        return self._fk_frame(q, self.flange_id)

    def _fk_frame(self, q: np.ndarray, frame_id: int) -> np.ndarray:
        # the joints, then one frame: the same numbers as framesForwardKinematics, which
        # places all ~25 frames (4 us a call against 6)
        pin.forwardKinematics(self.model, self.data, np.asarray(q, dtype=float))
        return pin.updateFramePlacement(self.model, self.data, frame_id).homogeneous.copy()

    def fk_camera(self, q: np.ndarray) -> np.ndarray:
        """(4, 4) T_base_camera of the wrist camera at ``q`` (FK flange @ T_flange_camera)."""
        if self.T_flange_camera is None:
            raise ConfigError("this robot has no wrist camera (add `wrist_camera:` to its YAML)",
                              source=self.source, field="wrist_camera")
        return self.fk_flange(q) @ self.T_flange_camera

    def tcp_jacobian(self, q: np.ndarray) -> np.ndarray:
        """(6, nq) TCP Jacobian in the LOCAL frame (linear rows first), at ``q``."""
        return pin.computeFrameJacobian(self.model, self.data, np.asarray(q, dtype=float), self.tcp_id, pin.LOCAL)

    @functools.cached_property
    def collision_boxes(self) -> RobotBoxes | None:
        """The collision model as joint-frame boxes for batched certificates
        (``harvest.motion.certify``; built on first use, ~10 ms), or None without a serial chain."""
        return None if self.ik_chain is None else robot_boxes(self.collision_model, self.ik_chain, self.hull_triangles)

    def within_limits(self, q: np.ndarray, tol: float = 1e-9) -> bool:
        q = np.asarray(q)
        return bool(np.all(q >= self.lower - tol) and np.all(q <= self.upper + tol))

    def __repr__(self) -> str:
        return f"Robot({self.name!r}, nq={self.nq}, tcp={TCP_FRAME!r} on {self.flange_frame!r})"


@functools.cache
def _load_cached(key: str) -> Robot:
    config, source = load_robot_config(key)
    return Robot(config, source)


def load_robot(name_or_path: str) -> Robot:
    """Load a robot once per process ('ur5', 'panda' or a YAML path). Raises ConfigError."""
    key = str(name_or_path)
    path = Path(key)
    if path.suffix in (".yaml", ".yml"):
        key = str(path.resolve())
    return _load_cached(key)


def write_convex_hulls() -> None:
    """Regenerate ``harvest/motion/convex_hulls.npz`` from every robot in ``robots/``."""
    from harvest.motion import hulls

    with hulls.recorded_meshes() as meshes:
        for name in robot_names():
            Robot(*load_robot_config(name))
    hulls.write(meshes)
    print(f"{len(meshes)} meshes of {', '.join(robot_names())} -> {hulls.HULLS_FILE}")


if __name__ == "__main__":
    import sys

    if sys.argv[1:] != ["--write-hulls"]:
        sys.exit("usage: python -m harvest.motion.robot --write-hulls")
    write_convex_hulls()
