"""Seeded synthetic datasets: one seed -> one plant + one frame, written as frame folders.

``render_dataset`` writes ``out/frame_{seed:06d}/`` with the harvest.io frame files (rgb.png,
depth.png, camera.json, labels.json, scene.json) plus ``instance.png`` (uint16: bunch index + 1,
0 = none) and ``part.png`` (uint8 part ids, harvest.scene.render.PART_IDS). Folders that are
already complete are skipped, so an interrupted run can be resumed. Same seed => same bytes.
"""

from __future__ import annotations

import dataclasses
import io as _io
import json
import os
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
from PIL import Image

from harvest.io.frame import scene_to_json, write_atomic, write_frame
from harvest.scene.camera import sample_camera_model, sample_camera_pose, sample_close_pose
from harvest.scene.plant import Plant, PlantConfig, generate_plant, load_plant_config
from harvest.scene.render import RenderedFrame, render_frame
from harvest.scene.render_config import RenderConfig, load_render_config
from harvest.scene.split import apply_split, choose_heldout, split_dims
from harvest.types import CameraIntrinsics

FRAME_FILES = ("rgb.png", "depth.png", "camera.json", "labels.json", "scene.json", "instance.png", "part.png")
"""What a complete synthetic frame folder holds."""


def _chosen(seed: int, pc: PlantConfig, rc: RenderConfig) -> set[tuple[int, str]]:
    return choose_heldout(np.random.default_rng([int(seed), 9]), split_dims(pc, rc))


def split_configs(seed: int, pc: PlantConfig, rc: RenderConfig, split: str = "all") -> tuple[PlantConfig, RenderConfig]:
    """The plant and render configs frame ``seed`` of ``split`` draws from (harvest.scene.split)."""
    chosen = _chosen(seed, pc, rc) if split == "heldout" else set()
    return (apply_split(pc, split, {n for i, n in chosen if i == 0}),
            apply_split(rc, split, {n for i, n in chosen if i == 1}))


def heldout_regions(seed: int, plant_config: PlantConfig | None = None,
                    render_config: RenderConfig | None = None) -> frozenset[str]:
    """Names of the held-out parameter regions frame ``seed`` of the 'heldout' split draws inside
    (plant and render range fields, 'camera' for the held-out camera models); the others it
    draws as training does. For reporting results region by region."""
    pc = plant_config if plant_config is not None else load_plant_config()
    rc = render_config if render_config is not None else load_render_config()
    return frozenset(n for _, n in _chosen(seed, pc, rc))


def scene_camera(seed: int, split: str = "all", plant_config: PlantConfig | None = None,
                 render_config: RenderConfig | None = None) -> tuple[Plant, np.ndarray, CameraIntrinsics, RenderConfig]:
    """What :func:`make_scene` renders, before rendering: (plant, T_base_camera, camera, render
    config), so the same camera can render the plant again after it changed (a harvest cycle)."""
    pc = plant_config if plant_config is not None else load_plant_config()
    rc = render_config if render_config is not None else load_render_config()
    pc, rc = split_configs(seed, pc, rc, split)
    plant = generate_plant(seed, pc)
    if rc.close_share > 0:  # its own stream: without close views every frame is as before
        rng_close = np.random.default_rng([int(seed), 12])
        if rng_close.random() < rc.close_share:
            T = sample_close_pose(plant, rng_close, rc)
            camera, rc = sample_camera_model(rng_close, dataclasses.replace(rc, cameras=rc.close_cameras))
            return plant, T, camera, rc
    rng = np.random.default_rng([int(seed), 3])
    T = sample_camera_pose(plant, rng, rc)
    camera, rc = sample_camera_model(rng, rc)
    return plant, T, camera, rc


def make_scene(seed: int, plant_config: PlantConfig | None = None,
               render_config: RenderConfig | None = None, split: str = "all") -> tuple[Plant, RenderedFrame]:
    """One deterministic plant and one frame of it from ``seed``, drawn from ``split``
    ('all': the configs' full ranges; 'train' / 'heldout': see harvest.scene.split)."""
    plant, T, camera, rc = scene_camera(seed, split, plant_config, render_config)
    return plant, render_frame(plant, T, camera, rc, seed)


def frame_dir(out: Path, seed: int) -> Path:
    return Path(out) / f"frame_{seed:06d}"


def _png(arr: np.ndarray) -> bytes:
    buf = _io.BytesIO()
    Image.fromarray(arr).save(buf, format="PNG", compress_level=1)
    return buf.getvalue()


def write_rendered(folder: Path, rf: RenderedFrame) -> Path:
    """Write a frame folder plus its masks (instance.png last: it marks the folder complete).

    scene.json (~600 primitives) is written compact: the indented form costs ~0.1 s per frame
    in Python's pure-Python JSON encoder."""
    write_frame(folder, dataclasses.replace(rf.frame, scene=None))
    if rf.frame.scene is not None:
        write_atomic(folder / "scene.json", json.dumps(scene_to_json(rf.frame.scene), separators=(",", ":")) + "\n")
    write_atomic(folder / "part.png", _png(rf.part))
    write_atomic(folder / "instance.png", _png(rf.instance.astype(np.uint16)))
    return folder


def is_complete(folder: Path) -> bool:
    return all((folder / f).is_file() for f in FRAME_FILES)


def _job(args: tuple[str, int, PlantConfig, RenderConfig, bool, str]) -> str:
    out, seed, pc, rc, preview, split = args
    folder = frame_dir(Path(out), seed)
    if is_complete(folder) and (not preview or (folder / "preview.png").is_file()):
        return str(folder)
    plant, rf = make_scene(seed, pc, rc, split)
    write_rendered(folder, rf)
    if preview:
        from harvest.scene.preview import preview_image

        write_atomic(folder / "preview.png", _png(preview_image(rf)))
    return str(folder)


# 8 parameters: the public entry point: one argument per `harvest render` option
def render_dataset(out: Path, seed: int, count: int, workers: int = 2, preview: bool = False,
                   plant_config: PlantConfig | None = None, render_config: RenderConfig | None = None,
                   split: str = "all") -> list[Path]:
    """Render seeds ``seed .. seed + count - 1`` into ``out/frame_{seed:06d}/`` over ``workers``
    processes with a progress bar; ``preview`` also writes each frame's ``preview.png`` mosaic
    and a batch ``out/preview.png`` (first frames). Returns the folders in seed order."""
    from tqdm import tqdm

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    pc = plant_config if plant_config is not None else load_plant_config()
    rc = render_config if render_config is not None else load_render_config()
    jobs = [(str(out), s, pc, rc, preview, split) for s in range(seed, seed + count)]
    workers = max(1, min(workers, count, os.cpu_count() or 1))
    if workers == 1:
        paths = [_job(j) for j in tqdm(jobs, desc="render", unit="frame")]
    else:
        chunk = max(1, min(4, len(jobs) // (4 * workers)))  # small batches keep every worker busy
        with ProcessPoolExecutor(workers) as ex:
            paths = list(tqdm(ex.map(_job, jobs, chunksize=chunk), total=len(jobs), desc="render", unit="frame"))
    if preview and paths:
        from harvest.scene.preview import batch_preview

        write_atomic(out / "preview.png", _png(batch_preview([Path(p) for p in paths[:6]])))
    return [Path(p) for p in paths]
