"""Live frames from a connected RealSense: :func:`capture` (needs the ``[realsense]`` extra).

Depth is aligned to colour by librealsense (``rs.align(rs.stream.color)``), so each frame folder
holds colour-grid depth and the colour intrinsics, exactly as :func:`harvest.io.read_frame` expects.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from harvest.errors import HarvestError
from harvest.interop.realsense import clean_scale, color_array, intrinsics_from_rs, require_pyrealsense2
from harvest.io.frame import write_frame
from harvest.types import Frame

WARMUP_FRAMES = 30
"""Frames dropped after start so that auto exposure settles (1 s at 30 fps)."""


def _next_index(out: Path) -> int:
    taken = [int(p.name[6:]) for p in out.glob("frame_*") if p.name[6:].isdigit()]
    return max(taken, default=-1) + 1


def capture(
    out: str | Path,
    count: int = 1,
    T_base_camera: np.ndarray | None = None,
    size: tuple[int, int] = (640, 480),
    fps: int = 30,
    timeout_ms: int = 5000,
) -> tuple[Path, ...]:
    """Capture ``count`` aligned RGB-D frames into ``out/frame_NNNNNN`` (numbering continues
    after the folders already there).

    Args:
        T_base_camera: (4, 4) camera pose in the robot base frame; None writes the identity.
        size: (width, height) [px] of both streams.
        fps: frame rate [Hz].

    Raises:
        HarvestError: no RealSense device found, or the camera would not start.
    """
    if isinstance(count, bool) or not isinstance(count, int) or count < 1:
        raise HarvestError(f"must be an integer >= 1, got {count!r}", field="count")
    rs = require_pyrealsense2()
    ctx = rs.context()
    if len(ctx.query_devices()) == 0:
        raise HarvestError("no RealSense device found (connect a D4xx camera to a USB 3 port)")
    if T_base_camera is None:
        warnings.warn("no camera pose given: camera.json has T_base_camera = identity", stacklevel=2)
        T_base_camera = np.eye(4)
    w, h = size
    cfg = rs.config()
    cfg.enable_stream(rs.stream.depth, w, h, rs.format.z16, fps)
    cfg.enable_stream(rs.stream.color, w, h, rs.format.rgb8, fps)
    pipe = rs.pipeline(ctx)
    try:
        profile = pipe.start(cfg)
    except RuntimeError as e:
        raise HarvestError(f"cannot start the RealSense at {w}x{h} {fps} Hz: {e}") from None
    out = Path(out)
    first = _next_index(out) if out.is_dir() else 0
    written: list[Path] = []
    try:
        scale = clean_scale(profile.get_device().first_depth_sensor().get_depth_scale())
        align = rs.align(rs.stream.color)
        for _ in range(WARMUP_FRAMES):
            pipe.wait_for_frames(timeout_ms)
        while len(written) < count:
            fs = align.process(pipe.wait_for_frames(timeout_ms))
            c, d = fs.get_color_frame(), fs.get_depth_frame()
            if not c or not d:
                continue
            intr = c.get_profile().as_video_stream_profile().get_intrinsics()
            if any(abs(k) > 1e-6 for k in intr.coeffs):
                warnings.warn(f"colour distortion {intr.model} {list(intr.coeffs)} is ignored (frames are pinhole)", stacklevel=2)
            frame = Frame(rgb=color_array(rs, c, "camera"),
                          depth=np.asanyarray(d.get_data()).astype(np.float64) * scale,
                          camera=intrinsics_from_rs(intr, scale), T_base_camera=np.asarray(T_base_camera, dtype=float))
            written.append(write_frame(out / f"frame_{first + len(written):06d}", frame))
    finally:
        pipe.stop()
    return tuple(written)
