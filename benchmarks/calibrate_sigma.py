"""Measure the 3D error of detected keypoints by how they were obtained (``method3d``).

    python benchmarks/calibrate_sigma.py data/val [--method auto] [--limit 100] [--model DIR]

Prints, per method3d and for the cut zone, the 68th-percentile 3D error (a 1-sigma for a
roughly normal error) and the median, next to ``harvest.perception.refine.SIGMA_BY_METHOD``,
whose values the planner's margins come from; then the calibration of the detections' own
``sigma3d`` (what the planner uses) by range: the share of 3D errors within 1 and 2 sigma
(goal 60-75 % within 1 sigma, issue 26). Run it on frames training never saw.
"""

from __future__ import annotations

import argparse
import warnings
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dataset", type=Path)
    ap.add_argument("--method", default="auto")
    ap.add_argument("--limit", type=int, default=None)
    ap.add_argument("--model", type=Path, default=None)
    a = ap.parse_args()
    from harvest.eval.evaluate import frame_dirs
    from harvest.eval.metrics import cut_zone_error, match_detections
    from harvest.io.frame import read_frame
    from harvest.perception import detect
    from harvest.perception.refine import SIGMA_BY_METHOD

    errs: dict[str, list[float]] = {}
    cz: dict[str, list[float]] = {}
    calib: list[tuple[str, float, float, float]] = []  # method3d, range z [m], error [m], sigma3d [m]
    for d in frame_dirs(a.dataset)[: a.limit]:
        f = read_frame(d)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            res = detect(f, a.method, a.model)
        m = match_detections(f.labels.bunches, res.detections)
        for gi, di in m.pairs:
            g, p = f.labels.bunches[gi], res.detections[di]
            for k, v in p.kpts3d.items():
                if k in g.kpts3d:
                    e = float(np.linalg.norm(v - g.kpts3d[k]))
                    errs.setdefault(p.method3d.get(k, "?"), []).append(e)
                    if k in p.sigma3d:
                        calib.append((p.method3d.get(k, "?"), float(g.kpts3d[k][2]), e, float(p.sigma3d[k])))
            c = cut_zone_error(g, p)
            if np.isfinite(c):
                cz.setdefault(p.method3d.get("P3", "?"), []).append(c / 1000.0)
    print("| method3d | n | median mm | p68 mm (1-sigma) | SIGMA_BY_METHOD mm |\n|---|---|---|---|---|")
    for k, v in sorted(errs.items()):
        print(f"| {k} | {len(v)} | {1e3 * np.median(v):.1f} | {1e3 * np.percentile(v, 68):.1f} | "
              f"{1e3 * SIGMA_BY_METHOD.get(k, float('nan')):.0f} |")
    for k, v in sorted(cz.items()):
        print(f"| cut zone, P3 by {k} | {len(v)} | {1e3 * np.median(v):.1f} | {1e3 * np.percentile(v, 68):.1f} | |")
    if not calib:
        return
    print("\ncalibration of sigma3d (every matched keypoint): share of 3D errors within 1 and 2 sigma, by range")
    print("| method3d | range | n | median error mm | median sigma mm | <= 1 sigma | <= 2 sigma |\n|---|---|---|---|---|---|---|")
    meth = np.array([c[0] for c in calib])
    z, e, sg = (np.array([c[i] for c in calib]) for i in (1, 2, 3))
    bins = ((0.0, 0.4, "< 0.4 m"), (0.4, 0.8, "0.4-0.8 m"), (0.8, 9.0, ">= 0.8 m"))
    for m in [*sorted(set(meth)), "all"]:
        for lo, hi, name in bins:
            sel = ((meth == m) | (m == "all")) & (z >= lo) & (z < hi)
            if sel.sum() < 5:
                continue
            print(f"| {m} | {name} | {int(sel.sum())} | {1e3 * np.median(e[sel]):.1f} | {1e3 * np.median(sg[sel]):.1f} | "
                  f"{np.mean(e[sel] <= sg[sel]):.2f} | {np.mean(e[sel] <= 2 * sg[sel]):.2f} |")


if __name__ == "__main__":
    main()
