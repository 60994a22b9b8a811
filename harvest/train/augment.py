"""Batch assembly with image-space domain randomisation (on top of the renderer's own).

Colour: global gain, per-channel gain (white balance), gamma, contrast and sensor noise, shared
by a frame and its patches; with ``aug_style`` > 0 also appearance far past one renderer's
(another generator's or a real camera's colours): per-channel tone curves, a rotation of every
colour about the grey axis (any hue), a channel permutation or grey, so that the boxes and
keypoints must come from shape and depth (``aug_style_patches`` off: the frame only, so the
keypoint head keeps its colour cue; a fraction: that share of frames' patches too). Ripeness is
measured from colour outside the network, so the network's colour invariance costs it nothing.
Depth: range-dependent noise, random pixel dropout and rectangular holes (IR shadows, black or
shiny surfaces), drawn independently for the RPN input and patches.
"""

from __future__ import annotations

from harvest.perception import tpmv2_codec as C


def _u(torch, g, n, lo, hi):
    return lo + (hi - lo) * torch.rand(n, generator=g)


def _style_params(torch, g, n, strength):
    """Per-image (N, 3) channel exponents and (N, 3, 3) colour matrices (identity where not drawn):
    with probability 0.5 s a tone curve per channel (exponent 0.5-2), 0.5 s a rotation about the
    grey axis by any angle, 0.25 s a channel permutation, 0.15 s grey."""
    expo = torch.ones(n, 3)
    curve = torch.rand(n, generator=g) < 0.5 * strength
    expo[curve] = torch.exp(_u(torch, g, int(curve.sum()) * 3, -0.69, 0.69)).reshape(-1, 3)
    mats = torch.eye(3).repeat(n, 1, 1)
    rot = torch.rand(n, generator=g) < 0.5 * strength
    th = _u(torch, g, n, -3.14159, 3.14159)
    k = torch.full((3,), 3 ** -0.5)
    K = torch.tensor([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    R = torch.eye(3)[None] + torch.sin(th)[:, None, None] * K[None] + (1 - torch.cos(th))[:, None, None] * (K @ K)[None]
    mats[rot] = R[rot]
    perm = torch.rand(n, generator=g) < 0.25 * strength
    for i in torch.nonzero(perm).flatten().tolist():
        mats[i] = torch.eye(3)[torch.randperm(3, generator=g)] @ mats[i]
    grey = torch.rand(n, generator=g) < 0.15 * strength
    mats[grey] = torch.tensor([0.299, 0.587, 0.114]).repeat(3, 1)
    return expo, mats


def _colour(torch, img, p):
    """img (N, 3, h, w) in [0, 1]; p: per-image params (gain (N,), wb (N, 3), gamma, contrast,
    noise, then optionally channel exponents (N, 3) and colour matrices (N, 3, 3))."""
    gain, wb, gamma, contrast, noise = p[:5]
    g = p[-1]
    if len(p) > 6:  # the appearance style: tone curves, then the colour matrix
        expo, mats = p[5], p[6]
        img = torch.einsum("nij,njhw->nihw", mats, img.clamp(1e-4, 1) ** expo[:, :, None, None]).clamp(0, 1)
    img = img.clamp(1e-4, 1) ** gamma[:, None, None, None]
    mean = img.mean((1, 2, 3), keepdim=True)
    img = (img - mean) * contrast[:, None, None, None] + mean
    img = img * gain[:, None, None, None] * wb[:, :, None, None]
    img = img + noise[:, None, None, None] * torch.randn(img.shape, generator=g)
    return img.clamp(0, 1)


def _holes(torch, shape, g, strength):
    """(N, h, w) bool keep-mask: pixel dropout + up to 3 rectangles per image."""
    n, h, w = shape
    keep = torch.rand(shape, generator=g) >= _u(torch, g, n, 0, 0.06 * strength)[:, None, None]
    for _ in range(3):
        on = torch.rand(n, generator=g) < 0.5 * strength
        cx, cy = torch.rand(n, generator=g) * w, torch.rand(n, generator=g) * h
        rw, rh = _u(torch, g, n, 0.02, 0.15) * w, _u(torch, g, n, 0.02, 0.15) * h
        xs, ys = torch.arange(w)[None, None, :], torch.arange(h)[None, :, None]
        box = ((xs - cx[:, None, None]).abs() < rw[:, None, None]) & (
            (ys - cy[:, None, None]).abs() < rh[:, None, None]
        )
        keep &= ~(box & on[:, None, None])
    return keep


def augment_batch(torch, t, frames, cfg, g):
    """-> RPN input (B, 6, S, S), KPN raw patches (N, RAW_C, P, P), patch -> batch-frame index (N,),
    patch targets (N, N_TGT), box targets (B, MAX_BOXES, 13)."""
    b = len(frames)
    a, ad = cfg.aug_color, cfg.aug_depth
    pf = t["p_frame"]
    sel = torch.nonzero(torch.isin(pf, frames)).flatten()
    if len(sel) > cfg.max_patches:
        sel = sel[torch.randperm(len(sel), generator=g)[: cfg.max_patches]]
    local = torch.searchsorted(torch.sort(frames).values, pf[sel])
    local = torch.argsort(frames)[local]  # position of each patch's frame inside ``frames``
    base = (
        _u(torch, g, b, 1 - 0.4 * a, 1 + 0.3 * a),
        _u(torch, g, b * 3, 1 - 0.15 * a, 1 + 0.15 * a).reshape(b, 3),
        torch.exp(_u(torch, g, b, -0.35 * a, 0.35 * a)),
        _u(torch, g, b, 1 - 0.3 * a, 1 + 0.2 * a),
        _u(torch, g, b, 0, 0.03 * a),
    )
    style = _style_params(torch, g, b, cfg.aug_style) if cfg.aug_style > 0 else ()
    params = base + style + (g,)
    rgb = _colour(torch, t["rgb"][frames].permute(0, 3, 1, 2).float() / 255.0, params)
    d = t["depth"][frames].float()
    if ad > 0:
        valid = d > 0  # before the noise: holes must stay exactly 0, as the sensor gives them
        d = d + torch.randn(d.shape, generator=g) * (0.001 + 0.003 * d**2) * ad
        d = d * _holes(torch, d.shape, g, ad) * valid
    cam = t["cam"][frames]
    centres = (torch.arange(C.S, dtype=torch.float32) + 0.5) * C.PAD / C.S
    pe_u = ((centres[None, None, :] - cam[:, 0, None, None]) / C.PAD).expand(b, C.S, C.S)
    pe_v = ((centres[None, :, None] - cam[:, 1, None, None]) / C.PAD).expand(b, C.S, C.S)
    x = torch.cat([rgb - 0.5, d[:, None], pe_u[:, None], pe_v[:, None]], 1)

    # the patches share the frame's colour draws; the style's only for the share of frames that
    # aug_style_patches names (a fraction draws which frames, so true and false draw as before)
    share = float(cfg.aug_style_patches) if style else 0.0
    if 0.0 < share < 1.0:
        styled = (torch.rand(b, generator=g) < share)[local]
    else:
        styled = torch.full((len(sel),), share >= 1.0)
    pcol = t["p_col"][sel].float() / 255.0
    col = torch.empty_like(pcol)
    for on, params_on in ((styled, base + style), (~styled, base)):
        if bool(on.any()):
            col[on] = _colour(torch, pcol[on], tuple(p[local[on]] for p in params_on) + (g,))
    col = col - 0.5
    xyz = t["p_xyz"][sel].float()
    if ad > 0 and len(sel):
        valid = xyz[:, 3] > 0
        z_m = xyz[:, 2] * C.XYZ_UNIT + 0.7  # rough absolute range for the noise model
        xyz[:, 2] += torch.randn(z_m.shape, generator=g) * (0.001 + 0.003 * z_m**2) * ad / C.XYZ_UNIT
        keep = (_holes(torch, valid.shape, g, ad) & valid).float()
        xyz = torch.cat([xyz[:, :3] * keep[:, None], keep[:, None]], 1)
    tgt = t["p_tgt"][sel].clone()
    if ad > 0 and len(sel):
        # the RPN's 3D centre is off by ~1-2 cm at inference: re-centre the patch on a shifted
        # centre, shifting the input xyz and every zero-centred target alike
        shift = torch.randn(len(sel), 3, generator=g) * torch.tensor([0.01, 0.01, 0.02]) * ad / C.XYZ_UNIT
        xyz[:, :3] -= shift[:, :, None, None] * xyz[:, 3:4]
        k = tgt[:, 9 : 9 + 8 * 11].reshape(len(sel), 11, 8)
        k[..., 3:6] -= shift[:, None, :]
        tgt[:, 9 : 9 + 8 * 11] = k.reshape(len(sel), -1)
        tgt[:, -6:-3] -= shift
    raw = torch.cat([col, xyz], 1)
    return x, raw, local, tgt, t["boxes"][frames]
