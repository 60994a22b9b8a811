"""TPMv2 inference with onnxruntime: RPN graph -> ZCF crop (numpy) -> KPN graph -> decode + KCU.

The shipped model is two graphs, ``harvest/models/tpmv2_rpn.onnx`` and ``tpmv2_kpn.onnx``;
``model_path`` names the RPN file (its twin is found by replacing ``_rpn`` with ``_kpn``) or a
folder holding both.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from functools import lru_cache
from pathlib import Path
from typing import NamedTuple

import numpy as np

from harvest.errors import ModelError
from harvest.geometry import min_cost_assignment
from harvest.perception import tpmv2_codec as C
from harvest.perception.common import depth_noise, depth_problem, exposure_problem, sanitize_depth
from harvest.perception.refine import refine_detection
from harvest.perception.tpmv2_kcu import deproject, kcu
from harvest.types import FRUIT_NAMES, STRUCTURE_NAMES, Detection, DetectionResult, DetectStatus, Frame

MODELS_DIR = Path(__file__).resolve().parent.parent / "models"
DEFAULT_MODEL = MODELS_DIR / "tpmv2_rpn.onnx"
BOX_MIN_SCORE = 0.4
"""RPN centre-heatmap peaks below this are not proposals (chosen on the validation seeds
100000-100039: precision 0.89 at recall 0.50, vs 0.71 / 0.64 at 0.3)."""
FRUIT_MIN_SCORE = 0.3
"""Fruit heatmap peaks below this are not fruits."""
MAX_BUNCHES = 8
PEDUNCLE_MIN_PROB = 0.35
"""KPN segmentation cells at least this likely to be peduncle feed the cut-zone fit."""


def _paths(model_path: Path | None) -> tuple[Path, Path]:
    # HARVEST_TPMV2_MODEL (set by the CLI's --model) reaches worker processes too
    p = Path(model_path or os.environ.get("HARVEST_TPMV2_MODEL") or DEFAULT_MODEL)
    if p.is_dir():
        return p / "tpmv2_rpn.onnx", p / "tpmv2_kpn.onnx"
    return p, p.with_name(p.name.replace("_rpn", "_kpn"))


@lru_cache(maxsize=4)
def _sessions(rpn_path: str, kpn_path: str, mtimes: tuple[float, float]):
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 2
    opts.add_session_config_entry("session.intra_op.allow_spinning", "0")  # shared, busy CPU
    out = []
    for path, inputs in ((rpn_path, ("image",)), (kpn_path, ("raw", "feat"))):
        try:
            s = ort.InferenceSession(path, opts, providers=["CPUExecutionProvider"])
        except Exception as e:  # noqa: BLE001 - onnxruntime raises several unrelated types
            raise ModelError(
                f"cannot load ONNX model ({type(e).__name__}: {str(e)[:200]})", source=path
            ) from None
        names = tuple(i.name for i in s.get_inputs())
        if names != inputs:
            raise ModelError(f"model inputs are {list(names)}, expected {list(inputs)}", source=path)
        out.append(s)
    return tuple(out)


def load_sessions(model_path: Path | None = None):
    """(rpn, kpn) onnxruntime sessions; ModelError naming the file when missing or corrupt."""
    rpn, kpn = _paths(model_path)
    for p in (rpn, kpn):
        if not p.is_file():
            raise ModelError("model file not found (train one with `harvest train`)", source=str(p))
    return _sessions(str(rpn), str(kpn), (rpn.stat().st_mtime, kpn.stat().st_mtime))


class RawBunch(NamedTuple):
    """A TPMv2 detection before it becomes a Detection, with the KCU's per-keypoint trust."""

    detection: Detection
    untrusted: frozenset[str]


def _peaks(hm: np.ndarray, thr: float, k: int) -> list[tuple[int, int, float]]:
    """3x3 non-maximum suppression on (n, n): up to k (row, col, score) above thr."""
    p = np.pad(hm, 1, constant_values=-1.0)
    n = hm.shape[0]
    mx = np.max([p[dy : dy + n, dx : dx + n] for dy in range(3) for dx in range(3)], 0)
    rr, cc = np.nonzero((hm >= mx) & (hm >= thr))
    order = np.argsort(-hm[rr, cc])[:k]
    return [(int(rr[i]), int(cc[i]), float(hm[rr[i], cc[i]])) for i in order]


def run_tpmv2(
    frame: Frame, model_path: Path | None = None, mode: str = "kcu",
    proposals: tuple[tuple[np.ndarray, np.ndarray], ...] = (), rpn: bool = True,
    extra: Callable[[list[np.ndarray]], tuple[tuple[np.ndarray, np.ndarray], ...]] | None = None,
) -> tuple[DetectionResult, list[RawBunch]]:
    """Full inference. ``mode`` chooses the 3D source: 'kcu' (DP + DC fused), 'dc', 'dp'.

    ``proposals``: extra boxes for the keypoint network, each (bbox2d (cu, cv, w, h) in the
    frame's pixels, bbox3d (cx, cy, cz, w, h, l) in its camera frame [m]), e.g. where a bunch
    is predicted; their detections come after the RPN's (score 0: nothing proposed them but the
    caller), or alone with ``rpn=False``. ``extra`` maps the RPN's 2D boxes (capture pixels) to
    more proposals of that form, once the RPN has run (``--method auto``: the geometric bunches
    no RPN box covers)."""
    t0 = time.perf_counter()
    rpn_s, kpn_s = load_sessions(model_path)
    # NaN, inf and negative depth (API callers) are no data, as in a PNG
    rgb, depth, cam = frame.rgb, sanitize_depth(frame.depth), frame.camera
    if rgb.ndim != 3 or rgb.shape[:2] != depth.shape or min(depth.shape) < 32:
        return DetectionResult(
            DetectStatus.BAD_FRAME, f"rgb {rgb.shape} / depth {depth.shape} unusable", ()
        ), []
    if (cam.width, cam.height) != (depth.shape[1], depth.shape[0]):
        return DetectionResult(
            DetectStatus.BAD_FRAME,
            f"intrinsics are for {cam.width}x{cam.height}, the images are {depth.shape[1]}x{depth.shape[0]}", ()
        ), []
    exposure = exposure_problem(rgb)
    if exposure is not None:  # the network proposes bunches in a blank image; nothing can be seen
        return DetectionResult(DetectStatus.BAD_FRAME, exposure, ()), []
    no_depth = depth_problem(depth)
    if no_depth is not None:  # nor in a frame without depth: no 3D keypoint stands on anything
        return DetectionResult(DetectStatus.BAD_FRAME, no_depth, ()), []
    # any capture size: shrink to fit the network's square, map 2D outputs back at the end
    rgb, depth, cam, _ = C.canonical(rgb, depth, cam)
    back = np.array([frame.camera.width / cam.width, frame.camera.height / cam.height])
    x = C.rpn_input(rgb, depth, cam)[None]
    t1 = time.perf_counter()
    hm, off, wh, box3d, feat = rpn_s.run(None, {"image": x})
    t2 = time.perf_counter()
    props = []
    for r, c, score in _peaks(hm[0, 0], BOX_MIN_SCORE, MAX_BUNCHES):
        bb = np.array(
            [
                (c + off[0, 0, r, c]) * C.CELL,
                (r + off[0, 1, r, c]) * C.CELL,
                *(np.maximum(wh[0, :, r, c], 0.05) * C.WH_UNIT),
            ]
        )
        puv = (np.array([c, r]) + 0.5) * C.CELL + box3d[0, :2, r, c] * C.WH_UNIT
        z = C.ref_depth(x[0, 3], r, c) + box3d[0, 2, r, c] * C.XYZ_UNIT
        z = _box_depth_check(depth, bb, float(z))
        centre = cam.deproject(puv, np.float64(z))
        size = np.maximum(box3d[0, 3:, r, c], 0.01) * C.XYZ_UNIT
        props.append((bb, np.concatenate([centre, size]), score))
    if not rpn:
        props = []
    if extra is not None:
        proposals = tuple(proposals) + tuple(extra([np.concatenate([bb[:2] * back, bb[2:] * back])
                                                    for bb, _, _ in props]))
    for bb2, bb3 in proposals:  # capture pixels -> the network's canonical pixels
        bb2 = np.asarray(bb2, float).copy()
        bb2[:2] /= back
        bb2[2:] /= back
        props.append((bb2, np.asarray(bb3, float), 0.0))
    if not props:
        ms = {
            "preprocess": (t1 - t0) * 1e3,
            "rpn": (t2 - t1) * 1e3,
            "total": (time.perf_counter() - t0) * 1e3,
        }
        return DetectionResult(
            DetectStatus.NO_BUNCH, "no bunch proposal above the score threshold", (), ms
        ), []
    squares = [C.patch_square(bb) for bb, _, _ in props]
    raw = np.stack([C.raw_patch(rgb, depth, cam, sq, p3[:3]) for sq, (_, p3, _) in zip(squares, props)])
    fp = np.stack([C.feat_patch(feat[0], sq) for sq in squares])
    t3 = time.perf_counter()
    k_out = kpn_s.run(None, {"raw": raw, "feat": fp})
    k_hm, k_off, k_3d, k_vis, k_rad, k_delta = k_out[:6]
    k_seg = k_out[6] if len(k_out) > 6 else None  # models before the segmentation head have none
    t4 = time.perf_counter()
    bunches = []
    noise = depth_noise(depth)
    for i, ((bb, p3, score), sq) in enumerate(zip(props, squares)):
        out = (k_hm[i], k_off[i], k_3d[i], k_vis[i], k_rad[i])
        b = _decode_bunch(out, sq, bb, p3, k_delta[i], score, depth, cam, mode)
        mask = None
        if k_seg is not None:  # the network's peduncle cells, as full-res pixels
            uu, vv, prob = C.seg_to_pixels(k_seg[i, C.SEG_CLASSES.index("peduncle")], sq, depth.shape)
            mask = (uu[prob >= PEDUNCLE_MIN_PROB], vv[prob >= PEDUNCLE_MIN_PROB])
        bunches.append(RawBunch(refine_detection(b.detection, depth, cam, mask, noise), b.untrusted))
    t5 = time.perf_counter()
    ms = {
        "preprocess": (t1 - t0) * 1e3,
        "rpn": (t2 - t1) * 1e3,
        "crop": (t3 - t2) * 1e3,
        "kpn": (t4 - t3) * 1e3,
        "decode_refine": (t5 - t4) * 1e3,
        "total": (t5 - t0) * 1e3,
    }
    if not np.allclose(back, 1.0):
        bunches = [RawBunch(C.scale_2d(b.detection, back), b.untrusted) for b in bunches]  # capture pixels
    dets = tuple(b.detection for b in bunches)
    return DetectionResult(DetectStatus.OK, f"{len(dets)} bunch(es)", dets, ms), bunches


SHIFT_MIN_M = 0.05
BOX_DEPTH_TOL = 0.12
"""[m] an RPN centre depth this far from the measured depth inside its own 2D box is replaced."""
BUNCH_DEPTH = 0.03
"""[m] a bunch's centre lies about this far behind its front surface (a fruit radius or so)."""


def _box_depth_check(depth: np.ndarray, bb: np.ndarray, z: float) -> float:
    """The RPN's centre depth, or the 30 % quantile of the valid depth inside the 2D box (plus
    BUNCH_DEPTH) when they disagree by more than BOX_DEPTH_TOL: the KPN was trained on patches
    zero-centred within a few cm of the bunch, and a centre a metre off (the RPN's depth
    reference on a far bunch sees the row behind) feeds it coordinates it never saw."""
    h, w = depth.shape
    u0, u1 = int(max(bb[0] - bb[2] / 2, 0)), int(min(bb[0] + bb[2] / 2 + 1, w))
    v0, v1 = int(max(bb[1] - bb[3] / 2, 0)), int(min(bb[1] + bb[3] / 2 + 1, h))
    if u0 >= u1 or v0 >= v1:
        return z
    win = depth[v0:v1, u0:u1]
    vals = np.sort(win[win > 0])
    if len(vals) < 20:
        return z
    zq = float(vals[int(0.3 * (len(vals) - 1))]) + BUNCH_DEPTH
    return zq if abs(zq - z) > BOX_DEPTH_TOL else z
"""DC keypoints are re-anchored when the trusted DPs agree they are this far off together."""


def _centre_shift(rows, vis) -> np.ndarray:
    """(3,) correction of the bunch's decoded centre: the median DP - DC over the keypoints with
    depth, when at least three (and 40 % of them) agree within 3 cm that DC is more than
    SHIFT_MIN_M off. DC is relative to the RPN's centre, whose depth is referenced to the depth
    around the RPN cell: on a small or far bunch that window sees the row behind, and every DC
    keypoint is then off together by up to metres (and the KCU rejects the good DPs as
    disagreeing). Keypoints the network trusts DP for count double."""
    d, w = [], []
    for _, r, c, _, t, _, dc, _, dp, _ in rows:
        if dp is not None:
            d.append(dp - dc)
            w.append(2 if float(vis[t, r, c]) >= 0.5 else 1)
    if len(d) < 3:
        return np.zeros(3)
    shifts = np.repeat(np.array(d), w, axis=0)
    med = np.median(shifts, axis=0)
    agree = np.linalg.norm(shifts - med, axis=1) < 0.03
    if agree.sum() < max(3, 0.4 * len(shifts)) or np.linalg.norm(med) < SHIFT_MIN_M:
        return np.zeros(3)
    return np.median(shifts[agree], axis=0)


# 9 parameters: one RoI's network outputs, decoded together
def _decode_bunch(out, sq, bb, prop3d, delta, score, depth, cam, mode) -> RawBunch:
    hm, off, k3, vis, rad = out
    centre = prop3d[:3]
    found: list[tuple[str, int, int, float, int]] = []  # (name, cell row, col, score, channel)
    for t, name in enumerate(STRUCTURE_NAMES):
        r0, c0 = np.unravel_index(int(np.argmax(hm[t])), hm[t].shape)
        found.append((name, int(r0), int(c0), float(hm[t, r0, c0]), t))
    fruits = _peaks(hm[5], FRUIT_MIN_SCORE, C.MAX_FRUITS)
    if fruits:  # the slot regression says which of OA..OF each peak is; assign one-to-one
        slots = np.array([rad[1, r, c] * 5 for r, c, _ in fruits])
        cost = np.abs(slots[:, None] - np.arange(C.MAX_FRUITS)[None, :])
        peaks, slot = min_cost_assignment(cost)
        for i, j in zip(peaks, slot):
            fr, fc, fs = fruits[i]
            found.append((FRUIT_NAMES[j], int(fr), int(fc), float(fs), 5))
    kp2, kp3, visb, conf, meth, radius, untrusted = {}, {}, {}, {}, {}, {}, set()
    rows = []
    for name, r, c, s, t in found:
        uv = C.patch_to_pixels(np.array([c, r]) + off[2 * t : 2 * t + 2, r, c], sq)
        dc = centre + k3[3 * t : 3 * t + 3, r, c] * C.XYZ_UNIT
        rr = float(np.clip(rad[0, r, c] * C.XYZ_UNIT, 0.01, 0.05)) if t == 5 else 0.0
        dp, dp_m = deproject(depth, cam, uv, rr)
        rows.append((name, r, c, s, t, uv, dc, rr, dp, dp_m))
    shift = _centre_shift(rows, vis)
    for name, r, c, s, t, uv, dc, rr, dp, dp_m in rows:
        fused = kcu(dp, dp_m, dc + shift, float(vis[t, r, c]), s, mode)
        kp2[name], kp3[name], conf[name], meth[name] = uv, fused.point, s, fused.method
        inside = 0 <= uv[0] < depth.shape[1] and 0 <= uv[1] < depth.shape[0]
        visb[name] = "out_of_view" if not inside else ("visible" if vis[t, r, c] >= 0.5 else "occluded")
        if t == 5:
            radius[name] = rr
        if not fused.trusted:
            untrusted.add(name)
    box3d = prop3d + delta * C.XYZ_UNIT
    box3d[:3] += shift
    box3d[3:] = np.maximum(box3d[3:], 0.005)
    det = Detection(
        bbox2d=bb,
        bbox3d=box3d,
        kpts2d=kp2,
        kpts3d=kp3,
        visibility=visb,
        fruit_radius=radius,
        score=score,
        source="tpmv2",
        confidence=conf,
        method3d=meth,
    )
    return RawBunch(det, frozenset(untrusted))


def detect_at(frame: Frame, bbox2d: np.ndarray, bbox3d: np.ndarray, model_path: Path | None = None) -> Detection | None:
    """The keypoint network's detection of the bunch predicted at ``bbox2d`` / ``bbox3d`` (frame
    pixels, camera frame), its cut zone fitted to depth where the peduncle shows; None when the
    model cannot run on the frame. The RPN still runs (the keypoint network reads its features),
    but only the given box is decoded."""
    res, raws = run_tpmv2(frame, model_path, proposals=((bbox2d, bbox3d),), rpn=False)
    return raws[-1].detection if res.status == DetectStatus.OK and raws else None


def detect_tpmv2(frame: Frame, model_path: Path | None = None) -> DetectionResult:
    """Detect bunches with the TPMv2 network (DP + DC fused by the KCU).

    Raises ModelError naming the file when the model is missing or corrupt."""
    return run_tpmv2(frame, model_path)[0]
