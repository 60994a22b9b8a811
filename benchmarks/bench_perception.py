"""Latency of the geometric perception method, per frame and per detected bunch.

    python benchmarks/bench_perception.py [--frames DIR] [--count 30] [--seed 200000]

Renders ``count`` frames (or reads the frame folders in DIR), runs ``detect_geometric`` on each
and prints median and p95 of wall and CPU time next to the baseline: TPD's point-cloud module,
28 ms per tomato (our goal: <= 20 ms per bunch, issue 12). CPU time is printed as well because the
2-core machine is shared: wall time includes waiting for the other processes. Also times the
RANSAC sphere fit on its own (300 points, 30 % outliers).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

BASELINE_MS = 28.0  # TPD §3.3: point-cloud processing per tomato
GOAL_MS = 20.0  # issue 12


def _frames(args):
    if args.frames is not None:
        from harvest.eval.evaluate import frame_dirs
        from harvest.io.frame import read_frame

        return [read_frame(d) for d in frame_dirs(args.frames)[: args.count]]
    from harvest.scene.dataset import make_scene

    return [make_scene(s)[1].frame for s in range(args.seed, args.seed + args.count)]


def _row(name: str, values: np.ndarray, baseline: str) -> str:
    return f"{name:34s} {np.median(values):8.1f} {np.percentile(values, 95):8.1f}   {baseline}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=Path, default=None)
    ap.add_argument("--count", type=int, default=30)
    ap.add_argument("--seed", type=int, default=200000)
    args = ap.parse_args()

    from harvest.perception.geometric import detect_geometric
    from harvest.perception.sphere import fit_sphere_ransac, sample_sphere_cap

    frames = _frames(args)
    detect_geometric(frames[0])  # warm-up: imports, config, LUTs
    wall, cpu, n, stages = [], [], [], {}
    for f in frames:
        t, c = time.perf_counter(), time.process_time()
        res = detect_geometric(f)
        wall.append(1000 * (time.perf_counter() - t))
        cpu.append(1000 * (time.process_time() - c))
        n.append(len(res.detections))
        for k, v in res.timings_ms.items():
            stages.setdefault(k, []).append(v)
    wall, cpu, n = np.array(wall), np.array(cpu), np.array(n)
    has = n > 0
    print(f"{len(frames)} frames, {n.sum()} detections ({n.mean():.2f} per frame)")
    print(f"{'[ms]':34s} {'median':>8s} {'p95':>8s}   baseline")
    print(_row("per frame, wall", wall, ""))
    print(_row("per frame, CPU", cpu, ""))
    print(
        _row("per bunch, wall", wall[has] / n[has], f"TPD {BASELINE_MS:.0f} ms/tomato, goal <= {GOAL_MS:.0f}")
    )
    print(
        _row("per bunch, CPU", cpu[has] / n[has], f"TPD {BASELINE_MS:.0f} ms/tomato, goal <= {GOAL_MS:.0f}")
    )
    for k, v in stages.items():
        print(_row(f"  stage {k} (wall, per frame)", np.array(v), ""))
    rng = np.random.default_rng(0)
    times = []
    for i in range(50):
        c = np.array([0.0, 0.0, 0.5]) + rng.normal(0, 0.02, 3)
        pts = sample_sphere_cap(c, 0.025, 210, np.zeros(3), np.radians(60), rng) + rng.normal(
            0, 0.001, (210, 3)
        )
        pts = np.r_[pts, c + rng.uniform(-0.05, 0.05, (90, 3))]
        t = time.perf_counter()
        fit_sphere_ransac(
            pts, threshold=0.003, r_min=0.012, r_max=0.04, iterations=48, viewpoint=np.zeros(3), rng=i
        )
        times.append(1000 * (time.perf_counter() - t))
    print(
        _row(
            "RANSAC sphere, 300 pts, 30 % out", np.array(times), "LIBRARY_NOTES: ~30 ms (numpy RANSAC + LSQ)"
        )
    )


if __name__ == "__main__":
    main()
