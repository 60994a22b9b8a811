"""RealSense-like RGB-D rendering of a synthetic plant with TPMv2 ground truth.

``render_frame`` ray casts the exact primitives (harvest.scene.raycast), shades them
(harvest.scene.shading), runs the sensor models (harvest.scene.sensor) and derives the labels in
camera coordinates:

- kpts3d: the keypoints in the camera frame [m] (fruits: centres); kpts2d: their projections;
- bbox2d (cu, cv, w, h) encloses all kpts2d; bbox3d (cx, cy, cz, w, h, l) encloses all kpts3d
  (boxes are not clipped to the image);
- visibility: 'out_of_view' (behind the camera or projecting outside the image), 'occluded'
  (the pixel shows another surface than the keypoint's own organ), 'no_depth' (its own organ is
  seen but the depth pixel is 0), else 'visible'.

Every labelled bunch of the scene is listed (same order as Plant.bunches, so Primitive.bunch and
the instance mask index into it); a bunch fully outside the image has every keypoint 'out_of_view'.
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from harvest.geometry import inv_T
from harvest.scene.camera import sample_camera_pose, sample_intrinsics
from harvest.scene.plant import Plant
from harvest.scene.raycast import NEAR, cast, ray_grid, sort_by_primitive, surface_normals
from harvest.scene.render_config import RenderConfig, load_render_config
from harvest.scene.sensor import DepthParams, depth_sensor, rgb_sensor, thin_miss
from harvest.scene.shading import PART_IDS, Lighting, backdrop_albedo, shade, sun_light
from harvest.scene.shadow import sun_visibility
from harvest.types import Bunch, CameraIntrinsics, Frame, Labels

__all__ = ["PART_IDS", "RenderConfig", "RenderedFrame", "load_render_config", "render_frame", "sample_camera_pose",
           "sample_intrinsics"]


@dataclass(frozen=True)
class RenderedFrame:
    """A synthetic capture with its ground truth."""

    frame: Frame
    """rgb, measured depth, camera, T_base_camera, labels (camera frame), scene (base frame)."""
    instance: np.ndarray
    """(H, W) int32: index into frame.labels.bunches + 1; 0 = not a labelled bunch's organ."""
    part: np.ndarray
    """(H, W) uint8 part ids, see PART_IDS (0 none, 1 stem, 2 peduncle, 3 subpeduncle, 4 fruit,
    5 calyx, 6 leaf, 7 wire, 8 background)."""
    depth_true: np.ndarray
    """(H, W) float32 noise-free depth along z [m]; 0 = nothing hit."""
    primitive: np.ndarray
    """(H, W) int32 index into scene.primitives of the visible surface; -1 = none."""
    info: dict[str, Any] = field(default_factory=dict)
    """The sampled randomisation parameters (time_of_day, exposure, ...)."""


def _quantise(depth: np.ndarray, scale: float) -> np.ndarray:
    # exactly what harvest.io.read_frame returns for the written depth.png
    raw = np.clip(np.rint(depth * np.float32(1.0 / scale)), 0, 65535).astype(np.uint16)
    return (raw.astype(np.float32) * np.float32(scale)).astype(np.float32)


def _labels(plant: Plant, T_camera_base: np.ndarray, camera: CameraIntrinsics, ibuf: np.ndarray,
            depth: np.ndarray) -> Labels:
    H, W = ibuf.shape
    out = []
    for b in plant.bunches:
        names = list(b.keypoints)
        P = np.stack([b.keypoints[k] for k in names]) @ T_camera_base[:3, :3].T + T_camera_base[:3, 3]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = camera.project(P)
        vis: dict[str, str] = {}
        for k, p, (u, v) in zip(names, P, uv, strict=True):
            if not (p[2] > NEAR and 0 <= u < W and 0 <= v < H):
                vis[k] = "out_of_view"
                continue
            iu, iv = int(u), int(v)
            if int(ibuf[iv, iu]) not in b.owners.get(k, ()):
                vis[k] = "occluded"
            elif depth[iv, iu] == 0:
                vis[k] = "no_depth"
            else:
                vis[k] = "visible"
        uv_ok = np.where(np.isfinite(uv), uv, 0.0)
        lo2, hi2 = uv_ok.min(0), uv_ok.max(0)
        lo3, hi3 = P.min(0), P.max(0)
        out.append(Bunch(
            bbox2d=np.concatenate([(lo2 + hi2) / 2, hi2 - lo2]),
            bbox3d=np.concatenate([(lo3 + hi3) / 2, hi3 - lo3]),
            kpts2d={k: uv_ok[i] for i, k in enumerate(names)},
            kpts3d={k: P[i] for i, k in enumerate(names)},
            visibility=vis,
            fruit_radius=dict(b.fruit_radius),
            ripeness=round(float(b.ripeness), 4),
            fruit_ripeness={k: round(float(v), 4) for k, v in b.fruit_ripeness.items()},
        ))
    return Labels(tuple(out))


class _Stopwatch:
    """Stage CPU times [ms] of this process for RenderedFrame.info (the benchmark prints them;
    CPU time is what a core costs, and less disturbed than wall time on a shared machine)."""

    def __init__(self) -> None:
        self.t = time.process_time()
        self.ms: dict[str, float] = {}

    def lap(self, name: str) -> None:
        t = time.process_time()
        self.ms[f"ms_{name}"] = (t - self.t) * 1e3
        self.t = t


@functools.lru_cache(maxsize=8)
def _pixel_rays(camera: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray]:
    """Flat (H*W,) x/z and y/z of every pixel's ray (float32)."""
    du, dv = ray_grid(camera)
    return np.tile(du, camera.height), np.repeat(dv, camera.width)


def render_frame(plant: Plant, T_base_camera: np.ndarray, camera: CameraIntrinsics, config: RenderConfig | None = None,
                 seed: int = 0) -> RenderedFrame:
    """Render one RGB-D frame of ``plant`` seen from ``T_base_camera`` (deterministic in ``seed``)."""
    cfg = config if config is not None else load_render_config()
    sw = _Stopwatch()
    prm, r_rgb, r_depth, r_tex = (np.random.default_rng(s) for s in np.random.SeedSequence([int(seed), 2]).spawn(4))
    H, W = camera.height, camera.width
    T_bc = np.asarray(T_base_camera, dtype=float)
    T_cb = inv_T(T_bc)
    prims = plant.arrays.transformed(T_cb)
    zbuf, ibuf = cast(prims, camera)
    sw.lap("cast")
    # hit pixels sorted by primitive: per-primitive work runs on contiguous slices
    flat, pid = sort_by_primitive(ibuf)
    dx, dy = _pixel_rays(camera)
    zs = zbuf.ravel()[flat]
    P = np.stack([dx[flat] * zs, dy[flat] * zs, zs])
    N = surface_normals(prims, pid, P)
    meta = _prim_meta(plant)
    part = meta["part"][pid]
    sw.lap("normals")
    # --- light, colours, shadows, shading, RGB sensor
    tod = prm.uniform(*cfg.time_of_day)
    sun_b, sun_rgb, sky_rgb = sun_light(tod, prm.uniform(*cfg.sun), prm.uniform(*cfg.ambient))
    bg_gain, texture = prm.uniform(*cfg.background_brightness), prm.uniform(*cfg.texture)
    style = _draw_style(cfg, seed)
    light = Lighting(T_cb[:3, :3] @ sun_b, T_cb[:3, :3] @ np.array([0.0, 0.0, 1.0]), sun_rgb, sky_rgb,
                     bg_gain, texture if style is None else style.texture, "smooth" if style is None else style.mode)
    cj = cfg.colour_jitter
    table = (plant.albedo * (1 + prm.uniform(-cj, cj)) * (1 + prm.uniform(-cj / 2, cj / 2, 3))).astype(np.float32)
    if style is not None:
        table = table * style.gains[meta["part"]]
    albedo = np.stack([table[:, c][pid] for c in range(3)])
    for k, kind in meta["backdrops"]:  # pixels are sorted by primitive: each backdrop is a slice
        a, b = np.searchsorted(pid, [k, k + 1])
        if b > a:
            albedo[:, a:b] = backdrop_albedo(r_tex, (H, W), flat[a:b], kind)
            if style is not None:
                albedo[:, a:b] *= style.gains[PART_IDS["background"]][:, None]
    sw.lap("albedo")
    bg_start = int(np.searchsorted(pid, meta["bg_first"]))  # pixels from here on are background
    shadow = np.ones(len(pid), dtype=np.float32)
    if cfg.shadows:  # on plant organs (the greenhouse lies in the canopy's shade anyway)
        Rb, tb = T_bc[:3, :3].tolist(), T_bc[:3, 3].tolist()
        Po = P[:, :bg_start]
        P_base = np.stack([Rb[i][0] * Po[0] + Rb[i][1] * Po[1] + Rb[i][2] * Po[2] + tb[i] for i in range(3)])
        shadow[:bg_start] = sun_visibility(plant, P_base, sun_b)
    sw.lap("shadow")
    radiance, spec = shade((H, W), flat, P, N, part, meta["plant"][pid], albedo, light, shadow, r_tex, bg_start)
    sw.lap("shade")
    exposure = prm.uniform(*cfg.exposure)
    if cfg.auto_exposure:  # mean linear level 0.2 (~120 of 255 after gamma) before the bias
        exposure *= 0.2 / max(float(radiance[:, ::8, ::8].mean()), 1e-4)
    wb = 1 + prm.uniform(-cfg.white_balance, cfg.white_balance, 3)
    rgb = rgb_sensor(radiance, r_rgb, exposure, wb, prm.uniform(*cfg.blur), prm.uniform(*cfg.rgb_noise),
                     prm.uniform(*cfg.shot_noise), prm.uniform(*cfg.vignetting))
    sw.lap("rgb")
    # --- depth sensor
    part_img: np.ndarray = np.zeros(H * W, dtype=np.uint8)
    part_img[flat] = part
    part_img = part_img.reshape(H, W)
    drop_table = np.zeros(len(PART_IDS), dtype=np.float32)
    for name, p in cfg.part_dropout.items():
        drop_table[PART_IDS[name]] = p
    p_miss = drop_table[part_img]
    thin = np.flatnonzero(meta["thin"][pid])  # capsule and cylinder pixels
    width = meta["radius"][pid[thin]] * np.float32(2 * camera.fx) / zs[thin]
    p_miss.ravel()[flat[thin]] = thin_miss(p_miss.ravel()[flat[thin]], width, cfg.thin_width_px)
    dp = DepthParams(camera.fx, cfg.stereo_focal, cfg.baseline, prm.uniform(*cfg.disparity_noise),
                     prm.uniform(*cfg.correlated_noise), prm.uniform(*cfg.edge_hole), prm.uniform(*cfg.flying_pixels),
                     prm.uniform(*cfg.dropout), cfg.min_depth, cfg.max_depth, cfg.shadow_band, cfg.specular_dropout,
                     cfg.thin_width_px)
    depth = depth_sensor(zbuf, p_miss, spec, dp, r_depth)  # IR saturation: the highlight, not the RGB exposure
    depth = _quantise(depth, camera.depth_scale)
    sw.lap("depth")
    inst = np.zeros(H * W, dtype=np.int32)
    inst[flat] = meta["bunch"][pid] + 1
    labels = _labels(plant, T_cb, camera, ibuf, depth)
    frame = Frame(rgb=rgb, depth=depth, camera=camera, T_base_camera=T_bc.copy(), labels=labels, scene=plant.scene)
    depth_true = np.where(np.isfinite(zbuf), zbuf, np.float32(0.0))
    sw.lap("labels")
    info = {"time_of_day": float(tod), "shading": "smooth" if style is None else style.mode, "exposure": float(exposure), "disparity_noise": dp.disparity_noise,
            "dropout": dp.dropout, **sw.ms}
    return RenderedFrame(frame, inst.reshape(H, W), part_img, depth_true, ibuf, info)


@dataclass(frozen=True)
class _Style:
    """A styled frame's appearance (RenderConfig.style_share)."""

    mode: str
    texture: float
    gains: np.ndarray
    """(len(PART_IDS), 3) albedo gain per part id."""


def _draw_style(cfg: RenderConfig, seed: int) -> _Style | None:
    """None for a frame in the default look; its own random stream, so that frames without a
    style render exactly as before the styles existed."""
    if cfg.style_share <= 0:
        return None
    rng = np.random.default_rng([int(seed), 2, 26])
    if rng.random() >= cfg.style_share:
        return None
    mode = cfg.shading_modes[int(rng.integers(len(cfg.shading_modes)))]
    x = cfg.part_colour
    gains = np.exp(rng.uniform(-x, x, (len(PART_IDS), 3))).astype(np.float32)
    gains[PART_IDS["fruit"]] = np.float32(np.exp(rng.uniform(-x / 2, x / 2)))  # hue is ripeness: brightness only
    return _Style(mode, float(rng.uniform(*cfg.styled_texture)), gains)


def _prim_meta(plant: Plant) -> dict[str, Any]:
    """Per-primitive lookup tables (cached on the plant)."""
    cached = plant.__dict__.get("_render_meta")
    if cached is not None:
        return cached
    prims = plant.scene.primitives
    bunch = np.array([p.bunch if p.part in ("fruit", "calyx", "peduncle", "subpeduncle") else -1 for p in prims])
    part = np.array([PART_IDS[p.part] for p in prims], dtype=np.uint8)
    organs = np.flatnonzero(part != PART_IDS["background"])
    meta = {
        "part": part,
        # primitives from here on are all background (the greenhouse is added last)
        "bg_first": np.array(organs[-1] + 1 if len(organs) else 0),
        "plant": np.array([p.plant for p in prims]),
        "bunch": np.where(bunch >= 0, bunch, -1).astype(np.int32),
        "thin": np.array([p.kind in ("capsule", "cylinder") for p in prims]),
        "radius": np.array([p.size[0] for p in prims], dtype=np.float32),
        "backdrops": [(i, {"greenhouse/foliage": 1, "greenhouse/wall": 2}[p.name]) for i, p in enumerate(prims)
                      if p.name in ("greenhouse/foliage", "greenhouse/wall")],
    }
    plant.__dict__["_render_meta"] = meta
    return meta
