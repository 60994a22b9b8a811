"""`harvest view`: show a plan.json in meshcat, live or as one self-contained HTML file. A leaf.

The scene is built once into a recorder that keeps meshcat's scene tree the way meshcat's
server does; the HTML is written from it directly (no server), and live mode replays it into a
meshcat server subprocess that this process owns and always stops (Ctrl-C, SIGTERM, or, on
Linux, this process dying: the server gets SIGKILL through PR_SET_PDEATHSIG).
"""

from __future__ import annotations

import base64
import contextlib
import ctypes
import html as html_lib
import importlib.metadata
import os
import select
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import meshcat
import meshcat.geometry as mg
import numpy as np
import pinocchio as pin
import umsgpack
from meshcat.animation import Animation
from meshcat.servers.tree import SceneTree, find_node, walk
from pinocchio.visualize import MeshcatVisualizer

from harvest.config import PROJECT_ROOT
from harvest.errors import HarvestError
from harvest.io import read_frame
from harvest.types import D435I, PlanStatus
from harvest.viewer_plan import PlanFile, read_plan
from harvest.viewer_scene import (
    OTHER_COLOR,
    PART_COLORS,
    PATH_COLOR,
    TARGET_COLOR,
    camera_frustum,
    cloud_object,
    cut_objects,
    default_view,
    floor_grid,
    frame_cloud,
    lines_object,
    merge,
    mesh_object,
    obstacle_groups,
    primitive_mesh,
    skeleton_meshes,
    text_png,
)

FOV_DEG = 75.0  # meshcat's default camera
HOLD_S = 0.7  # [s] the animation rests on the last pose before looping
_MAINJS = Path(meshcat.__file__).parent / "viewer" / "dist" / "main.min.js"


def view_plan(
    plan_path: str | Path,
    html: str | Path | None = None,
    live: bool | None = None,
    frame_dir: str | Path | None = None,
    *,
    block: bool = True,
    open_browser: bool = False,
    fps: float = 30.0,
    max_points: int = 40_000,
) -> str:
    """Show ``plan_path``: robot, point cloud, detected skeletons, collision geometry, cut pose and
    the trajectory as an animation (or the robot at ``q_start`` and the reason, without one).

    ``html``: write a self-contained HTML file there (open ``file.html#t=1.5`` to freeze at 1.5 s).
    ``live``: serve it with meshcat and print the URL; default: only when ``html`` is None. With
    ``block`` it serves until Ctrl-C / SIGTERM and then stops the server.
    ``frame_dir``: the frame folder for the point cloud; default: the plan's ``frame_dir``
    (resolved against the working directory, then the plan's folder; skipped with a note if absent).
    Returns the URL when live, else the HTML path. Raises HarvestError on invalid input.
    """
    plan = read_plan(plan_path)
    live = html is None if live is None else live
    scene = _build(plan, _cloud_frame(plan, frame_dir), fps, max_points, text_panel=live)
    out = ""
    if html is not None:
        path = Path(html)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(scene.html(_title(plan), _info_lines(plan)), encoding="utf-8")
        out = str(path)
    if live:
        out = _serve(scene, block=block, open_browser=open_browser)
    return out


# ---------------------------------------------------------------------------------------------
# the recorded scene


class _Recorder:
    """Stands in for meshcat's ViewerWindow: keeps the scene tree as meshcat's server does."""

    def __init__(self) -> None:
        self.tree = SceneTree()
        self.animation: tuple[str, str, bytes] | None = None

    def send(self, command) -> None:
        data = command.lower()
        cmd = (data["type"], data["path"], umsgpack.packb(data))
        node = find_node(self.tree, [p for p in data["path"].split("/") if p])
        if cmd[0] == "set_object":
            node.object, node.properties = cmd, []
        elif cmd[0] == "set_transform":
            node.transform = cmd
        elif cmd[0] == "set_property":
            node.properties.append(cmd)
        elif cmd[0] == "set_animation":
            self.animation = cmd
        else:
            raise ValueError(f"unsupported meshcat command {cmd[0]}")

    def commands(self) -> Iterator[tuple[str, str, bytes]]:
        """Objects before their properties and transforms; the animation last (it needs its targets)."""
        for node in walk(self.tree):
            if node.object is not None:
                yield node.object
            yield from node.properties
            if node.transform is not None:
                yield node.transform
        if self.animation is not None:
            yield self.animation

    def html(self, title: str, info: list[str]) -> str:
        cmds = ",\n".join(f'"{base64.b64encode(c[2]).decode()}"' for c in self.commands())
        info_html = "<br>".join(html_lib.escape(s) for s in info)
        return _HTML.format(title=html_lib.escape(title), info=info_html, mainjs=_MAINJS.read_text(), commands=cmds)


_HTML = """<!DOCTYPE html>
<html>
<head><meta charset="utf-8"><title>{title}</title>
<style>
body {{ margin: 0; }}
#meshcat-pane {{ width: 100vw; height: 100vh; overflow: hidden; }}
#harvest-info {{ position: absolute; left: 10px; top: 8px; padding: 6px 10px; color: #fff;
  font: 13px/1.4 sans-serif; background: rgba(20, 20, 30, 0.65); border-radius: 4px; pointer-events: none; }}
</style></head>
<body>
<div id="meshcat-pane"></div>
<div id="harvest-info">{info}</div>
<script>{mainjs}</script>
<script>
var viewer = new MeshCat.Viewer(document.getElementById("meshcat-pane"));
var commands = [
{commands}
];
for (var i = 0; i < commands.length; i++) {{
  var s = atob(commands[i]), a = new Uint8Array(s.length);
  for (var j = 0; j < s.length; j++) a[j] = s.charCodeAt(j);
  viewer.handle_command_bytearray(a);
}}
var m = /[#&]t=([0-9.]+)/.exec(location.hash);  // file.html#t=1.5 freezes the animation at 1.5 s
if (m && viewer.animator.actions.length) {{ viewer.animator.pause(); viewer.animator.seek(parseFloat(m[1])); }}
</script>
</body>
</html>
"""


# ---------------------------------------------------------------------------------------------
# the robot


def _erd_share() -> Path:
    return Path(str(importlib.metadata.distribution("example-robot-data").locate_file(""))) / "cmeel.prefix" / "share"


def _urdf_path(plan: PlanFile) -> Path:
    tried = [Path(plan.urdf)] if Path(plan.urdf).is_absolute() else [
        _erd_share() / "example-robot-data" / "robots" / plan.urdf, PROJECT_ROOT / plan.urdf]
    for p in tried:
        if p.is_file():
            return p
    raise HarvestError(f"URDF {plan.urdf!r} not found (looked for {', '.join(map(str, tried))})",
                       source=str(plan.path), field="urdf")


class _Robot:
    """The plan's URDF with its locked joints fixed; ``q`` in the plan's joint_names order."""

    def __init__(self, plan: PlanFile):
        src = str(plan.path)
        urdf = _urdf_path(plan)
        package_dirs = [str(_erd_share()), str(urdf.parent), str(PROJECT_ROOT)]
        try:
            model = pin.buildModelFromUrdf(str(urdf))
            vmodel = pin.buildGeomFromUrdf(model, str(urdf), pin.GeometryType.VISUAL, package_dirs=package_dirs)
        except (RuntimeError, ValueError) as e:
            raise HarvestError(f"cannot load {urdf}: {e}", source=src, field="urdf") from None
        valid = [model.names[i] for i in range(1, model.njoints)]
        q_ref = pin.neutral(model)
        lock_ids = []
        for name, value in plan.locked_joints.items():
            if not model.existJointName(name):
                raise HarvestError(f"unknown joint {name!r} (URDF joints: {', '.join(valid)})", source=src,
                                   field="locked_joints")
            jid = model.getJointId(name)
            q_ref[model.joints[jid].idx_q] = value
            lock_ids.append(jid)
        if lock_ids:
            model, vmodel = pin.buildReducedModel(model, vmodel, lock_ids, q_ref)
        self.model, self.vmodel = model, vmodel
        self.slots = []
        for i, name in enumerate(plan.joint_names):
            if not model.existJointName(name):
                raise HarvestError(f"{name!r} is not a movable joint of {urdf.name} (valid: {', '.join(valid)})",
                                   source=src, field=f"joint_names[{i}]")
            j = model.joints[model.getJointId(name)]
            self.slots.append((j.idx_q, j.nq))
        free = sorted(set(model.names[i] for i in range(1, model.njoints)) - set(plan.joint_names))
        if free:
            raise HarvestError(f"URDF joints {free} are neither planned nor in locked_joints", source=src,
                               field="joint_names")
        if not model.existFrame(plan.flange_frame):
            names = [f.name for f in model.frames]
            raise HarvestError(f"no frame {plan.flange_frame!r} in {urdf.name} (frames: {', '.join(names)})",
                               source=src, field="flange_frame")
        self.flange = model.getFrameId(plan.flange_frame)
        self.data, self.vdata = model.createData(), pin.GeometryData(vmodel)

    def q(self, q_plan: np.ndarray) -> np.ndarray:
        q = pin.neutral(self.model)
        for (iq, nq), v in zip(self.slots, q_plan):
            q[iq : iq + nq] = [np.cos(v), np.sin(v)] if nq == 2 else v  # continuous joints are (cos, sin)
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


# ---------------------------------------------------------------------------------------------
# building the scene


def _cloud_frame(plan: PlanFile, frame_dir: str | Path | None):
    if frame_dir is not None:  # asked for explicitly: errors are the user's to see
        return read_frame(frame_dir, labels=False)
    if plan.frame_dir is None:
        return None
    p = Path(plan.frame_dir)
    for cand in [p] if p.is_absolute() else [p, plan.path.parent / p]:
        if cand.is_dir():
            try:
                return read_frame(cand, labels=False)
            except HarvestError as e:
                _note(f"point cloud skipped: {e}")
                return None
    _note(f"point cloud skipped: frame folder {plan.frame_dir!r} not found")
    return None


def _note(msg: str) -> None:
    print(f"harvest view: {msg}", file=sys.stderr)


def _samples(plan: PlanFile, fps: float) -> np.ndarray:
    """(K, n) joint positions at ``fps`` over the trajectory, then held for HOLD_S."""
    tr = plan.trajectory
    assert tr is not None
    k = np.arange(int(np.ceil((tr.duration + HOLD_S) * fps)) + 1)
    t = np.minimum(k / fps, tr.t[-1])
    return np.stack([np.interp(t, tr.t, tr.q[:, j]) for j in range(tr.q.shape[1])], 1)


def _build(plan: PlanFile, frame, fps: float, max_points: int, text_panel: bool) -> _Recorder:
    rec = _Recorder()
    vis = meshcat.Visualizer(window=rec)
    root = vis["harvest"]
    robot = _Robot(plan)
    viz = MeshcatVisualizer(robot.model, None, robot.vmodel)
    with contextlib.redirect_stdout(sys.stderr):  # pinocchio prints nothing useful on stdout here
        viz.initViewer(viewer=root)
        viz.loadViewerModel(rootNodeName="robot")
    names = [f"robot/visuals/{g.name}" for g in robot.vmodel.geometryObjects]
    T_geom, T_flange = robot.poses(plan.q_start)
    for name, T in zip(names, T_geom):
        root[name].set_transform(T)
    cutter = [m for p in plan.tcp_geometry for m in primitive_mesh(p.kind, p.size, p.T_base_prim)]
    if cutter:
        root["robot/cutter"].set_object(mesh_object(merge(cutter), PART_COLORS["cutter"], 0.8))
        root["robot/cutter"].set_transform(T_flange)
    for part, mesh in obstacle_groups(plan.obstacles).items():
        root[f"obstacles/{part}"].set_object(mesh_object(mesh, PART_COLORS.get(part, 0x999999), 0.35))
    for i, det in enumerate(plan.detections):
        is_target = i == plan.target_index
        bones, fruits = skeleton_meshes(det, plan.T_base_camera)
        node = root[f"detections/{'target' if is_target else f'bunch_{i}'}"]
        color = TARGET_COLOR if is_target else OTHER_COLOR
        if bones is not None:
            node["skeleton"].set_object(mesh_object(bones, color))
        if fruits is not None:
            node["fruits"].set_object(mesh_object(fruits, color, 0.9, wireframe=True))
    if plan.cut is not None:
        ball, frames = cut_objects(plan.cut)
        root["cut/point"].set_object(ball)
        root["cut/frames"].set_object(frames)
    root["camera"].set_object(camera_frustum(plan.T_base_camera, frame.camera if frame is not None else D435I))
    if frame is not None:
        P, C = frame_cloud(frame, plan.T_base_camera, max_points)
        if len(P):
            root["cloud"].set_object(cloud_object(P, C))
    focus = [T[:3, 3] for T in T_geom] + [plan.T_base_camera[:3, 3]]
    if plan.trajectory is not None:
        qs = _samples(plan, fps)
        anim = Animation(default_framerate=fps)
        tcp = []
        for k, q in enumerate(qs):
            T_geom, T_flange = robot.poses(q)
            tcp.append((T_flange @ plan.T_flange_tcp)[:3, 3])
            with anim.at_frame(root, k) as f:
                for name, T in zip(names, T_geom):
                    _animate(f[name], T)
                if cutter:
                    _animate(f["robot/cutter"], T_flange)
            focus += [T[:3, 3] for T in T_geom]
        path = np.array(tcp)
        root["tcp_path"].set_object(lines_object(np.stack([path[:-1], path[1:]], 1), PATH_COLOR))
        vis.set_animation(anim, play=True, repetitions=10_000)
    plant = [p.T_base_prim[:3, 3] for p in plan.obstacles if p.plant == 0 and p.part != "background"]
    plant += [plan.cut.point] if plan.cut is not None else []
    focus_base = np.array(focus + plant)
    focus_world = focus_base @ plan.T_world_base[:3, :3].T + plan.T_world_base[:3, 3]
    toward = np.mean(plant, 0) if plant else np.array([1.0, 0, 0])  # base origin -> plant
    target, eye = default_view(focus_world, plan.T_world_base[:3, :3] @ toward, FOV_DEG)
    # meshcat's orbit controls turn about the origin of three.js' world (its camera rig cannot aim
    # elsewhere consistently), so the view target is made the origin by shifting the scene instead.
    shift = _translation(-target)
    root.set_transform(shift @ plan.T_world_base)
    vis["/Axes"].set_transform(shift)
    # meshcat's 20 m grid of long lines loses every line that crosses the camera plane in
    # software renderers (headless Chromium); a local floor grid of short segments does not.
    vis["/Grid"].set_property("visible", False)
    vis["floor"].set_object(lines_object(floor_grid(focus_world), 0x8A8F99))
    vis["floor"].set_transform(shift)
    vis["/Background"].set_property("top_color", [0.30, 0.33, 0.38])  # [0, 1] RGB
    vis["/Background"].set_property("bottom_color", [0.09, 0.10, 0.12])
    off = eye - target  # the camera sits in a y-up frame under /Cameras/default/rotated
    vis["/Cameras/default/rotated/<object>"].set_property("position", [off[0], off[2], -off[1]])
    if text_panel:
        _add_text_panel(vis, _info_lines(plan), target, eye, focus_world)
    return rec


def _animate(node, T: np.ndarray) -> None:
    scale = np.linalg.norm(T[:3, :3], axis=0)
    R = T.copy()
    R[:3, :3] /= scale[None, :]
    node.set_transform(R)
    if not np.allclose(scale, 1.0):
        node.set_property("scale", "vector3", scale.tolist())


def _translation(p: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = p
    return T


def _add_text_panel(vis, lines: list[str], target: np.ndarray, eye: np.ndarray, pts: np.ndarray) -> None:
    png = text_png(lines)
    tex = mg.ImageTexture(mg.PngImage(png))
    width = 0.8  # [m]
    aspect = 1024 / (16 + 38 * len(lines))
    z = eye - target
    z[2] = 0
    z /= np.linalg.norm(z)
    y = np.array([0, 0, 1.0])
    T = np.eye(4)
    T[:3, :3] = np.stack([np.cross(y, z), y, z], 1)
    T[:3, 3] = [0.0, 0.0, pts[:, 2].max() + 0.15 - target[2]]  # the scene is shifted by -target
    vis["info"].set_object(mg.Box([width, width / aspect, 0.001]), mg.MeshBasicMaterial(map=tex))
    vis["info"].set_transform(T)


def _title(plan: PlanFile) -> str:
    return f"harvest plan: {plan.robot or Path(plan.urdf).stem}, {plan.status.value}"


def _info_lines(plan: PlanFile) -> list[str]:
    lines = [f"{plan.path.name}: {plan.robot or Path(plan.urdf).stem}, status {plan.status.value}"]
    if plan.reason:
        lines.append(plan.reason)
    if plan.trajectory is not None:
        tr = plan.trajectory
        lines.append(f"trajectory {tr.duration:.2f} s, {len(tr.t)} samples (animated)")
    else:
        lines.append("no trajectory: robot shown at q_start")
    if plan.status is not PlanStatus.OK and plan.trajectory is not None:
        lines.append("(trajectory present but the plan is not ok)")
    if plan.timings_ms:
        lines.append("timings [ms]: " + ", ".join(f"{k} {v:.0f}" for k, v in plan.timings_ms.items()))
    return lines


# ---------------------------------------------------------------------------------------------
# live mode


def _pdeathsig() -> None:  # runs in the child before exec: die with the parent
    with contextlib.suppress(Exception):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG


def _start_server(timeout: float = 30.0) -> tuple[subprocess.Popen, str, str]:
    proc = subprocess.Popen(
        [sys.executable, "-u", "-m", "meshcat.servers.zmqserver"],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, start_new_session=True,
        preexec_fn=_pdeathsig if sys.platform.startswith("linux") else None,
    )
    assert proc.stdout is not None
    buf, deadline, urls = b"", time.monotonic() + timeout, {}
    while "web_url" not in urls:
        if proc.poll() is not None or time.monotonic() > deadline:
            _stop(proc)
            raise HarvestError(f"the meshcat server did not start (exit code {proc.returncode})")
        if select.select([proc.stdout], [], [], 0.2)[0]:
            chunk = os.read(proc.stdout.fileno(), 4096)
            buf += chunk
            for line in buf.decode(errors="replace").splitlines():
                key, _, value = line.strip().partition("=")
                if key in ("zmq_url", "web_url") and value:
                    urls[key] = value
    return proc, urls["zmq_url"], urls["web_url"]


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.kill()
    proc.wait()


def _serve(scene: _Recorder, block: bool, open_browser: bool) -> str:
    import zmq

    proc, zmq_url, web_url = _start_server()
    try:
        sock = zmq.Context.instance().socket(zmq.REQ)
        sock.connect(zmq_url)
        for kind, path, data in scene.commands():
            sock.send_multipart([kind.encode(), path.encode(), data])
            sock.recv()
        sock.close(linger=0)
        print(f"harvest view: meshcat at {web_url}" + ("  (Ctrl-C to stop)" if block else ""), flush=True)
        if open_browser:
            import webbrowser

            webbrowser.open(web_url, new=2)
        if not block:
            import atexit

            atexit.register(_stop, proc)
            return web_url
        old = signal.signal(signal.SIGTERM, _raise_interrupt)
        try:
            while proc.poll() is None:
                time.sleep(0.5)
            raise HarvestError(f"the meshcat server exited (code {proc.returncode})")
        except KeyboardInterrupt:
            pass
        finally:
            signal.signal(signal.SIGTERM, old)
    except BaseException:
        _stop(proc)
        raise
    _stop(proc)
    return web_url


def _raise_interrupt(signum, frame) -> None:
    raise KeyboardInterrupt
