"""Perception on the held-out parameter-region split beside the in-distribution split.

    python benchmarks/bench_perception_splits.py --heldout data/heldout --indist data/indist \\
        [--methods auto tpmv2 geometric] [--limit 200] [--model DIR] [--out runs/splits]

Render the sets first (different seeds from training's 0-7999):
    harvest render --seed 200000 --count 200 --split heldout --out data/heldout
    harvest render --seed 300000 --count 200 --split train --out data/indist

Prints one row per (split, method): the papers' metrics at score >= 0.7 (TPMv2 Table 1), 3D
outliers > 50 mm, the cut-zone error (median / p90) and the latency (median / p95 per frame),
next to the goals of issue 11 and the TPMv2 paper's figures. Writes ``summary.json``.
"""

from __future__ import annotations

import argparse
import json
import warnings
from pathlib import Path

GOALS = {"precision_2d": 0.97, "recall_2d_6kp": 0.95, "pck2d_40px": 0.95, "pck3d_20mm_global": 0.90,
         "pck3d_20mm_local": 0.90}
PAPER = {"precision_2d": 0.9372, "pck2d_40px": 0.8882, "pck3d_20mm_global": 0.7836, "pck3d_20mm_local": 0.7187}
COLS = ("precision_2d", "recall_2d_6kp", "qualified_3d", "pck2d_40px", "pck3d_20mm_global", "pck3d_20mm_local")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--heldout", type=Path, required=True)
    ap.add_argument("--indist", type=Path, required=True)
    ap.add_argument("--methods", nargs="+", default=["auto", "tpmv2", "geometric"])
    ap.add_argument("--limit", type=int, default=None)
    ap.add_argument("--model", type=Path, default=None)
    ap.add_argument("--out", type=Path, default=Path("runs/splits"))
    ap.add_argument("--min-score", type=float, default=0.7, help="headline score threshold (paper: 0.7)")
    args = ap.parse_args()
    from harvest.eval.evaluate import evaluate_dataset

    rows = []
    for split, folder in (("held-out", args.heldout), ("in-dist", args.indist)):
        for method in args.methods:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                m = evaluate_dataset(folder, method, args.out / f"{split}_{method}", limit=args.limit,
                                     model=args.model, min_score=args.min_score)
            cz, lat = m["cut_zone_mm"], m["latency_ms"]
            rows.append({"split": split, "method": method, **{k: m[k] for k in COLS},
                         "outliers_50mm": m["outliers_50mm"], "cut_zone_median": cz["median"],
                         "cut_zone_p90": cz["p90"], "cut_zone_n": cz["n"], "frames": m["frames"],
                         "frame_ms_median": lat["frame_median"], "frame_ms_p95": lat["frame_p95"]})
    head = ("split", "method", "2D prec", "recall (>= 6 kp)", "3D qual", "PCK2D@40", "PCK3D G", "PCK3D L", ">50mm",
            "cut-zone med/p90 mm", "ms med/p95")
    print("\n| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for r in rows:
        print(f"| {r['split']} | {r['method']} | " + " | ".join(f"{r[k]:.3f}" for k in COLS)
              + f" | {100 * r['outliers_50mm']:.1f} % | {r['cut_zone_median']:.1f} / {r['cut_zone_p90']:.1f}"
              + f" | {r['frame_ms_median']:.0f} / {r['frame_ms_p95']:.0f} |")
    print("| goal (issue 11) | auto | " + " | ".join(f"{GOALS.get(k, float('nan')):.2f}" for k in COLS)
          + " | < 1 % | ≤ 5 / ≤ 10 | ≤ 30 (TPMv2) |")
    print("| TPMv2 paper | | " + " | ".join(f"{PAPER.get(k, float('nan')):.3f}" for k in COLS) + " | | | |")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "summary.json").write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
