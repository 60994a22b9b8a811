"""Write the viewer's test fixtures: a small frame folder and hand-made plan.json files.

    python tests/data/make_viewer_fixtures.py

A one-plant scene of spheres and capsules is ray-cast analytically into a 160x120 RGB-D frame;
the plans carry that scene as obstacles, its skeletons as detections, a cut pose on the target
peduncle and a min-jerk joint interpolation q_start -> pre-cut -> cut found by a small damped
least-squares IK. Deterministic: rerunning gives the same files.
"""

from __future__ import annotations

import importlib.metadata
import json
from pathlib import Path

import numpy as np
import pinocchio as pin

from harvest.io.frame import bunch_to_json, write_frame
from harvest.types import CameraIntrinsics, Detection, Frame

HERE = Path(__file__).resolve().parent
CAM = CameraIntrinsics(width=160, height=120, fx=153.75, fy=153.75, cx=80.0, cy=60.0)
T_WORLD_BASE = np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0.8], [0, 0, 0, 1.0]])
ROBOTS = {
    "ur5": dict(urdf="ur_description/urdf/ur5_gripper.urdf", srdf="ur_description/srdf/ur5_gripper.srdf",
                joints=["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint",
                        "wrist_2_joint", "wrist_3_joint"],
                locked={}, flange="tool0", tcp=(0.05, -np.pi / 2), q0=[0.0, -2.2, 2.0, 0.2, np.pi / 2, 0.0]),
    "panda": dict(urdf="panda_description/urdf/panda.urdf", srdf="panda_description/srdf/panda.srdf",
                  joints=[f"panda_joint{i}" for i in range(1, 8)],
                  locked={"panda_finger_joint1": 0.04, "panda_finger_joint2": 0.04}, flange="panda_link8",
                  tcp=(0.1034, -np.pi / 4), q0=[0.0, -0.6, 0.0, -2.4, 0.0, 1.8, 0.785398]),
}


def _look_at(eye, target) -> np.ndarray:
    """T_base_camera with OpenCV axes: z forward, x right, y down."""
    z = np.subtract(target, eye) / np.linalg.norm(np.subtract(target, eye))
    x = np.cross(z, [0, 0, 1.0])
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, np.cross(z, x), z], 1)
    T[:3, 3] = eye
    return T


T_BASE_CAMERA = _look_at([0.05, 0.0, 0.40], [0.62, 0.0, 0.22])


def _pose(p, z_axis=None) -> list[list[float]]:
    T = np.eye(4)
    T[:3, 3] = p
    if z_axis is not None:
        z = np.asarray(z_axis, float) / np.linalg.norm(z_axis)
        x = np.cross([0, 1.0, 0], z) if abs(z[1]) < 0.9 else np.cross([1.0, 0, 0], z)
        x /= np.linalg.norm(x)
        T[:3, :3] = np.stack([x, np.cross(z, x), z], 1)
    return np.round(T, 6).tolist()


def plant() -> tuple[list[dict], list[dict]]:
    """(obstacles, bunches): primitives in the base frame, and per bunch its keypoints + radii."""
    prims: list[dict] = []

    def capsule(name, a, b, r, part, bunch=-1, plant=0):
        a, b = np.asarray(a, float), np.asarray(b, float)
        prims.append(dict(name=name, kind="capsule", T_base_prim=_pose((a + b) / 2, b - a),
                          size=[r, float(np.linalg.norm(b - a))], part=part, bunch=bunch, plant=plant))

    def sphere(name, c, r, part, bunch=-1, plant=0):
        prims.append(dict(name=name, kind="sphere", T_base_prim=_pose(c), size=[r], part=part, bunch=bunch, plant=plant))

    capsule("stem", [0.65, 0.0, -0.25], [0.65, 0.0, 0.65], 0.008, "stem")
    capsule("neighbour_stem", [0.68, 0.42, -0.25], [0.68, 0.42, 0.65], 0.008, "stem", plant=1)
    capsule("wire", [0.66, 0.02, 0.65], [0.66, 0.02, 1.2], 0.002, "wire")
    prims.append(dict(name="leaf_0", kind="ellipsoid", T_base_prim=_pose([0.69, -0.12, 0.42]), size=[0.03, 0.1, 0.015],
                      part="leaf", bunch=-1, plant=0))
    prims.append(dict(name="cloud_0", kind="box", T_base_prim=_pose([0.72, 0.2, 0.05]), size=[0.02, 0.02, 0.02],
                      part="background", bunch=-1, plant=0))
    bunches = []
    for b, (z, side) in enumerate([(0.22, -1.0), (0.48, 1.0)]):
        p3 = np.array([0.65, 0.0, z])
        p4 = p3 + [-0.05, 0.035 * side, -0.02]
        p5 = p4 + [-0.03, 0.09 * side, -0.05]
        capsule(f"peduncle_{b}_a", p3, p4, 0.004, "peduncle", b)
        capsule(f"peduncle_{b}_b", p4, p5, 0.004, "peduncle", b)
        fruits = {}
        for k, name in enumerate(["OA", "OB", "OC", "OD"]):
            u = (k + 0.5) / 4
            c = p4 + u * (p5 - p4) + [0.0, 0.0, -0.04 - 0.01 * (k % 2)]
            r = 0.028 - 0.002 * k
            sphere(f"fruit_{b}_{name}", c, r, "fruit", b)
            fruits[name] = (c, r)
        kp = {"S1": p3 + [0, 0, 0.12], "S2": p3 + [0, 0, 0.04], "P3": p3, "P4": p4, "P5": p5}
        bunches.append(dict(kp=kp, fruits=fruits))
    return prims, bunches


def detections(bunches: list[dict]) -> list[Detection]:
    Tcb = np.linalg.inv(T_BASE_CAMERA)
    out = []
    for b in bunches:
        pts = {**b["kp"], **{k: c for k, (c, _) in b["fruits"].items()}}
        k3 = {k: Tcb[:3, :3] @ p + Tcb[:3, 3] for k, p in pts.items()}
        k2 = {k: CAM.project(p) for k, p in k3.items()}
        a2, a3 = np.array(list(k2.values())), np.array(list(k3.values()))
        lo2, hi2, lo3, hi3 = a2.min(0), a2.max(0), a3.min(0), a3.max(0)
        out.append(Detection(
            bbox2d=np.r_[(lo2 + hi2) / 2, hi2 - lo2], bbox3d=np.r_[(lo3 + hi3) / 2, hi3 - lo3],
            kpts2d=k2, kpts3d=k3, visibility={k: "visible" for k in k3},
            fruit_radius={k: r for k, (_, r) in b["fruits"].items()}, score=0.9, source="geometric",
            confidence={k: 0.9 for k in k3}, method3d={k: "dp" for k in k3}, ripeness=0.8))
    return out


def render(prims: list[dict]) -> Frame:
    """Analytic ray cast: spheres, capsules as chains of spheres, a leaf wall and the floor."""
    v, u = np.mgrid[0 : CAM.height, 0 : CAM.width]
    d_cam = CAM.deproject(np.stack([u + 0.5, v + 0.5], -1).reshape(-1, 2), np.ones(u.size))
    d = d_cam @ T_BASE_CAMERA[:3, :3].T
    o = T_BASE_CAMERA[:3, 3]
    balls, colors = [], []
    palette = {"stem": (60, 140, 60), "fruit": (210, 50, 35), "peduncle": (120, 160, 60), "wire": (170, 170, 170),
               "leaf": (70, 150, 60), "background": (90, 90, 110)}
    for p in prims:
        T, s = np.asarray(p["T_base_prim"]), p["size"]
        if p["kind"] == "capsule":
            n = max(2, int(s[1] / (0.5 * s[0])))
            for w in np.linspace(-s[1] / 2, s[1] / 2, n):
                balls.append((T[:3, 3] + w * T[:3, 2], np.full(3, s[0])))
                colors.append(palette[p["part"]])
        elif p["kind"] in ("sphere", "ellipsoid", "box"):
            balls.append((T[:3, 3], np.array(s) / (2 if p["kind"] == "box" else 1) * np.ones(3)))  # axis-aligned
            colors.append(palette[p["part"]])
    t_best = np.full(len(d), np.inf)
    rgb = np.zeros((len(d), 3))
    t_wall = (1.0 - o[0]) / np.where(d[:, 0] > 1e-9, d[:, 0], np.nan)  # leaf wall at x = 1 m
    t_floor = (-0.8 - o[2]) / np.where(d[:, 2] < -1e-9, d[:, 2], np.nan)  # floor at world z = 0
    for t_plane, col in ((t_wall, (50, 110, 45)), (t_floor, (120, 95, 70))):
        hit = np.nan_to_num(t_plane, nan=np.inf) < t_best
        t_best[hit] = t_plane[hit]
        rgb[hit] = col
    for (c, r), col in zip(balls, colors):
        oc, ds = (o - c) / r, d / r  # ellipsoid -> unit sphere
        aq, bq = (ds * ds).sum(1), ds @ oc
        disc = bq**2 - aq * (oc @ oc - 1)
        t = (-bq - np.sqrt(np.maximum(disc, 0))) / aq
        hit = (disc > 0) & (t > 0) & (t < t_best)
        t_best[hit] = t[hit]
        n = (oc + t[hit, None] * ds[hit]) / r
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        ray = d[hit] / np.linalg.norm(d[hit], axis=1, keepdims=True)
        shade = 0.45 + 0.55 * np.clip((n * -ray).sum(1), 0, 1)
        rgb[hit] = np.outer(shade, col)
    z = np.where(np.isfinite(t_best), t_best, 0.0)  # d_cam has z = 1: t is the depth along camera z
    return Frame(rgb=np.clip(rgb, 0, 255).astype(np.uint8).reshape(CAM.height, CAM.width, 3),
                 depth=z.reshape(CAM.height, CAM.width).astype(np.float32), camera=CAM, T_base_camera=T_BASE_CAMERA)


def _ik(model, data, fid, T_goal: np.ndarray, q: np.ndarray) -> np.ndarray:
    goal = pin.SE3(T_goal[:3, :3], T_goal[:3, 3])
    for _ in range(400):
        pin.forwardKinematics(model, data, q)
        M = pin.updateFramePlacement(model, data, fid)
        err = pin.log6(M.actInv(goal)).vector
        if np.linalg.norm(err) < 1e-6:
            break
        J = pin.computeFrameJacobian(model, data, q, fid, pin.LOCAL)
        J = -pin.Jlog6(M.actInv(goal)) @ J
        q = q - J.T @ np.linalg.solve(J @ J.T + 1e-4 * np.eye(6), err) * 0.5
    assert np.linalg.norm(err) < 1e-4, f"fixture IK did not converge ({np.linalg.norm(err):.2e})"
    return q


def plan_json(name: str, prims: list[dict], dets: list[Detection], target: int) -> dict:
    cfg = ROBOTS[name]
    share = Path(str(importlib.metadata.distribution("example-robot-data").locate_file(""))) / "cmeel.prefix" / "share"
    model = pin.buildModelFromUrdf(str(share / "example-robot-data" / "robots" / cfg["urdf"]))
    if cfg["locked"]:
        q_ref = pin.neutral(model)
        ids = [model.getJointId(j) for j in cfg["locked"]]
        for j, v in zip(ids, cfg["locked"].values()):
            q_ref[model.joints[j].idx_q] = v
        model = pin.buildReducedModel(model, ids, q_ref)
    data, fid = model.createData(), model.getFrameId(cfg["flange"])
    dz, yaw = cfg["tcp"]
    T_flange_tcp = np.eye(4)
    T_flange_tcp[:3, :3] = pin.rpy.rpyToMatrix(0, 0, yaw)
    T_flange_tcp[2, 3] = dz
    kp = {k: T_BASE_CAMERA[:3, :3] @ p + T_BASE_CAMERA[:3, 3] for k, p in dets[target].kpts3d.items()}
    cut = kp["P3"] + 0.5 * (kp["P4"] - kp["P3"])
    a = np.array([cut[0], cut[1], 0.0]) / np.linalg.norm(cut[:2])  # approach: horizontal, from the base
    x = (kp["P4"] - kp["P3"]) - ((kp["P4"] - kp["P3"]) @ a) * a
    x /= np.linalg.norm(x)
    T_tcp = np.eye(4)
    T_tcp[:3, :3] = np.stack([x, np.cross(a, x), a], 1)
    T_tcp[:3, 3] = cut
    T_pre = T_tcp.copy()
    T_pre[:3, 3] -= 0.10 * a
    q0 = np.array(cfg["q0"])
    q_pre = _ik(model, data, fid, T_pre @ np.linalg.inv(T_flange_tcp), q0.copy())
    q_cut = _ik(model, data, fid, T_tcp @ np.linalg.inv(T_flange_tcp), q_pre.copy())
    dt, qs = 0.02, [q0[None]]
    for qa, qb, dur in ((q0, q_pre, 1.6), (q_pre, q_cut, 0.6)):
        s = np.linspace(0, 1, int(round(dur / dt)) + 1)[1:]
        s = 10 * s**3 - 15 * s**4 + 6 * s**5  # min-jerk
        qs.append(qa + s[:, None] * (qb - qa))
    q = np.vstack(qs)
    t = np.arange(len(q)) * dt
    qd = np.gradient(q, dt, axis=0)
    cutter = [dict(name=f"cutter_blade_{s}", kind="box", T_base_prim=(T_flange_tcp @ np.array(_pose([0, y, -0.012]))).tolist(),
                   size=[0.012, 0.004, 0.04], part="cutter") for s, y in (("a", 0.015), ("b", -0.015))]
    r6 = lambda x: np.round(np.asarray(x, float), 6).tolist()  # noqa: E731
    return {
        "version": 1, "status": "ok", "reason": "planned (hand-made viewer fixture)", "robot": name,
        "urdf": cfg["urdf"], "srdf": cfg["srdf"], "joint_names": cfg["joints"], "locked_joints": cfg["locked"],
        "flange_frame": cfg["flange"], "T_flange_tcp": r6(T_flange_tcp), "tcp_geometry": cutter,
        "T_world_base": r6(T_WORLD_BASE), "T_base_camera": r6(T_BASE_CAMERA), "frame_dir": "frame_small",
        "q_start": r6(q0), "trajectory": {"dt": dt, "t": r6(t), "q": r6(q), "qd": r6(qd), "qdd": r6(np.gradient(qd, dt, axis=0))},
        "cut": {"point": r6(cut), "T_base_tcp": r6(T_tcp), "T_base_precut": r6(T_pre), "approach": r6(a)},
        "target": {"index": target, **bunch_to_json(dets[target])},
        "detections": [bunch_to_json(d) for d in dets],
        "obstacles": prims,
        "timings_ms": {"detect": 21.0, "scene": 3.0, "ik": 2.0, "plan": 14.0, "time": 4.0, "validate": 6.0, "total": 50.0},
    }


def main() -> None:
    prims, bunches = plant()
    write_frame(HERE / "frame_small", render(prims))
    dets = detections(bunches)
    for name in ROBOTS:
        plan = plan_json(name, prims, dets, target=0)
        (HERE / f"plan_{name}.json").write_text(json.dumps(plan, indent=None, separators=(",", ":")) + "\n")
        print(f"wrote plan_{name}.json ({len(plan['trajectory']['t'])} samples)")


if __name__ == "__main__":
    main()
