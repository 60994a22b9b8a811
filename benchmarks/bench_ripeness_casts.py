"""The harvest rule under colour casts and other foliage greens: how many ripe trusses it calls
ripe and how many green ones it calls ripe, per cast, for the colour hue alone (the rule before
the foliage white balance) and for today's `with_ripeness`.

    python benchmarks/bench_ripeness_casts.py [--seeds 200000:200030] [--plot docs/ripeness_casts.png]

Each held-out frame is rendered once; a cast multiplies every pixel in linear light (a lamp or
a camera's white balance), a foliage palette only the stem, peduncle, calyx and leaf pixels
(another renderer's or cultivar's green; the part map says which). The truss ripeness comes
from the labelled keypoints, so only the colour reading is measured.
"""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np

from harvest.perception.ripeness import _srgb_to_linear, estimate_ripeness, linear_to_srgb, with_ripeness
from harvest.pick.pipeline import is_ripe, load_pipeline_config
from harvest.scene.dataset import make_scene
from harvest.scene.render import PART_IDS
from harvest.types import Detection, DetectionResult, DetectStatus

CASTS = {
    "none": (1.0, 1.0, 1.0), "warm": (1.3, 1.0, 0.7), "warm, strong": (1.5, 1.0, 0.55), "cool": (0.75, 1.0, 1.3),
    "magenta LED": (1.3, 0.75, 1.3), "magenta LED, strong": (1.5, 0.6, 1.6), "green": (0.85, 1.15, 0.85),
}
PALETTES = {"bluer foliage": (0.8, 1.0, 1.5), "yellower foliage": (1.5, 1.0, 0.6), "deeper green foliage": (0.6, 1.0, 0.6),
            "greyer foliage": (1.6, 1.0, 1.6)}
FOLIAGE_PARTS = tuple(PART_IDS[n] for n in ("stem", "peduncle", "subpeduncle", "calyx", "leaf"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="200000:200030", help="held-out seeds a:b")
    ap.add_argument("--plot", default=None, help="also draw the table as a PNG here")
    args = ap.parse_args()
    a, b = (int(x) for x in args.seeds.split(":"))
    cfg = load_pipeline_config()
    rows = {k: np.zeros((2, 4), int) for k in (*CASTS, *PALETTES)}  # [hue only, today] x [ripe called, ripe, green called, green]
    for seed in range(a, b):
        _, rf = make_scene(seed, split="heldout")
        fr = rf.frame
        dets = tuple(Detection(x.bbox2d, x.bbox3d, x.kpts2d, x.kpts3d, x.visibility, x.fruit_radius) for x in fr.labels.bunches)
        lin = _srgb_to_linear(fr.rgb.astype(np.float64))
        for name in rows:
            if name in CASTS:
                img = lin * np.asarray(CASTS[name])
            else:
                img = lin.copy()
                fol = np.isin(rf.part, FOLIAGE_PARTS)
                img[fol] *= np.asarray(PALETTES[name])
            f2 = dataclasses.replace(fr, rgb=linear_to_srgb(img))
            today = with_ripeness(f2, DetectionResult(DetectStatus.OK, "", dets)).detections
            for d, d1, truth in zip(dets, today, fr.labels.bunches):
                if truth.ripeness is None:
                    continue
                r0 = estimate_ripeness(f2, d)
                d0 = dataclasses.replace(d, ripeness=r0.truss, ripeness_sigma=r0.sigma, fruit_ripeness=r0.fruits)
                col = 0 if truth.ripeness >= 0.5 else 2
                for i, dd in enumerate((d0, d1)):
                    rows[name][i, col + 1] += 1
                    rows[name][i, col] += bool(dd.ripeness is not None and is_ripe(dd, cfg))
    print(f"{b - a} held-out frames (seeds {a}-{b - 1}), labelled keypoints; ripe = true ripeness >= 0.5\n")
    print("| cast or palette | ripe called ripe: hue alone | today | green called ripe: hue alone | today |")
    print("|---|---|---|---|---|")
    for name, r in rows.items():
        print(f"| {name} | {r[0, 0]}/{r[0, 1]} | {r[1, 0]}/{r[1, 1]} | {r[0, 2]}/{r[0, 3]} | {r[1, 2]}/{r[1, 3]} |")
    if args.plot:
        _plot(rows, args.plot, b - a)


def _plot(rows: dict[str, np.ndarray], path: str, n_frames: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(rows)
    y = np.arange(len(names))
    fig, axes = plt.subplots(1, 2, figsize=(10, 0.42 * len(names) + 1.4), sharey=True)
    for ax, col, title in ((axes[0], 2, "green trusses called ripe (lower is safer)"),
                           (axes[1], 0, "ripe trusses called ripe (higher picks more)")):
        for i, (label, colour, dy) in enumerate((("hue alone", "#c44e52", -0.2), ("today", "#4c72b0", 0.2))):
            share = [rows[k][i, col] / max(rows[k][i, col + 1], 1) for k in names]
            ax.barh(y + dy, share, height=0.38, color=colour, label=label)
            for yy, k, v in zip(y, names, share):
                ax.text(v + 0.01, yy + dy, f"{rows[k][i, col]}/{rows[k][i, col + 1]}", va="center", fontsize=7)
        ax.set_title(title, fontsize=10)
        ax.set_xlim(0, 1)
        ax.xaxis.set_major_formatter(matplotlib.ticker.PercentFormatter(1.0))
        ax.grid(axis="x", alpha=0.3)
    axes[0].set_yticks(y, names)
    axes[0].invert_yaxis()
    axes[1].legend(loc="lower right", fontsize=9)
    fig.suptitle(f"The harvest rule under colour casts and foliage palettes ({n_frames} held-out frames, labelled keypoints)",
                 fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
