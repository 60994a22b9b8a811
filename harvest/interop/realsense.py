"""pyrealsense2 glue: the optional import, intrinsics and extrinsics conversion, image formats,
and RealSense SDK recording playback (``.bag`` from older SDKs, ``.db3`` from librealsense 2.59).

Pixel convention: librealsense (like OpenCV and ROS) puts pixel centres at integer coordinates;
harvest puts them at integer + 0.5 (:mod:`harvest.types`), so ``cx = ppx + 0.5``.
"""

from __future__ import annotations

import queue
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from harvest.errors import MissingDependencyError, RecordingError
from harvest.interop.sources import Sample, Streams
from harvest.types import CameraIntrinsics

CENTRE_OFFSET = 0.5
"""harvest cx/cy minus librealsense/OpenCV/ROS cx/cy [px]."""
QUEUE_HIGH, QUEUE_LOW = 48, 8
"""Playback pauses when this many images wait to be written, and resumes below QUEUE_LOW."""


def require_pyrealsense2() -> Any:
    """Import pyrealsense2, or raise with the install hint."""
    try:
        import pyrealsense2 as rs
    except ImportError:
        raise MissingDependencyError("pyrealsense2", "realsense") from None
    return rs


def clean_scale(depth_units: float) -> float:
    """librealsense reports depth units as float32 (0.0010000000475); return the decimal it stands for."""
    return float(np.format_float_positional(np.float32(depth_units), unique=True))


def intrinsics_from_rs(intr: Any, depth_scale: float) -> CameraIntrinsics:
    """rs.intrinsics (float32, pixel centres at integers) -> harvest CameraIntrinsics."""
    return CameraIntrinsics(
        width=int(intr.width), height=int(intr.height), fx=float(intr.fx), fy=float(intr.fy),
        cx=float(intr.ppx) + CENTRE_OFFSET, cy=float(intr.ppy) + CENTRE_OFFSET, depth_scale=depth_scale,
    )


def transform_from_rs(extr: Any) -> np.ndarray:
    """rs.extrinsics (rotation column-major, translation [m]) -> (4, 4) matrix."""
    T = np.eye(4)
    T[:3, :3] = np.asarray(extr.rotation, dtype=float).reshape(3, 3).T
    T[:3, 3] = np.asarray(extr.translation, dtype=float)
    return T


def color_array(rs: Any, frame: Any, where: str) -> np.ndarray:
    """A colour rs.frame -> (H, W, 3) uint8 RGB."""
    fmt = frame.get_profile().format()
    a = np.asanyarray(frame.get_data())
    if fmt == rs.format.rgb8:
        return a.copy()
    if fmt == rs.format.bgr8:
        return a[..., ::-1].copy()
    if fmt == rs.format.rgba8:
        return a[..., :3].copy()
    if fmt == rs.format.bgra8:
        return a[..., 2::-1].copy()
    raise RecordingError(f"unsupported colour format {fmt} (valid: rgb8, bgr8, rgba8, bgra8)", source=where, topic="Color")


def same_grid(a: CameraIntrinsics, b: CameraIntrinsics, T: np.ndarray) -> bool:
    """Depth already on the colour grid: same size and intrinsics and an identity extrinsic."""
    same = (a.width, a.height) == (b.width, b.height) and np.allclose([a.fx, a.fy, a.cx, a.cy], [b.fx, b.fy, b.cx, b.cy], atol=1e-4)
    return bool(same and np.allclose(T, np.eye(4), atol=1e-6))


class RealSenseRecording:
    """A RealSense SDK recording played back frame by frame (not in real time, nothing dropped)."""

    def __init__(self, path: str | Path):
        rs = self.rs = require_pyrealsense2()
        self.path = str(path)
        try:
            dev = rs.context().load_device(self.path)
        except RuntimeError as e:
            raise RecordingError(f"pyrealsense2 cannot play it back: {e}", source=self.path) from None
        self.playback = dev.as_playback()
        self.playback.set_real_time(False)
        self.sensors: list[tuple[Any, Any]] = []
        color = depth = None
        scale = 0.001
        for s in dev.query_sensors():
            for p in s.get_stream_profiles():
                if p.stream_type() == rs.stream.color and color is None:
                    color = p.as_video_stream_profile()
                    self.sensors.append((s, p))
                elif p.stream_type() == rs.stream.depth and depth is None:
                    depth = p.as_video_stream_profile()
                    scale = clean_scale(s.as_depth_sensor().get_depth_scale())
                    self.sensors.append((s, p))
        for name, p in (("Color", color), ("Depth", depth)):
            if p is None:
                raise RecordingError("the recording has no such stream", source=self.path, topic=name)
        assert color is not None and depth is not None  # both checked just above
        if depth.format() != rs.format.z16:
            raise RecordingError(f"unsupported depth format {depth.format()} (valid: z16)", source=self.path, topic="Depth")
        cc = intrinsics_from_rs(color.get_intrinsics(), scale)
        dc = intrinsics_from_rs(depth.get_intrinsics(), scale)
        try:
            T = transform_from_rs(depth.get_extrinsics_to(color))
        except RuntimeError as e:
            raise RecordingError(f"no depth-to-colour extrinsic: {e}", source=self.path, topic="Depth") from None
        aligned = same_grid(dc, cc, T)
        self.streams = Streams(color=cc, depth=cc if aligned else dc, aligned=aligned,
                               T_color_depth=None if aligned else T, color_topic="Color", depth_topic="Depth",
                               period=1.0 / max(color.fps(), 1))
        self.depth_scale = scale
        self.total = 0
        """Number of colour images, when known (the progress bar's length)."""

    def samples(self) -> Iterator[Sample]:
        rs, q = self.rs, queue.Queue[Any]()

        def callback(f: Any) -> None:
            try:
                t = f.get_timestamp() * 1e-3
                if f.get_profile().stream_type() == rs.stream.color:
                    q.put(Sample("color", t, color_array(rs, f.as_video_frame(), self.path)))
                else:
                    raw = np.asanyarray(f.as_depth_frame().get_data())
                    q.put(Sample("depth", t, raw.astype(np.float64) * self.depth_scale))
            except Exception as e:  # surfaces in the consumer, not in librealsense's thread
                q.put(e)

        started = []
        try:
            self.playback.pause()  # playback runs from the first start: hold it until every stream listens
            for s, p in self.sensors:
                s.open(p)
                s.start(callback)
                started.append(s)
            self.playback.resume()
            paused = seen = False
            idle_since = None
            while True:
                try:
                    item = q.get(timeout=0.05)
                except queue.Empty:
                    if self.playback.current_status() == rs.playback_status.stopped:
                        idle_since = idle_since or time.monotonic()
                        if time.monotonic() - idle_since > (0.3 if seen else 3.0):  # let the queues drain
                            return
                    continue
                idle_since, seen = None, True
                if isinstance(item, Exception):
                    raise item
                if not paused and q.qsize() > QUEUE_HIGH:
                    self.playback.pause()
                    paused = True
                elif paused and q.qsize() < QUEUE_LOW:
                    self.playback.resume()
                    paused = False
                yield item
        finally:
            for s in started:
                s.stop()
                s.close()
