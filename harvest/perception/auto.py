"""``--method auto``: TPMv2 first, the geometric method where the network is missing or unsure.

- Model file missing or corrupt -> the whole frame goes to the geometric method, with a warning.
- No proposal at all, or a bunch scoring below ``AUTO_SCORE`` -> that bunch is replaced by the
  geometric detection overlapping it (2D IoU > ``MATCH_IOU``), or dropped if there is none. If
  the network fitted that bunch's cut zone to the peduncle's depth (P3 and P4 ``cut_fit``) and
  its P3 lies within ``CUT_AGREE`` of the geometric one, the geometric detection takes that cut
  zone instead of its knee prior (on the 100 validation frames the share of cut zones within the
  jaws' 10 mm rose from 27 to 29 %, boxes unchanged; on wrist-camera close-ups, where the
  network scores low but fits well, the median fell from 13.4 to 11.0 mm).
- A keypoint the KCU trusts neither via DP nor DC -> its 3D point is taken from the overlapping
  geometric detection when that has it (method3d from the geometric side).
- A cut zone the network could only regress (P3 or P4 by DC, not measured in depth nor fitted)
  -> the bunch's structure keypoints S1-P5 in 3D come from the overlapping geometric detection
  when that found the stem in depth (its P3 ``MEASURED``). On the 100 held-out-split validation
  frames (data/val), for the 30 such bunches the cut-zone error fell from about 46 to 19 mm
  (median); where the geometric P3 is its fallback model it would rise (33 -> 49 mm), so those
  keep the network's. The network's 2D keypoints stay (its heatmaps are a few px off; the 3D is
  what DC lacks).
The geometric method only runs when one of these happens (it costs far more than the network),
and then only on the unsure bunches' regions (their boxes grown by ``ROI_GROW`` per side, plus the
stem search window), unless those cover more than ``FULL_FRAME_SHARE`` of the frame.
Every fallback is a ``warnings.warn`` and a line in ``DetectionResult.warnings``.
"""

from __future__ import annotations

import dataclasses
import time
import warnings
from pathlib import Path

import numpy as np

from harvest.errors import ModelError
from harvest.geometry import iou_2d
from harvest.perception.common import boxes_from_keypoints
from harvest.perception.refine import keypoint_sigma
from harvest.perception.tpmv2 import run_tpmv2
from harvest.types import STRUCTURE_NAMES, Detection, DetectionResult, DetectStatus, Frame

AUTO_SCORE = 0.5
"""Bunch score below which auto asks the geometric method."""
MATCH_IOU = 0.3
ROI_GROW = 0.25
"""Share of an unsure bunch's box size added on each side of the geometric method's region (the
network's box of a bunch it is unsure of is often too small)."""
MEASURED = ("dp", "dp_search")
"""method3d of a geometric P3 that stands on the stem's measured depth (not its fallback model)."""
CUT_AGREE = 0.04
"""[m] the network's fitted P3 replaces the geometric one only this close to it (a fit 7 cm off,
on a bunch cut by the image border, sent a held-out plan into a fruit)."""
FULL_FRAME_SHARE = 0.5
"""Regions covering more of the frame than this: one full-frame geometric run is cheaper."""


def _geometric(frame: Frame) -> DetectionResult:
    from harvest.perception.geometric import detect_geometric

    return detect_geometric(frame)


def _geometric_regions(frame: Frame, rois: list[np.ndarray]) -> list[DetectionResult]:
    from harvest.perception.geometric import detect_geometric_regions

    return detect_geometric_regions(frame, rois)


def _grown(box: np.ndarray) -> np.ndarray:
    """(cu, cv, w, h) box -> (u0, v0, u1, v1) region, grown by ``ROI_GROW`` of its size per side."""
    cu, cv, w, h = np.asarray(box, float)[:4]
    hw, hh = (0.5 + ROI_GROW) * w, (0.5 + ROI_GROW) * h
    return np.array([cu - hw, cv - hh, cu + hw, cv + hh])


def _geometric_for(frame: Frame, boxes: list[np.ndarray]) -> list[DetectionResult]:
    """The geometric method on the region of each box (the full-frame result for all of them
    when one full-frame run is cheaper)."""
    rois = [_grown(b) for b in boxes]
    area = sum(max(r[2] - r[0], 0) * max(r[3] - r[1], 0) for r in rois)
    if area > FULL_FRAME_SHARE * frame.camera.width * frame.camera.height:
        return [_geometric(frame)] * len(boxes)
    return _geometric_regions(frame, rois)


def _warn(msgs: list[str], msg: str) -> None:
    warnings.warn(msg, stacklevel=3)
    msgs.append(msg)


def _best_match(det: Detection, others: tuple[Detection, ...]) -> Detection | None:
    ious = [iou_2d(np.asarray(det.bbox2d), np.asarray(o.bbox2d)) for o in others]
    if not ious or max(ious) <= MATCH_IOU:
        return None
    return others[int(np.argmax(ious))]


def detect_auto(frame: Frame, model_path: Path | None = None) -> DetectionResult:
    """Detect bunches with TPMv2, falling back to the geometric method (see the module docstring)."""
    msgs: list[str] = []
    try:
        res, raws = run_tpmv2(frame, model_path)
    except ModelError as e:
        _warn(msgs, f"TPMv2 model unavailable ({e}); using the geometric method for this frame")
        geo = _geometric(frame)
        return dataclasses.replace(geo, warnings=tuple(geo.warnings) + tuple(msgs))
    if res.status == DetectStatus.BAD_FRAME:
        # e.g. a capture size the network was not built for: the geometric method may still cope
        _warn(msgs, f"TPMv2 cannot use this frame ({res.reason}); using the geometric method")
        geo = _geometric(frame)
        return dataclasses.replace(geo, warnings=tuple(geo.warnings) + tuple(msgs))
    unsure = [r for r in raws if r.detection.score < AUTO_SCORE or r.untrusted or _regressed_cut(r.detection)]
    if res.status == DetectStatus.OK and not unsure:
        return res
    t0 = time.perf_counter()
    if res.status == DetectStatus.NO_BUNCH:
        geo = _geometric(frame)
        timings = dict(res.timings_ms) | {"geometric": (time.perf_counter() - t0) * 1e3}
        _warn(msgs, "TPMv2 found no bunch above its proposal threshold; using the geometric method")
        return dataclasses.replace(geo, timings_ms=timings, warnings=tuple(geo.warnings) + tuple(msgs))
    parts = _geometric_for(frame, [np.asarray(r.detection.bbox2d) for r in unsure])
    per_bunch = {id(r): p for r, p in zip(unsure, parts, strict=True)}
    timings = dict(res.timings_ms) | {"geometric": (time.perf_counter() - t0) * 1e3}
    out: list[Detection] = []
    for r in raws:
        det = r.detection
        geo_r = per_bunch.get(id(r))
        match = _best_match(det, geo_r.detections) if geo_r is not None else None
        if det.score < AUTO_SCORE:
            if match is None:
                _warn(
                    msgs,
                    f"TPMv2 bunch at {np.round(det.bbox2d[:2]).tolist()} px scored {det.score:.2f} "
                    f"< {AUTO_SCORE}; the geometric method does not confirm it, dropped",
                )
            else:
                _warn(
                    msgs,
                    f"TPMv2 bunch at {np.round(det.bbox2d[:2]).tolist()} px scored {det.score:.2f} "
                    f"< {AUTO_SCORE}; replaced by the geometric detection",
                )
                out.append(_with_fitted_cut(match, det, msgs))
            continue
        if r.untrusted:
            det = _patch_keypoints(det, sorted(r.untrusted), match, msgs, "TPMv2 trusts neither DP nor DC for")
        if _regressed_cut(det) and match is not None and match.method3d.get("P3") in MEASURED:
            det = _patch_keypoints(det, list(STRUCTURE_NAMES), match, msgs,
                                   "TPMv2 could only regress the cut zone (DC) of the bunch's")
        out.append(det)
    status = DetectStatus.OK if out else DetectStatus.NO_BUNCH
    reason = f"{len(out)} bunch(es)" if out else "every TPMv2 bunch was below the score threshold"
    return DetectionResult(status, reason, tuple(out), timings, tuple(res.warnings) + tuple(msgs))


def _with_fitted_cut(geo: Detection, net: Detection, msgs: list[str]) -> Detection:
    """The geometric detection ``geo`` replacing the low-scoring network bunch ``net``, with the
    network's cut zone P3, P4 (2D and 3D) when the network fitted that to the peduncle's depth
    points (``cut_fit``) and agrees with the geometric junction: a measured peduncle beats the
    geometric method's knee prior (held-out frames outside the 8-fruit region: 5 mm median for
    fitted cut zones against 24-33 mm for the geometric ones)."""
    names = ["P3", "P4"]
    if not all(net.method3d.get(n) == "cut_fit" and n in net.kpts3d and n in geo.kpts3d for n in names):
        return geo
    if np.linalg.norm(np.asarray(net.kpts3d["P3"], float) - np.asarray(geo.kpts3d["P3"], float)) > CUT_AGREE:
        return geo  # the two disagree on where the stem is: a fit on another structure
    return _patch_keypoints(geo, names, net, msgs, "the network fitted the cut zone", source="the network",
                            with_2d=True)


def _regressed_cut(det: Detection) -> bool:
    """P3 or P4 came from the network's depth regression (DC): no depth or fit measured them."""
    return any(det.method3d.get(k) == "dc" for k in ("P3", "P4"))


def _patch_keypoints(
    det: Detection,
    names: list[str],
    match: Detection | None,
    msgs: list[str],
    why: str,
    *,
    source: str = "the geometric method",
    with_2d: bool = False,
) -> Detection:
    """``det`` with the 3D of ``names`` taken from ``match`` (method3d, confidence and sigma3d
    with them; the 3D box refitted); ``why`` starts the warning. ``with_2d``: their 2D keypoints
    and visibility too, and the 2D box refitted (else the 2D keypoints, and so the 2D box, stay)."""
    usable = [n for n in names if match is not None and n in match.kpts3d]
    if not usable:
        _warn(msgs, f"{why} {names} and no geometric detection covers them; kept the network's regression")
        return det
    assert match is not None
    kp2, kp3, vis = dict(det.kpts2d), dict(det.kpts3d), dict(det.visibility)
    meth, conf = dict(det.method3d), dict(det.confidence)
    sig = dict(det.sigma3d or keypoint_sigma(det))
    match_sigma = match.sigma3d if match.sigma3d else keypoint_sigma(match)
    for n in usable:
        kp3[n] = np.asarray(match.kpts3d[n], float)
        meth[n] = match.method3d.get(n, "geometric")
        conf[n] = float(match.confidence.get(n, match.score))
        if n in match_sigma:
            sig[n] = float(match_sigma[n])
        if with_2d:
            kp2[n] = np.asarray(match.kpts2d[n], float)
            vis[n] = match.visibility.get(n, vis.get(n, "visible"))
    _warn(msgs, f"{why} {usable}; took their {'2D and 3D' if with_2d else '3D'} from {source}")
    bbox2d, bbox3d = boxes_from_keypoints(kp2, kp3)
    return dataclasses.replace(det, kpts2d=kp2, kpts3d=kp3, visibility=vis, method3d=meth, confidence=conf,
                               sigma3d=sig, bbox3d=bbox3d, bbox2d=bbox2d if with_2d else det.bbox2d)
