"""Preview mosaics of synthetic frames: RGB with labels drawn, coloured depth, part and instance
masks. A leaf module (nothing in the pipeline imports it)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from harvest.scene.render import RenderedFrame
from harvest.types import FRUIT_NAMES, Frame

VIS_COLOURS = {"visible": (60, 255, 60), "occluded": (255, 210, 0), "no_depth": (0, 200, 255),
               "out_of_view": (160, 160, 160)}
PART_COLOURS = np.array([
    [0, 0, 0], [40, 160, 40], [230, 230, 60], [250, 140, 220], [230, 40, 40], [20, 90, 20], [120, 220, 120],
    [200, 200, 200], [70, 70, 110],
], dtype=np.uint8)
_SKELETON = (("S1", "S2"), ("S2", "P3"), ("P3", "P4"), ("P4", "P5"))


def colour_depth(depth: np.ndarray, near: float = 0.25, far: float = 2.5) -> np.ndarray:
    """(H, W) depth [m] -> (H, W, 3) uint8 turbo colours; no data is black."""
    import matplotlib

    v = np.clip((depth - near) / (far - near), 0, 1)
    img = (matplotlib.colormaps["turbo"](v)[..., :3] * 255).astype(np.uint8)
    img[depth <= 0] = 0
    return img


def draw_labels(frame: Frame) -> np.ndarray:
    """The RGB image with each in-view bunch's box, skeleton and keypoints (coloured by
    visibility: green visible, yellow occluded, cyan no depth)."""
    im = Image.fromarray(frame.rgb)
    d = ImageDraw.Draw(im)
    if frame.labels is None:
        return np.asarray(im)
    for i, b in enumerate(frame.labels.bunches):
        if all(v == "out_of_view" for v in b.visibility.values()):
            continue
        cu, cv, w, h = (float(x) for x in b.bbox2d)
        d.rectangle([cu - w / 2, cv - h / 2, cu + w / 2, cv + h / 2], outline=(255, 255, 255))
        d.text((cu - w / 2 + 2, cv - h / 2 + 1), f"#{i}", fill=(255, 255, 255))
        kp = {k: tuple(float(x) for x in v) for k, v in b.kpts2d.items()}
        for a, c in _SKELETON:
            if a in kp and c in kp:
                d.line([kp[a], kp[c]], fill=(255, 255, 255), width=2)
        for f in FRUIT_NAMES:
            if f in kp and "P5" in kp and "P4" in kp:
                d.line([kp[f], kp["P4"] if FRUIT_NAMES.index(f) < 3 else kp["P5"]], fill=(200, 200, 200), width=1)
        for k, (u, v) in kp.items():
            col = VIS_COLOURS[b.visibility.get(k, "visible")]
            r = 4 if k in FRUIT_NAMES else 3
            d.ellipse([u - r, v - r, u + r, v + r], outline=col, width=2)
            d.text((u + 5, v - 6), k, fill=col)
    return np.asarray(im)


def preview_image(rf: RenderedFrame) -> np.ndarray:
    """2x2 mosaic (H*2, W*2, 3): labelled RGB | coloured depth / part mask | instance mask."""
    inst = rf.instance
    palette = np.random.default_rng(7).integers(60, 255, (max(int(inst.max()) + 1, 2), 3)).astype(np.uint8)
    palette[0] = 0
    top = np.concatenate([draw_labels(rf.frame), colour_depth(rf.frame.depth)], axis=1)
    bottom = np.concatenate([PART_COLOURS[rf.part], palette[inst]], axis=1)
    return np.concatenate([top, bottom], axis=0)


def batch_preview(folders: list[Path], columns: int = 3) -> np.ndarray:
    """Mosaic of several frame folders' preview.png, each scaled to half size."""
    tiles = []
    for f in folders:
        im = Image.open(Path(f) / "preview.png").convert("RGB")
        tiles.append(im)
    # captures differ in size: every tile gets the first one's half-size width, aspect kept
    w = tiles[0].width // 2
    h = max(round(t.height * w / t.width) for t in tiles)
    arrays = [np.asarray(t.resize((w, round(t.height * w / t.width)), Image.Resampling.BILINEAR)) for t in tiles]
    rows = (len(arrays) + columns - 1) // columns
    out = np.zeros((rows * h, min(columns, len(arrays)) * w, 3), dtype=np.uint8)
    for i, a in enumerate(arrays):
        r, c = divmod(i, columns)
        out[r * h : r * h + a.shape[0], c * w : (c + 1) * w] = a
    return out
