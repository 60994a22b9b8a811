"""Synthetic greenhouse tomato scenes: procedural plants, a RealSense-like renderer, datasets.

    from harvest.scene import make_scene
    plant, rf = make_scene(seed=0)      # rf.frame is a harvest.types.Frame with labels + scene
"""

from harvest.scene.camera import sample_camera_pose, sample_intrinsics
from harvest.scene.dataset import make_scene, render_dataset
from harvest.scene.plant import (
    POSE_CLASSES,
    BunchTruth,
    Plant,
    PlantConfig,
    generate_plant,
    load_plant_config,
)
from harvest.scene.render import PART_IDS, RenderConfig, RenderedFrame, load_render_config, render_frame

__all__ = [
    "PART_IDS",
    "POSE_CLASSES",
    "BunchTruth",
    "Plant",
    "PlantConfig",
    "RenderConfig",
    "RenderedFrame",
    "generate_plant",
    "load_plant_config",
    "load_render_config",
    "make_scene",
    "render_dataset",
    "render_frame",
    "sample_camera_pose",
    "sample_intrinsics",
]
