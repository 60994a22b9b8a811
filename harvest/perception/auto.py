"""``--method auto``: TPMv2 first, the geometric method where the network is missing or unsure.

- Model file missing or corrupt -> the whole frame goes to the geometric method, with a warning.
- No proposal at all, or a bunch scoring below ``AUTO_SCORE`` -> that bunch is replaced by the
  geometric detection overlapping it (2D IoU > ``MATCH_IOU``), or dropped if there is none.
- A keypoint the KCU trusts neither via DP nor DC -> its 3D point is taken from the overlapping
  geometric detection when that has it (method3d from the geometric side).
The geometric method only runs when one of these happens (it costs far more than the network).
Every fallback is a ``warnings.warn`` and a line in ``DetectionResult.warnings``.
"""

from __future__ import annotations

import dataclasses
import time
import warnings
from pathlib import Path

import numpy as np

from harvest.errors import ModelError
from harvest.eval.metrics import iou_2d
from harvest.perception.tpmv2 import run_tpmv2
from harvest.types import Detection, DetectionResult, DetectStatus, Frame

AUTO_SCORE = 0.5
"""Bunch score below which auto asks the geometric method."""
MATCH_IOU = 0.3


def _geometric(frame: Frame) -> DetectionResult:
    from harvest.perception.geometric import detect_geometric

    return detect_geometric(frame)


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
    low = [r for r in raws if r.detection.score < AUTO_SCORE]
    shaky = [r for r in raws if r.untrusted and r.detection.score >= AUTO_SCORE]
    if res.status == DetectStatus.OK and not low and not shaky:
        return res
    t0 = time.perf_counter()
    geo = _geometric(frame)
    timings = dict(res.timings_ms) | {"geometric": (time.perf_counter() - t0) * 1e3}
    if res.status == DetectStatus.NO_BUNCH:
        _warn(msgs, "TPMv2 found no bunch above its proposal threshold; using the geometric method")
        return dataclasses.replace(geo, timings_ms=timings, warnings=tuple(geo.warnings) + tuple(msgs))
    out: list[Detection] = []
    for r in raws:
        det = r.detection
        match = _best_match(det, geo.detections)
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
                out.append(match)
            continue
        if r.untrusted:
            det = _patch_keypoints(det, sorted(r.untrusted), match, msgs)
        out.append(det)
    status = DetectStatus.OK if out else DetectStatus.NO_BUNCH
    reason = f"{len(out)} bunch(es)" if out else "every TPMv2 bunch was below the score threshold"
    return DetectionResult(status, reason, tuple(out), timings, tuple(res.warnings) + tuple(msgs))


def _patch_keypoints(det: Detection, names: list[str], match: Detection | None, msgs: list[str]) -> Detection:
    usable = [n for n in names if match is not None and n in match.kpts3d]
    if not usable:
        _warn(
            msgs,
            f"TPMv2 trusts neither DP nor DC for {names} and no geometric detection covers them; "
            "kept the network's regression",
        )
        return det
    assert match is not None
    kp3, meth, conf = dict(det.kpts3d), dict(det.method3d), dict(det.confidence)
    for n in usable:
        kp3[n] = np.asarray(match.kpts3d[n], float)
        meth[n] = match.method3d.get(n, "geometric")
        conf[n] = float(match.confidence.get(n, match.score))
    _warn(msgs, f"TPMv2 trusts neither DP nor DC for {usable}; took them from the geometric method")
    return dataclasses.replace(det, kpts3d=kp3, method3d=meth, confidence=conf)
