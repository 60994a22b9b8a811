"""The papers' evaluation metrics (TPMv2 §3.1, TPD §2.9 and §2.2), pure numpy.

Definitions (boxes and keypoints in camera coordinates, like the labels):
- 2D IoU / 3D IoU: intersection over union of the axis-aligned boxes (area / volume).
- error_c = |PD_centre - GT_centre| / Ref, with **Ref = the diagonal of the GT box**
  (sqrt(w^2 + h^2) in 2D, sqrt(w^2 + h^2 + l^2) in 3D). The paper only says Ref "is related
  with the height, width or length"; the diagonal is defined even for flat boxes and is
  scale-free.
- Matching: detections, sorted by score, are greedily matched to the unmatched GT bunch with the
  highest 2D IoU, if that IoU > 0.5. Unmatched detections are false positives, unmatched GT
  bunches false negatives. 2D box precision = TP / (TP + FP), recall = TP / (TP + FN).
  GT bunches with every keypoint out of view are ignored (see :func:`in_view`).
- 3D box "qualified": share of all predicted boxes (TP + FP, as the paper counts them) that are
  matched with 3D IoU > 0.5 and 3D error_c < 0.4.
- delta (Eq. 7 with Ref_j = 1): per GT keypoint of a matched bunch, the distance between the
  predicted and GT keypoint with the same name, in px (2D) or mm (3D). A keypoint the detection
  lacks has delta = inf (counted as wrong by PCK, left out of distributions).
  Global frame (GCS) = camera frame; local frame (LCS) = relative to the bunch's own box centre
  (the predicted box centre for predicted points, the GT box centre for GT points).
- PCK@t = share of GT keypoints of matched bunches with delta < t (40 px in 2D, 20 mm in 3D).
- d_lmk (TPD Eq. 7) is TPD's landmark error, on the **calyx**: the mean image distance [px]
  between the predicted calyx (fruit centre + r * its pose axis) and the true one (GT centre +
  r * the GT axis), over the GT fruits assigned a prediction as for coaxiality; N/A (NaN) for a
  method without fruit axes or without the camera. ``kpt2d_mean_px`` is the mean 2D distance
  over all predicted keypoints with a GT match (what d_lmk would be over the 11 keypoints).
- Coaxiality (TPD §2.2): the true fruit pose is the segment from the tail (c - r a) to the calyx
  (c + r a) of the GT fruit (centre c, radius r, unit axis a towards the calyx); it is wrapped in
  a cylinder of radius 15 mm over exactly that segment (TPD §2.2). A predicted pose (segment
  from the predicted centre to centre + r_pd a_pd) is correct if both ends lie inside that
  cylinder. Predicted fruits are assigned to GT fruits of the same bunch by minimum total centre
  distance (TPD scores single fruits, not letters). ``coaxiality`` is over every GT fruit (with a
  known axis) of a matched bunch, a fruit without a correct pose failing, as TPD's accuracy is
  over its samples; ``coaxiality_matched`` only over fruits assigned a prediction;
  ``coaxiality_directed`` also requires the axis to point towards the calyx, not the tail. A
  method that estimates no fruit axis gets N/A (NaN), not 0.
- outliers_50mm: share of GT 3D keypoints of matched bunches off by more than 50 mm (or missing).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import NamedTuple

import numpy as np

from harvest.eval.coaxiality import (
    COAXIAL_RADIUS,
    calyx_distances,
    coaxial,
    coaxiality_pairs,
    gt_fruit_axes,
    in_cylinder,
)
from harvest.geometry import box_iou, iou_2d, iou_3d
from harvest.types import KEYPOINT_NAMES, Bunch, CameraIntrinsics, Detection, Labels

IOU_THRESHOLD = 0.5
QUALIFIED_ERROR_C = 0.4
PCK2D_PX = 40.0  # [px]
PCK3D_MM = 20.0  # [mm]


def error_c(pd_box: np.ndarray, gt_box: np.ndarray) -> float:
    """Centre error normalised by the GT box diagonal (2D or 3D box, see module docstring)."""
    pd, gt = np.asarray(pd_box, dtype=float), np.asarray(gt_box, dtype=float)
    k = len(gt) // 2
    ref = float(np.linalg.norm(gt[k:]))
    err = float(np.linalg.norm(pd[:k] - gt[:k]))
    return err / ref if ref > 0 else (0.0 if err == 0 else float("inf"))


class Matching(NamedTuple):
    pairs: tuple[tuple[int, int], ...]
    """(GT index, detection index) of matched bunches."""
    false_positives: tuple[int, ...]
    """Detection indices without a GT bunch."""
    false_negatives: tuple[int, ...]
    """GT indices without a detection."""


def match_detections(
    gt: Sequence[Bunch], dets: Sequence[Detection], iou_threshold: float = IOU_THRESHOLD
) -> Matching:
    """Greedy matching by descending score on 2D IoU > ``iou_threshold``."""
    order = sorted(range(len(dets)), key=lambda i: -float(dets[i].score))
    free = set(range(len(gt)))
    pairs, fps = [], []
    for di in order:
        best, best_iou = -1, iou_threshold
        for gi in free:
            iou = iou_2d(dets[di].bbox2d, gt[gi].bbox2d)
            if iou > best_iou:
                best, best_iou = gi, iou
        if best < 0:
            fps.append(di)
        else:
            free.remove(best)
            pairs.append((best, di))
    return Matching(tuple(pairs), tuple(sorted(fps)), tuple(sorted(free)))


class KeypointDeltas(NamedTuple):
    """Per GT keypoint name: delta in px (2D) and mm (3D); inf if not predicted."""

    d2_global: dict[str, float]
    d2_local: dict[str, float]
    d3_global: dict[str, float]
    d3_local: dict[str, float]
    err3: dict[str, np.ndarray]
    """name -> (3,) predicted - GT [mm] (GCS), for predicted keypoints only."""
    cut_zone_mm: float = float("nan")
    """:func:`cut_zone_error` [mm]; inf when P3 or P4 is not predicted, NaN without GT P3/P4."""


CUT_ZONE_FRACTIONS = (0.3, 0.5, 0.7)
"""Where along the true P3 -> P4 the cutter may cut."""


def cut_zone_error(gt: Bunch, pd: Bunch) -> float:
    """Largest distance [mm] from the true points at 30, 50 and 70 % of P3 -> P4 to the detected
    P3 -> P4 segment: how far the cut zone the planner aims at is from the real peduncle."""
    if "P3" not in gt.kpts3d or "P4" not in gt.kpts3d:
        return float("nan")
    if "P3" not in pd.kpts3d or "P4" not in pd.kpts3d:
        return float("inf")
    g3, g4 = np.asarray(gt.kpts3d["P3"], float), np.asarray(gt.kpts3d["P4"], float)
    a, b = np.asarray(pd.kpts3d["P3"], float), np.asarray(pd.kpts3d["P4"], float)
    ab = b - a
    worst = 0.0
    for f in CUT_ZONE_FRACTIONS:
        q = g3 + f * (g4 - g3)
        t = float(np.clip((q - a) @ ab / max(float(ab @ ab), 1e-12), 0.0, 1.0))
        worst = max(worst, float(np.linalg.norm(q - (a + t * ab))))
    return 1000.0 * worst


def keypoint_deltas(gt: Bunch, pd: Bunch) -> KeypointDeltas:
    c2g, c2p = np.asarray(gt.bbox2d[:2], float), np.asarray(pd.bbox2d[:2], float)
    c3g, c3p = np.asarray(gt.bbox3d[:3], float), np.asarray(pd.bbox3d[:3], float)
    out: KeypointDeltas = KeypointDeltas({}, {}, {}, {}, {}, cut_zone_error(gt, pd))
    for k, g in gt.kpts2d.items():
        p = pd.kpts2d.get(k)
        out.d2_global[k] = float(np.linalg.norm(p - g)) if p is not None else np.inf
        out.d2_local[k] = float(np.linalg.norm((p - c2p) - (g - c2g))) if p is not None else np.inf
    for k, g in gt.kpts3d.items():
        p = pd.kpts3d.get(k)
        if p is None:
            out.d3_global[k] = out.d3_local[k] = np.inf
            continue
        out.err3[k] = 1000.0 * (np.asarray(p) - g)
        out.d3_global[k] = float(np.linalg.norm(out.err3[k]))
        out.d3_local[k] = 1000.0 * float(np.linalg.norm((p - c3p) - (g - c3g)))
    return out


def pck(deltas: Sequence[float] | np.ndarray, threshold: float) -> float:
    """Share of deltas below ``threshold`` (inf counts as wrong); NaN for no keypoints."""
    d = np.asarray(list(deltas), dtype=float)
    return float(np.mean(d < threshold)) if d.size else float("nan")


def kpt2d_distances(gt: Bunch, pd: Bunch) -> list[float]:
    """2D distances [px] of the predicted keypoints that have a GT keypoint (all 11 names)."""
    return [float(np.linalg.norm(pd.kpts2d[k] - gt.kpts2d[k])) for k in pd.kpts2d if k in gt.kpts2d]


# ---------------------------------------------------------------------------------------------
# aggregation over a data set

HEADLINE = (
    "precision_2d",
    "recall_2d",
    "qualified_3d",
    "pck2d_40px",
    "pck3d_20mm_global",
    "pck3d_20mm_local",
    "coaxiality",
    "d_lmk_px",
)


class FrameStats(NamedTuple):
    """What one frame contributes to the data-set metrics."""

    tp: int
    fp: int
    fn: int
    boxes: list[tuple[float, float, float, float]]
    """Per matched bunch: (iou2d, iou3d, error_c 2D, error_c 3D)."""
    deltas: list[KeypointDeltas]
    coax: list[tuple[bool, bool]]
    """Per scored fruit: (coaxial, coaxial and same direction)."""
    gt_fruits: int
    """GT fruits with a known axis in matched bunches."""
    kpt2d: list[float]
    """2D distances [px] of every predicted keypoint with a GT match."""
    dlmk: list[float] = []
    """Calyx landmark distances [px] (TPD's d_lmk terms)."""
    seen6: tuple[int, int] = (0, 0)
    """(matched, all) GT bunches with >= 6 keypoints in the image: issue 11's recall population."""


def frame_stats(
    gt: Labels,
    dets: Sequence[Detection],
    gt_axes: Sequence[Mapping[str, np.ndarray]] | None = None,
    *,
    min_score: float = 0.0,
    iou_threshold: float = IOU_THRESHOLD,
    camera: CameraIntrinsics | None = None,
) -> FrameStats:
    dets = [d for d in dets if d.score >= min_score]
    m = match_detections(gt.bunches, dets, iou_threshold)
    seen = [in_view(b) for b in gt.bunches]
    boxes, deltas, coax, kp2, dl, n_fruits = [], [], [], [], [], 0
    pairs = [(gi, di) for gi, di in m.pairs if seen[gi]]
    fns = [gi for gi in m.false_negatives if seen[gi]]
    for gi, di in pairs:
        g, d = gt.bunches[gi], dets[di]
        boxes.append(
            (
                iou_2d(d.bbox2d, g.bbox2d),
                iou_3d(d.bbox3d, g.bbox3d),
                error_c(d.bbox2d, g.bbox2d),
                error_c(d.bbox3d, g.bbox3d),
            )
        )
        deltas.append(keypoint_deltas(g, d))
        kp2 += kpt2d_distances(g, d)
        if gt_axes is not None and gi < len(gt_axes):
            coax += coaxiality_pairs(g, d, gt_axes[gi])
            if camera is not None:
                dl += calyx_distances(g, d, gt_axes[gi], camera)
            n_fruits += sum(1 for k in gt_axes[gi] if k in g.kpts3d)
    six = [sum(v != "out_of_view" for v in b.visibility.values()) >= 6 for b in gt.bunches]
    seen6 = (sum(six[gi] for gi, _ in pairs), sum(six))
    return FrameStats(len(pairs), len(m.false_positives), len(fns), boxes, deltas, coax, n_fruits, kp2, dl, seen6)


def in_view(b: Bunch) -> bool:
    """A GT bunch counts if any keypoint projects into the image. Bunches wholly out of view are
    'ignore' regions (as in COCO): a detection matched to one is neither a TP nor an FP, and
    missing one is no FN."""
    return any(v != "out_of_view" for v in b.visibility.values()) if b.visibility else True


def _ratio(a: float, b: float) -> float:
    return float(a / b) if b else float("nan")


def summarise(stats: Sequence[FrameStats]) -> dict[str, float]:
    """Headline numbers of a list of frames (see the module docstring for definitions)."""
    tp, fp, fn = (sum(getattr(s, f) for s in stats) for f in ("tp", "fp", "fn"))
    boxes = np.array([b for s in stats for b in s.boxes]).reshape(-1, 4)
    d2 = [v for s in stats for kd in s.deltas for v in kd.d2_global.values()]
    d3g = [v for s in stats for kd in s.deltas for v in kd.d3_global.values()]
    d3l = [v for s in stats for kd in s.deltas for v in kd.d3_local.values()]
    d2l = [v for s in stats for kd in s.deltas for v in kd.d2_local.values()]
    coax = [c[0] for s in stats for c in s.coax]
    coax_dir = [c[1] for s in stats for c in s.coax]
    dl = [v for s in stats for v in s.dlmk]
    kp2 = [v for s in stats for v in s.kpt2d]
    qualified = (boxes[:, 1] > IOU_THRESHOLD) & (boxes[:, 3] < QUALIFIED_ERROR_C)
    return {
        "precision_2d": _ratio(tp, tp + fp),
        "recall_2d": _ratio(tp, tp + fn),
        "recall_2d_6kp": _ratio(sum(s.seen6[0] for s in stats), sum(s.seen6[1] for s in stats)),
        # TPMv2 counts every predicted box: a false positive is an unqualified 3D box
        "qualified_3d": _ratio(float(qualified.sum()), tp + fp),
        "pck2d_40px": pck(d2, PCK2D_PX),
        "pck2d_40px_local": pck(d2l, PCK2D_PX),
        "pck3d_20mm_global": pck(d3g, PCK3D_MM),
        "pck3d_20mm_local": pck(d3l, PCK3D_MM),
        "outliers_50mm": float(np.mean(np.asarray(d3g) > 50.0)) if d3g else float("nan"),
        # TPD's accuracy is over the true fruits (a missed fruit fails); N/A without fruit axes
        "coaxiality": _ratio(sum(coax), sum(s.gt_fruits for s in stats)) if coax else float("nan"),
        "coaxiality_matched": float(np.mean(coax)) if coax else float("nan"),
        "coaxiality_directed": float(np.mean(coax_dir)) if coax_dir else float("nan"),
        "coaxiality_all": _ratio(sum(coax), sum(s.gt_fruits for s in stats)) if coax else float("nan"),
        "d_lmk_px": float(np.mean(dl)) if dl else float("nan"),
        "kpt2d_mean_px": float(np.mean(kp2)) if kp2 else float("nan"),
        "tp": tp,
        "fp": fp,
        "fn": fn,
        "fruits_scored": len(coax),
        "fruits_gt": sum(s.gt_fruits for s in stats),
    }


def _finite(v: Sequence[float]) -> list[float]:
    return [float(x) for x in v if np.isfinite(x)]


def evaluate_detections(
    pairs, *, min_score: float = 0.0, folds: int = 5, iou_threshold: float = IOU_THRESHOLD
) -> dict:
    """All metrics for an iterable of ``(labels, detections)``, ``(labels, detections, gt_axes)``
    or ``(labels, detections, gt_axes, camera)`` per frame (``gt_axes`` from
    :func:`gt_fruit_axes`; without it coaxiality is NaN, without the camera d_lmk is).

    Returns headline numbers (``summarise``), ``std``: their standard deviation over ``folds``
    contiguous folds of frames (TPMv2 Table 1 reports mean (std)), ``per_keypoint`` PCKs and
    medians, and the raw distributions for plots: ``deltas`` (name -> finite deltas, px / mm),
    ``errors3d`` (name -> [[dx, dy, dz]] mm) and ``boxes`` (iou2d, iou3d, error_c2d, error_c3d).
    """
    stats = []
    for item in pairs:
        labels, dets = item[0], item[1]
        axes = item[2] if len(item) > 2 else None
        cam = item[3] if len(item) > 3 else None
        stats.append(frame_stats(labels, dets, axes, min_score=min_score, iou_threshold=iou_threshold, camera=cam))
    out: dict = {"frames": len(stats), **summarise(stats)}
    out["gt_bunches"] = out["tp"] + out["fn"]
    out["detections"] = out["tp"] + out["fp"]
    if folds > 1 and len(stats) >= folds:
        parts = [
            summarise(fold)
            for ix in np.array_split(np.arange(len(stats)), folds)
            for fold in [[stats[i] for i in ix]]
        ]
        out["std"] = {k: float(np.nanstd([p[k] for p in parts])) for k in HEADLINE}
    else:
        out["std"] = {k: float("nan") for k in HEADLINE}
    kds = [kd for s in stats for kd in s.deltas]
    names = sorted(
        {k for kd in kds for k in kd.d2_global} | {k for kd in kds for k in kd.d3_global}, key=_key_order
    )
    deltas: dict[str, dict[str, list[float]]] = {
        f: {} for f in ("2d_global", "2d_local", "3d_global", "3d_local")
    }
    per_kp = {}
    for k in names:
        raw = {
            "2d_global": [kd.d2_global[k] for kd in kds if k in kd.d2_global],
            "2d_local": [kd.d2_local[k] for kd in kds if k in kd.d2_local],
            "3d_global": [kd.d3_global[k] for kd in kds if k in kd.d3_global],
            "3d_local": [kd.d3_local[k] for kd in kds if k in kd.d3_local],
        }
        for f, v in raw.items():
            deltas[f][k] = _finite(v)
        per_kp[k] = {
            "n": len(raw["3d_global"]),
            "predicted": _ratio(len(deltas["3d_global"][k]), len(raw["3d_global"])),
            "pck2d_40px": pck(raw["2d_global"], PCK2D_PX),
            "pck3d_20mm_global": pck(raw["3d_global"], PCK3D_MM),
            "pck3d_20mm_local": pck(raw["3d_local"], PCK3D_MM),
            "median_2d_px": float(np.median(deltas["2d_global"][k]))
            if deltas["2d_global"][k]
            else float("nan"),
            "median_3d_mm": float(np.median(deltas["3d_global"][k]))
            if deltas["3d_global"][k]
            else float("nan"),
        }
    out["per_keypoint"] = per_kp
    cz = np.array([kd.cut_zone_mm for kd in kds if not np.isnan(kd.cut_zone_mm)])
    fin = cz[np.isfinite(cz)]
    out["cut_zone_mm"] = {
        "median": float(np.median(cz)) if cz.size else float("nan"),
        "p90": float(np.percentile(cz, 90)) if cz.size else float("nan"),
        "n": int(cz.size),
        "missing": int(cz.size - fin.size),
        "within_5mm": float(np.mean(cz <= 5.0)) if cz.size else float("nan"),
        "within_10mm": float(np.mean(cz <= 10.0)) if cz.size else float("nan"),
    }
    deltas["cut_zone"] = {"P3-P4": _finite(cz.tolist())}
    out["deltas"] = deltas
    out["errors3d"] = {k: [kd.err3[k].tolist() for kd in kds if k in kd.err3] for k in names}
    boxes = np.array([b for s in stats for b in s.boxes]).reshape(-1, 4)
    out["boxes"] = {
        f: boxes[:, i].tolist() for i, f in enumerate(("iou2d", "iou3d", "error_c2d", "error_c3d"))
    }
    return out


def _key_order(name: str) -> int:
    return KEYPOINT_NAMES.index(name) if name in KEYPOINT_NAMES else len(KEYPOINT_NAMES)


__all__ = [
    "COAXIAL_RADIUS",
    "Matching",
    "box_iou",
    "coaxial",
    "coaxiality_pairs",
    "cut_zone_error",
    "calyx_distances",
    "kpt2d_distances",
    "error_c",
    "evaluate_detections",
    "frame_stats",
    "gt_fruit_axes",
    "in_cylinder",
    "in_view",
    "iou_2d",
    "iou_3d",
    "keypoint_deltas",
    "match_detections",
    "pck",
    "summarise",
]
