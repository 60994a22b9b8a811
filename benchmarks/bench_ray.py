"""Simulation throughput: local process pool vs Ray, at 1 and 2 workers.

    python benchmarks/bench_ray.py --scenes 20 --seed 400000

Prints scenes per second for each backend and worker count, and Ray's overhead per scene
against the local pool at the same worker count. Each run starts from an empty folder (no resume).
Ray's time includes starting and stopping its local instance, as a user's run does.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

from harvest.sim.batch import SimOptions, simulate


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenes", type=int, default=20)
    ap.add_argument("--seed", type=int, default=400000)
    ap.add_argument("--robot", default="ur5")
    a = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench-ray-"))
    res: dict[tuple[str, int], float] = {}
    for workers in (1, 2):
        for backend in ("local", "ray"):
            out = tmp / f"{backend}{workers}"
            t0 = time.perf_counter()
            simulate(SimOptions(a.scenes, a.seed, a.robot, out, workers, use_labels=True, backend=backend))
            res[(backend, workers)] = time.perf_counter() - t0
    shutil.rmtree(tmp, ignore_errors=True)
    print(f"\n{a.scenes} scenes ({a.robot}, --use-labels), wall time per batch")
    print("| backend | workers | wall s | scenes/s | Ray overhead per scene vs local |")
    print("|---|---|---|---|---|")
    for (backend, workers), t in res.items():
        over = "" if backend == "local" else f"{(t - res[('local', workers)]) / a.scenes * 1e3:+.0f} ms"
        print(f"| {backend} | {workers} | {t:.1f} | {a.scenes / t:.2f} | {over} |")


if __name__ == "__main__":
    main()
