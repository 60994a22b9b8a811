"""`harvest view`: show a plan.json in meshcat, live or as one self-contained HTML file. A leaf:
nothing imports it, and it reads plan.json (and the frame folder it names), never the planner.

The scene is built once into a recorder; the HTML is written from it directly, and live mode
replays it into a meshcat server that this process owns and always stops.
"""

from __future__ import annotations

import contextlib
import sys
from pathlib import Path

import numpy as np

from harvest.errors import HarvestError
from harvest.io.frame import read_frame, write_atomic
from harvest.types import D435I, Frame, PlanStatus
from harvest.viewer.plan import PlanFile, read_plan
from harvest.viewer.recorder import Animation, MeshcatVisualizer, SceneRecorder, serve, static_html
from harvest.viewer.robot import ViewerRobot
from harvest.viewer.scene import (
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
    text_panel_object,
)

FOV_DEG = 75.0  # [deg] meshcat's default camera, vertical
HOLD_S = 0.7  # [s] the animation rests on the last pose before it loops
REPETITIONS = 10_000  # animation loops (meshcat plays nothing with 0)
LOOK_COLOR = 0x33CCFF  # the wrist camera's lines of sight in a look plan


# 8 parameters: the public entry point: one argument per `harvest view` option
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
    """Show a plan: robot, point cloud, detected skeletons, collision geometry, cut pose and the
    trajectory as an animation; without a trajectory, the robot at ``q_start`` and the reason.

    ``html``: write one self-contained HTML file there (``file.html#t=1.5`` freezes it at 1.5 s).
    ``live``: serve the scene with meshcat and print its URL; default: only when ``html`` is None.
    ``block``: serve until Ctrl-C or SIGTERM, then stop the server (else stop it at exit).
    ``frame_dir``: the frame folder for the point cloud; default: the plan's ``frame_dir``
    (relative to the working directory, else to the plan's folder; skipped with a note if absent).
    ``fps`` [1/s]: animation sampling; ``max_points``: point-cloud cap after a 4 mm voxel filter.
    Returns the URL when live, else the HTML path. Raises HarvestError on invalid input.
    """
    if not fps > 0 or max_points < 0:
        raise HarvestError(f"need fps > 0 and max_points >= 0, got fps={fps}, max_points={max_points}")
    plan = read_plan(plan_path)
    live = html is None if live is None else live
    scene = build_scene(plan, _frame(plan, frame_dir), fps=fps, max_points=max_points, text_panel=live)
    out = ""
    if html is not None:
        write_atomic(Path(html), static_html(scene, _title(plan), info_lines(plan)))
        out = str(html)
    if live:
        out = serve(scene, block=block, open_browser=open_browser)
    return out


def _find_frame(plan: PlanFile, frame_dir: str, prefix: str = "") -> Frame | None | bool:
    """The frame a plan names (absolute, or relative to the cwd or the plan's folder); a bad
    folder is a note and None; False when no such folder exists."""
    p = Path(frame_dir)
    for cand in [p] if p.is_absolute() else [p, plan.path.parent / p]:
        if cand.is_dir():
            try:
                return read_frame(cand, labels=False)
            except HarvestError as e:
                _note(f"{prefix}point cloud skipped: {e}")
                return None
    return False


def _other_frame(plan: PlanFile, frame_dir: str | None) -> Frame | None:
    """Another view's frame for its cloud and intrinsics; a missing or bad folder is a note."""
    found = _find_frame(plan, frame_dir, f"view {frame_dir}: ") if frame_dir is not None else None
    return found if isinstance(found, Frame) else None


def _frame(plan: PlanFile, frame_dir: str | Path | None) -> Frame | None:
    if frame_dir is not None:  # asked for explicitly: its errors are the user's to see
        return read_frame(frame_dir, labels=False)
    if plan.frame_dir is None:
        return None
    found = _find_frame(plan, plan.frame_dir)
    if found is False:
        _note(f"point cloud skipped: frame folder {plan.frame_dir!r} not found")
        return None
    return found if isinstance(found, Frame) else None


def _note(msg: str) -> None:
    print(f"harvest view: {msg}", file=sys.stderr)


def build_scene(plan: PlanFile, frame: Frame | None, *, fps: float = 30.0, max_points: int = 40_000,
                text_panel: bool = False) -> SceneRecorder:
    """The whole scene as recorded meshcat commands. Base-frame content lives under
    /meshcat/harvest, posed at T_world_base (less the view shift, see ``_set_view``)."""
    rec = SceneRecorder()
    vis = rec.visualizer()
    root = vis["harvest"]
    robot = ViewerRobot(plan.urdf, plan.joint_names, plan.locked_joints, plan.flange_frame, str(plan.path))
    viz = MeshcatVisualizer(robot.model, None, robot.vmodel)
    with contextlib.redirect_stdout(sys.stderr):  # keep stdout for the URL
        viz.initViewer(viewer=root)
        viz.loadViewerModel(rootNodeName="robot")
    names = [f"robot/visuals/{g.name}" for g in robot.vmodel.geometryObjects]
    T_geom, T_flange = robot.poses(plan.q_start)
    for name, T in zip(names, T_geom):
        root[name].set_transform(T)
    cutter = [m for p in plan.tcp_geometry for m in primitive_mesh(p.kind, p.size, p.T_base_prim)]
    if cutter:  # tcp_geometry poses are T_flange_prim: the node follows the flange
        root["robot/cutter"].set_object(mesh_object(merge(cutter), PART_COLORS["cutter"], 0.8))
        root["robot/cutter"].set_transform(T_flange)
    _draw_scene(root, plan, frame, max_points)
    focus = [T[:3, 3] for T in T_geom] + [plan.T_base_camera[:3, 3]]
    if plan.trajectory is not None:
        focus += _animate_trajectory(vis, root, robot, plan, names, bool(cutter), fps)
    _set_view(vis, root, plan, np.array(focus), text_panel)
    return rec


def _draw_scene(root, plan: PlanFile, frame: Frame | None, max_points: int) -> None:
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
    for i, (fd, T) in enumerate(plan.cameras[1:], start=1):  # the other views of a multi-view plan
        other = _other_frame(plan, fd)
        root[f"camera_{i}"].set_object(camera_frustum(T, other.camera if other is not None else D435I))
        if other is not None and max_points > 0:
            P, C = frame_cloud(other, T, max_points // 2)
            if len(P):
                root[f"cloud_{i}"].set_object(cloud_object(P, C))
    if plan.look_camera is not None:  # a look plan: where the wrist camera will look from, and at what
        T, cam = plan.look_camera
        root["look/camera"].set_object(camera_frustum(T, cam, 0.08))
        if plan.look_target is not None:
            p3, p4 = plan.look_target
            root["look/target"].set_object(lines_object(np.stack([np.stack([p3, p4]), np.stack([T[:3, 3], (p3 + p4) / 2])]),
                                                        LOOK_COLOR))
    if frame is not None and max_points > 0:
        P, C = frame_cloud(frame, plan.T_base_camera, max_points)
        if len(P):
            root["cloud"].set_object(cloud_object(P, C))


def _animate_trajectory(vis, root, robot: ViewerRobot, plan: PlanFile, names: list[str], cutter: bool,
                        fps: float) -> list[np.ndarray]:
    """Keyframes at ``fps`` (linear in q between trajectory samples), the TCP path as a line;
    returns the link origins it visits (for the view)."""
    tr = plan.trajectory
    assert tr is not None
    k = np.arange(int(np.ceil((tr.t[-1] - tr.t[0] + HOLD_S) * fps)) + 1)
    t = np.minimum(tr.t[0] + k / fps, tr.t[-1])
    qs = np.stack([np.interp(t, tr.t, tr.q[:, j]) for j in range(tr.q.shape[1])], 1)
    anim, tcp, visited = Animation(default_framerate=fps), [], []
    for i, q in enumerate(qs):
        T_geom, T_flange = robot.poses(q)
        tcp.append((T_flange @ plan.T_flange_tcp)[:3, 3])
        visited += [T[:3, 3] for T in T_geom]
        with anim.at_frame(root, i) as f:
            for name, T in zip(names, T_geom):
                _keyframe(f[name], T)
            if cutter:
                _keyframe(f["robot/cutter"], T_flange)
    path = np.array(tcp)
    if len(path) > 1:
        root["tcp_path"].set_object(lines_object(np.stack([path[:-1], path[1:]], 1), PATH_COLOR))
    vis.set_animation(anim, play=True, repetitions=REPETITIONS)
    return visited


def _keyframe(node, T: np.ndarray) -> None:
    """Animation tracks carry position + quaternion; a mesh scale goes in its own track."""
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


def _set_view(vis, root, plan: PlanFile, focus_base: np.ndarray, text_panel: bool) -> None:
    """Frame the robot and the plant, from the side and a little above; floor, background, label."""
    plant = [p.T_base_prim[:3, 3] for p in plan.obstacles if p.plant == 0 and p.part != "background"]
    plant += [plan.cut.point] if plan.cut is not None else []
    pts = np.vstack([focus_base, *plant]) if plant else focus_base
    R, p = plan.T_world_base[:3, :3], plan.T_world_base[:3, 3]
    pts_world = pts @ R.T + p
    toward = R @ (np.mean(plant, 0) if plant else np.array([1.0, 0, 0]))  # base origin -> plant
    target, eye = default_view(pts_world, toward, FOV_DEG)
    # meshcat's orbit controls turn about three.js' origin and its camera rig cannot aim anywhere
    # else consistently, so the view target is made the origin by shifting the scene instead.
    shift = _translation(-target)
    root.set_transform(shift @ plan.T_world_base)
    vis["/Axes"].set_transform(shift)
    # meshcat's 20 m grid of long lines loses every line that crosses the camera plane in software
    # renderers (headless Chromium); a local floor grid (world z = 0) of short segments does not.
    vis["/Grid"].set_property("visible", False)
    vis["floor"].set_object(lines_object(floor_grid(pts_world), 0x8A8F99))
    vis["floor"].set_transform(shift)
    vis["/Background"].set_property("top_color", [0.30, 0.33, 0.38])  # RGB in [0, 1]
    vis["/Background"].set_property("bottom_color", [0.09, 0.10, 0.12])
    off = eye - target  # the camera sits in a y-up frame under /Cameras/default/rotated
    vis["/Cameras/default/rotated/<object>"].set_property("position", [off[0], off[2], -off[1]])
    if text_panel:  # live pages have no HTML overlay: a label above the scene, facing the camera
        lines = info_lines(plan)
        z = np.array([off[0], off[1], 0.0]) / max(np.linalg.norm(off[:2]), 1e-9)
        T = np.eye(4)
        T[:3, :3] = np.stack([np.cross([0, 0, 1.0], z), [0, 0, 1.0], z], 1)
        T[2, 3] = pts_world[:, 2].max() + 0.15 - target[2]
        vis["info"].set_object(text_panel_object(lines, width=0.8))
        vis["info"].set_transform(T)


def _title(plan: PlanFile) -> str:
    return f"harvest plan: {plan.robot or Path(plan.urdf).stem}, {plan.status.value}"


def info_lines(plan: PlanFile) -> list[str]:
    """What the overlay (HTML) or the label (live) says about the plan."""
    lines = [f"{plan.path.name}: {plan.robot or Path(plan.urdf).stem}, status {plan.status.value}"]
    if plan.reason:
        lines.append(plan.reason)
    if plan.trajectory is not None:
        tr = plan.trajectory
        lines.append(f"trajectory {tr.duration:.2f} s, {len(tr.t)} samples (animated)")
        if plan.status is not PlanStatus.OK:
            lines.append("the plan is not ok: its trajectory is shown anyway")
    else:
        lines.append("no trajectory: the robot is shown at q_start")
    if plan.timings_ms:
        lines.append("timings [ms]: " + ", ".join(f"{k} {v:.0f}" for k, v in plan.timings_ms.items()))
    return lines
