"""ROS 1 and ROS 2 bags with ``sensor_msgs/Image`` + ``CameraInfo``, read with ``rosbags``.

Topics are picked automatically (the realsense-ros driver's names first), or given as
``(color, depth, info)``. Depth is taken as aligned to colour when its topic is an aligned stream
(``aligned_depth_to_color``) or its image has the colour camera's size and frame; otherwise it
is registered with the depth ``camera_info`` and the depth->colour transform from ``/tf_static``.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from harvest.errors import HarvestError, RecordingError
from harvest.interop.sources import Sample, Streams
from harvest.types import CameraIntrinsics

IMAGE = "sensor_msgs/msg/Image"
INFO = "sensor_msgs/msg/CameraInfo"
TF = "tf2_msgs/msg/TFMessage"
SDK_MARKER = "/file_version"
"""Topic every RealSense SDK recording starts with (its streams live under /device_0/)."""

COLOR_ENCODINGS = {"rgb8": (3, False), "bgr8": (3, True), "rgba8": (4, False), "bgra8": (4, True), "mono8": (1, False)}
"""encoding -> (channels, stored as BGR)."""
DEPTH_ENCODINGS = {"16UC1": ("u2", 0.001), "mono16": ("u2", 0.001), "32FC1": ("f4", 1.0)}
"""encoding -> (dtype, meters per unit); 16-bit depth is millimetres (REP 118)."""
CENTRE_OFFSET = 0.5
"""harvest cx/cy minus ROS/OpenCV cx/cy [px] (harvest puts pixel centres at integer + 0.5)."""
COLOR_PREFERENCE = ("/color/image_raw", "/color/image_rect_color", "/color/image_rect", "/rgb/image_raw", "color", "rgb")
DEPTH_PREFERENCE = ("/aligned_depth_to_color/image_raw", "aligned_depth", "/depth/image_rect_raw", "/depth/image_raw", "depth")


def open_bag(path: str | Path) -> Any:
    """An opened rosbags AnyReader; any failure becomes a RecordingError naming the file."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    p = Path(path)
    if not p.exists():
        raise RecordingError("file not found", source=str(p))
    try:
        reader = AnyReader([p], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        reader.open()
    except Exception as e:
        raise RecordingError(f"not a readable ROS 1 / ROS 2 bag ({type(e).__name__}: {e})", source=str(p)) from None
    return reader


def is_sdk_recording(reader: Any) -> bool:
    topics = {c.topic for c in reader.connections}
    return SDK_MARKER in topics and any(t.startswith("/device_0/") for t in topics)


def _pick(candidates: list[str], preference: tuple[str, ...]) -> str | None:
    for key in preference:
        hits = sorted(t for t in candidates if t.endswith(key) or (not key.startswith("/") and key in t))
        if hits:
            return hits[0]
    return None


def choose_topics(reader: Any, path: str, topics: tuple[str, str, str] | None) -> tuple[str, str, str]:
    """(color image, depth image, colour camera_info) topics."""
    by_type: dict[str, list[str]] = {}
    for c in reader.connections:
        by_type.setdefault(c.msgtype, []).append(c.topic)
    images, infos = sorted(set(by_type.get(IMAGE, []))), sorted(set(by_type.get(INFO, [])))
    if topics is not None:
        for topic, kind, valid in zip(topics, ("Image", "Image", "CameraInfo"), (images, images, infos)):
            if topic not in valid:
                raise RecordingError(f"not a sensor_msgs/{kind} topic in this bag (valid: {', '.join(valid) or 'none'})",
                                     source=path, topic=topic)
        return topics
    if not images:
        found = ", ".join(sorted({c.topic for c in reader.connections})) or "none"
        raise RecordingError(f"no sensor_msgs/Image topics (topics: {found})", source=path)
    color = _pick([t for t in images if "depth" not in t], COLOR_PREFERENCE)
    depth = _pick([t for t in images if t != color], DEPTH_PREFERENCE)
    for name, t in (("colour", color), ("depth", depth)):
        if t is None:
            raise RecordingError(f"no {name} image topic among {', '.join(images)} (use --topics COLOR,DEPTH,INFO)", source=path)
    assert color is not None and depth is not None  # both checked just above
    info = color.rsplit("/", 1)[0] + "/camera_info"
    if info not in infos:
        raise RecordingError(f"no sensor_msgs/CameraInfo for {color} (valid: {', '.join(infos) or 'none'})", source=path, topic=info)
    return color, depth, info


def _stamp(msg: Any, log_ns: int) -> float:
    st = msg.header.stamp
    t = st.sec + st.nanosec * 1e-9
    return t if t > 0 else log_ns * 1e-9


def _first(reader: Any, topic: str, path: str) -> Any:
    conns = [c for c in reader.connections if c.topic == topic]
    try:
        for c, _t, raw in reader.messages(connections=conns):
            return reader.deserialize(raw, c.msgtype)
    except Exception as e:
        raise RecordingError(f"cannot read a message ({type(e).__name__}: {e})", source=path, topic=topic) from None
    raise RecordingError("has no messages", source=path, topic=topic)


def intrinsics_from_info(msg: Any, depth_scale: float, path: str, topic: str) -> CameraIntrinsics:
    K = np.asarray(getattr(msg, "k", None) if getattr(msg, "k", None) is not None else msg.K, dtype=float)
    if K.shape != (9,) or K[0] <= 0 or K[4] <= 0 or msg.width <= 0 or msg.height <= 0:
        raise RecordingError(f"invalid camera matrix k={K.tolist()} for {msg.width}x{msg.height}", source=path, topic=topic)
    return CameraIntrinsics(width=int(msg.width), height=int(msg.height), fx=float(K[0]), fy=float(K[4]),
                            cx=float(K[2]) + CENTRE_OFFSET, cy=float(K[5]) + CENTRE_OFFSET, depth_scale=depth_scale)


def _tf_matrix(tr: Any) -> np.ndarray:
    x, y, z, w = tr.rotation.x, tr.rotation.y, tr.rotation.z, tr.rotation.w
    n = np.sqrt(x * x + y * y + z * z + w * w)
    x, y, z, w = x / n, y / n, z / n, w / n
    T = np.eye(4)
    T[:3, :3] = [[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                 [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                 [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]]
    T[:3, 3] = [tr.translation.x, tr.translation.y, tr.translation.z]
    return T


def static_transform(reader: Any, path: str, target: str, source: str) -> np.ndarray:
    """T_target_source from the bag's /tf_static (a chain of any length)."""
    edges: dict[str, list[tuple[str, np.ndarray]]] = {}
    conns = [c for c in reader.connections if c.msgtype == TF and c.topic in ("/tf_static", "tf_static")]
    try:
        for c, _t, raw in reader.messages(connections=conns):
            for ts in reader.deserialize(raw, c.msgtype).transforms:
                T = _tf_matrix(ts.transform)  # T_parent_child
                edges.setdefault(ts.header.frame_id, []).append((ts.child_frame_id, T))
                edges.setdefault(ts.child_frame_id, []).append((ts.header.frame_id, np.linalg.inv(T)))
    except Exception as e:
        raise RecordingError(f"cannot read ({type(e).__name__}: {e})", source=path, topic="/tf_static") from None
    todo, seen = [(target, np.eye(4))], {target}
    while todo:  # breadth-first from the target frame: T_target_frame
        frame, T = todo.pop(0)
        if frame == source:
            return T
        for nxt, T_fn in edges.get(frame, []):
            if nxt not in seen:
                seen.add(nxt)
                todo.append((nxt, T @ T_fn))
    raise RecordingError(f"no transform from '{source}' to '{target}' (depth is not aligned, so registering it "
                         "needs the depth->colour extrinsic)", source=path, topic="/tf_static")


def decode_color(msg: Any, path: str, topic: str) -> np.ndarray:
    enc = msg.encoding
    if enc not in COLOR_ENCODINGS:
        raise RecordingError(f"unsupported colour encoding '{enc}' (valid: {', '.join(COLOR_ENCODINGS)})", source=path, topic=topic)
    ch, bgr = COLOR_ENCODINGS[enc]
    a = _pixels(msg, np.dtype("u1"), ch, path, topic)
    a = np.repeat(a, 3, axis=2) if ch == 1 else a[..., :3]
    return np.ascontiguousarray(a[..., ::-1] if bgr else a)


def decode_depth(msg: Any, path: str, topic: str) -> np.ndarray:
    """-> (H, W) float64 depth [m], 0 = no data."""
    enc = msg.encoding
    if enc not in DEPTH_ENCODINGS:
        raise RecordingError(f"unsupported depth encoding '{enc}' (valid: {', '.join(DEPTH_ENCODINGS)})", source=path, topic=topic)
    dt, unit = DEPTH_ENCODINGS[enc]
    a = _pixels(msg, np.dtype(dt).newbyteorder(">" if msg.is_bigendian else "<"), 1, path, topic)[..., 0]
    d = a.astype(np.float64) * unit
    return np.where(np.isfinite(d) & (d > 0), d, 0.0)


def _pixels(msg: Any, dtype: np.dtype, ch: int, path: str, topic: str) -> np.ndarray:
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    data = np.asarray(msg.data, dtype=np.uint8)
    row = w * ch * dtype.itemsize
    if h <= 0 or w <= 0 or step < row or data.size < h * step:
        raise RecordingError(f"image data is {data.size} bytes, but {w}x{h} {msg.encoding} with step {step} needs "
                             f"{h * step}", source=path, topic=topic)
    return data[: h * step].reshape(h, step)[:, :row].copy().view(dtype).reshape(h, w, ch)


class BagRecording:
    """A ROS bag's colour and depth image streams."""

    def __init__(self, reader: Any, path: str, topics: tuple[str, str, str] | None = None):
        self.reader, self.path = reader, path
        color, depth, info = choose_topics(reader, path, topics)
        cmsg = _first(reader, info, path)
        first_depth = _first(reader, depth, path)
        unit = DEPTH_ENCODINGS.get(first_depth.encoding, ("", 0.001))[1]
        scale = 0.001 if unit == 1.0 else unit
        cc = intrinsics_from_info(cmsg, scale, path, info)
        first_color = _first(reader, color, path)
        if (first_color.width, first_color.height) != (cc.width, cc.height):
            raise RecordingError(f"image is {first_color.width}x{first_color.height} but {info} says {cc.width}x{cc.height}",
                                 source=path, topic=color)
        same_frame = first_depth.header.frame_id == first_color.header.frame_id
        aligned = "aligned_depth" in depth or same_frame
        if aligned:
            if (first_depth.width, first_depth.height) != (cc.width, cc.height):
                raise RecordingError(f"aligned depth is {first_depth.width}x{first_depth.height} but colour is "
                                     f"{cc.width}x{cc.height}", source=path, topic=depth)
            dc, T = cc, None
        else:
            dinfo = depth.rsplit("/", 1)[0] + "/camera_info"
            if dinfo not in {c.topic for c in reader.connections}:
                raise RecordingError(f"depth is not aligned to colour and has no camera_info {dinfo}", source=path, topic=depth)
            dc = intrinsics_from_info(_first(reader, dinfo, path), scale, path, dinfo)
            if (first_depth.width, first_depth.height) != (dc.width, dc.height):
                raise RecordingError(f"image is {first_depth.width}x{first_depth.height} but {dinfo} says "
                                     f"{dc.width}x{dc.height}", source=path, topic=depth)
            T = static_transform(reader, path, first_color.header.frame_id, first_depth.header.frame_id)
        self.streams = Streams(color=cc, depth=dc, aligned=aligned, T_color_depth=T, color_topic=color, depth_topic=depth)
        self.total = sum(c.msgcount for c in reader.connections if c.topic == color)
        """Number of colour images (the progress bar's length)."""

    def samples(self) -> Iterator[Sample]:
        s = self.streams
        conns = [c for c in self.reader.connections if c.topic in (s.color_topic, s.depth_topic)]
        sizes = {s.color_topic: (s.color.width, s.color.height), s.depth_topic: (s.depth.width, s.depth.height)}
        it = self.reader.messages(connections=conns)
        while True:
            topic = "?"
            try:
                item = next(it, None)
                if item is None:
                    return
                c, t_log, raw = item
                topic = c.topic
                msg = self.reader.deserialize(raw, c.msgtype)
            except HarvestError:
                raise
            except Exception as e:
                raise RecordingError(f"cannot read a message ({type(e).__name__}: {e})", source=self.path, topic=topic) from None
            if (msg.width, msg.height) != sizes[topic]:
                raise RecordingError(f"image is {msg.width}x{msg.height}, expected {sizes[topic][0]}x{sizes[topic][1]}",
                                     source=self.path, topic=topic)
            if topic == s.color_topic:
                yield Sample("color", _stamp(msg, t_log), decode_color(msg, self.path, topic))
            else:
                yield Sample("depth", _stamp(msg, t_log), decode_depth(msg, self.path, topic))
