"""harvest view: the recorded scene, the self-contained HTML (rendered in headless Chromium) and
the live meshcat server's life cycle. Fixtures: tests/data/plan_{ur5,panda}.json + frame_small/
(tests/data/make_viewer_fixtures.py writes them)."""

from __future__ import annotations

import base64
import contextlib
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from html.parser import HTMLParser
from pathlib import Path

import coal
import numpy as np
import pytest
import umsgpack
from PIL import Image

from harvest.errors import HarvestError
from harvest.io.frame import read_frame
from harvest.viewer.plan import read_plan
from harvest.viewer.robot import ViewerRobot
from harvest.viewer.view import HOLD_S, view_plan

DATA = Path(__file__).resolve().parent / "data"
ROOT = Path(__file__).resolve().parent.parent
PLANS = {"ur5": DATA / "plan_ur5.json", "panda": DATA / "plan_panda.json"}
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
W, H = 1024, 768


def commands(html: str) -> list[dict]:
    """The meshcat commands inlined in a page written by view_plan."""
    body = html[html.index("var commands = [") : html.index("];", html.index("var commands = ["))]
    return [umsgpack.unpackb(base64.b64decode(s)) for s in re.findall(r'"([A-Za-z0-9+/=]+)"', body)]


def by_path(cmds: list[dict], kind: str) -> dict[str, dict]:
    return {c["path"]: c for c in cmds if c["type"] == kind}


def matrix(cmd: dict) -> np.ndarray:
    return np.array(cmd["matrix"], dtype=float).reshape(4, 4).T  # meshcat sends column-major


def quat_matrix(q: list[float]) -> np.ndarray:
    x, y, z, w = q  # three.js order
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def write_plan(tmp_path: Path, robot: str = "ur5", **changes) -> Path:
    data = json.loads(PLANS[robot].read_text())
    data["frame_dir"] = str(DATA / "frame_small")
    for k, v in changes.items():
        if v is KeyError:
            del data[k]
        else:
            data[k] = v
    p = tmp_path / f"plan_{robot}.json"
    p.write_text(json.dumps(data))
    return p


@pytest.fixture(scope="module")
def pages(tmp_path_factory) -> dict[str, tuple[Path, str, list[dict]]]:
    out = {}
    for robot in PLANS:
        tmp = tmp_path_factory.mktemp(robot)
        html = tmp / "view.html"
        assert view_plan(write_plan(tmp, robot), html=html) == str(html)
        text = html.read_text()
        out[robot] = (html, text, commands(text))
    return out


# ---------------------------------------------------------------------------------------------
# the scene


@pytest.mark.parametrize("robot", list(PLANS))
def test_scene_has_every_layer(pages, robot):
    _, text, cmds = pages[robot]
    objects = by_path(cmds, "set_object")
    plan = read_plan(PLANS[robot])
    rob = ViewerRobot(plan.urdf, plan.joint_names, plan.locked_joints, plan.flange_frame, "test")
    for g in rob.vmodel.geometryObjects:
        assert f"/meshcat/harvest/robot/visuals/{g.name}" in objects, g.name
    if robot == "panda":  # locked fingers are still drawn
        assert any("finger" in g.name for g in rob.vmodel.geometryObjects)
    parts = {p.part for p in plan.obstacles}
    assert {f"/meshcat/harvest/obstacles/{p}" for p in parts} <= set(objects)
    for layer in ("detections/target/skeleton", "detections/target/fruits", "detections/bunch_1/skeleton",
                  "cut/point", "cut/frames", "camera", "cloud", "tcp_path", "robot/cutter"):
        assert f"/meshcat/harvest/{layer}" in objects, layer
    anims = [c for c in cmds if c["type"] == "set_animation"]
    assert len(anims) == 1 and anims[0]["options"]["play"] and anims[0]["options"]["repetitions"] >= 1
    assert cmds[-1]["type"] == "set_animation"  # after its targets exist
    assert "status ok" in text and plan.reason in text


@pytest.mark.parametrize("robot", list(PLANS))
def test_animation_follows_forward_kinematics(pages, robot):
    """Keyframes at 30 fps; the cutter (on the flange) ends where the plan's cut pose puts it."""
    _, _, cmds = pages[robot]
    plan = read_plan(PLANS[robot])
    anim = next(c for c in cmds if c["type"] == "set_animation")["animations"]
    clips = {a["path"]: a["clip"] for a in anim}
    n_frames = int(np.ceil((plan.trajectory.duration + HOLD_S) * 30)) + 1
    for clip in clips.values():
        assert clip["fps"] == 30
        for track in clip["tracks"]:
            assert [k["time"] for k in track["keys"]] == list(range(n_frames))
    tracks = {t["name"]: t["keys"] for t in clips["/meshcat/harvest/robot/cutter"]["tracks"]}
    k_end = int(round(plan.trajectory.duration * 30))
    T = np.eye(4)
    T[:3, :3] = quat_matrix(tracks[".quaternion"][k_end]["value"])
    T[:3, 3] = tracks[".position"][k_end]["value"]
    np.testing.assert_allclose(T @ plan.T_flange_tcp, plan.cut.T_base_tcp, atol=2e-4)
    T[:3, :3] = quat_matrix(tracks[".quaternion"][0]["value"])
    T[:3, 3] = tracks[".position"][0]["value"]
    assert np.linalg.norm(T[:3, 3] - plan.cut.T_base_tcp[:3, 3]) > 0.1  # it does move
    root = matrix(by_path(cmds, "set_transform")["/meshcat/harvest"])
    np.testing.assert_allclose(root[:3, :3], plan.T_world_base[:3, :3], atol=1e-12)


def test_point_cloud_is_the_deprojected_frame(tmp_path):
    """Every cloud point is a frame pixel deprojected along its ray and moved by T_base_camera."""
    html = tmp_path / "v.html"
    view_plan(write_plan(tmp_path), html=html, max_points=500)
    cloud = by_path(commands(html.read_text()), "set_object")["/meshcat/harvest/cloud"]["object"]
    attrs = cloud["geometries"][0]["data"]["attributes"]
    P = np.frombuffer(attrs["position"]["array"].data, np.float32).reshape(-1, 3)
    C = np.frombuffer(attrs["color"]["array"].data, np.float32).reshape(-1, 3)
    assert len(P) == 500
    frame, plan = read_frame(DATA / "frame_small"), read_plan(PLANS["ur5"])
    Tcb = np.linalg.inv(plan.T_base_camera)
    pc = P @ Tcb[:3, :3].T + Tcb[:3, 3]
    uv = frame.camera.project(pc) - 0.5  # pixel centres
    u, v = np.round(uv).astype(int).T
    np.testing.assert_allclose(uv, np.stack([u, v], 1), atol=1e-3)
    np.testing.assert_allclose(pc[:, 2], frame.depth[v, u], atol=1e-5)
    np.testing.assert_allclose(C, frame.rgb[v, u] / 255.0, atol=1e-6)


def test_failed_plan_shows_robot_at_start_and_reason(tmp_path):
    reason = "no IK solution for the pre-cut pose (closest 4.2 cm)"
    p = write_plan(tmp_path, status="ik_failed", reason=reason, trajectory=None, cut=None, target=None)
    html = tmp_path / "v.html"
    view_plan(p, html=html)
    text = html.read_text()
    cmds = commands(text)
    assert not [c for c in cmds if c["type"] == "set_animation"]
    assert reason in text and "ik_failed" in text and "q_start" in text
    plan = read_plan(p)
    rob = ViewerRobot(plan.urdf, plan.joint_names, plan.locked_joints, plan.flange_frame, "test")
    T_geom, _ = rob.poses(plan.q_start)
    tf = by_path(cmds, "set_transform")
    for g, T in zip(rob.vmodel.geometryObjects, T_geom):
        np.testing.assert_allclose(matrix(tf[f"/meshcat/harvest/robot/visuals/{g.name}"]), T, atol=1e-6)
    assert "/meshcat/harvest/cut/point" not in by_path(cmds, "set_object")


def test_missing_frame_dir_is_a_note_not_an_error(tmp_path, capsys):
    html = tmp_path / "v.html"
    view_plan(write_plan(tmp_path, frame_dir="no/such/frame"), html=html)
    assert "point cloud skipped" in capsys.readouterr().err
    objects = by_path(commands(html.read_text()), "set_object")
    assert "/meshcat/harvest/cloud" not in objects and "/meshcat/harvest/camera" in objects
    with pytest.raises(HarvestError, match="not a frame folder"):  # asked for explicitly: an error
        view_plan(write_plan(tmp_path), html=html, frame_dir=tmp_path / "nope")


@pytest.mark.parametrize(
    "changes, field",
    [
        ({"status": "great"}, "status"),
        ({"joint_names": KeyError}, "joint_names"),
        ({"q_start": [0.0, 1.0]}, "q_start"),
        ({"T_world_base": [[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]}, "T_world_base"),
        ({"trajectory": {"dt": 0.01, "t": [0.0, 0.0], "q": [[0] * 6] * 2, "qd": [[0] * 6] * 2, "qdd": [[0] * 6] * 2}},
         "trajectory.t"),
        ({"obstacles": [{"kind": "torus", "size": [1], "T_base_prim": np.eye(4).tolist()}]}, "obstacles[0].kind"),
        ({"obstacles": [{"kind": "sphere", "size": [0.1], "T_base_prim": np.eye(4).tolist(), "bunch": "x"}]},
         "obstacles[0].bunch"),
        ({"obstacles": [{"kind": "sphere", "size": [0.1], "T_base_prim": np.eye(4).tolist(), "plant": 1.5}]},
         "obstacles[0].plant"),
        ({"version": 7}, "version"),
        ({"urdf": "nope/robot.urdf"}, "urdf"),
        ({"locked_joints": {"no_such_joint": 0.0}}, "locked_joints"),
        ({"joint_names": ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint",
                          "wrist_2_joint", "bogus"]}, "joint_names[5]"),
        ({"joint_names": ["shoulder_pan_joint"] * 6}, "joint_names[1]"),
        ({"joint_names": ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint",
                          "wrist_2_joint"], "q_start": [0.0] * 5, "trajectory": None}, "joint_names"),
        ({"flange_frame": "no_frame"}, "flange_frame"),
        ({"target": {"index": 9}}, "target.index"),
    ],
)
def test_invalid_plan_names_the_field(tmp_path, changes, field):
    with pytest.raises(HarvestError) as e:
        view_plan(write_plan(tmp_path, **changes), html=tmp_path / "v.html")
    assert f"field '{field}'" in str(e.value) and "plan_ur5.json" in str(e.value)


def test_cli_bad_bunch_value_is_invalid_input(tmp_path):
    # one primitive parser for scene.json and plan.json: a bad 'bunch' is invalid input (exit 2)
    bad = [{"kind": "sphere", "size": [0.1], "T_base_prim": np.eye(4).tolist(), "bunch": "x"}]
    plan = write_plan(tmp_path, obstacles=bad)
    r = subprocess.run([sys.executable, "-m", "harvest.cli", "view", str(plan), "--html", str(tmp_path / "v.html")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr
    assert "obstacles[0].bunch" in r.stderr and "Traceback" not in r.stderr


def test_not_json_is_a_harvest_error(tmp_path):
    p = tmp_path / "plan.json"
    p.write_text("{not json")
    with pytest.raises(HarvestError, match="invalid JSON"):
        view_plan(p, html=tmp_path / "v.html")


# ---------------------------------------------------------------------------------------------
# the HTML in a browser


class _Refs(HTMLParser):
    def __init__(self):
        super().__init__()
        self.refs: list[str] = []

    def handle_starttag(self, tag, attrs):
        self.refs += [f"<{tag} {k}={v}>" for k, v in attrs if k in ("src", "href", "data", "srcset", "poster")]
        if tag in ("link", "iframe", "object", "embed"):
            self.refs.append(f"<{tag}>")


@pytest.mark.parametrize("robot", list(PLANS))
def test_html_is_self_contained(pages, robot):
    _, text, _ = pages[robot]
    parser = _Refs()
    parser.feed(text)
    assert parser.refs == []
    assert not re.search(r"""(?:fetch|import|importScripts)\(\s*["'](?:https?:)?//""", text)
    assert len(text) < 25e6  # meshes dominate: ~11 MB UR5, ~16 MB Panda


def screenshot(html: Path, png: Path, t: float) -> np.ndarray:
    """Render ``html`` frozen at ``t`` [s], offline (every host name fails to resolve)."""
    with tempfile.TemporaryDirectory() as profile:
        r = subprocess.run(
            [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader",
             "--disable-background-networking", "--disable-component-update", "--disable-sync", "--no-first-run",
             "--host-resolver-rules=MAP * ~NOTFOUND", f"--user-data-dir={profile}", f"--screenshot={png}",
             f"--window-size={W},{H}", "--virtual-time-budget=1000", f"{html.as_uri()}#t={t}"],
            capture_output=True, text=True, timeout=120)
    assert png.exists(), r.stderr[-2000:]
    return np.asarray(Image.open(png).convert("RGB")).astype(int)


def project(cmds: list[dict], plan, p_base: np.ndarray) -> np.ndarray:
    """Pixels (N, 2) of base-frame points in the page's default view (meshcat camera: 75 deg
    vertical fov, looking at the origin of the shifted scene, z up)."""
    M = matrix(by_path(cmds, "set_transform")["/meshcat/harvest"])  # shift @ T_world_base
    a, b, c = by_path(cmds, "set_property")["/Cameras/default/rotated/<object>"]["value"]
    eye = np.array([a, -c, b])  # the camera's y-up frame -> world
    f = -eye / np.linalg.norm(eye)
    r = np.cross(f, [0, 0, 1.0])
    r /= np.linalg.norm(r)
    u = np.cross(r, f)
    d = (p_base @ M[:3, :3].T + M[:3, 3]) - eye
    x, y, z = d @ r, d @ u, d @ f
    th = np.tan(np.radians(75.0) / 2)
    return np.stack([(x / (z * th * W / H) + 1) / 2 * W, (1 - y / (z * th)) / 2 * H], 1)


def robot_pixels(img: np.ndarray) -> np.ndarray:
    """Light grey/white (UR5 links, Panda shells) or UR5 joint-cap blue: neither the dark background
    gradient, nor the green plant and cloud, nor red fruit."""
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    grey = (img.min(-1) > 105) & (img.max(-1) - img.min(-1) < 40)
    blue = (b > 110) & (b > r + 25) & (b >= g)
    return grey | blue


def patch(mask: np.ndarray, uv: np.ndarray, half: int = 5) -> float:
    u, v = int(round(uv[0])), int(round(uv[1]))
    if not (half <= u < W - half and half <= v < H - half):
        return 0.0
    return float(mask[v - half : v + half + 1, u - half : u + half + 1].mean())


def link_centres(plan, q: np.ndarray) -> np.ndarray:
    rob = ViewerRobot(plan.urdf, plan.joint_names, plan.locked_joints, plan.flange_frame, "test")
    T_geom, _ = rob.poses(q)
    out = []
    for g, T in zip(rob.vmodel.geometryObjects, T_geom):
        if isinstance(g.geometry, coal.BVHModelBase):  # meshes: their box centre lies on or in the link
            v = np.asarray(g.geometry.vertices())
            c = (v.min(0) + v.max(0)) / 2
            out.append(T[:3, :3] @ c + T[:3, 3])
    return np.array(out)


@pytest.mark.skipif(CHROMIUM is None, reason="needs Debian's `chromium` package (apt-get install -y chromium)")
@pytest.mark.parametrize("robot, times", [("ur5", (0.0, None)), ("panda", (None,))])
def test_chromium_renders_robot_and_plant(pages, tmp_path, robot, times):
    html, _, cmds = pages[robot]
    plan = read_plan(PLANS[robot])
    shots = []
    for t in times:
        t = plan.trajectory.duration if t is None else t
        img = screenshot(html, tmp_path / f"{robot}_{t:.2f}.png", t)
        assert img.std() > 15 and len(np.unique(img.reshape(-1, 3), axis=0)) > 2000  # not blank
        q = np.array([np.interp(t, plan.trajectory.t, plan.trajectory.q[:, j]) for j in range(len(plan.joint_names))])
        mask = robot_pixels(img)
        hits = [patch(mask, uv) > 0.3 for uv in project(cmds, plan, link_centres(plan, q))]
        assert sum(hits) >= max(3, 0.4 * len(hits)), f"robot links at t={t}: {hits}"  # small wrists may be dark
        fruit = plan.T_base_camera[:3, :3] @ np.array(plan.detections[plan.target_index].kpts3d["OA"]) + plan.T_base_camera[:3, 3]
        red = (img[..., 0] > 120) & (img[..., 0] > 1.5 * img[..., 1])
        assert patch(red, project(cmds, plan, fruit[None])[0], 12) > 0.05, "target fruit not drawn"
        shots.append(img)
    if len(shots) == 2:  # the animation moves the arm
        assert (np.abs(shots[0] - shots[1]).sum(-1) > 60).mean() > 0.01


# ---------------------------------------------------------------------------------------------
# live mode


def _live(plan: Path, tmp_path: Path) -> tuple[subprocess.Popen, str]:
    code = f"from harvest.viewer.view import view_plan; view_plan({str(plan)!r})"
    proc = subprocess.Popen([sys.executable, "-c", code], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=(tmp_path / "live.err").open("w"), text=True)
    line = ""
    deadline = time.monotonic() + 60
    while "http" not in line and time.monotonic() < deadline and proc.poll() is None:
        line = proc.stdout.readline()
    if "http" not in line:
        proc.kill()
        pytest.fail(f"no URL printed: {line!r} {(tmp_path / 'live.err').read_text()[-2000:]}")
    return proc, re.search(r"http://\S+", line).group(0)


def _children(pid: int) -> list[int]:
    try:
        return [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


def _cleanup(proc: subprocess.Popen, servers: list[int], url: str) -> None:
    """Kill what this test started and is still running (a server only while its port answers,
    so a recycled pid is never hit)."""
    if proc.poll() is None:
        proc.kill()
        proc.wait()
    if _port_open(url):
        for pid in servers:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)


def _port_open(url: str) -> bool:
    host, port = re.match(r"http://([^:/]+):(\d+)", url).groups()
    with socket.socket() as s:
        s.settimeout(0.5)
        return s.connect_ex((host, int(port))) == 0


def _wait_closed(url: str, seconds: float = 10.0) -> bool:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        if not _port_open(url):
            return True
        time.sleep(0.2)
    return False


def _received(url: str) -> list[dict]:
    """What a browser gets: the server sends the whole scene when a websocket opens."""
    import asyncio

    import tornado.websocket

    async def run():
        ws = await tornado.websocket.websocket_connect(url.replace("http://", "ws://").replace("/static/", "/"))
        got = []
        while True:
            try:
                msg = await asyncio.wait_for(ws.read_message(), 3.0)
            except TimeoutError:
                break
            if msg is None:
                break
            got.append(umsgpack.unpackb(msg))
        ws.close()
        return got

    return asyncio.run(run())


def test_live_serves_the_scene_and_stops_on_ctrl_c(pages, tmp_path):
    proc, url = _live(write_plan(tmp_path), tmp_path)
    servers = _children(proc.pid)
    try:
        page = urllib.request.urlopen(url, timeout=10).read().decode()
        assert "MeshCat" in page
        got = _received(url)
        static = pages["ur5"][2]
        assert {(c["type"], c["path"]) for c in static} <= {(c["type"], c["path"]) for c in got}
        assert ("set_object", "/meshcat/info") in {(c["type"], c["path"]) for c in got}  # the live label
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=15) == 0
        assert _wait_closed(url), "the meshcat server outlived the viewer"
    finally:
        _cleanup(proc, servers, url)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux-only")
def test_live_server_dies_with_a_killed_viewer(tmp_path):
    proc, url = _live(write_plan(tmp_path), tmp_path)
    servers = _children(proc.pid)
    assert servers, "the viewer started no server process"
    try:
        os.kill(proc.pid, signal.SIGKILL)  # no cleanup code can run: the kernel must stop the server
        proc.wait(timeout=10)
        assert _wait_closed(url), "the meshcat server outlived a SIGKILLed viewer"
    finally:
        _cleanup(proc, servers, url)

