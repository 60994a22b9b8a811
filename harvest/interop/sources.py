"""What a recording reader hands the importer: stream descriptions and time-stamped images.

Both readers (:mod:`harvest.interop.rosbag` and :mod:`harvest.interop.realsense`) describe their
streams with :class:`Streams` and yield :class:`Sample` s in roughly time order;
:func:`pair_by_time` turns those into colour/depth pairs.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable, Iterator
from dataclasses import dataclass

import numpy as np

from harvest.types import CameraIntrinsics


@dataclass(frozen=True)
class Streams:
    """The colour and depth streams of a recording."""

    color: CameraIntrinsics
    """Colour intrinsics (its ``depth_scale`` is the depth stream's)."""
    depth: CameraIntrinsics
    """Intrinsics of the depth images as recorded; equal to ``color`` when ``aligned``."""
    aligned: bool
    """Depth is already on the colour pixel grid (an aligned stream)."""
    T_color_depth: np.ndarray | None
    """(4, 4) depth-camera -> colour-camera coordinates [m]; None when ``aligned``."""
    color_topic: str
    depth_topic: str
    period: float = 1 / 30
    """Nominal frame period [s], for pairing."""


@dataclass(frozen=True)
class Sample:
    """One image from a recording."""

    kind: str
    """'color' or 'depth'."""
    t: float
    """Capture time [s] (header stamp or the device's timestamp)."""
    data: np.ndarray
    """'color': (H, W, 3) uint8 RGB; 'depth': (H, W) float64 depth along z [m], 0 = no data."""


@dataclass(frozen=True)
class Skipped:
    """A message the importer did not turn into a frame, and why."""

    topic: str
    t: float
    """[s]"""
    reason: str


def pair_by_time(
    samples: Iterable[Sample], tolerance: float, topics: dict[str, str]
) -> Iterator[tuple[Sample, Sample] | Skipped]:
    """Pair each colour image with the nearest depth image within ``tolerance`` [s].

    ``samples`` may interleave the two streams out of order by up to ``tolerance``. Each depth
    image is used at most once. Unpaired images come out as :class:`Skipped`.
    """
    colors: deque[Sample] = deque()
    depths: deque[Sample] = deque()
    latest_depth = -np.inf

    def settle(final: bool) -> Iterator[tuple[Sample, Sample] | Skipped]:
        while colors and (final or latest_depth > colors[0].t + tolerance):
            c = colors.popleft()
            while depths and depths[0].t < c.t - tolerance:
                d = depths.popleft()
                yield Skipped(topics["depth"], d.t, f"no colour image within {tolerance * 1e3:.0f} ms")
            best = min(range(len(depths)), key=lambda i: abs(depths[i].t - c.t), default=None)
            if best is not None and abs(depths[best].t - c.t) <= tolerance:
                d = depths[best]
                del depths[best]
                yield c, d
            else:
                yield Skipped(topics["color"], c.t, f"no depth image within {tolerance * 1e3:.0f} ms")

    for s in samples:
        if s.kind == "color":
            colors.append(s)
        else:
            depths.append(s)
            latest_depth = max(latest_depth, s.t)
        yield from settle(False)
    yield from settle(True)
    for d in depths:
        yield Skipped(topics["depth"], d.t, "no colour image left to pair with")
