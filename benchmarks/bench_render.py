"""Synthetic RGB-D frame throughput (640x480) against the goal of 10 frames/s per core.

    python benchmarks/bench_render.py [--frames 40] [--workers 2] [--seed 1000]

Per frame, on one process: plant generation, render_frame (ray casting, shading, sensor models,
labels) and both together (make_scene), as wall time and as this process's CPU time (the latter
is less disturbed by other jobs on a shared machine). Then the dataset throughput of
``render_dataset`` (PNG writing included) over ``--workers`` processes.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from harvest.scene.camera import sample_camera_pose, sample_intrinsics  # noqa: E402
from harvest.scene.dataset import render_dataset  # noqa: E402
from harvest.scene.plant import generate_plant, load_plant_config  # noqa: E402
from harvest.scene.render import load_render_config, render_frame  # noqa: E402

GOAL_MS = 100.0  # [ms] per frame per core (10 frames/s)


def _row(name: str, ms: list[float]) -> str:
    a = np.asarray(ms)
    med, p95 = np.median(a), np.percentile(a, 95)
    return f"{name:<28} {med:8.1f} {p95:8.1f} {1e3 / med:8.1f}   {GOAL_MS:6.0f} ms  {'ok' if med <= GOAL_MS else 'MISS'}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=1000)
    args = ap.parse_args()
    pc, rc = load_plant_config(), load_render_config()
    generate_plant(0, pc)  # warm-up: imports, noise banks
    p0 = generate_plant(1, pc)
    rng = np.random.default_rng(0)
    render_frame(p0, sample_camera_pose(p0, rng, rc), sample_intrinsics(rng, rc), rc, 0)
    wall = {"generate_plant": [], "render_frame": [], "make_scene (both)": []}
    cpu = {k: [] for k in wall}
    for s in range(args.seed, args.seed + args.frames):
        t0, c0 = time.perf_counter(), time.process_time()
        plant = generate_plant(s, pc)
        t1, c1 = time.perf_counter(), time.process_time()
        rng = np.random.default_rng([s, 3])
        render_frame(plant, sample_camera_pose(plant, rng, rc), sample_intrinsics(rng, rc), rc, s)
        t2, c2 = time.perf_counter(), time.process_time()
        for d, (a, b, c) in ((wall, (t0, t1, t2)), (cpu, (c0, c1, c2))):
            d["generate_plant"].append((b - a) * 1e3)
            d["render_frame"].append((c - b) * 1e3)
            d["make_scene (both)"].append((c - a) * 1e3)
    print(f"640x480 synthetic frames, {args.frames} seeds, one process (load average {os.getloadavg()[0]:.1f})")
    print(f"{'stage':<28} {'median':>8} {'p95':>8} {'fps':>8}   {'goal':>9}")
    for title, d in (("wall", wall), ("cpu", cpu)):
        for k, v in d.items():
            print(_row(f"{k} [{title}]", v))
    with tempfile.TemporaryDirectory() as tmp:
        n = max(args.frames, 2 * args.workers)
        t = time.perf_counter()
        render_dataset(Path(tmp), args.seed, n, workers=args.workers)
        dt = time.perf_counter() - t
    print(f"render_dataset: {n} frames on {args.workers} workers in {dt:.1f} s = {n / dt:.1f} frames/s "
          f"({n / dt / args.workers:.1f} per worker; goal {1e3 / GOAL_MS:.0f} per core); "
          f"5000 frames would take {5000 / (n / dt) / 60:.1f} min")


if __name__ == "__main__":
    main()
