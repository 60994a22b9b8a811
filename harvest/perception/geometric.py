"""The geometric (TPD §2.12-style) perception fallback: RGB-D frame -> one detection per bunch.

Pipeline (no learned model):
1. Validate the frame; clip depth to the working range (NaN, inf and far pixels -> no data).
2. Fruits: spheres found in the organised point cloud by local fits, voting, RANSAC refinement
   and a free-space check (harvest.perception.fruits); colour decides how strict the shape test
   is (a green sphere could be a curled leaf). Each accepted fruit is refitted to its own
   surface points after TPD's open3d clean-up (voxel down-sampling, statistical outliers).
3. Bunches: fruits whose surfaces nearly touch are linked; groups that break a truss's size
   limits are re-split with a smaller gap.
4. Per bunch: the stem line from thin green pixels (harvest.perception.stem), then the skeleton
   model (harvest.perception.skeleton) gives P3-P5, S1-S2, the fruit order OA..OF and each
   fruit's pose axis (centre -> calyx, TPD).
5. Keypoint depth: structure keypoints take the nearest valid stem depth within +-10 px (TPD)
   when it agrees with the model; boxes enclose the keypoints like the labels; a score.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from harvest.perception.common import (
    box_filter3,
    boxes_from_keypoints,
    colour_index,
    depth_at,
    depth_noise,
    dilate_cross,
    exposure_problem,
    frame_problem,
    half_resolution,
    hsv_lut,
    hue_in,
    ripeness_from_hue,
    sanitize_depth,
    up_in_camera,
)
from harvest.perception.fruits import Fruit, depth_tolerance, find_fruits, organised_cloud
from harvest.perception.geometric_config import GeometricConfig, load_geometric_config
from harvest.perception.skeleton import build_skeleton
from harvest.perception.stem import StemLine, find_stem_2d, lift_stem, thin_mask
from harvest.types import KEYPOINT_NAMES, CameraIntrinsics, Detection, DetectionResult, DetectStatus, Frame


@functools.cache
def _default_config() -> GeometricConfig:
    return load_geometric_config()


def _empty(status: DetectStatus, reason: str, t0: float) -> DetectionResult:
    return DetectionResult(status, reason, (), {"total": 1000.0 * (time.perf_counter() - t0)})


def detect_geometric(
    frame: Frame, config: GeometricConfig | None = None, roi: np.ndarray | None = None
) -> DetectionResult:
    """Detect every tomato bunch in ``frame`` without a network (see the module docstring).

    ``roi`` (u0, v0, u1, v1) [px]: look only for fruits whose centres project inside it, on a crop
    of the frame that also holds the stem search window around it (what ``auto`` does for one
    unsure bunch); 2D outputs stay in full-frame pixels."""
    if roi is None:
        t0 = time.perf_counter()
        prep = _prepare(frame, config)
        if isinstance(prep, DetectionResult):
            return prep
        depth, cfg = prep
        return _detect(np.asarray(frame.rgb), depth, frame, cfg, t0)
    return detect_geometric_regions(frame, [roi], config)[0]


def detect_geometric_regions(
    frame: Frame, rois: Sequence[np.ndarray], config: GeometricConfig | None = None
) -> list[DetectionResult]:
    """:func:`detect_geometric` on each region (u0, v0, u1, v1) [px] of ``frame``: one result
    per region, in order. The whole-frame work (validation, depth clean-up, the noise
    measurement that sets the tolerances) is done once for all of them."""
    t0 = time.perf_counter()
    prep = _prepare(frame, config)
    if isinstance(prep, DetectionResult):
        return [prep] * len(rois)
    depth, cfg = prep
    out = []
    for k, roi in enumerate(rois):
        t = t0 if k == 0 else time.perf_counter()  # the shared preparation counts for the first
        out.append(_detect_in_roi(frame, cfg, depth, np.asarray(roi, float), t))
    return out


def _prepare(frame: Frame, config: GeometricConfig | None) -> tuple[np.ndarray, GeometricConfig] | DetectionResult:
    """(clean depth, config adapted to the frame's noise), or the BAD_FRAME result."""
    t0 = time.perf_counter()
    cfg = config if config is not None else _default_config()
    problem = frame_problem(np.asarray(frame.rgb), np.asarray(frame.depth), frame.camera)
    if problem is not None:
        return _empty(DetectStatus.BAD_FRAME, problem, t0)
    depth = sanitize_depth(frame.depth, cfg.min_range, cfg.max_range)
    return depth, noise_adapted(cfg, depth)


def noise_adapted(cfg: GeometricConfig, depth: np.ndarray) -> GeometricConfig:
    """``cfg`` with its depth tolerances widened to the frame's measured depth noise
    (common.depth_noise) where that is above what the configured model allows: a noisier camera
    than the one the defaults describe would otherwise lose every fruit (on 60 held-out frames,
    2 mm more noise at 0.5 m took the recall from 0.23 to 0.05). Never narrows them."""
    s = depth_noise(depth)
    if not np.isfinite(s):
        return cfg
    z = float(np.median(depth[depth > 0]))
    return dataclasses.replace(
        cfg,
        depth_tol_z2=max(cfg.depth_tol_z2, cfg.tol_noise_factor * s),
        window_rms=max(cfg.window_rms, cfg.window_noise_factor * s * z * z),
    )


def _detect_in_roi(
    frame: Frame, cfg: GeometricConfig, depth: np.ndarray, roi: np.ndarray, t0: float
) -> DetectionResult:
    W, H = frame.camera.width, frame.camera.height
    r0 = np.clip(np.round(roi).astype(int), 0, [W, H, W, H])
    d = depth[r0[1] : r0[3], r0[0] : r0[2]]
    if r0[2] <= r0[0] or r0[3] <= r0[1] or not np.any(d > 0):
        return _empty(DetectStatus.NO_BUNCH, f"no depth in the region {r0.tolist()} px", t0)
    # the crop holds the stem search window (cfg.stem_search_*) at the region's nearest plausible
    # depth, so the result matches a full-frame run on this bunch
    z = float(np.percentile(d[d > 0], 10))
    m = int(np.ceil(frame.camera.fx * (max(cfg.stem_search_up, cfg.stem_search_side) + 0.02) / z))
    c = np.array([max(r0[0] - m, 0), max(r0[1] - m, 0), min(r0[2] + m, W), min(r0[3] + m, H)])
    c[:2] -= c[:2] % 2  # even origin: the half-resolution structure maps bin as on the full frame
    cam = dataclasses.replace(
        frame.camera,
        width=int(c[2] - c[0]),
        height=int(c[3] - c[1]),
        cx=frame.camera.cx - c[0],
        cy=frame.camera.cy - c[1],
    )
    sub = dataclasses.replace(
        frame,
        rgb=np.asarray(frame.rgb)[c[1] : c[3], c[0] : c[2]],
        depth=np.ascontiguousarray(depth[c[1] : c[3], c[0] : c[2]]),  # one copy, not one per kernel call
        camera=cam,
    )
    res = _detect(np.asarray(sub.rgb), np.asarray(sub.depth), sub, cfg, t0, seed_roi=r0 - [c[0], c[1]] * 2)
    off = np.array([c[0], c[1]], float)
    dets = tuple(
        dataclasses.replace(
            det,
            bbox2d=np.asarray(det.bbox2d, float) + np.r_[off, 0.0, 0.0],  # (cu, cv, w, h)
            kpts2d={k: np.asarray(v, float) + off for k, v in det.kpts2d.items()},
        )
        for det in res.detections
    )
    return dataclasses.replace(res, detections=dets)


def _detect(
    rgb: np.ndarray,
    depth: np.ndarray,
    frame: Frame,
    cfg: GeometricConfig,
    t0: float,
    seed_roi: np.ndarray | None = None,
) -> DetectionResult:
    if not np.any(depth > 0):
        return _empty(DetectStatus.BAD_FRAME, f"no depth between {cfg.min_range} and {cfg.max_range} m", t0)
    idx = colour_index(rgb)
    exposure = exposure_problem(rgb)
    if exposure is not None:
        return _empty(DetectStatus.BAD_FRAME, exposure, t0)
    _, sat_lut, val_lut = hsv_lut()
    coloured = ((sat_lut > cfg.min_saturation) & (val_lut > cfg.min_value))[idx]  # one lookup per pixel
    if not np.any(coloured & (depth > 0)):
        return _empty(DetectStatus.NO_BUNCH, "no coloured pixels with depth in range", t0)
    timings = {}
    t = time.perf_counter()
    cloud = organised_cloud(depth, frame.camera)
    seeds = coloured
    if seed_roi is not None:  # fruit centres in the region: seeds within a fruit radius of it
        pad = int(frame.camera.fx * cfg.fruit_radius[1] / max(float(np.median(depth[depth > 0])), 0.1))
        seeds = np.zeros_like(coloured)
        u0, v0, u1, v1 = (int(x) for x in seed_roi)
        sl = np.s_[max(v0 - pad, 0) : v1 + pad, max(u0 - pad, 0) : u1 + pad]
        seeds[sl] = coloured[sl]
    found = find_fruits(depth, cloud, seeds, frame.camera, cfg)
    if seed_roi is not None:
        u0, v0, u1, v1 = seed_roi
        found = [f for f in found if u0 <= f.uv[0] <= u1 and v0 <= f.uv[1] <= v1]
    fruits = [f for f in found if _fruit_ok(f, idx, cfg)]
    timings["fruits"] = 1000.0 * (time.perf_counter() - t)
    if not fruits:
        return DetectionResult(DetectStatus.NO_BUNCH, "no fruit found", (), {**timings, "total": _ms(t0)})
    t = time.perf_counter()
    up = up_in_camera(frame.T_base_camera)
    z_med = float(np.median([f.centre[2] for f in fruits]))
    maps = structure_maps(rgb, depth, frame.camera, fruits, z_med, cfg)
    timings["masks"] = _ms(t)
    t = time.perf_counter()
    dets = []
    for group in group_fruits(fruits, cfg):
        dets.append(_bunch_detection(group, frame.camera, up, maps, idx, cfg))
    timings["skeleton"] = _ms(t)
    timings["total"] = _ms(t0)
    dets.sort(key=lambda d: -d.score)
    return DetectionResult(
        DetectStatus.OK, f"{len(dets)} bunch(es), {len(fruits)} fruits", tuple(dets), timings
    )


def _ms(t: float) -> float:
    return 1000.0 * (time.perf_counter() - t)


def _hues(idx: np.ndarray, pixels: np.ndarray) -> np.ndarray:
    """Hue [deg] of the (N, 2) (u, v) ``pixels`` of the colour-index image ``idx``."""
    return hsv_lut()[0][idx[pixels[:, 1], pixels[:, 0]]]


def _fruit_hue(f: Fruit, idx: np.ndarray) -> float:
    h = _hues(idx, f.pixels)
    h = np.where(h > 300.0, h - 360.0, h)
    return float(np.median(h))


def _fruit_ok(f: Fruit, idx: np.ndarray, cfg: GeometricConfig) -> bool:
    """Shape test, stricter for green fruits (a sphere fitted to a curled leaf is green too): the
    fit's residual within the configured noise model at the fruit's range, or within a multiple
    of the depth noise measured on the fruit's own pixels (a camera noisier than the model)."""
    red = bool(hue_in(np.array(_fruit_hue(f, idx)), *cfg.red_hue))
    if f.support < (cfg.min_support if red else cfg.green_min_support):
        return False
    if f.rms <= (cfg.max_rms_rel if red else cfg.green_max_rms_rel) * float(depth_tolerance(f.centre[2], cfg)):
        return True
    return bool(np.isfinite(f.noise) and f.rms <= (cfg.max_rms_noise if red else cfg.green_max_rms_noise) * f.noise)


def _components(adjacent: np.ndarray) -> np.ndarray:
    """(n,) component labels of the symmetric (n, n) bool adjacency, numbered in the order of
    each component's lowest node: scipy's ``connected_components(directed=False)``."""
    n = len(adjacent)
    lab = np.full(n, -1)
    k = 0
    for start in range(n):
        if lab[start] >= 0:
            continue
        lab[start] = k
        stack = [start]
        while stack:
            for j in np.flatnonzero(adjacent[stack.pop()] & (lab < 0)):
                lab[j] = k
                stack.append(int(j))
        k += 1
    return lab


def group_fruits(fruits: list[Fruit], cfg: GeometricConfig, level: int = 0) -> list[list[Fruit]]:
    """Bunches: connected components of 'surfaces closer than link_gap', re-split with the next
    smaller gap while a group has too many fruits or is too large for one truss."""
    if len(fruits) <= 1:
        return [fruits] if fruits else []
    C = np.array([f.centre for f in fruits])
    R = np.array([f.radius for f in fruits])
    D = np.linalg.norm(C[:, None] - C[None], axis=2)
    lab = _components(D < R[:, None] + R[None] + cfg.link_gap[level])
    out = []
    for k in np.unique(lab):
        g = [fruits[i] for i in np.flatnonzero(lab == k)]
        too_big = len(g) > cfg.max_bunch_fruits or D[np.ix_(lab == k, lab == k)].max() > cfg.max_bunch_extent
        if too_big and level + 1 < len(cfg.link_gap):
            out += group_fruits(g, cfg, level + 1)
        else:
            out.append(g)
    return out


class StructureMaps(NamedTuple):
    """Half-resolution maps for the thin green structures (stems, peduncles)."""

    thin: np.ndarray
    """(H/2, W/2) bool: thin green pixels."""
    depth: np.ndarray
    """(H/2, W/2) float32 [m]: depth of the thin pixels, 0 elsewhere."""
    camera: CameraIntrinsics
    """Intrinsics of the half-resolution maps."""


def structure_maps(
    rgb: np.ndarray,
    depth: np.ndarray,
    camera: CameraIntrinsics,
    fruits: list[Fruit],
    z_med: float,
    cfg: GeometricConfig,
) -> StructureMaps:
    """Thin green structures at half resolution: 2x2 binning and a 3x3 box filter average the
    sensor noise out of dark greens before the hue test."""
    rgb2, depth2, cam2 = half_resolution(rgb, depth, camera)
    rgb2 = box_filter3(rgb2)
    h, sat, val = hsv_lut()
    green = (hue_in(h, *cfg.green_hue) & (sat > cfg.min_saturation) & (val > cfg.min_value))[colour_index(rgb2)]
    for f in fruits:  # fruit surfaces are not stems
        green[f.pixels[:, 1] // 2, f.pixels[:, 0] // 2] = False
    # a green far background (no depth) must not merge with stems into "wide" regions: keep green
    # pixels with depth in range and those close to them (stereo drops blobs of thin stems)
    green &= dilate_cross(green & (depth2 > 0), cfg.depth_gap_px)
    thin = thin_mask(green, max(3, int(cam2.fx * cfg.stem_max_width / z_med)))
    return StructureMaps(thin, np.where(thin, depth2, 0.0).astype(np.float32), cam2)


def _find_stem(
    group: list[Fruit], up: np.ndarray, maps: StructureMaps, cfg: GeometricConfig
) -> StemLine | None:
    camera, thin, stem_depth = maps.camera, maps.thin, maps.depth
    C = np.array([f.centre for f in group])
    uv = camera.project(C)
    z = float(np.median(C[:, 2]))
    px_per_m = camera.fx / z
    up_uv = camera.project(C.mean(0) + 0.05 * up) - camera.project(C.mean(0))
    up_uv /= max(np.linalg.norm(up_uv), 1e-9)
    top = float(uv[:, 1].min())
    rows = (int(top - cfg.stem_search_up * px_per_m), int(uv[:, 1].max() + cfg.stem_search_down * px_per_m))
    cols = (
        int(uv[:, 0].min() - cfg.stem_search_side * px_per_m),
        int(uv[:, 0].max() + cfg.stem_search_side * px_per_m),
    )
    # evidence: thin green pixels with depth near the bunch count fully, those without depth
    # (thin stems often have none) a quarter; depth elsewhere means another plant
    v0, v1 = max(rows[0], 0), min(rows[1], thin.shape[0])
    u0, u1 = max(cols[0], 0), min(cols[1], thin.shape[1])
    ev = np.zeros(thin.shape, np.float32)
    roi_t, roi_d = thin[v0:v1, u0:u1], stem_depth[v0:v1, u0:u1]
    near = np.abs(roi_d - z) < cfg.stem_depth_gate
    ev[v0:v1, u0:u1] = np.where(roi_t & near, 1.0, np.where(roi_t & (roi_d == 0), cfg.no_depth_evidence, 0.0))
    line = find_stem_2d(ev, rows, cols, up_uv, cfg.stem_max_angle, band_px=1)
    if line is None or line[2] < cfg.stem_min_coverage:
        return None
    return lift_stem(line, max(rows[0], 0), rows, stem_depth, thin, camera, up, z, cfg.stem_depth_gate)


def _fallback_stem(group: list[Fruit], up: np.ndarray) -> StemLine:
    """No stem seen: assume it rises from above the bunch's top fruit (low confidence)."""
    top = max(group, key=lambda f: f.centre @ up)
    return StemLine(top.centre + up * (top.radius + 0.03), up.copy(), 0.005, 0.0, 0)


def _bunch_detection(
    group: list[Fruit],
    camera: CameraIntrinsics,
    up: np.ndarray,
    maps: StructureMaps,
    idx: np.ndarray,
    cfg: GeometricConfig,
) -> Detection:
    stem = _find_stem(group, up, maps, cfg)
    found = stem is not None
    if stem is None:
        stem = _fallback_stem(group, up)
    sk = build_skeleton(group, stem, up, cfg)
    kp3 = dict(sk.kpts3d)
    method, conf = {}, {}
    for k in ("S1", "S2", "P3"):
        method[k], conf[k] = (
            ("dp" if stem.depth_points else "model"),
            (min(1.0, 0.3 + stem.coverage) if found else 0.2),
        )
        p = _snap_to_depth(kp3[k], stem, maps, cfg)
        if p is not None:
            kp3[k], method[k] = p
    for k in ("P4", "P5"):
        method[k], conf[k] = "model", 0.4 if found else 0.2
    for name, i in sk.fruit_index.items():
        method[name], conf[name] = "sphere", float(group[i].support)
    names = [k for k in KEYPOINT_NAMES if k in kp3]
    kp3 = {k: kp3[k] for k in names}
    kp2 = {k: camera.project(kp3[k]) for k in names}
    bbox2d, bbox3d = boxes_from_keypoints(kp2, kp3)
    fruit_hues = np.concatenate([_hues(idx, f.pixels) for f in group])
    score = _score(group, found and stem.coverage >= cfg.stem_sure_coverage, kp2, camera, cfg)
    vis = {k: ("visible" if method[k] in ("dp", "dp_search", "sphere") else "occluded") for k in names}
    return Detection(
        bbox2d=bbox2d,
        bbox3d=bbox3d,
        kpts2d=kp2,
        kpts3d=kp3,
        visibility=vis,
        fruit_radius=sk.fruit_radius,
        score=score,
        source="geometric",
        confidence=conf,
        method3d={k: method[k] for k in names},
        ripeness=ripeness_from_hue(fruit_hues),
        fruit_axis=sk.fruit_axis,
    )


def _score(
    group: list[Fruit],
    stem_found: bool,
    kp2: dict[str, np.ndarray],
    camera: CameraIntrinsics,
    cfg: GeometricConfig,
) -> float:
    """Bunch confidence in [0, 1]: how complete the bunch looks (a lone fruit is rarely a whole
    truss: its box cannot match), whether its stem was seen, whether it is cut by the image
    border, and how well its fruits fit."""
    n = len(group)
    complete = 0.05 + 0.95 * (1.0 - np.exp(-(n - 1) / cfg.score_fruit_scale))
    margin = 2.0
    uv = np.array([f.uv for f in group])
    r_px = np.array([camera.fx * f.radius / f.centre[2] for f in group])
    cut = np.any(uv[:, 0] - r_px < margin) or np.any(uv[:, 0] + r_px > camera.width - margin)
    cut |= np.any(uv[:, 1] - r_px < margin) or np.any(uv[:, 1] + r_px > camera.height - margin)
    support = float(np.mean([f.support for f in group]))
    return float(
        complete * (1.0 if stem_found else cfg.score_no_stem) * (cfg.score_cut if cut else 1.0) * support
    )


def _snap_to_depth(
    p: np.ndarray, stem: StemLine, maps: StructureMaps, cfg: GeometricConfig
) -> tuple[np.ndarray, str] | None:
    """TPD's keypoint index: the nearest valid stem depth within +-10 px (full resolution), accepted
    when it agrees with the fitted stem line (then the axis point one radius behind the surface)."""
    if stem.depth_points == 0:
        return None
    uv = maps.camera.project(p)
    hit = depth_at(maps.depth, uv, max(1, cfg.depth_search_px // 2))
    if hit is None:
        return None
    z, how = hit
    q = maps.camera.deproject(uv, z)
    q = q + stem.radius * q / np.linalg.norm(q)
    if abs(q[2] - p[2]) > 2 * float(depth_tolerance(p[2], cfg)):
        return None
    return q, how


def compile_kernels() -> None:
    """Run every kernel (``harvest.kernels``) once through the wrappers a frame's data goes
    through (``scripts/setup.sh`` calls this): with the ahead-of-time extension, a check that the
    wrappers pass the types it was compiled for; jitted, numba compiles them on import (about 10
    s once per install, then its disk cache), not on the first frame."""
    from harvest.geometry import voxel_downsample
    from harvest.perception.fruits import check_free_space, clean_points, organised_cloud, sphere_candidates
    from harvest.perception.sphere import fit_sphere_ransac, refine_sphere, sample_sphere_cap, sphere_through
    from harvest.types import D435I

    cfg = _default_config()
    rng = np.random.default_rng(0)
    c = np.array([0.0, 0.0, 0.5])
    pts = sample_sphere_cap(c, 0.03, 40, np.zeros(3), 1.0, rng)
    fit_sphere_ransac(pts, threshold=0.002, r_min=0.02, r_max=0.04, iterations=8, viewpoint=np.zeros(3),
                      radius_prior=0.03, initial=(c, 0.03), rng=rng)
    refine_sphere(pts, c, 0.03, 0.02, 0.04, radius_prior=0.03, scale=0.001)
    depth = np.full((D435I.height, D435I.width), 0.5, np.float32)
    sphere_candidates(organised_cloud(depth, D435I), np.array([[320, 240]]), D435I, cfg, cfg.window_fracs[0])
    check_free_space(depth, c, 0.03, D435I, cfg)
    voxel_downsample(pts, cfg.voxel)
    clean_points(pts, 0.002, 16, 2.0)
    sphere_through(pts[:8].reshape(2, 4, 3))
    find_stem_2d(np.zeros((40, 40), np.float32), (0, 40), (0, 40), np.array([0.0, -1.0]), cfg.stem_max_angle, 1)
