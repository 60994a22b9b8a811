"""End-to-end pick benchmark: frame -> verified trajectory, per robot, from frames and from labels.

    python benchmarks/bench_pipeline.py --scenes 200 --seed 200000 --workers 2 --split heldout --out runs/bench_pipeline

Prints success, failure taxonomy and latency (median, p95) next to the goals and the papers'
baselines. Rows are cached in OUT/<robot>_<frames|labels>/ (the simulate format), so a rerun resumes.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from harvest.sim.batch import SimOptions, simulate

BASELINES_MS = {"TPM (per bunch, perception only)": 1000.0, "TPD perception (YOLO-lmk + point cloud)": 90.0}
GOAL_TOTAL_MEDIAN_MS = 100.0
GOAL_SUCCESS = 0.95


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenes", type=int, default=200)
    ap.add_argument("--seed", type=int, default=200000)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--robots", default="ur5,panda")
    ap.add_argument("--out", type=Path, default=Path("runs/bench_pipeline"))
    ap.add_argument("--split", default="heldout", choices=("all", "train", "heldout"),
                    help="generator parameter regions (the goals are on the held-out split)")
    a = ap.parse_args()
    table = ["| robot | input | success | touching | median total ms | p95 total ms | median detect ms | goal |", "|---|---|---|---|---|---|---|---|"]
    for robot in a.robots.split(","):
        for use_labels in (False, True):
            name = f"{robot}_{'labels' if use_labels else 'frames'}"
            s = simulate(SimOptions(a.scenes, a.seed, robot, a.out / name, a.workers, use_labels, split=a.split))
            lat = s["latency_ms"]
            tot, det = lat.get("total", {}), lat.get("detect", {})
            table.append(
                f"| {robot} | {'labels' if use_labels else 'frames'} | {s['success_rate']:.1%} | {s['touching_trajectories']} | "
                f"{tot.get('median', float('nan')):.1f} | {tot.get('p95', float('nan')):.1f} | {det.get('median', float('nan')):.1f} | "
                f">= {GOAL_SUCCESS:.0%}, median <= {GOAL_TOTAL_MEDIAN_MS:.0f} ms |"
            )
            print(f"\n## {name}\n{s['table']}")
    print("\n" + "\n".join(table))
    print("\nbaselines: " + ", ".join(f"{k}: {v:.0f} ms" for k, v in BASELINES_MS.items()))


if __name__ == "__main__":
    main()
