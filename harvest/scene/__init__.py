"""Synthetic greenhouse tomato scenes: procedural plants, a RealSense-like renderer, datasets.

    from harvest.scene import make_scene
    plant, rf = make_scene(seed=0)      # rf.frame is a harvest.types.Frame with labels + scene
"""

from typing import Any

# Loaded on first use: a plan imports harvest.scene.camera (look_at) and needs neither the
# plant generator nor the renderer.
_LAZY = {
    "sample_camera_pose": "harvest.scene.camera",
    "sample_intrinsics": "harvest.scene.camera",
    "make_scene": "harvest.scene.dataset",
    "render_dataset": "harvest.scene.dataset",
    "POSE_CLASSES": "harvest.scene.plant",
    "BunchTruth": "harvest.scene.plant",
    "Plant": "harvest.scene.plant",
    "PlantConfig": "harvest.scene.plant",
    "generate_plant": "harvest.scene.plant",
    "load_plant_config": "harvest.scene.plant",
    "PART_IDS": "harvest.scene.render",
    "RenderConfig": "harvest.scene.render",
    "RenderedFrame": "harvest.scene.render",
    "load_render_config": "harvest.scene.render",
    "render_frame": "harvest.scene.render",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'harvest.scene' has no attribute '{name}'")


__all__ = sorted(_LAZY)
