"""``harvest eval``: run a perception method over a folder of frames and score it.

Prints a table shaped like TPMv2's Table 1, writes ``metrics.json`` (numbers, per-keypoint
breakdown, latencies and the raw delta distributions) and the delta plots into ``out_dir``.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from harvest.errors import HarvestError
from harvest.eval.metrics import HEADLINE, evaluate_detections, gt_fruit_axes
from harvest.io.frame import read_frame, write_json

PAPER_ROWS = (
    # name, 2D box precision, 3D qualified, PCK2D@40, PCK3D@20 GCS, LCS, coaxiality, ms per bunch
    (
        "TPMv2 paper",
        "0.9372 (0.02)",
        "0.8700 (0.02)",
        "0.8882 (0.01)",
        "0.7836 (0.02)",
        "0.7187 (0.02)",
        "-",
        "-",
    ),
    ("TPD paper", "-", "-", "-", "-", "-", "0.934", "28"),
)
HEADER = ("Method", "2D BBox", "3D BBox", "2D Kpt", "3D Kpt GCS", "3D Kpt LCS", "Coaxiality", "ms/bunch")


def frame_dirs(dataset_dir: Path) -> list[Path]:
    """Frame folders under ``dataset_dir`` (sorted); ``dataset_dir`` itself if it is one."""
    dataset_dir = Path(dataset_dir)
    if not dataset_dir.is_dir():
        raise HarvestError("not a folder of frames", source=str(dataset_dir))
    if (dataset_dir / "camera.json").exists():
        return [dataset_dir]
    return sorted(p for p in dataset_dir.iterdir() if p.is_dir() and not p.name.startswith("."))


def _cell(m: dict, key: str) -> str:
    v, s = m.get(key, math.nan), m.get("std", {}).get(key, math.nan)
    if v is None or not np.isfinite(v):
        return "-"
    return f"{v:.4f} ({s:.2f})" if np.isfinite(s) else f"{v:.4f}"


def format_table(metrics: dict) -> str:
    """TPMv2 Table 1 layout: means (std over 5 folds of frames), the papers' rows below."""
    lat = metrics.get("latency_ms", {}).get("per_bunch_median", math.nan)
    row = (
        str(metrics.get("method", "?")),
        _cell(metrics, "precision_2d"),
        _cell(metrics, "qualified_3d"),
        _cell(metrics, "pck2d_40px"),
        _cell(metrics, "pck3d_20mm_global"),
        _cell(metrics, "pck3d_20mm_local"),
        _cell(metrics, "coaxiality"),
        f"{lat:.1f}" if np.isfinite(lat) else "-",
    )
    rows = [HEADER, row, *PAPER_ROWS]
    widths = [max(len(r[i]) for r in rows) for i in range(len(HEADER))]
    lines = ["| " + " | ".join(c.ljust(w) for c, w in zip(r, widths)) + " |" for r in rows]
    lines.insert(1, "|" + "|".join("-" * (w + 2) for w in widths) + "|")
    lat = metrics.get("latency_ms", {})
    extra = [
        f"frames {metrics.get('frames', 0)}, GT bunches {metrics.get('gt_bunches', 0)}, "
        f"detections {metrics.get('detections', 0)} (TP {metrics.get('tp', 0)}, FP {metrics.get('fp', 0)}, "
        f"FN {metrics.get('fn', 0)}), 2D box recall {metrics.get('recall_2d', math.nan):.4f} over every GT bunch with a "
        f"keypoint in view, {metrics.get('recall_2d_6kp', math.nan):.4f} over those with >= 6 keypoints in view",
        f"coaxiality over all GT fruits {metrics.get('coaxiality_all', math.nan):.4f}, directed "
        f"{metrics.get('coaxiality_directed', math.nan):.4f}; d_lmk (calyx) {metrics.get('d_lmk_px', math.nan):.1f} px; "
        f"mean 2D keypoint distance {metrics.get('kpt2d_mean_px', math.nan):.1f} px; "
        f"3D keypoints > 50 mm: {100 * metrics.get('outliers_50mm', math.nan):.1f} %",
    ]
    alls = metrics.get("all_scores")
    if alls:
        extra.insert(
            1,
            f"headline at score >= {metrics.get('min_score')}; over all {alls['detections']} detections: "
            f"2D box precision {alls['precision_2d']:.4f}, recall {alls['recall_2d']:.4f}, "
            f"PCK3D@20 GCS {alls['pck3d_20mm_global']:.4f}",
        )
    pr = metrics.get("pr_curve")
    if pr:
        extra.append(
            "score threshold -> 2D box precision / recall: "
            + ", ".join(f"{p['min_score']:.1f}: {p['precision_2d']:.3f}/{p['recall_2d']:.3f}" for p in pr)
        )
    if lat:
        extra.append(
            f"latency [ms]: per frame median {lat.get('frame_median', math.nan):.1f} / p95 "
            f"{lat.get('frame_p95', math.nan):.1f}; per bunch median {lat.get('per_bunch_median', math.nan):.1f}"
            f" / p95 {lat.get('per_bunch_p95', math.nan):.1f}"
        )
    cz = metrics.get("cut_zone_mm")
    if cz and cz.get("n"):
        extra.append(
            f"cut-zone error (max distance of the true 30/50/70 % points of P3-P4 to the detected "
            f"P3-P4) over {cz['n']} matched bunches: median {cz['median']:.1f} mm, p90 {cz['p90']:.1f} mm, "
            f"<= 5 mm {100 * cz['within_5mm']:.0f} %, <= 10 mm {100 * cz['within_10mm']:.0f} %"
            + (f", P3/P4 missing {cz['missing']}" if cz.get("missing") else "")
        )
    rp = metrics.get("ripeness")
    if rp and rp.get("n"):
        extra.append(
            f"truss ripeness (0 green .. 1 red) over {rp['n']} matched bunches with a labelled ripeness: median "
            f"|error| {rp['median_abs']:.3f}, p90 {rp['p90_abs']:.3f}, within 1 sigma {100 * rp['within_1sigma']:.0f} %"
            + (f", no estimate {rp['missing']}" if rp.get("missing") else "")
        )
    kp = metrics.get("per_keypoint", {})
    if kp:
        names = list(kp)
        extra.append("per keypoint  " + " ".join(f"{k:>5}" for k in names))
        for key, label in (
            ("pck2d_40px", "PCK2D@40   "),
            ("pck3d_20mm_global", "PCK3D@20 G "),
            ("predicted", "predicted  "),
            ("median_2d_px", "median px  "),
            ("median_3d_mm", "median mm  "),
        ):
            extra.append(f"  {label} " + " ".join(f"{kp[k][key]:5.2f}" for k in names))
    return "\n".join(lines + [""] + extra)


PR_THRESHOLDS = (0.0, 0.3, 0.5, 0.6, 0.7, 0.8, 0.9)
PR_KEYS = ("precision_2d", "recall_2d", "tp", "fp", "fn")
PAPER_MIN_SCORE = 0.7
"""TPMv2 Table 1 counts detections with confidence > 0.7."""


def evaluate_dataset(
    dataset_dir: Path,
    method: str,
    out_dir: Path,
    limit: int | None = None,
    min_score: float = PAPER_MIN_SCORE,
    model: Path | None = None,
) -> dict:
    """Detect on every frame folder of ``dataset_dir``, score against its labels, write
    ``out_dir/metrics.json`` and the figures, print the table; returns the metrics dict.

    Headline metrics use detections with score >= ``min_score`` (the paper's 0.7);
    ``metrics["all_scores"]`` repeats the headline numbers over every detection."""
    from tqdm import tqdm

    from harvest.eval.plots import plot_metrics
    from harvest.perception import detect

    dirs = frame_dirs(Path(dataset_dir))
    if limit is not None:
        dirs = dirs[:limit]
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    pairs, unreadable, unlabelled = [], [], []
    frame_ms: list[float] = []
    bunch_ms: list[float] = []
    status: dict[str, int] = {}
    for d in tqdm(dirs, desc=f"eval {method}", unit="frame"):
        try:
            frame = read_frame(d)
        except HarvestError as e:
            unreadable.append({"frame": str(d), "error": str(e)})
            continue
        t0 = time.perf_counter()
        res = detect(frame, method, model)
        ms = 1000.0 * (time.perf_counter() - t0)
        frame_ms.append(ms)
        status[res.status.value] = status.get(res.status.value, 0) + 1
        if res.detections:
            bunch_ms.append(ms / len(res.detections))
        if frame.labels is None:
            unlabelled.append(str(d))
            continue
        axes = gt_fruit_axes(frame.labels, frame.scene, frame.T_base_camera) if frame.scene else None
        pairs.append((frame.labels, res.detections, axes, frame.camera))
    metrics = evaluate_detections(pairs, min_score=min_score)
    everything = evaluate_detections(pairs, min_score=-math.inf)
    metrics["all_scores"] = {k: everything[k] for k in (*HEADLINE, "tp", "fp", "fn", "detections")}
    # the precision-recall trade-off of the score (TPMv2 Fig. 9)
    metrics["pr_curve"] = [
        {
            "min_score": t,
            **{k: v for k, v in evaluate_detections(pairs, min_score=t, folds=1).items() if k in PR_KEYS},
        }
        for t in PR_THRESHOLDS
    ]
    metrics["ripeness"] = ripeness_error(pairs)
    metrics["min_score"] = min_score
    metrics["method"] = method
    metrics["dataset"] = str(dataset_dir)
    metrics["status_counts"] = status
    metrics["unreadable"] = unreadable
    metrics["unlabelled"] = unlabelled
    metrics["latency_ms"] = {
        "frame_median": float(np.median(frame_ms)) if frame_ms else math.nan,
        "frame_p95": float(np.percentile(frame_ms, 95)) if frame_ms else math.nan,
        "per_bunch_median": float(np.median(bunch_ms)) if bunch_ms else math.nan,
        "per_bunch_p95": float(np.percentile(bunch_ms, 95)) if bunch_ms else math.nan,
    }
    table = format_table(metrics)
    print(table)
    (out_dir / "table.md").write_text(table + "\n")
    write_json(out_dir / "metrics.json", _jsonable(metrics))
    if metrics["tp"]:
        plot_metrics(metrics, out_dir, title=f"({method}, {metrics['frames']} frames)")
    return metrics


def ripeness_error(pairs) -> dict:
    """Truss ripeness error against the labels that carry it, over the matched bunches (any
    score): n, median and p90 of |error|, the share within 1 sigma, and how many matched
    bunches had no estimate."""
    from harvest.eval.metrics import match_detections

    err, within, missing = [], [], 0
    for labels, dets, _axes, _cam in pairs:
        for gi, di in match_detections(labels.bunches, dets).pairs:
            g, d = labels.bunches[gi], dets[di]
            if g.ripeness is None:
                continue
            if d.ripeness is None:
                missing += 1
                continue
            e = abs(float(d.ripeness) - float(g.ripeness))
            err.append(e)
            if d.ripeness_sigma:
                within.append(e <= float(d.ripeness_sigma))
    if not err:
        return {"n": 0, "missing": missing}
    return {"n": len(err), "median_abs": float(np.median(err)), "p90_abs": float(np.percentile(err, 90)),
            "within_1sigma": float(np.mean(within)) if within else math.nan, "missing": missing}


def _jsonable(o):
    """NaN/inf -> None so that metrics.json is strict JSON."""
    if isinstance(o, dict):
        return {k: _jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_jsonable(v) for v in o]
    if isinstance(o, float) and not math.isfinite(o):
        return None
    return o
