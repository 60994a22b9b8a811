"""harvest: one RGB-D frame of a tomato plant -> a collision-free, jerk-limited cutting trajectory."""

from __future__ import annotations

from typing import Any

from harvest.errors import ConfigError, FrameError, HarvestError, MissingDependencyError, ModelError
from harvest.io.frame import read_frame, write_frame
from harvest.types import (
    D435I,
    KEYPOINT_NAMES,
    Bunch,
    BunchSkeleton,
    CameraIntrinsics,
    CutPose,
    Detection,
    DetectionResult,
    DetectStatus,
    Frame,
    Labels,
    MotionResult,
    PlanStatus,
    Primitive,
    SceneGeometry,
    Trajectory,
)

__version__ = "0.1.0"

_LAZY = {
    "plan_pick": ("harvest.pick.pipeline", "plan_pick"),
    "PickPlan": ("harvest.pick.pipeline", "PickPlan"),
    "PipelineConfig": ("harvest.pick.pipeline", "PipelineConfig"),
    "load_pipeline_config": ("harvest.pick.pipeline", "load_pipeline_config"),
    "detect": ("harvest.perception", "detect"),
    "load_robot": ("harvest.motion.robot", "load_robot"),
    "plan_motion": ("harvest.motion.motion", "plan_motion"),
    "load_motion_config": ("harvest.motion.motion_config", "load_motion_config"),
    "write_plan": ("harvest.io.plan", "write_plan"),
    "HarvestCycle": ("harvest.pick.cycle", "HarvestCycle"),
}


def __getattr__(name: str) -> Any:
    # Heavy stages (pinocchio, OMPL, open3d) load on first use, so `import harvest` stays fast.
    if name in _LAZY:
        import importlib

        mod, attr = _LAZY[name]
        return getattr(importlib.import_module(mod), attr)
    raise AttributeError(f"module 'harvest' has no attribute '{name}'")


__all__ = [
    "D435I",
    "KEYPOINT_NAMES",
    "Bunch",
    "BunchSkeleton",
    "CameraIntrinsics",
    "ConfigError",
    "CutPose",
    "Detection",
    "DetectionResult",
    "DetectStatus",
    "Frame",
    "FrameError",
    "HarvestError",
    "Labels",
    "MissingDependencyError",
    "ModelError",
    "MotionResult",
    "PlanStatus",
    "Primitive",
    "SceneGeometry",
    "Trajectory",
    "read_frame",
    "write_frame",
    *_LAZY,
]
