"""Figures: delta distributions like TPMv2 Figs. 10-13, and detections drawn on a frame.

Uses matplotlib's object API (no pyplot, no display needed) and PIL for the overlays.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from harvest.io.frame import write_atomic
from harvest.types import KEYPOINT_NAMES, Bunch, Frame

SKELETON = (("S1", "S2"), ("S2", "P3"), ("P3", "P4"), ("P4", "P5"))
"""Keypoint pairs drawn as lines (stem, peduncle)."""


def _figure(w: float, h: float):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w, h), dpi=110)
    FigureCanvasAgg(fig)
    return fig


def _save(fig, path: Path) -> Path:
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", bbox_inches="tight")
    write_atomic(path, buf.getvalue())
    return path


def _boxplot(
    ax, data: dict[str, dict[str, list[float]]], frames: Sequence[str], unit: str, thr: float
) -> None:
    names = [k for k in KEYPOINT_NAMES if any(data[f].get(k) for f in frames)]
    colours = ("tab:blue", "tab:orange")
    width = 0.8 / len(frames)
    for i, f in enumerate(frames):
        vals = [data[f].get(k) or [np.nan] for k in names]
        pos = np.arange(len(names)) + (i - (len(frames) - 1) / 2) * width
        bp = ax.boxplot(
            vals, positions=pos, widths=width * 0.9, whis=(5, 95), showfliers=False, patch_artist=True
        )
        for b in bp["boxes"]:
            b.set_facecolor(colours[i])
            b.set_alpha(0.6)
        ax.plot(
            [],
            [],
            color=colours[i],
            lw=6,
            alpha=0.6,
            label=f.split("_")[1].replace("global", "GCS").replace("local", "LCS"),
        )
        p90 = [np.percentile(v, 90) if len(v) and np.isfinite(v).any() else np.nan for v in vals]
        ax.scatter(pos, p90, marker="_", color="k", s=60, zorder=3)
    ax.axhline(thr, color="r", ls="--", lw=1, label=f"PCK threshold {thr:g} {unit}")
    ax.set_xticks(np.arange(len(names)), names)
    ax.set_ylabel(f"delta [{unit}]")
    ax.set_ylim(bottom=0)
    ax.legend(loc="upper left", fontsize=8)
    ax.grid(axis="y", alpha=0.3)


def plot_metrics(metrics: dict, out_dir: Path, title: str = "") -> list[Path]:
    """Write fig10_boxes.png, fig11_delta2d.png, fig12_delta3d.png, fig13_error3d.png."""
    out_dir = Path(out_dir)
    paths = []
    deltas = metrics["deltas"]
    fig = _figure(8, 3.6)
    _boxplot(fig.add_subplot(), deltas, ("2d_global", "2d_local"), "px", 40.0)
    fig.suptitle(f"2D keypoint delta (box 25-75 %, whiskers 5-95 %, bar = 90th pct) {title}", fontsize=9)
    paths.append(_save(fig, out_dir / "fig11_delta2d.png"))

    fig = _figure(8, 3.6)
    _boxplot(fig.add_subplot(), deltas, ("3d_global", "3d_local"), "mm", 20.0)
    fig.suptitle(f"3D keypoint delta {title}", fontsize=9)
    paths.append(_save(fig, out_dir / "fig12_delta3d.png"))

    fig = _figure(10, 3.4)
    err = np.array([e for v in metrics["errors3d"].values() for e in v]).reshape(-1, 3)
    out = np.linalg.norm(err, axis=1) > 50.0 if len(err) else np.zeros(0, bool)
    for i, (a, b) in enumerate(((0, 1), (0, 2), (2, 1))):
        ax = fig.add_subplot(1, 3, i + 1)
        ax.scatter(err[~out, a], err[~out, b], s=2, alpha=0.3, color="tab:blue")
        ax.scatter(err[out, a], err[out, b], s=3, alpha=0.6, color="tab:red")
        t = np.linspace(0, 2 * np.pi, 100)
        ax.plot(50 * np.cos(t), 50 * np.sin(t), color="tab:blue", lw=1)
        ax.set_xlabel(f"{'xyz'[a]} error [mm]")
        ax.set_ylabel(f"{'xyz'[b]} error [mm]")
        ax.set_xlim(-100, 100)
        ax.set_ylim(-100, 100)
        ax.set_aspect("equal")
    share = float(out.mean()) if len(out) else float("nan")
    fig.suptitle(
        f"3D keypoint error, camera axes; circle = 50 mm, outliers {100 * share:.1f} % {title}", fontsize=9
    )
    paths.append(_save(fig, out_dir / "fig13_error3d.png"))

    fig = _figure(10, 3.0)
    boxes = metrics["boxes"]
    for i, (key, thr) in enumerate((("iou2d", 0.5), ("iou3d", 0.5), ("error_c2d", 0.4), ("error_c3d", 0.4))):
        ax = fig.add_subplot(1, 4, i + 1)
        ax.hist(boxes[key], bins=20, range=(0, 1), color="tab:green", alpha=0.7)
        ax.axvline(thr, color="r", ls="--", lw=1)
        ax.set_xlabel(key)
    fig.suptitle(f"Matched boxes: IoU and error_c {title}", fontsize=9)
    paths.append(_save(fig, out_dir / "fig10_boxes.png"))
    return paths


def draw_detections(frame: Frame, detections: Sequence[Bunch], path: Path, labels: bool = True) -> Path:
    """PNG of the RGB with each detection's 2D box, skeleton and fruits (and, thin and white,
    the ground truth when the frame has labels and ``labels`` is set)."""
    im = Image.fromarray(np.asarray(frame.rgb, dtype=np.uint8)).convert("RGB")
    dr = ImageDraw.Draw(im)
    cam = frame.camera
    if labels and frame.labels is not None:
        for b in frame.labels.bunches:
            _draw_bunch(dr, b, cam, colour=(255, 255, 255), width=1, text=False)
    palette = ((0, 255, 255), (255, 0, 255), (255, 255, 0), (0, 255, 0), (255, 128, 0))
    for i, d in enumerate(detections):
        _draw_bunch(dr, d, cam, colour=palette[i % len(palette)], width=2, text=True)
        cu, cv, w, h = d.bbox2d
        score = getattr(d, "score", None)
        if score is not None:
            dr.text((cu - w / 2 + 2, cv - h / 2 - 12), f"{score:.2f}", fill=palette[i % len(palette)])
    path = Path(path)
    import io

    buf = io.BytesIO()
    im.save(buf, format="PNG")
    write_atomic(path, buf.getvalue())
    return path


def _draw_bunch(dr: ImageDraw.ImageDraw, b: Bunch, cam, colour, width: int, text: bool) -> None:
    cu, cv, w, h = (float(x) for x in b.bbox2d)
    dr.rectangle([cu - w / 2, cv - h / 2, cu + w / 2, cv + h / 2], outline=colour, width=width)
    for a, c in SKELETON:
        if a in b.kpts2d and c in b.kpts2d:
            dr.line([tuple(b.kpts2d[a]), tuple(b.kpts2d[c])], fill=colour, width=width)
    for k, uv in b.kpts2d.items():
        u, v = float(uv[0]), float(uv[1])
        if k.startswith("O"):
            z = float(b.kpts3d[k][2]) if k in b.kpts3d else 0.5
            r = cam.fx * float(b.fruit_radius.get(k, 0.02)) / max(z, 1e-3)
            dr.ellipse([u - r, v - r, u + r, v + r], outline=colour, width=width)
            axis = getattr(b, "fruit_axis", {}).get(k)
            if axis is not None and k in b.kpts3d:
                tip = cam.project(
                    np.asarray(b.kpts3d[k]) + float(b.fruit_radius.get(k, 0.02)) * np.asarray(axis)
                )
                dr.line([(u, v), (float(tip[0]), float(tip[1]))], fill=colour, width=width)
        dr.ellipse([u - 2, v - 2, u + 2, v + 2], fill=colour)
        if text:
            dr.text((u + 4, v - 4), k, fill=colour)
