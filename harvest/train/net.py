"""The TPMv2 network in PyTorch (paper §2.3): an hourglass RPN and a patch KPN.

The two stages are separate modules so they export to two ONNX graphs; the ZCF crop between
them is ``harvest.perception.tpmv2_codec`` (numpy at inference, ``grid_sample`` here).
Shapes use the constants of ``tpmv2_codec``: RPN (B, 6, S, S) -> grids (B, *, G, G); KPN
(N, RAW_C, P, P) + (N, FEAT_C, PF, PF) -> grids (N, *, PG, PG) and (N, 6).
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from harvest.perception import tpmv2_codec as C


class Res(nn.Module):
    """Residual block: two 3x3 convs with BN, 1x1 projection when the width changes."""

    def __init__(self, cin: int, cout: int):
        super().__init__()
        self.body = nn.Sequential(
            nn.Conv2d(cin, cout, 3, padding=1, bias=False),
            nn.BatchNorm2d(cout),
            nn.ReLU(inplace=True),
            nn.Conv2d(cout, cout, 3, padding=1, bias=False),
            nn.BatchNorm2d(cout),
        )
        self.skip = (
            nn.Identity()
            if cin == cout
            else nn.Sequential(nn.Conv2d(cin, cout, 1, bias=False), nn.BatchNorm2d(cout))
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu(self.body(x) + self.skip(x))


class Hourglass(nn.Module):
    """Recursive hourglass: skip branch at this scale, down-sample, recurse, up-sample, add."""

    def __init__(self, widths: tuple[int, ...]):
        super().__init__()
        c = widths[0]
        self.skip = Res(c, c)
        self.down = Res(c, widths[1]) if len(widths) > 1 else None
        self.inner = (
            Hourglass(widths[1:])
            if len(widths) > 2
            else (Res(widths[1], widths[1]) if len(widths) > 1 else None)
        )
        self.up = Res(widths[1], c) if len(widths) > 1 else None

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.down is None:
            return self.skip(x)
        assert self.up is not None and self.inner is not None  # built together with down
        y = self.down(F.max_pool2d(x, 2))
        y = self.up(self.inner(y))
        return self.skip(x) + F.interpolate(y, scale_factor=2.0, mode="nearest")


def head(cin: int, cout: int, bias: float = 0.0) -> nn.Sequential:
    h = nn.Sequential(nn.Conv2d(cin, cin, 3, padding=1), nn.ReLU(inplace=True), nn.Conv2d(cin, cout, 1))
    last = h[-1]
    assert isinstance(last, nn.Conv2d) and last.bias is not None
    nn.init.constant_(last.bias, bias)
    return h


def conv1(cin: int, cout: int, bias: float = 0.0) -> nn.Conv2d:
    c = nn.Conv2d(cin, cout, 1)
    assert c.bias is not None
    nn.init.constant_(c.bias, bias)
    return c


HM_BIAS = -2.19  # CenterNet's prior: sigmoid(-2.19) = 0.1, keeps the focal loss stable early


class RPN(nn.Module):
    """Region proposal network. Outputs (all at G x G): box-centre heatmap (1, logits),
    centre sub-cell offset (2), 2D box size (2, /WH_UNIT), 3D box (6: projected-centre pixel
    offset /WH_UNIT (2), centre z minus the cell's reference depth
    (``tpmv2_codec.ref_depth``) /XYZ_UNIT, size /XYZ_UNIT (3)) and the ZCF feature map."""

    def __init__(self, width: int = 64):
        super().__init__()
        w = width
        self.stem = nn.Sequential(
            # stride 4 quickly: full-resolution residual blocks cost most of the latency budget
            nn.Conv2d(6, 32, 5, stride=2, padding=2, bias=False),
            nn.BatchNorm2d(32),
            nn.ReLU(inplace=True),
            nn.Conv2d(32, 48, 3, stride=2, padding=1, bias=False),
            nn.BatchNorm2d(48),
            nn.ReLU(inplace=True),
            Res(48, w),
        )
        self.hg = Hourglass((w, w + 32, w + 64, w + 64))
        self.neck = nn.Sequential(nn.Conv2d(w, w, 3, padding=1), nn.ReLU(inplace=True))  # shared by the heads
        self.hm = conv1(w, 1, HM_BIAS)
        self.off = conv1(w, 2)
        self.wh = conv1(w, 2)
        self.box3d = conv1(w, 6)
        self.feat = nn.Sequential(nn.Conv2d(w, C.FEAT_C, 1), nn.ReLU(inplace=True))

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, ...]:
        f = self.hg(self.stem(x))
        n = self.neck(f)
        return self.hm(n), self.off(n), self.wh(n), self.box3d(n), self.feat(f)


class KPN(nn.Module):
    """Keypoint network on one ZCF patch. Outputs (at PG x PG): keypoint heatmaps (N_TYPES
    logits; fruits share the last), sub-cell offsets (2 per type), DC 3D keypoints (3 per type,
    zero-centred, /XYZ_UNIT), DP-trust logits (1 per type), fruit radius (/XYZ_UNIT) and slot index (/5, which of OA..OF);
    and the
    3D box delta (6, /XYZ_UNIT). ``kfp`` toggles keypoint-focused processing."""

    def __init__(self, width: int = 64, kfp: bool = True):
        super().__init__()
        w, t = width, C.N_TYPES
        self.kfp = kfp
        self.raw = nn.Sequential(
            nn.Conv2d(C.RAW_C, 32, 3, stride=2, padding=1, bias=False),
            nn.BatchNorm2d(32),
            nn.ReLU(inplace=True),
            Res(32, 48),
        )
        self.fuse = Res(48 + C.FEAT_C, w)
        self.hg = Hourglass((w, w + 32, w + 64))
        self.neck = nn.Sequential(nn.Conv2d(w, w, 3, padding=1), nn.ReLU(inplace=True))
        self.hm = conv1(w, t, HM_BIAS)
        self.off = conv1(w, 2 * t)
        self.vis = conv1(w, t)
        self.radius = conv1(w, 2)
        self.kpt3d = head(w, 3 * t)
        self.seg = conv1(w, len(C.SEG_CLASSES))
        self.delta = nn.Sequential(nn.Linear(2 * w, 64), nn.ReLU(inplace=True), nn.Linear(64, 6))

    def forward(self, raw: torch.Tensor, feat: torch.Tensor) -> tuple[torch.Tensor, ...]:
        r = self.raw(raw)
        f = F.interpolate(feat, size=r.shape[-2:], mode="bilinear", align_corners=False)
        x = self.hg(self.fuse(torch.cat([r, f], 1)))
        n = self.neck(x)
        hm = self.hm(n)
        if self.kfp:  # KFP: amplify features near predicted keypoints, damp the rest
            x = x * (1.0 + torch.sigmoid(hm).amax(1, keepdim=True))
        pooled = torch.cat([x.mean((2, 3)), x.amax((2, 3))], 1)
        return hm, self.off(n), self.kpt3d(x), self.vis(n), self.radius(n), self.delta(pooled), self.seg(n)


class RPNExport(nn.Module):
    """RPN with sigmoid on the heatmap, for ONNX."""

    def __init__(self, rpn: RPN):
        super().__init__()
        self.rpn = rpn

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, ...]:
        hm, off, wh, box3d, feat = self.rpn(x)
        return torch.sigmoid(hm), off, wh, box3d, feat


class KPNExport(nn.Module):
    """KPN with sigmoid on heatmaps and DP-trust, for ONNX."""

    def __init__(self, kpn: KPN):
        super().__init__()
        self.kpn = kpn

    def forward(self, raw: torch.Tensor, feat: torch.Tensor) -> tuple[torch.Tensor, ...]:
        hm, off, k3, vis, rad, delta, seg = self.kpn(raw, feat)
        return torch.sigmoid(hm), off, k3, torch.sigmoid(vis), rad, delta, torch.softmax(seg, 1)


RPN_OUTPUTS = ("hm", "off", "wh", "box3d", "feat")
KPN_OUTPUTS = ("hm", "off", "kpt3d", "vis", "radius", "delta", "seg")
