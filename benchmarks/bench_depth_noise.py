"""Perception on frames with more depth noise than the renderer's: how the methods degrade.

    python benchmarks/bench_depth_noise.py --frames data/heldout [--count 60] [--methods geometric auto]

Adds stereo-like Gaussian noise (sigma grows with z^2; quoted at 0.5 m) to each frame's depth,
seeded per frame, and scores detections at score >= 0.4 against the labels: 2D box precision,
recall (bunches with >= 6 keypoints in view), PCK3D@20 mm and the cut-zone error, each level
beside the unchanged frames (the baseline row, +0 mm).
"""

from __future__ import annotations

import argparse
import dataclasses
import warnings
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=Path, required=True)
    ap.add_argument("--count", type=int, default=60)
    ap.add_argument("--methods", nargs="+", default=["geometric", "auto"])
    ap.add_argument("--levels-mm", nargs="+", type=float, default=[0.0, 2.0, 4.0])
    a = ap.parse_args()
    from harvest.eval.evaluate import frame_dirs
    from harvest.eval.metrics import cut_zone_error, evaluate_detections, match_detections
    from harvest.io.frame import read_frame
    from harvest.perception import detect

    frames = [read_frame(d) for d in frame_dirs(a.frames)[: a.count]]
    print("| method | added noise at 0.5 m | 2D prec. | recall | PCK3D@20 | cut zone median mm (n) |")
    print("|---|---|---|---|---|---|")
    for method in a.methods:
        for mm in a.levels_mm:
            pairs, cz = [], []
            for i, f in enumerate(frames):
                d = np.array(f.depth, dtype=np.float32)
                ok = np.isfinite(d) & (d > 0)
                noise = np.random.default_rng(i).normal(0.0, mm / 1000.0, int(ok.sum())) * (d[ok] / 0.5) ** 2
                d[ok] += noise.astype(np.float32)
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    dets = detect(dataclasses.replace(f, depth=d), method, None).detections
                pairs.append((f.labels, dets))
                kept = [x for x in dets if x.score >= 0.4]
                m = match_detections(f.labels.bunches, kept)
                cz += [cut_zone_error(f.labels.bunches[g], kept[k]) for g, k in m.pairs]
            s = evaluate_detections(pairs, min_score=0.4, folds=1)
            cz = [c for c in cz if np.isfinite(c)]
            med = f"{np.median(cz):.1f} ({len(cz)})" if cz else "n/a"
            print(f"| {method} | +{mm:.0f} mm | {s['precision_2d']:.3f} | {s['recall_2d_6kp']:.3f} | "
                  f"{s['pck3d_20mm_global']:.3f} | {med} |", flush=True)


if __name__ == "__main__":
    main()
