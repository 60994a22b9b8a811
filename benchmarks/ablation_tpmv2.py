"""TPMv2 ablation like the paper's Table 1 on a held-out frame-folder dataset.

    python benchmarks/ablation_tpmv2.py DATASET_DIR [--out DIR] [--limit N]

Rows: DC only, DP only (TPMv1-like: 2D keypoints + deprojection), DP + DC + KCU (= tpmv2),
auto (with the geometric fallbacks) and the geometric method. Metrics: harvest.eval.metrics.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

COLS = (
    ("precision_2d", "2D box prec."),
    ("qualified_3d", "3D box qual."),
    ("pck2d_40px", "PCK2D@40px"),
    ("pck3d_20mm_global", "PCK3D@20mm G"),
    ("pck3d_20mm_local", "PCK3D@20mm L"),
    ("outliers_50mm", "3D >50mm"),
    ("recall_2d", "recall"),
)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("dataset", type=Path)
    ap.add_argument("--out", type=Path, default=Path("out/ablation_tpmv2"))
    ap.add_argument("--limit", type=int, default=None)
    ap.add_argument("--rows", default="dc,dp,kcu,auto,geometric")
    args = ap.parse_args()

    from harvest.eval.coaxiality import gt_fruit_axes
    from harvest.eval.evaluate import frame_dirs
    from harvest.eval.metrics import evaluate_detections
    from harvest.io.frame import read_frame
    from harvest.perception.tpmv2 import run_tpmv2

    dirs = frame_dirs(args.dataset)[: args.limit]
    frames = [read_frame(d) for d in dirs]
    axes = [gt_fruit_axes(f.labels, f.scene, f.T_base_camera) if f.scene else None for f in frames]
    rows = {}
    for row in args.rows.split(","):
        if row in ("dc", "dp", "kcu"):

            def fn(f, m=row):
                return run_tpmv2(f, mode=m)[0]
        elif row == "auto":
            from harvest.perception.auto import detect_auto as fn
        else:
            try:
                from harvest.perception.geometric import detect_geometric as fn
            except ImportError as e:
                print(f"skip {row}: {e}")
                continue
        ms, pairs = [], []
        for f, ax in zip(frames, axes):
            t0 = time.perf_counter()
            res = fn(f)
            ms.append((time.perf_counter() - t0) * 1e3)
            pairs.append((f.labels, res.detections, ax))
        m = evaluate_detections(pairs)
        m["latency_median_ms"], m["latency_p95_ms"] = float(np.median(ms)), float(np.percentile(ms, 95))
        rows[row] = m
        print(row, {k: round(m[k], 4) for k, _ in COLS}, f"{m['latency_median_ms']:.1f} ms", flush=True)
    names = {
        "dc": "TPMv2 DC only",
        "dp": "TPMv2 DP only (TPMv1-like)",
        "kcu": "TPMv2 DP+DC+KCU",
        "auto": "auto (TPMv2 + geometric fallback)",
        "geometric": "geometric",
    }
    lines = [
        "| method | " + " | ".join(c for _, c in COLS) + " | median / p95 ms |",
        "|---" * (len(COLS) + 2) + "|",
    ]
    for r, m in rows.items():
        cells = [f"{m[k]:.4f}" for k, _ in COLS]
        lines.append(
            f"| {names[r]} | "
            + " | ".join(cells)
            + f" | {m['latency_median_ms']:.1f} / {m['latency_p95_ms']:.1f} |"
        )
    table = "\n".join(lines)
    print(f"\n{len(frames)} frames from {args.dataset}\n" + table)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "ablation.md").write_text(table + "\n")
    slim = {
        r: {k: v for k, v in m.items() if k not in ("deltas", "errors3d", "boxes")} for r, m in rows.items()
    }
    (args.out / "ablation.json").write_text(json.dumps(slim, indent=1, default=float))


if __name__ == "__main__":
    main()
