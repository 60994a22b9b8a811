"""TPMv2 input/target geometry shared by training (torch) and inference (numpy + onnxruntime).

Everything that must match bit-for-bit between ``harvest.train`` and ``harvest.perception.tpmv2``
lives here: the input encoding, the RPN/KPN output grids and the patch crop (ZCF unit).

Coordinates: full-resolution pixels (u, v) as in ``harvest.types``. The 640x480 frame is padded
at the bottom to 640x640 and resized to S x S, so one input pixel covers ``PAD / S`` full-res
pixels. S = 192: on this 2-core CPU it trains ~1.7x faster than 256 px and gave clearly better
keypoints than 128 px at equal time (LIBRARY_NOTES, PyTorch section); the KPN sees each bunch
again at full resolution through its own 64x64 patch, so the RPN only has to find boxes.
"""

from __future__ import annotations

import numpy as np
from PIL import Image

from harvest.types import CameraIntrinsics

PAD = 640
"""Side of the padded square [full-res px]."""
S = 192
"""RPN input side [px]."""
RPN_STRIDE = 4
G = S // RPN_STRIDE
"""RPN output grid side (48)."""
CELL = PAD / G
"""Full-res pixels per RPN cell."""
P = 64
"""KPN raw-patch side [px]."""
PF = 16
"""KPN feature-patch side (cropped from the RPN feature map)."""
PG = 32
"""KPN output grid side."""
FEAT_C = 32
"""Channels of the RPN feature map fed to the KPN."""
RAW_C = 7
"""KPN raw-patch channels: R, G, B, X-cx, Y-cy, Z-cz (zero-centred, [dm]), valid."""
N_TYPES = 6
"""KPN heatmap channels: S1, S2, P3, P4, P5 and one heatmap shared by all fruits."""
MAX_FRUITS = 6
SEG_CLASSES = ("other", "stem", "peduncle", "fruit")
"""KPN part-segmentation classes at PG x PG over the patch (stem includes the twine; fruit
includes the calyx; 'other' is leaves, background and everything else)."""
PART_TO_SEG = {"stem": 1, "wire": 1, "peduncle": 2, "subpeduncle": 2, "fruit": 3, "calyx": 3}
"""harvest.scene.render.PART_IDS names -> SEG_CLASSES index (others 0)."""
XYZ_UNIT = 0.1
"""[m] per unit of zero-centred coordinates and of 3D regressions."""
WH_UNIT = 100.0
"""[px] per unit of 2D box size."""
Z_REF = 0.7
"""[m] reference depth where a cell has no measured depth nearby."""
REF_WIN = 32
REF_Q = 0.3
"""Window side [input px] around an RPN cell, and the quantile of its valid depths, giving the
reference for the cell's 3D-box-centre depth: regressing depth relative to the measured depth is
much easier than absolute depth (LIBRARY_NOTES)."""
MARGIN = 1.3
"""Patch side = MARGIN * max(w, h) + MARGIN_PX."""
MARGIN_PX = 16.0


def canonical_scale(width: int, height: int) -> float:
    """Scale that brings a capture of any size inside the PAD x PAD square (1 if it fits)."""
    return min(1.0, PAD / max(width, height))


def resize_nearest(img: np.ndarray, width: int, height: int) -> np.ndarray:
    """(H, W) map resampled to (height, width) by nearest pixel centre (depth, class maps)."""
    h, w = img.shape[:2]
    ui = np.minimum(((np.arange(width) + 0.5) * w / width).astype(int), w - 1)
    vi = np.minimum(((np.arange(height) + 0.5) * h / height).astype(int), h - 1)
    return np.ascontiguousarray(img[vi[:, None], ui[None, :]])


def scale_2d(bunch, k: np.ndarray):
    """A Bunch or Detection with its 2D box and keypoints scaled by ``k`` = (sx, sy)."""
    import dataclasses

    k = np.asarray(k, float)
    return dataclasses.replace(bunch, bbox2d=np.asarray(bunch.bbox2d, float) * np.concatenate([k, k]),
                               kpts2d={n: np.asarray(v, float) * k for n, v in bunch.kpts2d.items()})


def canonical(rgb: np.ndarray, depth: np.ndarray, cam: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray,
                                                                                  CameraIntrinsics, float]:
    """(rgb, depth, intrinsics, scale) of the capture resized so that it fits the PAD square.

    Captures larger than PAD (848x480, 1280x720, ...) are shrunk with the intrinsics scaled to
    match (continuous pixel coordinates, pixel i spanning [i, i + 1), map as u * s); colour antialiased, depth nearest (averaging
    across edges makes flying pixels). 2D outputs are divided by ``scale`` to get back."""
    h, w = depth.shape
    s = canonical_scale(w, h)
    if s == 1.0:
        return rgb, depth, cam, 1.0
    nw, nh = max(1, round(w * s)), max(1, round(h * s))
    sx, sy = nw / w, nh / h
    small = np.asarray(Image.fromarray(np.ascontiguousarray(rgb)).resize((nw, nh), Image.Resampling.BILINEAR, reducing_gap=2.0))
    d = resize_nearest(depth, nw, nh)
    c = CameraIntrinsics(width=nw, height=nh, fx=cam.fx * sx, fy=cam.fy * sy,
                         cx=cam.cx * sx, cy=cam.cy * sy, depth_scale=cam.depth_scale)
    return small, d, c, float(s)


def rpn_arrays(rgb: np.ndarray, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(S, S, 3) uint8 colour and (S, S) float32 depth [m] of the padded, resized frame."""
    h, w = depth.shape
    if h > PAD or w > PAD:
        raise ValueError(f"frame {w}x{h} is larger than the {PAD}x{PAD} pad")
    sh, sw = round(h * S / PAD), round(w * S / PAD)
    # resizing before padding (same scale) is 3x cheaper than padding first; antialiased bilinear
    # for colour, nearest for depth (averaging across edges creates flying pixels)
    small = np.zeros((S, S, 3), np.uint8)
    small[:sh, :sw] = np.asarray(Image.fromarray(np.ascontiguousarray(rgb)).resize((sw, sh), Image.Resampling.BILINEAR))
    idx = ((np.arange(S) + 0.5) * PAD / S).astype(int)
    d = np.zeros((S, S), np.float32)
    d[:sh, :sw] = depth[np.minimum(idx[:sh], h - 1)[:, None], np.minimum(idx[:sw], w - 1)[None, :]]
    return small, d


def pe_channels(cam: CameraIntrinsics) -> np.ndarray:
    """(2, S, S) PE_u = (u - cx) / PAD and PE_v = (v - cy) / PAD at the input pixel centres."""
    centres = (np.arange(S) + 0.5) * PAD / S
    pe_u = np.broadcast_to((centres[None, :] - cam.cx) / PAD, (S, S))
    pe_v = np.broadcast_to((centres[:, None] - cam.cy) / PAD, (S, S))
    return np.stack([pe_u, pe_v]).astype(np.float32)


def rpn_input(rgb: np.ndarray, depth: np.ndarray, cam: CameraIntrinsics) -> np.ndarray:
    """(6, S, S) float32: R, G, B in [-0.5, 0.5], D [m] (0 = no data), PE_u, PE_v."""
    small, d = rpn_arrays(rgb, depth)
    col = small.transpose(2, 0, 1).astype(np.float32) / 255.0 - 0.5
    return np.concatenate([col, d[None], pe_channels(cam)])


def ref_depth(d_small: np.ndarray, row: int, col: int) -> float:
    """Reference depth [m] of RPN cell (row, col): the REF_Q quantile (rounded down) of the valid
    depths of the (S, S) input depth in a REF_WIN window centred on the cell, or Z_REF if there are none. A low
    quantile in a wide window rarely lands on the background seen through the bunch."""
    c0 = col * RPN_STRIDE + RPN_STRIDE // 2 - REF_WIN // 2
    r0 = row * RPN_STRIDE + RPN_STRIDE // 2 - REF_WIN // 2
    win = d_small[max(r0, 0) : max(r0 + REF_WIN, 0), max(c0, 0) : max(c0 + REF_WIN, 0)]
    v = np.sort(win[win > 0])
    return float(v[int((len(v) - 1) * REF_Q)]) if len(v) else Z_REF


def patch_square(bbox2d: np.ndarray) -> np.ndarray:
    """(4,) 2D box (cu, cv, w, h) [px] -> (3,) crop square (cu, cv, side) [px]."""
    side = MARGIN * max(float(bbox2d[2]), float(bbox2d[3])) + MARGIN_PX
    return np.array([bbox2d[0], bbox2d[1], side], float)


def square_grid(square: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Sample-point centres (u (n,), v (n,)) [full-res px] of an n x n grid over the square."""
    cu, cv, side = square
    t = (np.arange(n) + 0.5) / n * side - side / 2
    return cu + t, cv + t


def raw_patch(
    rgb: np.ndarray, depth: np.ndarray, cam: CameraIntrinsics, square: np.ndarray, centre3d: np.ndarray
) -> np.ndarray:
    """(RAW_C, P, P) float32 ZCF patch: colour plus xyz zero-centred at the 3D box centre."""
    us, vs = square_grid(square, P)
    h, w = depth.shape
    ui, vi = np.floor(us).astype(int), np.floor(vs).astype(int)
    inside = ((ui >= 0) & (ui < w))[None, :] & ((vi >= 0) & (vi < h))[:, None]
    uc, vc = np.clip(ui, 0, w - 1), np.clip(vi, 0, h - 1)
    col = rgb[vc[:, None], uc[None, :]].astype(np.float32) / 255.0 - 0.5
    z = depth[vc[:, None], uc[None, :]].astype(np.float32)
    valid = inside & (z > 0)
    col[~inside] = 0.0
    x = (us[None, :] - cam.cx) / cam.fx * z
    y = (vs[:, None] - cam.cy) / cam.fy * z
    xyz = np.stack([x, y, z]) - np.asarray(centre3d, np.float32)[:, None, None]
    xyz = np.where(valid[None], xyz / XYZ_UNIT, 0.0)
    return np.concatenate([col.transpose(2, 0, 1), xyz, valid[None]]).astype(np.float32)


def seg_patch(seg_full: np.ndarray, square: np.ndarray) -> np.ndarray:
    """(PG, PG) uint8 class map sampled (nearest) from a full-res (H, W) class map over the
    square; 0 outside the image."""
    us, vs = square_grid(square, PG)
    h, w = seg_full.shape
    ui, vi = np.floor(us).astype(int), np.floor(vs).astype(int)
    inside = ((ui >= 0) & (ui < w))[None, :] & ((vi >= 0) & (vi < h))[:, None]
    out = seg_full[np.clip(vi, 0, h - 1)[:, None], np.clip(ui, 0, w - 1)[None, :]]
    return np.where(inside, out, 0).astype(np.uint8)


def seg_to_pixels(prob: np.ndarray, square: np.ndarray, shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Full-res pixels (u (n,), v (n,)) inside the square with their (n,) value of a (PG, PG)
    map (nearest cell): the inverse of :func:`seg_patch` for the refinement's masks."""
    cu, cv, side = square
    h, w = shape
    u0, u1 = max(int(np.floor(cu - side / 2)), 0), min(int(np.ceil(cu + side / 2)), w)
    v0, v1 = max(int(np.floor(cv - side / 2)), 0), min(int(np.ceil(cv + side / 2)), h)
    if u0 >= u1 or v0 >= v1:
        z = np.zeros(0, int)
        return z, z, np.zeros(0)
    uu, vv = np.meshgrid(np.arange(u0, u1), np.arange(v0, v1))
    cx = np.clip(((uu + 0.5 - (cu - side / 2)) / side * PG).astype(int), 0, PG - 1)
    cy = np.clip(((vv + 0.5 - (cv - side / 2)) / side * PG).astype(int), 0, PG - 1)
    return uu.ravel(), vv.ravel(), prob[cy, cx].ravel()


def feat_patch(feat: np.ndarray, square: np.ndarray) -> np.ndarray:
    """Bilinear crop (C, PF, PF) of an RPN feature map (C, G, G), zero outside; identical to
    ``torch.nn.functional.grid_sample(align_corners=False, padding_mode='zeros')``."""
    us, vs = square_grid(square, PF)
    gx, gy = us / CELL - 0.5, vs / CELL - 0.5  # continuous cell coordinates
    x0, y0 = np.floor(gx).astype(int), np.floor(gy).astype(int)
    fx, fy = (gx - x0).astype(np.float32), (gy - y0).astype(np.float32)
    c, gh, gw = feat.shape
    out = np.zeros((c, PF, PF), np.float32)
    for dy, wy in ((0, 1 - fy), (1, fy)):
        yy = y0 + dy
        oky = (yy >= 0) & (yy < gh)
        for dx, wx in ((0, 1 - fx), (1, fx)):
            xx = x0 + dx
            okx = (xx >= 0) & (xx < gw)
            wgt = (wy * oky)[:, None] * (wx * okx)[None, :]
            vals = feat[:, np.clip(yy, 0, gh - 1)[:, None], np.clip(xx, 0, gw - 1)[None, :]]
            out += vals * wgt[None]
    return out


def feat_grid(square: np.ndarray) -> np.ndarray:
    """(PF, PF, 2) normalised grid for torch ``grid_sample`` equal to :func:`feat_patch`."""
    us, vs = square_grid(square, PF)
    gx = (us / CELL) * 2 / G - 1  # align_corners=False: x_norm = (2 * x_cell + 1) / W - 1
    gy = (vs / CELL) * 2 / G - 1
    return np.stack(np.broadcast_arrays(gx[None, :], gy[:, None]), -1).astype(np.float32)


def patch_to_pixels(cells: np.ndarray, square: np.ndarray) -> np.ndarray:
    """(..., 2) continuous KPN-grid coords (cell centre = k + 0.5) -> full-res pixels."""
    cu, cv, side = square
    return np.asarray(cells) / PG * side + np.array([cu, cv]) - side / 2


def pixels_to_patch(uv: np.ndarray, square: np.ndarray) -> np.ndarray:
    cu, cv, side = square
    return (np.asarray(uv) - np.array([cu, cv]) + side / 2) / side * PG
