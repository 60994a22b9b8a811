"""Perception on the held-out split region by region: which unseen plant or camera region costs what.

    python benchmarks/bench_heldout_regions.py --frames data/heldout [--methods auto geometric]
        [--limit 150] [--min-score 0.4] [--model DIR] [--out runs/regions]

Each frame of the 'heldout' split draws some of the generator's held-out parameter regions
(knee length, fruit radius, stem lean, 8 fruits, rachis length, camera distance, disparity
noise, camera model: configs/plant.yaml, configs/render.yaml) inside their ranges and the rest
as training does (harvest.scene.split). The frame's seed, from its folder name
(``frame_<seed>``, as ``harvest render`` writes it), says which (harvest.scene.dataset.heldout_regions).
Per region this scores the frames inside it beside the held-out frames outside it, with the
metrics of ``harvest eval`` at score >= ``--min-score``: 2D box precision, recall (bunches with
>= 6 keypoints in view), PCK3D@20 mm and the cut-zone error. Prints one table per method and
writes ``summary.json`` and ``regions_<method>.png``.
"""

from __future__ import annotations

import argparse
import json
import re
import warnings
from pathlib import Path

KEYS = ("precision_2d", "recall_2d_6kp", "pck3d_20mm_global")


def _seed(folder: Path) -> int:
    m = re.fullmatch(r"frame_(\d+)", folder.name)
    if m is None:
        raise SystemExit(f"{folder}: the folder name carries no seed (expected frame_<seed>, as harvest render writes)")
    return int(m.group(1))


def _score(pairs: list, sel, min_score: float) -> dict:
    """The metrics of the frames ``sel`` of ``pairs``, one fold."""
    from harvest.eval.metrics import evaluate_detections

    sel = list(sel)
    metrics = evaluate_detections([pairs[i] for i in sel], min_score=min_score, folds=1)
    cz = metrics["cut_zone_mm"]
    return {"frames": len(sel), **{k: metrics[k] for k in KEYS}, "cut_zone_median": cz["median"],
            "within_10mm": cz["within_10mm"], "cut_zones": cz["n"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=Path, required=True, help="frames of harvest render --split heldout")
    ap.add_argument("--methods", nargs="+", default=["auto", "geometric"])
    ap.add_argument("--limit", type=int, default=None)
    ap.add_argument("--min-score", type=float, default=0.4)
    ap.add_argument("--model", type=Path, default=None)
    ap.add_argument("--out", type=Path, default=Path("runs/regions"))
    a = ap.parse_args()
    from tqdm import tqdm

    from harvest.eval.coaxiality import gt_fruit_axes
    from harvest.eval.evaluate import frame_dirs
    from harvest.io.frame import read_frame
    from harvest.perception import detect
    from harvest.scene.dataset import heldout_regions
    from harvest.scene.plant import load_plant_config
    from harvest.scene.render_config import load_render_config

    dirs = frame_dirs(a.frames)[: a.limit]
    seeds = [_seed(d) for d in dirs]
    pc, rc = load_plant_config(), load_render_config()  # once, not per seed
    regions = [heldout_regions(s, pc, rc) for s in seeds]
    names = sorted(set().union(*regions))
    a.out.mkdir(parents=True, exist_ok=True)
    summary: dict[str, dict] = {}
    for method in a.methods:
        pairs = []
        for d in tqdm(dirs, desc=f"detect {method}", unit="frame"):
            frame = read_frame(d)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                res = detect(frame, method, a.model)
            axes = gt_fruit_axes(frame.labels, frame.scene, frame.T_base_camera) if frame.scene else None
            pairs.append((frame.labels, res.detections, axes, frame.camera))
        rows = {"all": {"in": _score(pairs, range(len(pairs)), a.min_score), "out": None}}
        for n in names:
            inside = [i for i, r in enumerate(regions) if n in r]
            outside = [i for i, r in enumerate(regions) if n not in r]
            rows[n] = {"in": _score(pairs, inside, a.min_score),
                       "out": _score(pairs, outside, a.min_score)}
        summary[method] = rows
        _print(method, rows, a.min_score)
        _plot(method, rows, a.out / f"regions_{method}.png")
    (a.out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    print(f"wrote {a.out / 'summary.json'}")


def _print(method: str, rows: dict, min_score: float) -> None:
    print(f"\n{method}, score >= {min_score}: inside the region / the other held-out frames")
    head = ("region", "frames", "2D prec", "recall", "PCK3D@20", "cut zone med mm", "cut zone <= 10 mm")
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for n, r in rows.items():
        i, o = r["in"], r["out"]
        if o is None:
            cells = [f"{i['frames']}", *(f"{i[k]:.3f}" for k in KEYS), f"{i['cut_zone_median']:.1f}",
                     f"{100 * i['within_10mm']:.0f} %"]
        else:
            cells = [f"{i['frames']} / {o['frames']}", *(f"{i[k]:.3f} / {o[k]:.3f}" for k in KEYS),
                     f"{i['cut_zone_median']:.1f} / {o['cut_zone_median']:.1f}",
                     f"{100 * i['within_10mm']:.0f} / {100 * o['within_10mm']:.0f} %"]
        print(f"| {n} | " + " | ".join(cells) + " |")


def _plot(method: str, rows: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    names = [n for n in rows if rows[n]["out"] is not None]
    y = np.arange(len(names))
    fig, axes = plt.subplots(1, 3, figsize=(13, 0.45 * len(names) + 1.6), sharey=True)
    for ax, key, label in zip(axes, ("cut_zone_median", "recall_2d_6kp", "precision_2d"),
                              ("cut-zone error, median [mm]", "recall (>= 6 keypoints in view)", "2D box precision")):
        ax.barh(y + 0.2, [rows[n]["in"][key] for n in names], 0.4, label="inside the region", color="tab:red")
        ax.barh(y - 0.2, [rows[n]["out"][key] for n in names], 0.4, label="other held-out frames", color="tab:grey")
        ax.axvline(rows["all"]["in"][key], color="k", lw=0.8, ls="--")
        ax.set_xlabel(label)
    axes[0].set_yticks(y, names)
    axes[0].invert_yaxis()
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=2, fontsize=9)
    fig.suptitle(f"{method} on the held-out split, region by region (dashed: all held-out frames)")
    fig.tight_layout(rect=(0, 0.06, 1, 1))
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    main()
