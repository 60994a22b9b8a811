"""Exact analytic ray casting of scene primitives (sphere, ellipsoid, capsule, cylinder, box).

Why analytic numpy instead of a mesh ray caster: the rendered surfaces are *exactly* the
primitives written to scene.json (collision checks and labels see the same geometry), normals are
exact, and with per-primitive screen-space culling it is fast on one core.

Rays go through pixel centres (u + 0.5, v + 0.5) in the camera frame with direction
``d = (dx, dy, 1)``, ``dx = (u + 0.5 - cx) / fx``, ``dy = (v + 0.5 - cy) / fy``, so the ray
parameter ``t`` *is* the depth along camera z. Every quadric coefficient is separable into a row
part (dx) and a column part (dy), so most per-pixel work is a handful of broadcast adds.

Primitives are split into render items (harvest.scene.items) and culled to their screen boxes.
"""

from __future__ import annotations

import numpy as np

from harvest.scene.items import (
    DISC,
    ELLIPSOID,
    KIND_CODES,
    NEAR,
    SPHERE,
    TUBE,
    Items,
    PrimitiveArrays,
    build_items,
    screen_boxes,
)
from harvest.types import CameraIntrinsics

__all__ = ["KIND_CODES", "NEAR", "PrimitiveArrays", "cast", "ray_grid", "sort_by_primitive", "surface_normals"]


class _Grid:
    """Per-camera ray tables (float32)."""

    def __init__(self, camera: CameraIntrinsics):
        self.du = ((np.arange(camera.width) + 0.5 - camera.cx) / camera.fx).astype(np.float32)
        self.dv = ((np.arange(camera.height) + 0.5 - camera.cy) / camera.fy).astype(np.float32)
        self.dxy = self.dv[:, None] * self.du[None, :]
        self.dd = self.dv[:, None] ** 2 + (self.du[None, :] ** 2 + np.float32(1.0))


_INF = np.float32(np.inf)


def _root(Bh, A, disc):
    """Smaller root of A t^2 - 2 Bh t + C = 0 given its discriminant Bh^2 - A C; NaN where there
    is none (NaN fails every depth comparison, so it needs no masking)."""
    t = Bh - np.sqrt(disc)
    t /= A
    return t


def _lin(k0, k1, k2, du, dv):
    """k . (dx, dy, 1) over the pixel block, as a broadcast of a row and a column."""
    return (k0 * du)[None, :] + (k1 * dv + k2)[:, None]


# 10 parameters: a vectorised ray-casting kernel over flat arrays
def _quad(g: _Grid, sl, q00, q01, q02, q11, q12, q22, du, dv):
    """d^T Q d over the pixel block, Q symmetric (separable but for the dx dy term)."""
    A = ((q00 * du + 2 * q02) * du)[None, :] + ((q11 * dv + 2 * q12) * dv + q22)[:, None]
    A += (2 * q01) * g.dxy[sl]
    return A


def _cross_rows(o: np.ndarray, W: np.ndarray) -> np.ndarray:
    """(n, 3, 3) K with K d = o x (W d): the discriminant is written as |d'|^2 - |o' x d'|^2
    (Lagrange's identity) because Bh^2 - A C cancels catastrophically in float32 for thin,
    far primitives (2 m away, 1 mm thick leaflets came out as speckle)."""
    ox = np.zeros((len(o), 3, 3))
    ox[:, 0, 1], ox[:, 0, 2], ox[:, 1, 2] = -o[:, 2], o[:, 1], -o[:, 0]
    ox[:, 1, 0], ox[:, 2, 0], ox[:, 2, 1] = o[:, 2], -o[:, 1], o[:, 0]
    return ox @ W


_SYM = ([0, 0, 0, 1, 1, 2], [0, 1, 2, 1, 2, 2])


def _coefficients(it: Items) -> np.ndarray:
    """(N, 20) per-item coefficients, vectorized (the cast loop then only reads a row).

    sphere and ellipsoid: M (6, quadratic form of A), m (3, Bh = m.d), K (9, rows of o' x d');
    tube: Q (6, A), q (3, Bh), k (3, the 2D cross term), r^2, e (3, the axis), oe, half.
    """
    n = len(it.kind)
    out = np.zeros((n, 20))
    c, R, s = it.c, it.R, it.size
    ell = (it.kind == ELLIPSOID) | (it.kind == SPHERE)
    if ell.any():
        W = np.swapaxes(R[ell], 1, 2) / s[ell][:, :, None]  # d' = W d in unit-sphere coordinates
        M = np.swapaxes(W, 1, 2) @ W
        out[ell, :6] = M[:, _SYM[0], _SYM[1]]
        out[ell, 6:9] = np.einsum("nij,nj->ni", M, c[ell])
        out[ell, 9:18] = _cross_rows(-np.einsum("nij,nj->ni", W, c[ell]), W).reshape(-1, 9)
    tube = it.kind == TUBE
    if tube.any():
        Rt, ct = R[tube], c[tube]
        a, b, e = Rt[:, :, 0], Rt[:, :, 1], Rt[:, :, 2]
        o = -np.einsum("nji,nj->ni", Rt, ct)  # camera centre in local coordinates
        Q = a[:, :, None] * a[:, None, :] + b[:, :, None] * b[:, None, :]
        out[tube, :6] = Q[:, _SYM[0], _SYM[1]]
        out[tube, 6:9] = -(o[:, :1] * a + o[:, 1:2] * b)
        out[tube, 9:12] = o[:, :1] * b - o[:, 1:2] * a
        out[tube, 12] = s[tube, 0] ** 2
        out[tube, 13:16] = e
        out[tube, 16], out[tube, 17] = o[:, 2], s[tube, 1]
    return out


def _ellipsoid(g: _Grid, sl, k, du, dv):
    A = _quad(g, sl, k[0], k[1], k[2], k[3], k[4], k[5], du, dv)
    X = _lin(k[9], k[10], k[11], du, dv)
    disc = A - X * X
    X = _lin(k[12], k[13], k[14], du, dv)
    disc -= X * X
    X = _lin(k[15], k[16], k[17], du, dv)
    disc -= X * X
    return _root(_lin(k[6], k[7], k[8], du, dv), A, disc)


def _tube(g: _Grid, sl, k, du, dv):
    A = _quad(g, sl, k[0], k[1], k[2], k[3], k[4], k[5], du, dv)
    X = _lin(k[9], k[10], k[11], du, dv)
    disc = A * k[12]
    disc -= X * X
    t = _root(_lin(k[6], k[7], k[8], du, dv), A, disc)
    zl = _lin(k[13], k[14], k[15], du, dv)
    zl *= t
    zl += k[16]
    return np.where(np.abs(zl) <= k[17], t, _INF)  # NaN t: NaN zl fails the test too


def _plane(R, c, axis, offset, du, dv):
    """t where the ray meets local plane x_axis = offset, and the local coords there."""
    n = R[:, axis].tolist()
    o = (-(R.T @ c)).tolist()
    dn = (n[0] * du)[None, :] + (n[1] * dv + n[2])[:, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (offset - o[axis]) / dn
    return t, o


def _disc(R, c, r, du, dv):
    t, o = _plane(R, c, 2, 0.0, du, dv)
    a, b = R[:, 0].tolist(), R[:, 1].tolist()
    pa = ((a[0] * du)[None, :] + (a[1] * dv + a[2])[:, None]) * t + o[0]
    pb = ((b[0] * du)[None, :] + (b[1] * dv + b[2])[:, None]) * t + o[1]
    return np.where((pa * pa + pb * pb <= r * r) & (t > 0), t, _INF)


def _box(R, c, h, du, dv):
    o = (-(R.T @ c)).tolist()
    h = h.tolist()
    best = None
    for i in range(3):
        if abs(o[i]) <= h[i]:
            continue  # the camera is between this pair of faces: neither faces it
        t, _ = _plane(R, c, i, float(np.sign(o[i]) * h[i]), du, dv)
        ok = t > 0
        for j in (x for x in range(3) if x != i):
            ax = R[:, j].tolist()
            pj = ((ax[0] * du)[None, :] + (ax[1] * dv + ax[2])[:, None]) * t + o[j]
            ok &= np.abs(pj) <= h[j]
        ti = np.where(ok, t, _INF)
        best = ti if best is None else np.minimum(best, ti)
    if best is None:  # camera inside the box
        return np.full((len(dv), len(du)), _INF, dtype=np.float32)
    return best


def cast(prims_cam: PrimitiveArrays, camera: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray]:
    """Z-buffer the primitives (camera frame). Returns depth (H, W) float32 [m] (inf = no hit)
    and the index of the visible primitive (H, W) int32 (-1 = none)."""
    H, W = camera.height, camera.width
    g = _Grid(camera)
    zbuf = np.full((H, W), np.inf, dtype=np.float32)
    ibuf = np.full((H, W), -1, dtype=np.int32)
    it = build_items(prims_cam)
    boxes = screen_boxes(it.R, it.c, it.half, camera, it.radius)
    coef = _coefficients(it)
    with np.errstate(invalid="ignore", divide="ignore"):
        _draw(it, boxes, coef, g, zbuf, ibuf)
    return zbuf, ibuf


def _draw(it: Items, boxes: np.ndarray, coef: np.ndarray, g: _Grid, zbuf: np.ndarray, ibuf: np.ndarray) -> None:
    # items reaching the near plane may have roots behind the camera: only those need a t test
    near = (it.c[:, 2] - np.linalg.norm(it.half, axis=1) <= 2 * NEAR).tolist()
    kinds, prim = it.kind.tolist(), it.prim.tolist()
    for j in np.flatnonzero((boxes[:, 2] > boxes[:, 0]) & (boxes[:, 3] > boxes[:, 1])).tolist():
        u0, v0, u1, v1 = boxes[j].tolist()
        sl = (slice(v0, v1), slice(u0, u1))
        du, dv = g.du[u0:u1], g.dv[v0:v1]
        kind = kinds[j]
        if kind == SPHERE or kind == ELLIPSOID:
            t = _ellipsoid(g, sl, coef[j].tolist(), du, dv)
        elif kind == TUBE:
            t = _tube(g, sl, coef[j].tolist(), du, dv)
        elif kind == DISC:
            t = _disc(it.R[j], it.c[j], float(it.size[j, 0]), du, dv)
        else:
            t = _box(it.R[j], it.c[j], it.size[j], du, dv)
        zs = zbuf[sl]
        hit = t < zs
        if near[j]:
            hit &= t > NEAR
        np.copyto(zs, t, where=hit)
        np.copyto(ibuf[sl], np.int32(prim[j]), where=hit)


def ray_grid(camera: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray]:
    """Ray direction components through pixel centres: (W,) x/z and (H,) y/z (float32)."""
    g = _Grid(camera)
    return g.du, g.dv


def sort_by_primitive(ibuf: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Flat indices of the hit pixels, sorted by primitive (stable), and their primitive ids."""
    flat = np.flatnonzero(ibuf.ravel() >= 0)
    pid = ibuf.ravel()[flat]
    order = np.argsort(pid.astype(np.uint16) if pid.max(initial=0) < 65536 else pid, kind="stable")
    return flat[order], pid[order]


def surface_normals(prims_cam: PrimitiveArrays, pid: np.ndarray, P: np.ndarray) -> np.ndarray:
    """Exact unit normals (3, M) float32, camera frame, at the hit points ``P`` (3, M) of pixels
    showing primitive ``pid`` (M,), which must be sorted (see :func:`sort_by_primitive`).

    Works primitive by primitive on contiguous runs, in structure-of-arrays form with scalar
    coefficients (no per-pixel 3x3 gathers, no BLAS calls).
    """
    counts = np.bincount(pid, minlength=len(prims_cam.kind))
    starts = np.concatenate([[0], np.cumsum(counts)]).tolist()
    N = np.empty((3, len(pid)), dtype=np.float32)
    for k in np.flatnonzero(counts).tolist():
        a, b = starts[k], starts[k + 1]
        R = prims_cam.R[k].tolist()
        c = prims_cam.c[k].tolist()
        kind, s = int(prims_cam.kind[k]), prims_cam.size[k].tolist()
        if kind == 4:
            o = [-(R[0][i] * c[0] + R[1][i] * c[1] + R[2][i] * c[2]) for i in range(3)]
            faces = [i for i in range(3) if abs(o[i]) > s[i] / 2]
            if len(faces) == 1:  # only one face looks at the camera: a constant normal
                i = faces[0]
                for j in range(3):
                    N[j, a:b] = np.sign(o[i]) * R[j][i]
                continue
        x, y, z = P[0, a:b] - c[0], P[1, a:b] - c[1], P[2, a:b] - c[2]
        loc = [R[0][i] * x + R[1][i] * y + R[2][i] * z for i in range(3)]
        if kind == 0:
            n = loc
        elif kind == 1:
            n = [loc[i] * (1.0 / (s[i] * s[i])) for i in range(3)]
        elif kind == 2:
            n = [loc[0], loc[1], loc[2] - np.clip(loc[2], -s[1] / 2, s[1] / 2)]
        elif kind == 3:
            cap = np.abs(loc[2]) >= s[1] / 2 - 1e-5
            n = [np.where(cap, 0, loc[0]), np.where(cap, 0, loc[1]), np.where(cap, loc[2], 0)]
        else:
            q = [np.abs(loc[i]) * (2.0 / s[i]) for i in range(3)]
            ax = np.where(q[0] >= q[1], np.where(q[0] >= q[2], 0, 2), np.where(q[1] >= q[2], 1, 2))
            n = [np.where(ax == i, np.sign(loc[i]), 0).astype(np.float32) for i in range(3)]
        for i in range(3):
            np.add(R[i][0] * n[0] + R[i][1] * n[1], R[i][2] * n[2], out=N[i, a:b])
        nn = np.sqrt(N[0, a:b] ** 2 + N[1, a:b] ** 2 + N[2, a:b] ** 2)
        N[:, a:b] /= np.maximum(nn, 1e-12)
    return N
