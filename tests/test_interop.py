"""harvest.interop: recordings in (RealSense SDK .db3, ROS 2 bags), live capture, trajectories out.

The recordings are genuine: pyrealsense2's software_device + recorder writes the SDK .db3, and
rosbags writes the ROS 2 bag with the realsense-ros driver's topics and messages. Each is fed a
synthetic frame and imported with ``harvest import`` in a subprocess.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyrealsense2 as rs
import pytest
from PIL import Image
from rosbags.rosbag2 import Writer
from rosbags.typesys import Stores, get_typestore
from scipy.spatial.transform import Rotation

from harvest.cli import EXIT_INVALID, EXIT_OK
from harvest.interop.export import load_plan
from harvest.interop.register import register_depth
from harvest.io.frame import read_frame, write_frame
from harvest.scene.dataset import make_scene
from harvest.scene.render import render_frame
from harvest.scene.render_config import load_render_config
from harvest.types import CameraIntrinsics

SEED = 6  # a scene whose labels give an OK plan on the UR5
TS = get_typestore(Stores.ROS2_HUMBLE)
COLOR, DEPTH, INFO = "/camera/camera/color/image_raw", "/camera/camera/aligned_depth_to_color/image_raw", "/camera/camera/color/camera_info"


def run(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "harvest.cli", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout)


def one_line_error(r, *words):
    assert r.returncode == EXIT_INVALID, (r.returncode, r.stdout, r.stderr)
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    for w in words:
        assert str(w) in r.stderr, (w, r.stderr)


def f32_grid(cam: CameraIntrinsics) -> CameraIntrinsics:
    """Intrinsics on a 1/256 px grid: exactly representable in float32 (the SDK stores float32)."""
    q = {k: round(getattr(cam, k) * 256) / 256 for k in ("fx", "fy", "cx", "cy")}
    return dataclasses.replace(cam, **q)


def raw_depth(depth_m: np.ndarray, scale: float = 0.001) -> np.ndarray:
    return np.clip(np.rint(np.nan_to_num(depth_m) / scale), 0, 65535).astype(np.uint16)


# --------------------------------------------------------------------------------------------
# writers of genuine recordings


def rs_intrinsics(cam: CameraIntrinsics) -> rs.intrinsics:
    i = rs.intrinsics()
    i.width, i.height, i.fx, i.fy = cam.width, cam.height, cam.fx, cam.fy
    i.ppx, i.ppy = cam.cx - 0.5, cam.cy - 0.5  # librealsense puts pixel centres at integers
    i.model, i.coeffs = rs.distortion.none, [0.0] * 5
    return i


def write_sdk_recording(path: Path, rgbs, depths, color_cam, depth_cam=None, T_color_depth=None, fps=30):
    """A RealSense SDK .db3 from a software_device: z16 depth and rgb8 colour, ``len(rgbs)`` frames."""
    depth_cam = depth_cam or color_cam
    dev = rs.software_device()
    ds, cs = dev.add_sensor("Depth"), dev.add_sensor("Color")
    profiles = []
    for sensor, cam, kind, fmt, bpp, uid in ((ds, depth_cam, rs.stream.depth, rs.format.z16, 2, 0),
                                             (cs, color_cam, rs.stream.color, rs.format.rgb8, 3, 1)):
        vs = rs.video_stream()
        vs.type, vs.index, vs.uid, vs.fps, vs.bpp, vs.fmt = kind, 0, uid, fps, bpp, fmt
        vs.width, vs.height, vs.intrinsics = cam.width, cam.height, rs_intrinsics(cam)
        profiles.append(sensor.add_video_stream(vs))
    ds.add_read_only_option(rs.option.depth_units, 0.001)
    dp, cp = profiles
    ex = rs.extrinsics()
    T = np.eye(4) if T_color_depth is None else T_color_depth
    ex.rotation = T[:3, :3].T.ravel().tolist()  # column-major
    ex.translation = T[:3, 3].tolist()
    dp.register_extrinsics_to(cp, ex)
    recorder = rs.recorder(str(path), dev)
    ds.open(dp)
    cs.open(cp)
    sync = rs.syncer()
    ds.start(sync)
    cs.start(sync)
    for i, (rgb, depth) in enumerate(zip(rgbs, depths)):
        for sensor, prof, pix, bpp in ((ds, dp, depth, 2), (cs, cp, rgb, 3)):
            f = rs.software_video_frame()
            f.pixels, f.bpp, f.stride = np.ascontiguousarray(pix), bpp, bpp * pix.shape[1]
            f.timestamp, f.domain, f.frame_number = (i + 1) * 1000.0 / fps, rs.timestamp_domain.hardware_clock, i + 1
            f.profile = prof.as_video_stream_profile()
            if sensor is ds:
                f.depth_units = 0.001
            sensor.on_video_frame(f)
        time.sleep(0.02)
    ds.stop()
    cs.stop()
    ds.close()
    cs.close()
    del recorder
    return path


def _header(t: float, frame_id: str):
    sec = int(t)
    return TS.types["std_msgs/msg/Header"](stamp=TS.types["builtin_interfaces/msg/Time"](sec=sec, nanosec=int(round((t - sec) * 1e9))),
                                           frame_id=frame_id)


def image_msg(a: np.ndarray, encoding: str, t: float, frame_id: str):
    a = np.ascontiguousarray(a)
    h, w = a.shape[:2]
    return TS.types["sensor_msgs/msg/Image"](header=_header(t, frame_id), height=h, width=w, encoding=encoding, is_bigendian=0,
                                             step=a.nbytes // h, data=a.view(np.uint8).ravel())


def info_msg(cam: CameraIntrinsics, t: float, frame_id: str):
    K = np.array([cam.fx, 0, cam.cx - 0.5, 0, cam.fy, cam.cy - 0.5, 0, 0, 1], dtype=float)  # ROS: centres at integers
    P = np.array([cam.fx, 0, cam.cx - 0.5, 0, 0, cam.fy, cam.cy - 0.5, 0, 0, 0, 1, 0], dtype=float)
    roi = TS.types["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    return TS.types["sensor_msgs/msg/CameraInfo"](header=_header(t, frame_id), height=cam.height, width=cam.width,
                                                  distortion_model="plumb_bob", d=np.zeros(5), k=K, r=np.eye(3).ravel(), p=P,
                                                  binning_x=0, binning_y=0, roi=roi)


def tf_msg(T_parent_child: np.ndarray, parent: str, child: str):
    x, y, z, w = Rotation.from_matrix(T_parent_child[:3, :3]).as_quat()
    tr = TS.types["geometry_msgs/msg/Transform"](
        translation=TS.types["geometry_msgs/msg/Vector3"](*T_parent_child[:3, 3]),
        rotation=TS.types["geometry_msgs/msg/Quaternion"](x=x, y=y, z=z, w=w))
    st = TS.types["geometry_msgs/msg/TransformStamped"](header=_header(0.0, parent), child_frame_id=child, transform=tr)
    return TS.types["tf2_msgs/msg/TFMessage"](transforms=[st])


def write_ros2_bag(path: Path, messages):
    """messages: (topic, t [s], msg) in time order."""
    with Writer(path, version=8) as w:
        conns = {}
        for topic, t, msg in messages:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, msg.__msgtype__, typestore=TS)
            w.write(conns[topic], int(t * 1e9) + 1, TS.serialize_cdr(msg, msg.__msgtype__))
    return path


def driver_bag(path: Path, frames, cam: CameraIntrinsics, n: int = 3):
    """The realsense-ros driver's aligned topics: colour, aligned depth (16UC1, mm), camera_info."""
    msgs = []
    for i in range(n):
        rgb, depth = frames[i % len(frames)]
        t = 100.0 + i / 30
        msgs += [(COLOR, t, image_msg(rgb, "rgb8", t, "camera_color_optical_frame")),
                 (INFO, t, info_msg(cam, t, "camera_color_optical_frame")),
                 (DEPTH, t + 0.002, image_msg(depth, "16UC1", t + 0.002, "camera_color_optical_frame"))]
    return write_ros2_bag(path, msgs)


# --------------------------------------------------------------------------------------------
# fixtures


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """The synthetic frame (on float32-exact intrinsics) and its plant, written as a frame folder."""
    plant, rf0 = make_scene(SEED)
    cfg = load_render_config()
    cam = f32_grid(rf0.frame.camera)
    rf = render_frame(plant, rf0.frame.T_base_camera, cam, cfg, SEED)
    d = tmp_path_factory.mktemp("orig")
    folder = write_frame(d / "frame", rf.frame)
    (d / "T.json").write_text(json.dumps(np.asarray(rf.frame.T_base_camera).tolist()))
    return {"plant": plant, "rf": rf, "cfg": cfg, "folder": folder, "pose": d / "T.json", "frame": read_frame(folder)}


@pytest.fixture(scope="module")
def arrays(scene):
    f = scene["frame"]
    return np.asarray(Image.open(scene["folder"] / "rgb.png")), np.asarray(Image.open(scene["folder"] / "depth.png")), f.camera


def assert_same_frame(orig: Path, imported: Path, intr_tol: float = 0.0):
    a, b = read_frame(orig, labels=False), read_frame(imported)
    assert np.array_equal(a.rgb, b.rgb)
    da = np.asarray(Image.open(orig / "depth.png")).astype(int)
    db = np.asarray(Image.open(imported / "depth.png")).astype(int)
    assert np.abs(da - db).max() <= 1
    for k in ("width", "height", "fx", "fy", "cx", "cy", "depth_scale"):
        assert abs(getattr(a.camera, k) - getattr(b.camera, k)) <= intr_tol, k
    assert np.allclose(a.T_base_camera, b.T_base_camera, atol=1e-12)


# --------------------------------------------------------------------------------------------
# import round trips


def test_sdk_recording_round_trip(scene, arrays, tmp_path):
    rgb, depth, cam = arrays
    rec = write_sdk_recording(tmp_path / "walk.db3", [rgb] * 3, [depth] * 3, cam)
    r = run("import", rec, "--out", tmp_path / "out", "--camera-pose", scene["pose"])
    assert r.returncode == EXIT_OK, r.stderr
    frames = sorted((tmp_path / "out").glob("frame_*"))
    assert [f.name for f in frames] == ["frame_000000", "frame_000001", "frame_000002"], r.stdout
    for f in frames:
        assert_same_frame(scene["folder"], f)
    assert "realsense" in r.stdout and "aligned" in r.stdout


def test_every_start_count(scene, arrays, tmp_path):
    rgb, depth, cam = arrays
    rgbs = [np.roll(rgb, i, axis=1) for i in range(5)]
    rec = write_sdk_recording(tmp_path / "five.db3", rgbs, [depth] * 5, cam)
    r = run("import", rec, "--out", tmp_path / "out", "--every", "2", "--start", "1", "--count", "2")
    assert r.returncode == EXIT_OK, r.stderr
    frames = sorted((tmp_path / "out").glob("frame_*"))
    assert [f.name for f in frames] == ["frame_000001", "frame_000003"]
    assert np.array_equal(read_frame(frames[1]).rgb, rgbs[3])
    assert "identity" in r.stderr  # no pose given: says what it wrote


def test_ros2_bag_round_trip_and_same_plan(scene, arrays, tmp_path):
    rgb, depth, cam = arrays
    bag = driver_bag(tmp_path / "bag", [(rgb, depth)], cam)
    r = run("import", bag, "--out", tmp_path / "out", "--camera-pose", scene["pose"])
    assert r.returncode == EXIT_OK, r.stderr
    assert COLOR in r.stdout and DEPTH in r.stdout
    frames = sorted((tmp_path / "out").glob("frame_*"))
    assert len(frames) == 3
    assert_same_frame(scene["folder"], frames[0], intr_tol=1e-9)
    # the same plan: from perception (a recording has no labels; whatever it finds, the same), and
    # from the labels copied next to the imported frame (an OK plan with a trajectory)
    for name in ("labels.json", "scene.json"):
        shutil.copy(scene["folder"] / name, frames[0] / name)
    for extra, status in (((), None), (("--use-labels",), "ok")):
        plans = []
        for i, folder in enumerate((scene["folder"], frames[0])):
            out = tmp_path / f"plan{i}.json"
            r = run("plan", folder, "--robot", "ur5", "--deterministic", *extra, "--out", out)
            assert r.returncode in (0, 1), r.stderr
            p = json.loads(out.read_text())
            for key in ("frame_dir", "frames"):  # where the frame was read from, nothing else
                p.pop(key)
            for c in p.get("cameras", []):
                c.pop("frame_dir")
            plans.append(p)
        assert status in (None, plans[0]["status"]) and plans[0] == plans[1]


def test_topics_override_and_unknown_topic(arrays, tmp_path):
    rgb, depth, cam = arrays
    bag = driver_bag(tmp_path / "bag", [(rgb, depth)], cam, n=1)
    r = run("import", bag, "--out", tmp_path / "ok", "--topics", f"{COLOR},{DEPTH},{INFO}")
    assert r.returncode == EXIT_OK, r.stderr
    r = run("import", bag, "--out", tmp_path / "bad", "--topics", f"{COLOR},/camera/depth/nope,{INFO}")
    one_line_error(r, "bag", "/camera/depth/nope", DEPTH)


# --------------------------------------------------------------------------------------------
# unaligned depth: registered to colour, checked against the colour camera's rendered truth

T_COLOR_DEPTH = np.eye(4)
T_COLOR_DEPTH[:3, :3] = Rotation.from_euler("xyz", [0.4, -1.2, 0.3], degrees=True).as_matrix()
T_COLOR_DEPTH[:3, 3] = [-0.015, 0.0008, 0.0012]  # D435-like: depth origin 15 mm left of the colour imager


@pytest.fixture(scope="module")
def unaligned(scene):
    """Depth rendered from a second virtual camera (other intrinsics, offset and tilted)."""
    color_cam = scene["frame"].camera
    depth_cam = f32_grid(CameraIntrinsics(width=424, height=320, fx=color_cam.fx * 0.62, fy=color_cam.fy * 0.62,
                                          cx=213.3, cy=158.7))
    T_base_depth = scene["rf"].frame.T_base_camera @ T_COLOR_DEPTH
    rd = render_frame(scene["plant"], T_base_depth, depth_cam, scene["cfg"], SEED)
    return {"depth_cam": depth_cam, "depth_raw": raw_depth(rd.depth_true), "truth": scene["rf"].depth_true}


def registration_error(registered: np.ndarray, truth: np.ndarray) -> tuple[float, float, float]:
    both = (registered > 0) & (truth > 0)
    err = np.abs(registered[both] - truth[both])
    return float(np.median(err)), float(np.percentile(err, 90)), float(both.sum() / max((truth > 0).sum(), 1))


def test_register_identity_is_exact(arrays):
    _rgb, depth, cam = arrays
    d = depth * 0.001
    assert np.array_equal(register_depth(d, cam, cam, np.eye(4)), d)


def test_unaligned_sdk_recording_is_registered(scene, arrays, unaligned, tmp_path):
    rgb, _depth, cam = arrays
    rec = write_sdk_recording(tmp_path / "raw.db3", [rgb], [unaligned["depth_raw"]], cam, unaligned["depth_cam"], T_COLOR_DEPTH)
    r = run("import", rec, "--out", tmp_path / "out", "--camera-pose", scene["pose"])
    assert r.returncode == EXIT_OK, r.stderr
    assert "registered" in r.stdout
    f = read_frame(tmp_path / "out" / "frame_000000")
    assert f.camera == cam and np.array_equal(f.rgb, rgb)
    med, p90, cover = registration_error(f.depth, unaligned["truth"])
    print(f"SDK registration: median {med * 1e3:.2f} mm, p90 {p90 * 1e3:.2f} mm, coverage {cover:.1%}")
    assert med < 0.002 and cover > 0.8
    # the unregistered depth (same pixel grid assumed) is far off: the check has teeth
    naive = np.zeros_like(f.depth)
    naive[: unaligned["depth_raw"].shape[0], : unaligned["depth_raw"].shape[1]] = unaligned["depth_raw"] * 0.001
    assert registration_error(naive, unaligned["truth"])[0] > 0.01


def test_unaligned_ros2_bag_uses_tf_static(scene, arrays, unaligned, tmp_path):
    rgb, _depth, cam = arrays
    t = 5.0
    msgs = [("/tf_static", 0.0, tf_msg(np.linalg.inv(T_COLOR_DEPTH), "camera_depth_optical_frame", "camera_color_optical_frame")),
            (COLOR, t, image_msg(rgb, "rgb8", t, "camera_color_optical_frame")),
            (INFO, t, info_msg(cam, t, "camera_color_optical_frame")),
            ("/camera/camera/depth/image_rect_raw", t, image_msg(unaligned["depth_raw"], "16UC1", t, "camera_depth_optical_frame")),
            ("/camera/camera/depth/camera_info", t, info_msg(unaligned["depth_cam"], t, "camera_depth_optical_frame"))]
    bag = write_ros2_bag(tmp_path / "bag", msgs)
    r = run("import", bag, "--out", tmp_path / "out")
    assert r.returncode == EXIT_OK, r.stderr
    assert "registered" in r.stdout and "/camera/camera/depth/image_rect_raw" in r.stdout
    f = read_frame(tmp_path / "out" / "frame_000000")
    med, p90, cover = registration_error(f.depth, unaligned["truth"])
    print(f"ROS 2 registration: median {med * 1e3:.2f} mm, p90 {p90 * 1e3:.2f} mm, coverage {cover:.1%}")
    assert med < 0.002 and cover > 0.8


# --------------------------------------------------------------------------------------------
# bad input: exit 2, one line naming the file and the topic


def test_corrupt_bag(tmp_path):
    bad = tmp_path / "junk.db3"
    bad.write_bytes(np.random.default_rng(0).integers(0, 256, 40000, dtype=np.uint8).tobytes())
    one_line_error(run("import", bad, "--out", tmp_path / "o"), "junk.db3")
    one_line_error(run("import", tmp_path / "missing.bag", "--out", tmp_path / "o"), "missing.bag")


def test_truncated_bags(arrays, tmp_path):
    rgb, depth, cam = arrays
    bag = driver_bag(tmp_path / "bag", [(rgb, depth)], cam)
    db3 = next(bag.glob("*.db3"))
    db3.write_bytes(db3.read_bytes()[: db3.stat().st_size // 2])
    one_line_error(run("import", bag, "--out", tmp_path / "o"), "bag")
    rec = write_sdk_recording(tmp_path / "sdk.db3", [rgb] * 2, [depth] * 2, cam)
    rec.write_bytes(rec.read_bytes()[: rec.stat().st_size // 2])
    one_line_error(run("import", rec, "--out", tmp_path / "o2"), "sdk.db3")


def test_bag_without_images(tmp_path):
    bag = write_ros2_bag(tmp_path / "chat", [("/chatter", 1.0, TS.types["std_msgs/msg/String"](data="hi"))])
    one_line_error(run("import", bag, "--out", tmp_path / "o"), "chat", "no sensor_msgs/Image topics", "/chatter")


def test_mismatched_sizes(arrays, tmp_path):
    rgb, depth, cam = arrays
    small = depth[::2, ::2]
    bag = driver_bag(tmp_path / "bag", [(rgb, small)], cam, n=1)
    one_line_error(run("import", bag, "--out", tmp_path / "o"), "bag", DEPTH, f"{small.shape[1]}x{small.shape[0]}")
    half = dataclasses.replace(cam, width=cam.width // 2)
    msgs = [(COLOR, 1.0, image_msg(rgb, "rgb8", 1.0, "c")), (INFO, 1.0, info_msg(half, 1.0, "c")),
            (DEPTH, 1.0, image_msg(depth, "16UC1", 1.0, "c"))]
    one_line_error(run("import", write_ros2_bag(tmp_path / "bag2", msgs), "--out", tmp_path / "o2"), "bag2", COLOR)


# --------------------------------------------------------------------------------------------
# camera pose from the robot


def test_camera_pose_from_robot(scene, arrays, tmp_path):
    rgb, depth, cam = arrays
    bag = driver_bag(tmp_path / "bag", [(rgb, depth)], cam, n=1)
    q = "0,-2.2,2.0,0.2,1.5707963267948966,0"
    one_line_error(run("import", bag, "--out", tmp_path / "o", "--robot", "ur5", "--q", q), "ur5.yaml", "camera")
    yaml_text = (Path(__file__).resolve().parents[1] / "robots" / "ur5.yaml").read_text()
    robot = tmp_path / "ur5_cam.yaml"
    robot.write_text(yaml_text + "camera:\n  frame: tool0\n  pose: {xyz: [0.0, 0.05, 0.03], rpy: [0.0, 0.0, 0.0]}\n")
    r = run("import", bag, "--out", tmp_path / "o", "--robot", robot, "--q", q)
    assert r.returncode == EXIT_OK, r.stderr
    from harvest.motion.robot import load_robot

    rb = load_robot(str(robot))
    T_tool0 = rb.fk_tcp(np.array([float(x) for x in q.split(",")])) @ np.linalg.inv(rb.T_flange_tcp)
    expected = T_tool0 @ rb.config.camera.pose.matrix()
    assert np.allclose(read_frame(tmp_path / "o" / "frame_000000").T_base_camera, expected, atol=1e-9)
    one_line_error(run("import", bag, "--out", tmp_path / "o3", "--robot", robot, "--q", "1,2"), "--q")


# --------------------------------------------------------------------------------------------
# export


@pytest.fixture(scope="module")
def plan_json(tmp_path_factory):
    d = tmp_path_factory.mktemp("plan")
    assert run("render", "--seed", SEED, "--count", "1", "--out", d).returncode == 0
    out = d / "plan.json"
    r = run("plan", d / f"frame_{SEED:06d}", "--robot", "ur5", "--use-labels", "--deterministic", "--out", out)
    assert r.returncode == EXIT_OK, r.stdout + r.stderr
    return out


def _times(points):
    return np.array([p["time_from_start"]["sec"] + p["time_from_start"]["nanosec"] * 1e-9 for p in points])


def test_export_joint_trajectory_round_trip(plan_json, tmp_path):
    out = tmp_path / "traj.json"
    r = run("export", plan_json, "--format", "joint-trajectory", "--out", out)
    assert r.returncode == EXIT_OK, r.stderr
    plan, jt = json.loads(plan_json.read_text()), json.loads(out.read_text())
    tr = plan["trajectory"]
    assert jt["joint_names"] == plan["joint_names"] and jt["header"]["frame_id"] == "base_link"
    assert np.abs(_times(jt["points"]) - np.array(tr["t"])).max() <= 1e-9
    for key, field in (("positions", "q"), ("velocities", "qd"), ("accelerations", "qdd")):
        assert np.abs(np.array([p[key] for p in jt["points"]]) - np.array(tr[field])).max() <= 1e-9
    # the cut pose, printed as a PoseStamped
    line = next(ln for ln in r.stdout.splitlines() if ln.startswith("cut pose"))
    pose = json.loads(line.split(": ", 1)[1])
    assert pose["header"]["frame_id"] == "base_link"
    o, p = pose["pose"]["orientation"], pose["pose"]["position"]
    T = np.array(plan["cut"]["T_base_tcp"])
    assert np.allclose(Rotation.from_quat([o["x"], o["y"], o["z"], o["w"]]).as_matrix(), T[:3, :3], atol=1e-8)
    assert np.allclose([p["x"], p["y"], p["z"]], T[:3, 3], atol=1e-12)


def test_export_csv_round_trip(plan_json, tmp_path):
    out = tmp_path / "traj.csv"
    assert run("export", plan_json, "--format", "csv", "--out", out).returncode == EXIT_OK
    lines = out.read_text().splitlines()
    plan = json.loads(plan_json.read_text())
    n = len(plan["joint_names"])
    assert lines[0].split(",") == ["t", *(f"q_{j}" for j in plan["joint_names"]), *(f"qd_{j}" for j in plan["joint_names"])]
    rows = np.array([[float(x) for x in ln.split(",")] for ln in lines[1:]])
    tr = plan["trajectory"]
    assert np.abs(rows[:, 0] - tr["t"]).max() <= 1e-9
    assert np.abs(rows[:, 1:1 + n] - np.array(tr["q"])).max() <= 1e-9
    assert np.abs(rows[:, 1 + n:] - np.array(tr["qd"])).max() <= 1e-9


@pytest.mark.parametrize("rate", [30.0, 125.0, 250.0, 1000.0])
def test_export_resampled_within_limits(plan_json, tmp_path, rate):
    out = tmp_path / "traj.yaml"
    r = run("export", plan_json, "--rate", rate, "--out", out)
    assert r.returncode == EXIT_OK, r.stderr
    import yaml

    jt = yaml.safe_load(out.read_text())
    plan = load_plan(plan_json)
    tr = plan["trajectory"]
    t = _times(jt["points"])
    q, qd, qdd = (np.array([p[k] for p in jt["points"]]) for k in ("positions", "velocities", "accelerations"))
    assert np.allclose(np.diff(t)[:-1], 1 / rate, atol=1e-9) and abs(t[-1] - tr["t"][-1]) <= 1e-9
    limits = yaml.safe_load((Path(__file__).resolve().parents[1] / "robots" / "ur5.yaml").read_text())["limits"]
    assert np.all(np.abs(qd) <= np.array(limits["velocity"]) * (1 + 1e-9))
    assert np.all(np.abs(qdd) <= np.array(limits["acceleration"]) * (1 + 1e-9))
    assert np.allclose(q[0], tr["q"][0], atol=1e-12) and np.allclose(q[-1], tr["q"][-1], atol=1e-12)
    # at the plan's own sample times the resampled points are the plan's samples
    k = np.rint(t / tr["dt"]).astype(int)
    on = np.abs(t - k * tr["dt"]) < 1e-9
    assert np.abs(q[on] - tr["q"][k[on]]).max() <= 1e-9 and np.abs(qd[on] - tr["qd"][k[on]]).max() <= 1e-9
    # between samples positions and velocities stay consistent (finite differences of q vs qd)
    if rate >= 250:
        fd = (q[2:] - q[:-2]) / (t[2:] - t[:-2])[:, None]
        assert np.abs(fd - qd[1:-1])[:-2].max() < 0.05


def test_export_bad_input(plan_json, tmp_path):
    bad = tmp_path / "p.json"
    bad.write_text(json.dumps({"joint_names": ["a"], "trajectory": {"t": [0, 1], "q": [[0]], "qd": [[0], [0]], "qdd": [[0], [0]]}}))
    one_line_error(run("export", bad), "p.json", "trajectory.q")
    one_line_error(run("export", plan_json, "--rate", "-5"), "rate")
    none = tmp_path / "none.json"
    p = json.loads(plan_json.read_text())
    p.update(trajectory=None, status="ik_failed", reason="no IK")
    none.write_text(json.dumps(p))
    r = run("export", none)
    assert r.returncode == 1 and "ik_failed" in r.stdout


# --------------------------------------------------------------------------------------------
# capture


def test_capture_without_camera(tmp_path):
    if len(rs.context().query_devices()) > 0:  # a real camera is attached: capture one frame instead
        r = run("capture", "--out", tmp_path, "--count", "1")
        assert r.returncode == EXIT_OK, r.stderr
        assert read_frame(tmp_path / "frame_000000").depth.shape == read_frame(tmp_path / "frame_000000").rgb.shape[:2]
        return
    one_line_error(run("capture", "--out", tmp_path / "o"), "no RealSense device found")
    assert not (tmp_path / "o").exists()



def test_ros1_bag_bgr8_and_float_depth(scene, arrays, tmp_path):
    """A ROS 1 bag (uppercase CameraInfo.K), bgr8 colour and 32FC1 depth in metres."""
    from rosbags.rosbag1 import Writer as Writer1

    ts1 = get_typestore(Stores.ROS1_NOETIC)
    rgb, depth, cam = arrays
    t = 7.25
    stamp = ts1.types["builtin_interfaces/msg/Time"](sec=7, nanosec=250_000_000)
    header = ts1.types["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id="camera_color_optical_frame")
    img = ts1.types["sensor_msgs/msg/Image"]

    def image(a, enc):
        a = np.ascontiguousarray(a)
        return img(header=header, height=a.shape[0], width=a.shape[1], encoding=enc, is_bigendian=0,
                   step=a.nbytes // a.shape[0], data=a.view(np.uint8).ravel())

    K = np.array([cam.fx, 0, cam.cx - 0.5, 0, cam.fy, cam.cy - 0.5, 0, 0, 1.0])
    roi = ts1.types["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    info = ts1.types["sensor_msgs/msg/CameraInfo"](header=header, height=cam.height, width=cam.width, distortion_model="plumb_bob",
                                                   D=np.zeros(5), K=K, R=np.eye(3).ravel(), P=np.zeros(12), binning_x=0,
                                                   binning_y=0, roi=roi)
    path = tmp_path / "walk.bag"
    with Writer1(path) as w:
        for topic, msg in ((COLOR, image(rgb[..., ::-1], "bgr8")), (INFO, info),
                           (DEPTH, image((depth * 0.001).astype(np.float32), "32FC1"))):
            c = w.add_connection(topic, msg.__msgtype__, typestore=ts1)
            w.write(c, int(t * 1e9), ts1.serialize_ros1(msg, msg.__msgtype__))
    r = run("import", path, "--out", tmp_path / "out", "--camera-pose", scene["pose"])
    assert r.returncode == EXIT_OK, r.stderr
    assert_same_frame(scene["folder"], tmp_path / "out" / "frame_000000", intr_tol=1e-9)
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    one_line_error(run("import", path, "--out", tmp_path / "o2"), "walk.bag")


def test_long_sdk_recording_drops_nothing(tmp_path):
    """Every image of a 90-frame recording comes back, paired with its own depth (the playback is
    paused while the streams start, and throttled while frames are written)."""
    cam = CameraIntrinsics(width=160, height=120, fx=150.0, fy=150.0, cx=80.0, cy=60.0)
    n = 90
    rgbs = [np.full((120, 160, 3), i, np.uint8) for i in range(n)]
    depths = [np.full((120, 160), 400 + i, np.uint16) for i in range(n)]
    rec = write_sdk_recording(tmp_path / "long.db3", rgbs, depths, cam)
    r = run("import", rec, "--out", tmp_path / "out")
    assert r.returncode == EXIT_OK, r.stderr
    assert "skipped" not in r.stdout, r.stdout
    frames = sorted((tmp_path / "out").glob("frame_*"))
    assert len(frames) == n
    for i, f in enumerate(frames):
        fr = read_frame(f)
        assert fr.rgb[0, 0, 0] == i and np.asarray(Image.open(f / "depth.png"))[0, 0] == 400 + i
