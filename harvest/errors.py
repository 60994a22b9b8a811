"""One exception family for invalid input or configuration.

Expected failures (no bunch found, IK unreachable, planner timeout) are *not*
exceptions: they are results with a ``status`` and a ``reason``.
"""

from __future__ import annotations


class HarvestError(Exception):
    """Invalid input or configuration. The message names what and where."""

    def __init__(self, message: str, *, source: str | None = None, field: str | None = None):
        self.source = source
        self.field = field
        parts = []
        if source:
            parts.append(str(source))
        if field:
            parts.append(f"field '{field}'")
        prefix = ": ".join(parts)
        super().__init__(f"{prefix}: {message}" if prefix else message)


class FrameError(HarvestError):
    """A frame folder (rgb.png, depth.png, camera.json, labels.json, scene.json) is invalid."""


class ConfigError(HarvestError):
    """A YAML config (configs/, robots/) is invalid."""


class ModelError(HarvestError):
    """A shipped or user-supplied model file is missing or corrupt."""


class MissingDependencyError(HarvestError, ImportError):
    """An optional extra (torch, ray) is needed but not installed."""

    def __init__(self, package: str, extra: str):
        super().__init__(
            f"this needs the optional package '{package}'; install it with "
            f"`pip install -e .[{extra}]`"
        )


class RecordingError(HarvestError):
    """A camera recording or bag (RealSense .bag/.db3, ROS 1/2 bag) is unreadable or lacks what an
    RGB-D frame needs. ``topic`` names the topic or stream at fault."""

    def __init__(self, message: str, *, source: str | None = None, topic: str | None = None):
        self.topic = topic
        super().__init__(f"topic '{topic}': {message}" if topic else message, source=source)
