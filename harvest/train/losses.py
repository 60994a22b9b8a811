"""Targets built in torch (in the main process, as the notes advise) and the TPMv2 losses.

Heatmaps use CenterNet's penalty-reduced focal loss rather than the paper's L2: with few
positive cells per map it converges much faster, which matters for a 20-minute budget.
"""

from __future__ import annotations

import torch
from torch.nn import functional as F

from harvest.perception import tpmv2_codec as C
from harvest.train.data import N_K, SEG0

FRUIT0 = 5  # index of OA in KEYPOINT_NAMES; all fruits share heatmap channel 5
SEG_WEIGHTS = torch.tensor([0.5, 2.0, 4.0, 1.0])
"""Cross-entropy weights of SEG_CLASSES (other, stem, peduncle, fruit)."""


def focal(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    logits = logits.float()
    pos = target >= 0.999
    lp, ln = F.logsigmoid(logits), F.logsigmoid(-logits)
    p = torch.sigmoid(logits)
    loss_pos = ((1 - p) ** 2 * lp)[pos].sum()
    loss_neg = ((1 - target) ** 4 * p**2 * ln)[~pos].sum()
    return -(loss_pos + loss_neg) / pos.sum().clamp(min=1)


def gaussian_maps(centres: torch.Tensor, sigma: torch.Tensor, mask: torch.Tensor, n: int) -> torch.Tensor:
    """(B, K, 2) integer cell centres, (B, K) sigma [cells], (B, K) mask -> (B, n, n) max-gaussians."""
    g = torch.arange(n, dtype=torch.float32, device=centres.device)
    dx = g[None, None, None, :] - centres[..., 0, None, None]
    dy = g[None, None, :, None] - centres[..., 1, None, None]
    m = torch.exp(-(dx**2 + dy**2) / (2 * sigma[..., None, None] ** 2)) * mask[..., None, None]
    return m.amax(1) if m.shape[1] else torch.zeros(centres.shape[0], n, n)


def gather(pred: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """(B, C, n, n) and (B, K) flat cell indices -> (B, K, C)."""
    b, c = pred.shape[:2]
    flat = pred.float().reshape(b, c, -1)
    return flat.gather(2, idx[:, None, :].expand(b, c, idx.shape[1])).transpose(1, 2)


def ref_depths(d: torch.Tensor, cell: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """(B, S, S) input depth, (B, K, 2) integer cells -> (B, K) reference depths; the torch twin
    of ``tpmv2_codec.ref_depth`` (REF_Q quantile of the valid depths in the window)."""
    out = torch.full(mask.shape, C.Z_REF)
    half, s = C.REF_WIN // 2, C.RPN_STRIDE
    for b, k in torch.nonzero(mask > 0).tolist():
        c0 = int(cell[b, k, 0]) * s + s // 2 - half
        r0 = int(cell[b, k, 1]) * s + s // 2 - half
        win = d[b, max(r0, 0) : max(r0 + C.REF_WIN, 0), max(c0, 0) : max(c0 + C.REF_WIN, 0)]
        v = torch.sort(win[win > 0]).values
        if len(v):
            out[b, k] = v[int((len(v) - 1) * C.REF_Q)]
    return out


def rpn_loss(
    out: tuple[torch.Tensor, ...], boxes: torch.Tensor, depth: torch.Tensor
) -> dict[str, torch.Tensor]:
    """``boxes`` (B, MAX_BOXES, 13): mask, bbox2d (4), projected 3D centre (2), bbox3d (6);
    ``depth`` (B, S, S) the (augmented) input depth [m]."""
    hm, off, wh, box3d = out[:4]
    mask = boxes[..., 0]
    c = boxes[..., 1:3] / C.CELL
    cell = c.floor().clamp(0, C.G - 1)
    sigma = (boxes[..., 3:5].amin(-1) / C.CELL / 8).clamp(0.8, 3.0)
    target = gaussian_maps(cell, sigma, mask, C.G)
    idx = (cell[..., 1] * C.G + cell[..., 0]).long()
    m = mask[..., None]
    n = mask.sum().clamp(min=1)
    centre_px = (cell + 0.5) * C.CELL
    # centre depth relative to the measured depth around the cell, in XYZ_UNIT like the sizes
    dz = (boxes[..., 9] - ref_depths(depth, cell, mask)) / C.XYZ_UNIT
    t_box3d = torch.cat(
        [(boxes[..., 5:7] - centre_px) / C.WH_UNIT, dz[..., None], boxes[..., 10:13] / C.XYZ_UNIT], -1
    )
    return {
        "hm_box": focal(hm[:, 0], target),
        "off_box": ((gather(off, idx) - (c - cell)).abs() * m).sum() / n,
        "wh_box": ((gather(wh, idx) - boxes[..., 3:5] / C.WH_UNIT).abs() * m).sum() / n,
        "box3d": ((gather(box3d, idx) - t_box3d).abs() * m).sum() / n,
    }


def kpn_loss(out: tuple[torch.Tensor, ...], tgt: torch.Tensor) -> dict[str, torch.Tensor]:
    """``tgt`` (N, N_TGT) rows of ``harvest.train.data._kpt_targets``."""
    hm, off, k3, vis, rad, delta, seg = out
    k = tgt[:, 9 : 9 + 8 * N_K].reshape(-1, N_K, 8)
    seg_t = tgt[:, SEG0 : SEG0 + C.PG * C.PG].reshape(-1, C.PG, C.PG).long()
    present = k[..., 0]
    c = k[..., 1:3]
    cell = c.floor().clamp(0, C.PG - 1)
    idx = (cell[..., 1] * C.PG + cell[..., 0]).long()
    types = torch.clamp(torch.arange(N_K), max=FRUIT0)
    maps = []
    for t in range(C.N_TYPES):
        sel = types == t
        maps.append(gaussian_maps(cell[:, sel], torch.ones_like(present[:, sel]), present[:, sel], C.PG))
    target = torch.stack(maps, 1)
    n = present.sum().clamp(min=1)
    # per keypoint j, read its type's channels at its own cell
    off_p = gather(off, idx).reshape(len(tgt), N_K, C.N_TYPES, 2)[:, torch.arange(N_K), types]
    k3_p = gather(k3, idx).reshape(len(tgt), N_K, C.N_TYPES, 3)[:, torch.arange(N_K), types]
    vis_p = gather(vis, idx)[:, torch.arange(N_K), types]
    rad_p = gather(rad, idx)
    fruit = present * (torch.arange(N_K) >= FRUIT0).float()
    nf = fruit.sum().clamp(min=1)
    slot = (torch.arange(N_K) - FRUIT0).clamp(min=0).float() / 5
    return {
        "hm_kpt": focal(hm, target),
        "off_kpt": ((off_p - (c - cell)).abs().sum(-1) * present).sum() / n,
        "kpt3d": 2.0 * ((k3_p - k[..., 3:6]).abs().sum(-1) * present).sum() / n,
        "vis": 0.5
        * (F.binary_cross_entropy_with_logits(vis_p, k[..., 6], reduction="none") * present).sum()
        / n,
        "radius": 2.0 * ((rad_p[..., 0] - k[..., 7]).abs() * fruit).sum() / nf,
        "slot": ((rad_p[..., 1] - slot).abs() * fruit).sum() / nf,
        "delta": (delta.float() - tgt[:, -6:]).abs().mean() * 6 / 2,
        # thin parts are a few cells of 1024: weight them up so the peduncle mask is learned
        "seg": F.cross_entropy(seg.float(), seg_t, weight=SEG_WEIGHTS.to(seg.device)),
    }


BOX_TERMS = ("hm_box", "off_box", "wh_box", "box3d")
KPT_TERMS = ("hm_kpt", "off_kpt", "kpt3d", "vis", "radius", "slot", "seg")
