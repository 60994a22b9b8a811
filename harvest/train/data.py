"""Training data: render generator frames once, encode them into compact arrays (one .npz).

Rendering inside the loader capped training at ~13 img/s (LIBRARY_NOTES), so the set is
rendered up front. Per frame we keep the S x S RPN input (uint8 colour + float16 depth) and the
box targets; per labelled bunch, ``JITTERS`` ZCF patches cut at full resolution around a jittered
proposal (imitating RPN errors), with keypoint targets in the KPN grid. Heatmaps are built in
torch at train time (``harvest.train.targets``).
"""

from __future__ import annotations

import dataclasses
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from harvest.perception import tpmv2_codec as C
from harvest.perception.tpmv2_kcu import deproject
from harvest.types import FRUIT_NAMES, KEYPOINT_NAMES, Frame

MAX_BOXES = 8
JITTERS = 2
MIN_IN_VIEW = 4
DP_OK_M = 0.015
"""A GT keypoint is 'DP-trustworthy' when DP from its true 2D point lands within this [m]."""


def rpn_arrays(frame: Frame) -> tuple[np.ndarray, np.ndarray]:
    """(S, S, 3) uint8 colour and (S, S) float16 depth [m] of the RPN input."""
    rgb, d = C.rpn_arrays(frame.rgb, frame.depth)
    return rgb, d.astype(np.float16)


def seg_classes(part: np.ndarray) -> np.ndarray:
    """(H, W) harvest.scene.render.PART_IDS -> (H, W) uint8 ``tpmv2_codec.SEG_CLASSES`` index."""
    from harvest.scene.render import PART_IDS

    lut = np.zeros(max(PART_IDS.values()) + 1, np.uint8)
    for name, k in C.PART_TO_SEG.items():
        lut[PART_IDS[name]] = k
    return lut[part]


def canonical_frame(frame: Frame, seg: np.ndarray | None = None) -> tuple[Frame, np.ndarray | None]:
    """``frame`` resized to fit the network's PAD square (``tpmv2_codec.canonical``), labels and
    the (H, W) class map ``seg`` too (nearest)."""
    rgb, depth, cam, s = C.canonical(frame.rgb, frame.depth, frame.camera)
    if s == 1.0:
        return frame, seg
    if seg is not None:
        seg = C.resize_nearest(seg, cam.width, cam.height)
    labels = frame.labels
    if labels is not None:
        k = np.array([cam.width / frame.camera.width, cam.height / frame.camera.height])
        labels = dataclasses.replace(labels, bunches=tuple(C.scale_2d(b, k) for b in labels.bunches))
    return dataclasses.replace(frame, rgb=rgb, depth=depth, camera=cam, labels=labels), seg


def encode_frame(frame: Frame, rng: np.random.Generator, part: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Arrays of one labelled frame (see the module docstring); ``part`` (H, W) is the
    renderer's part mask (segmentation targets; all 'other' without it)."""
    assert frame.labels is not None
    frame, seg = canonical_frame(frame, None if part is None else seg_classes(part))
    cam = frame.camera
    rgb, dep = rpn_arrays(frame)
    boxes = np.zeros((MAX_BOXES, 13), np.float32)  # mask, bbox2d(4), proj centre(2), bbox3d(6)
    patches, targets = [], []
    labelled = frame.labels.bunches if frame.labels is not None else ()
    for i, b in enumerate([b for b in labelled if _in_view(b)][:MAX_BOXES]):
        box3d = np.asarray(b.bbox3d, float)
        boxes[i] = [1, *b.bbox2d, *cam.project(box3d[:3]), *box3d]
        for _ in range(JITTERS):
            bb = np.asarray(b.bbox2d, float).copy()
            bb[:2] += rng.normal(0, 0.04, 2) * bb[2:]
            bb[2:] *= np.exp(rng.normal(0, 0.08, 2))
            prop = box3d.copy()
            prop[:3] += rng.normal(0, 0.01, 3)
            prop[3:] *= np.exp(rng.normal(0, 0.08, 3))
            sq = C.patch_square(bb)
            raw = C.raw_patch(frame.rgb, frame.depth, cam, sq, prop[:3])
            patches.append(_pack_patch(raw))
            row = _kpt_targets(b, frame, sq, prop)
            if seg is not None:
                row[SEG0 : SEG0 + C.PG * C.PG] = C.seg_patch(seg, sq).ravel()
            targets.append(row)
    out = {"rgb": rgb, "depth": dep, "boxes": boxes, "cam": np.array([cam.cx, cam.cy], np.float32)}
    k = len(patches)
    out["p_col"] = np.stack(patches)[:, :3].astype(np.uint8) if k else np.zeros((0, 3, C.P, C.P), np.uint8)
    out["p_xyz"] = (
        np.stack(patches)[:, 3:].astype(np.float16) if k else np.zeros((0, 4, C.P, C.P), np.float16)
    )
    out["p_tgt"] = np.stack(targets).astype(np.float32) if k else np.zeros((0, N_TGT), np.float32)
    return out


def _in_view(b) -> bool:
    """Train on bunches with >= MIN_IN_VIEW keypoints in the image and the box centre in the pad."""
    n = sum(v != "out_of_view" for v in b.visibility.values())
    return n >= MIN_IN_VIEW and 0 <= b.bbox2d[0] < C.PAD and 0 <= b.bbox2d[1] < C.PAD


def _pack_patch(raw: np.ndarray) -> np.ndarray:
    col = np.clip((raw[:3] + 0.5) * 255.0 + 0.5, 0, 255)
    return np.concatenate([col, raw[3:]])


N_K = len(KEYPOINT_NAMES)
# per-patch target row: square(3) proposal box3d(6) then per keypoint:
# present, cell_u, cell_v, dx, dy, dz (zero-centred /XYZ_UNIT), dp_ok, radius/XYZ_UNIT;
# then the PG x PG part-class map (SEG_CLASSES index, row-major), then the 3D box delta (6)
SEG0 = 9 + 8 * N_K
N_TGT = SEG0 + C.PG * C.PG + 6


def _kpt_targets(b, frame: Frame, sq: np.ndarray, prop: np.ndarray) -> np.ndarray:
    row = np.zeros(N_TGT, np.float32)
    row[:3], row[3:9] = sq, prop
    for j, name in enumerate(KEYPOINT_NAMES):
        if name not in b.kpts2d or name not in b.kpts3d:
            continue
        uv, p = np.asarray(b.kpts2d[name], float), np.asarray(b.kpts3d[name], float)
        cell = C.pixels_to_patch(uv, sq)
        inside = bool(np.all((cell >= 0) & (cell < C.PG)))
        r = float(b.fruit_radius.get(name, 0.0)) if name in FRUIT_NAMES else 0.0
        if name in FRUIT_NAMES and r <= 0:
            r = 0.022
        dp, _ = deproject(frame.depth, frame.camera, uv, r)
        ok = dp is not None and float(np.linalg.norm(dp - p)) < DP_OK_M
        row[9 + 8 * j : 9 + 8 * (j + 1)] = [
            float(inside),
            *cell,
            *((p - prop[:3]) / C.XYZ_UNIT),
            float(ok),
            r / C.XYZ_UNIT,
        ]
    row[-6:] = (np.asarray(b.bbox3d, float) - prop) / C.XYZ_UNIT
    return row


def _render_one(args: tuple[int, Any, Any, str]) -> dict[str, np.ndarray]:
    seed, plant_cfg, render_fn, split = args
    from harvest.scene.dataset import make_scene

    rcfg = render_fn(seed) if callable(render_fn) else render_fn
    _, rendered = make_scene(seed, plant_config=plant_cfg, render_config=rcfg, split=split)
    return encode_frame(rendered.frame, np.random.default_rng([seed, 7]), rendered.part)


def build_cache(
    path: Path,
    seeds: list[int],
    plant_config=None,
    render_config=None,
    workers: int = 2,
    progress: bool = True,
    split: str = "all",
) -> Path:
    """Render ``seeds`` and save the encoded arrays to ``path`` (.npz). ``render_config`` may be a
    callable seed -> RenderConfig (domain randomisation), picklable."""
    from tqdm import tqdm

    jobs = [(s, plant_config, render_config, split) for s in seeds]
    if workers > 1:
        with ProcessPoolExecutor(workers) as ex:
            frames = list(
                tqdm(
                    ex.map(_render_one, jobs, chunksize=8),
                    total=len(jobs),
                    disable=not progress,
                    desc="render",
                )
            )
    else:
        frames = [_render_one(j) for j in tqdm(jobs, disable=not progress, desc="render")]
    return save_cache(path, frames)


def save_cache(path: Path, frames: list[dict[str, np.ndarray]]) -> Path:
    counts = np.array([len(f["p_tgt"]) for f in frames])
    arrays = {k: np.stack([f[k] for f in frames]) for k in ("rgb", "depth", "boxes", "cam")}
    for k in ("p_col", "p_xyz", "p_tgt"):
        arrays[k] = np.concatenate([f[k] for f in frames])
    arrays["p_frame"] = np.repeat(np.arange(len(frames)), counts)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.npz")
    np.savez(tmp, **arrays)  # type: ignore[arg-type]  # numpy's stubs take **kwds as allow_pickle
    tmp.replace(path)
    return path


def merge_caches(paths: list[Path], path: Path) -> Path:
    """Concatenate caches (e.g. rendered in chunks) into one."""
    parts = [load_cache(p) for p in paths]
    offsets = np.cumsum([0] + [len(c["rgb"]) for c in parts[:-1]])
    arrays = {k: np.concatenate([c[k] for c in parts]) for k in parts[0] if k != "p_frame"}
    arrays["p_frame"] = np.concatenate([c["p_frame"] + o for c, o in zip(parts, offsets)])
    tmp = path.with_suffix(".tmp.npz")
    np.savez(tmp, **arrays)  # type: ignore[arg-type]  # numpy's stubs take **kwds as allow_pickle
    tmp.replace(path)
    return path


def load_cache(path: Path) -> dict[str, np.ndarray]:
    with np.load(path) as z:
        return {k: z[k] for k in z.files}
