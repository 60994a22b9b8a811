"""``--method auto``: proposals from both sources, keypoints from the network's head, one score.

1. The geometric method runs on the whole frame: it finds nearly every bunch (a proposal
   source) and measures fruits and stems in depth.
2. The RPN proposes its boxes; every geometric bunch box that no RPN box covers (2D IoU <=
   ``proposal_iou``) is proposed too. The keypoint network (RoI keypoints, part segmentation,
   cut-zone fit) runs on every proposal.
3. Per proposal, the geometric detection overlapping it (IoU > ``match_iou``) only patches
   what the head could not measure:
   - a keypoint the KCU trusts neither via DP nor DC takes the geometric 3D point;
   - a cut zone the head could only regress (P3 or P4 by DC) takes the geometric structure
     keypoints when those stand on the stem's measured depth (``MEASURED``);
   - a head that does not recognise the patch at all (mean structure confidence below
     ``head_min_conf``) gives way to the geometric detection, which keeps the head's fitted cut
     zone when that agrees with it (``cut_agree``).
4. One bunch score, a logistic model over ``SCORE_FEATURES`` (RPN score, geometric score,
   whether both saw it, head confidence, trusted keypoints, fitted cut zone, close view),
   fitted on validation frames of the training split by ``benchmarks/fit_auto_score.py``; the
   detections below ``keep_score`` are dropped, then the lower-scoring of two detections of one
   bunch (boxes overlapping by ``nms_iou``, or P3 within ``nms_p3``).
The parameters live in ``configs/auto.yaml`` (``AutoConfig``). A missing or corrupt model, or
a frame the network cannot use, sends the whole frame to the geometric method with a warning;
every fallback is a ``warnings.warn`` and a line in ``DetectionResult.warnings``.
"""

from __future__ import annotations

import dataclasses
import functools
import time
import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from harvest.errors import ModelError
from harvest.geometry import iou_2d
from harvest.perception.auto_config import AutoConfig, load_auto_config
from harvest.perception.common import boxes_from_keypoints
from harvest.perception.refine import keypoint_sigma
from harvest.perception.tpmv2 import RawBunch, run_tpmv2
from harvest.types import STRUCTURE_NAMES, Detection, DetectionResult, DetectStatus, Frame

MEASURED = ("dp", "dp_search")
"""method3d of a geometric P3 that stands on the stem's measured depth (not its fallback model)."""
CLOSE_RANGE = 0.4
"""[m] a bunch nearer than this is a close view (the wrist camera's look): the score's last input."""


@functools.cache
def _default_config() -> AutoConfig:
    return load_auto_config()


def _geometric(frame: Frame) -> DetectionResult:
    from harvest.perception.geometric import detect_geometric

    return detect_geometric(frame)


def _warn(msgs: list[str], msg: str) -> None:
    warnings.warn(msg, stacklevel=3)
    msgs.append(msg)


def _best_match(det: Detection, others: tuple[Detection, ...], min_iou: float) -> Detection | None:
    ious = [iou_2d(np.asarray(det.bbox2d), np.asarray(o.bbox2d)) for o in others]
    if not ious or max(ious) <= min_iou:
        return None
    return others[int(np.argmax(ious))]


@dataclasses.dataclass(frozen=True)
class Candidate:
    """One proposal after the head: its detection (patched, unscored) and the score's inputs."""

    detection: Detection
    features: np.ndarray
    """(len(SCORE_FEATURES),) in that order."""


def candidates(frame: Frame, model_path: Path | None = None, config: AutoConfig | None = None
               ) -> tuple[DetectionResult | None, list[Candidate], DetectionResult, list[str]]:
    """(the network's result or None when it cannot run, the scored proposals' candidates, the
    geometric result, warnings). What ``detect_auto`` scores; the score fit reads it too."""
    cfg = config or _default_config()
    msgs: list[str] = []
    t0 = time.perf_counter()
    geo = _geometric(frame)
    geo_ms = (time.perf_counter() - t0) * 1e3
    geo = dataclasses.replace(geo, timings_ms=dict(geo.timings_ms) | {"geometric": geo_ms})
    geo_dets = geo.detections if geo.status == DetectStatus.OK else ()

    def uncovered(rpn_boxes: list[np.ndarray]) -> tuple[tuple[np.ndarray, np.ndarray], ...]:
        return tuple((np.asarray(g.bbox2d, float), np.asarray(g.bbox3d, float)) for g in geo_dets
                     if all(iou_2d(np.asarray(g.bbox2d), b) <= cfg.proposal_iou for b in rpn_boxes))

    try:
        res, raws = run_tpmv2(frame, model_path, extra=uncovered)
    except ModelError as e:
        _warn(msgs, f"TPMv2 model unavailable ({e}); using the geometric method for this frame")
        return None, [], geo, msgs
    if res.status == DetectStatus.BAD_FRAME:
        # e.g. a capture size the network was not built for: the geometric method may still cope
        _warn(msgs, f"TPMv2 cannot use this frame ({res.reason}); using the geometric method")
        return None, [], geo, msgs
    res = dataclasses.replace(res, timings_ms=dict(res.timings_ms) | {"geometric": geo_ms})
    return res, [_candidate(r, geo_dets, cfg, msgs) for r in raws], geo, msgs


def _candidate(r: RawBunch, geo_dets: tuple[Detection, ...], cfg: AutoConfig, msgs: list[str]) -> Candidate:
    det = r.detection
    match = _best_match(det, geo_dets, cfg.match_iou)
    conf = [float(det.confidence.get(n, 0.0)) for n in STRUCTURE_NAMES]
    head_conf = float(np.mean(conf)) if conf else 0.0
    cut_fit = all(det.method3d.get(n) == "cut_fit" for n in ("P3", "P4"))
    features = np.array([
        det.score, match.score if match is not None else 0.0, float(match is not None), head_conf,
        1.0 - len(r.untrusted) / max(len(det.kpts3d), 1), float(cut_fit),
        float(np.asarray(det.bbox3d, float)[2] < CLOSE_RANGE),
    ])
    if head_conf < cfg.head_min_conf and match is not None:
        det = _with_fitted_cut(match, det, msgs, cfg.cut_agree)
    else:
        if r.untrusted and match is not None:
            det = _patch_keypoints(det, sorted(r.untrusted), match, msgs, "TPMv2 trusts neither DP nor DC for")
        if _regressed_cut(det) and match is not None and match.method3d.get("P3") in MEASURED:
            det = _patch_keypoints(det, list(STRUCTURE_NAMES), match, msgs,
                                   "TPMv2 could only regress the cut zone (DC) of the bunch's")
    return Candidate(det, features)


def bunch_score(features: np.ndarray, cfg: AutoConfig) -> float:
    """The fitted probability that a candidate is a real bunch."""
    z = float(np.dot(np.asarray(cfg.score_weights, float), features)) + cfg.score_bias
    return float(1.0 / (1.0 + np.exp(-z)))


def _same_bunch(a: Detection, b: Detection, cfg: AutoConfig) -> bool:
    """Two detections of one bunch: boxes overlapping by more than ``nms_iou``, or P3 within
    ``nms_p3`` in 3D."""
    if iou_2d(np.asarray(a.bbox2d), np.asarray(b.bbox2d)) > cfg.nms_iou:
        return True
    if "P3" in a.kpts3d and "P3" in b.kpts3d:
        return float(np.linalg.norm(np.asarray(a.kpts3d["P3"], float) - np.asarray(b.kpts3d["P3"], float))) < cfg.nms_p3
    return False


def keep_bunches(scored: Sequence[tuple[float, Detection]], cfg: AutoConfig) -> list[int]:
    """Indices into ``scored`` ((score, detection) pairs) of the detections ``detect_auto``
    keeps, best first: scoring at least ``keep_score``, and no second detection of a bunch
    already kept (``_same_bunch``)."""
    kept: list[int] = []
    for i in sorted(range(len(scored)), key=lambda i: -scored[i][0]):
        score, det = scored[i]
        if score >= cfg.keep_score and not any(_same_bunch(det, scored[j][1], cfg) for j in kept):
            kept.append(i)
    return kept


def detect_auto(frame: Frame, model_path: Path | None = None, config: AutoConfig | None = None) -> DetectionResult:
    """Detect bunches from both proposal sources (see the module docstring)."""
    cfg = config or _default_config()
    res, cands, geo, msgs = candidates(frame, model_path, cfg)
    if res is None:
        return dataclasses.replace(geo, warnings=tuple(geo.warnings) + tuple(msgs))
    if not cands:  # the geometric method's reason says more (no depth in range, a bad frame)
        status, reason = DetectStatus.NO_BUNCH, "neither the network nor the geometric method proposed a bunch"
        if geo.status != DetectStatus.OK:
            status, reason = geo.status, geo.reason
        return DetectionResult(status, reason, (), res.timings_ms, tuple(res.warnings) + tuple(msgs))
    scored = [(bunch_score(c.features, cfg), c.detection) for c in cands]
    out = [dataclasses.replace(scored[i][1], score=scored[i][0]) for i in keep_bunches(scored, cfg)]
    status = DetectStatus.OK if out else DetectStatus.NO_BUNCH
    reason = f"{len(out)} bunch(es)" if out else (
        f"{len(cands)} proposal(s), none scoring {cfg.keep_score} (configs/auto.yaml keep_score)")
    return DetectionResult(status, reason, tuple(out), res.timings_ms, tuple(res.warnings) + tuple(msgs))


def _with_fitted_cut(geo: Detection, net: Detection, msgs: list[str], cut_agree: float) -> Detection:
    """The geometric detection ``geo`` replacing the low-scoring network bunch ``net``, with the
    network's cut zone P3, P4 (2D and 3D) when the network fitted that to the peduncle's depth
    points (``cut_fit``) and agrees with the geometric junction: a measured peduncle beats the
    geometric method's knee prior (held-out frames outside the 8-fruit region: 5 mm median for
    fitted cut zones against 24-33 mm for the geometric ones)."""
    names = ["P3", "P4"]
    if not all(net.method3d.get(n) == "cut_fit" and n in net.kpts3d and n in geo.kpts3d for n in names):
        return geo
    if np.linalg.norm(np.asarray(net.kpts3d["P3"], float) - np.asarray(geo.kpts3d["P3"], float)) > cut_agree:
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
