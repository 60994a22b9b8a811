"""Recordings -> frame folders: :func:`import_recording`.

Reads a RealSense SDK recording (``.bag`` / ``.db3``, played back with pyrealsense2) or a ROS 1 /
ROS 2 bag with ``sensor_msgs/Image`` and ``CameraInfo`` (read with rosbags), pairs colour and
depth images by time, aligns depth to colour (the recording's aligned stream, or a z-buffer
registration with both intrinsics and the depth->colour extrinsic), and writes frame folders
with :func:`harvest.io.write_frame`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from harvest.errors import HarvestError, RecordingError
from harvest.interop.register import register_depth
from harvest.interop.rosbag import BagRecording, is_sdk_recording, open_bag
from harvest.interop.sources import Skipped, pair_by_time
from harvest.io.frame import write_frame
from harvest.types import Frame


@dataclass(frozen=True)
class ImportResult:
    """What :func:`import_recording` wrote and left out."""

    frames: tuple[Path, ...]
    """Frame folders written, in time order."""
    skipped: tuple[Skipped, ...]
    """Images that were not paired (topic, time [s], reason)."""
    reader: str
    """'realsense' (pyrealsense2 playback of an SDK recording) or 'rosbag'."""
    color_topic: str
    depth_topic: str
    registered: bool
    """True when depth was registered to colour here (no aligned stream in the recording)."""
    warnings: tuple[str, ...] = ()


def _check_int(value: int | None, name: str, low: int) -> None:
    if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < low):
        raise HarvestError(f"must be an integer >= {low}, got {value!r}", field=name)


def open_recording(path: str | Path, topics: tuple[str, str, str] | None = None):
    """The reader for ``path``: pyrealsense2 playback for SDK recordings, rosbags otherwise."""
    reader = open_bag(path)
    if not is_sdk_recording(reader):
        return BagRecording(reader, str(path), topics), "rosbag"
    colors = sum(c.msgcount for c in reader.connections if "/Color_0/image/data" in c.topic)
    reader.close()
    from harvest.interop.realsense import RealSenseRecording

    rec = RealSenseRecording(path)
    rec.total = colors
    return rec, "realsense"


# 8 parameters: the public entry point: one argument per `harvest import` option
def import_recording(
    path: str | Path,
    out: str | Path,
    every: int = 1,
    start: int = 0,
    count: int | None = None,
    topics: tuple[str, str, str] | None = None,
    T_base_camera: np.ndarray | None = None,
    progress: bool = True,
) -> ImportResult:
    """Write frame folders ``out/frame_NNNNNN`` (N = index of the colour/depth pair in the recording).

    Args:
        path: RealSense ``.bag`` / ``.db3``, a ROS 1 ``.bag``, or a ROS 2 bag (folder or ``.db3``/``.mcap``).
        out: folder for the frame folders.
        every: keep every N-th pair.
        start: skip the first S pairs.
        count: stop after K frames (None = all).
        topics: (colour image, depth image, colour camera_info) for ROS bags; None = pick them.
        T_base_camera: (4, 4) camera pose in the robot base frame written to camera.json;
            None writes the identity and adds a warning.
        progress: show a tqdm progress bar on stderr.

    Raises:
        RecordingError: the file is unreadable or lacks a stream; the message names file and topic.
        MissingDependencyError: an SDK recording without pyrealsense2 installed.
    """
    _check_int(every, "every", 1)
    _check_int(start, "start", 0)
    _check_int(count, "count", 1)
    warnings: list[str] = []
    if T_base_camera is None:
        T_base_camera = np.eye(4)
        warnings.append("no camera pose given: camera.json has T_base_camera = identity (pass the hand-eye pose)")
    if topics is not None and len(topics) != 3:
        raise HarvestError(f"needs 3 topics (colour, depth, colour camera_info), got {list(topics)}", field="topics")
    rec, kind = open_recording(path, topics)
    if kind == "realsense" and topics is not None:
        warnings.append("--topics is ignored for a RealSense SDK recording")
    s = rec.streams
    if not s.aligned:
        warnings.append(f"depth registered to colour ({s.depth.width}x{s.depth.height} -> {s.color.width}x{s.color.height})")
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise HarvestError("exists and is not a folder", source=str(out))
    frames: list[Path] = []
    skipped: list[Skipped] = []
    tolerance = 0.5 * s.period
    samples = rec.samples()
    pairs = pair_by_time(samples, tolerance, {"color": s.color_topic, "depth": s.depth_topic})
    bar = tqdm(total=rec.total or None, disable=not progress, unit="pair",
               desc=f"import {Path(path).name}", leave=False)
    index = -1
    try:
        for item in pairs:
            if isinstance(item, Skipped):
                skipped.append(item)
                continue
            index += 1
            bar.update(1)
            if index < start or (index - start) % every:
                continue
            color, depth = item
            if color.data.shape != (s.color.height, s.color.width, 3):
                raise RecordingError(f"image is {color.data.shape[1]}x{color.data.shape[0]}, expected "
                                     f"{s.color.width}x{s.color.height}", source=str(path), topic=s.color_topic)
            d = depth.data if s.aligned else register_depth(depth.data, s.depth, s.color, s.T_color_depth)
            if d.shape != (s.color.height, s.color.width):
                raise RecordingError(f"depth is {d.shape[1]}x{d.shape[0]}, colour is {s.color.width}x{s.color.height}",
                                     source=str(path), topic=s.depth_topic)
            frame = Frame(rgb=color.data, depth=d, camera=s.color, T_base_camera=np.asarray(T_base_camera, dtype=float))
            frames.append(write_frame(out / f"frame_{index:06d}", frame))
            if count is not None and len(frames) >= count:
                break
    finally:
        for it in (pairs, samples):  # generators: close them; other iterators have nothing to close
            close = getattr(it, "close", None)
            if close is not None:
                close()
        bar.close()
    return ImportResult(frames=tuple(frames), skipped=tuple(skipped), reader=kind, color_topic=s.color_topic,
                        depth_topic=s.depth_topic, registered=not s.aligned, warnings=tuple(warnings))
