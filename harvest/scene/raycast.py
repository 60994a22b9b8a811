"""Exact analytic ray casting of scene primitives (sphere, ellipsoid, capsule, cylinder, box).

Why analytic numpy instead of a mesh ray caster: the rendered surfaces are *exactly* the
primitives written to scene.json (collision checks and labels see the same geometry), normals are
exact, and with per-primitive screen-space culling it is fast on one core.

Rays go through pixel centres (u + 0.5, v + 0.5) in the camera frame with direction
``d = (dx, dy, 1)``, ``dx = (u + 0.5 - cx) / fx``, ``dy = (v + 0.5 - cy) / fy``, so the ray
parameter ``t`` *is* the depth along camera z. Every quadric coefficient is separable into a row
part (dx) and a column part (dy), so most per-pixel work is a handful of broadcast adds.

Primitives are split into render items: capsules into an open tube plus end spheres (shared
joints of a chain are drawn once), cylinders into a tube plus two discs, boxes into the faces
that face the camera.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harvest.types import CameraIntrinsics

KIND_CODES = {"sphere": 0, "ellipsoid": 1, "capsule": 2, "cylinder": 3, "box": 4}
NEAR = 0.02  # [m] nothing closer than this is rendered
_SPH, _ELL, _TUBE, _DISC, _BOX = range(5)


@dataclass(frozen=True)
class PrimitiveArrays:
    """Primitives stacked as arrays, in one frame (base or camera)."""

    kind: np.ndarray
    """(N,) int, KIND_CODES."""
    R: np.ndarray
    """(N, 3, 3) rotation; columns are the primitive's local axes."""
    c: np.ndarray
    """(N, 3) centre [m]."""
    size: np.ndarray
    """(N, 3) sizes padded with 0 (see harvest.types.Primitive) [m]."""

    def transformed(self, T: np.ndarray) -> PrimitiveArrays:
        """The same primitives expressed in another frame (``T`` maps their frame to the new one)."""
        R = np.matmul(T[:3, :3], self.R)
        c = self.c @ T[:3, :3].T + T[:3, 3]
        return PrimitiveArrays(self.kind, R, c, self.size)

    def subset(self, mask: np.ndarray) -> PrimitiveArrays:
        return PrimitiveArrays(self.kind[mask], self.R[mask], self.c[mask], self.size[mask])


_CORNERS = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float)


def _screen_boxes(R: np.ndarray, c: np.ndarray, half: np.ndarray, camera: CameraIntrinsics,
                  radius: np.ndarray | None = None) -> np.ndarray:
    """(N, 4) int pixel boxes (u0, v0, u1, v1), half-open and clipped, of oriented boxes (camera
    frame); empty when out of view, the whole image when crossing the near plane. Where a
    bounding-sphere ``radius`` is given (> 0), the box is also cut to the sphere's exact
    projection (much tighter for round things than the projected box corners)."""
    corners = c[:, None, :] + np.einsum("nij,nkj->nki", R, _CORNERS[None] * half[:, None, :])
    z = corners[..., 2]
    W, H = camera.width, camera.height
    behind = z.max(axis=1) <= NEAR
    crossing = (z.min(axis=1) <= NEAR) & ~behind
    zs = np.where(z > NEAR, z, 1.0)
    x, y = corners[..., 0] / zs, corners[..., 1] / zs
    lo_x, hi_x, lo_y, hi_y = x.min(1), x.max(1), y.min(1), y.max(1)
    if radius is not None:
        # exact x/z and y/z bounds of a sphere: tangent lines from the camera centre
        rr = radius * radius
        ok = (radius > 0) & (c[:, 2] - radius > NEAR)
        den = np.where(ok, c[:, 2] ** 2 - rr, 1.0)
        for q, lo, hi in ((c[:, 0], lo_x, hi_x), (c[:, 1], lo_y, hi_y)):
            root = radius * np.sqrt(np.maximum(q * q + c[:, 2] ** 2 - rr, 0.0))
            np.copyto(lo, np.maximum(lo, (q * c[:, 2] - root) / den), where=ok)
            np.copyto(hi, np.minimum(hi, (q * c[:, 2] + root) / den), where=ok)
    out = np.zeros((len(c), 4), dtype=np.int64)
    out[:, 0] = np.clip(np.floor(camera.fx * lo_x + camera.cx - 0.5), 0, W)
    out[:, 1] = np.clip(np.floor(camera.fy * lo_y + camera.cy - 0.5), 0, H)
    out[:, 2] = np.clip(np.ceil(camera.fx * hi_x + camera.cx + 0.5), 0, W)
    out[:, 3] = np.clip(np.ceil(camera.fy * hi_y + camera.cy + 0.5), 0, H)
    for j in np.flatnonzero(crossing):
        out[j] = _clipped_box(corners[j], camera)
    out[behind] = 0
    return out


_EDGES = np.array([(i, j) for i in range(8) for j in range(i + 1, 8) if bin(i ^ j).count("1") == 1])


def _clipped_box(corners: np.ndarray, camera: CameraIntrinsics) -> tuple[int, int, int, int]:
    """Pixel box of the part of an oriented box (its 8 corners, camera frame) in front of the near
    plane: the visible corners plus where the box's edges cross the plane. The floor, passing
    under the camera, then covers the lower image only."""
    z = corners[:, 2]
    pts = [corners[z > NEAR]]
    a, b = corners[_EDGES[:, 0]], corners[_EDGES[:, 1]]
    za, zb = a[:, 2], b[:, 2]
    cross = (za - NEAR) * (zb - NEAR) < 0
    if cross.any():
        s = (NEAR * 1.001 - za[cross]) / (zb[cross] - za[cross])
        pts.append(a[cross] + s[:, None] * (b[cross] - a[cross]))
    q = np.vstack(pts)
    u = camera.fx * q[:, 0] / q[:, 2] + camera.cx
    v = camera.fy * q[:, 1] / q[:, 2] + camera.cy
    W, H = camera.width, camera.height
    return (int(np.clip(np.floor(u.min() - 0.5), 0, W)), int(np.clip(np.floor(v.min() - 0.5), 0, H)),
            int(np.clip(np.ceil(u.max() + 0.5), 0, W)), int(np.clip(np.ceil(v.max() + 0.5), 0, H)))


def _clip_tubes(R: np.ndarray, c: np.ndarray, r: np.ndarray, hl: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cut tube axes to the part in front of the camera (z >= NEAR + r), so that a long pipe
    passing beside the camera does not cover the whole image. Returns new centres, half lengths
    (0 where nothing is left)."""
    e = R[:, :, 2]
    a, b = c - e * hl[:, None], c + e * hl[:, None]
    zmin = NEAR + r
    za, zb = a[:, 2], b[:, 2]
    cut = ((za < zmin) | (zb < zmin)) & (np.abs(zb - za) > 1e-12)
    if not cut.any():
        return c, hl
    s = np.where(cut, (zmin - za) / np.where(cut, zb - za, 1.0), 0.0)
    pa = np.where(((za < zmin) & cut)[:, None], a + s[:, None] * (b - a), a)
    pb = np.where(((zb < zmin) & cut)[:, None], a + s[:, None] * (b - a), b)
    both = (za < zmin) & (zb < zmin)
    c2 = np.where(cut[:, None], 0.5 * (pa + pb), c)
    hl2 = np.where(cut, 0.5 * np.linalg.norm(pb - pa, axis=1), hl)
    hl2[both] = 0.0
    return c2, hl2


@dataclass(frozen=True)
class _Items:
    kind: np.ndarray
    prim: np.ndarray
    R: np.ndarray
    c: np.ndarray
    size: np.ndarray  # sphere (r), ellipsoid (a, b, c), tube (r, half), disc (r), box (half extents)
    half: np.ndarray  # local half extents for culling
    radius: np.ndarray  # bounding-sphere radius for round items, 0 for others


def _items(p: PrimitiveArrays) -> _Items:
    k, R, c, s = p.kind, p.R, p.c, p.size
    idx = np.arange(len(k))
    out = []

    def add(kind, m, Rm, cm, sm, hm, rad=None):
        out.append((np.full(len(m), kind), m, Rm, cm, sm, hm, np.zeros(len(m)) if rad is None else rad))

    eye = np.broadcast_to(np.eye(3), (len(k), 3, 3))
    m = idx[k == 0]
    add(_SPH, m, eye[m], c[m], s[m], np.repeat(s[m, :1], 3, 1), s[m, 0])
    m = idx[k == 1]
    add(_ELL, m, R[m], c[m], s[m], s[m], s[m].max(1))
    m = idx[(k == 2) | (k == 3)]
    r = s[m, 0]
    cm, hl = _clip_tubes(R[m], c[m], r, s[m, 1] / 2)
    m, cm, r, hl = m[hl > 0], cm[hl > 0], r[hl > 0], hl[hl > 0]
    add(_TUBE, m, R[m], cm, np.column_stack([r, hl, hl]), np.column_stack([r, r, hl]))
    m = idx[k == 2]
    ends = np.concatenate([c[m] + R[m, :, 2] * (s[m, 1:2] / 2), c[m] - R[m, :, 2] * (s[m, 1:2] / 2)])
    em = np.concatenate([m, m])
    er = np.concatenate([s[m, 0], s[m, 0]])
    # a chain's consecutive capsules share an end sphere: draw it once, and not at all where the
    # chain bends by < 8 deg (the tubes alone leave a sliver < 0.1 r there, invisible)
    key = np.round(np.column_stack([ends, er]) * 1e6).astype(np.int64)
    _, first, inverse, counts = np.unique(key, axis=0, return_index=True, return_inverse=True, return_counts=True)
    inverse = inverse.ravel()
    keep = np.ones(len(first), dtype=bool)
    joints = np.flatnonzero(counts == 2)
    if len(joints):
        srt = np.argsort(inverse, kind="stable")
        pos = np.concatenate([[0], np.cumsum(counts)])[joints]
        e1, e2 = R[em[srt[pos]], :, 2], R[em[srt[pos + 1]], :, 2]
        keep[joints] = np.abs(np.einsum("ij,ij->i", e1, e2)) < np.cos(np.deg2rad(8.0))
    first = np.sort(first[keep])
    add(_SPH, em[first], np.broadcast_to(np.eye(3), (len(first), 3, 3)), ends[first], np.column_stack([er[first]] * 3),
        np.column_stack([er[first]] * 3), er[first])
    m = idx[k == 3]
    for sign in (1.0, -1.0):
        cc = c[m] + sign * R[m, :, 2] * (s[m, 1:2] / 2)
        add(_DISC, m, R[m], cc, s[m], np.column_stack([s[m, 0], s[m, 0], np.zeros(len(m))]))
    m = idx[k == 4]
    add(_BOX, m, R[m], c[m], s[m] / 2, s[m] / 2)
    cat = [np.concatenate([o[i] for o in out]) for i in range(7)]
    return _Items(*cat)


class _Grid:
    """Per-camera ray tables (float32)."""

    def __init__(self, camera: CameraIntrinsics):
        self.du = ((np.arange(camera.width) + 0.5 - camera.cx) / camera.fx).astype(np.float32)
        self.dv = ((np.arange(camera.height) + 0.5 - camera.cy) / camera.fy).astype(np.float32)
        self.dxy = self.dv[:, None] * self.du[None, :]
        self.dd = self.dv[:, None] ** 2 + (self.du[None, :] ** 2 + np.float32(1.0))


_INF = np.float32(np.inf)


def _quadratic(Bh, A, C):
    """Smaller root of A t^2 - 2 Bh t + C = 0 (inf where none)."""
    disc = Bh * Bh - A * C
    ok = disc >= 0
    t = (Bh - np.sqrt(np.where(ok, disc, 0))) / A
    return np.where(ok, t, _INF)


def _sphere(g: _Grid, sl, c, r, du, dv):
    cx, cy, cz = c
    Bh = (cx * du)[None, :] + (cy * dv + cz)[:, None]
    return _quadratic(Bh, g.dd[sl], cx * cx + cy * cy + cz * cz - r * r)


def _ellipsoid(g: _Grid, sl, R, c, s, du, dv):
    Rs = R / (s * s)
    M = Rs @ R.T
    m = (M @ c).tolist()
    (m00, m01, m02), (_, m11, m12), (_, _, m22) = M.tolist()
    A = ((m00 * du + 2 * m02) * du)[None, :] + ((m11 * dv + 2 * m12) * dv + m22)[:, None] + (2 * m01) * g.dxy[sl]
    Bh = (m[0] * du)[None, :] + (m[1] * dv + m[2])[:, None]
    return _quadratic(Bh, A, float(c @ M @ c) - 1.0)


def _tube(g: _Grid, sl, R, c, r, half, du, dv):
    a, b, e = R[:, 0].tolist(), R[:, 1].tolist(), R[:, 2].tolist()
    oa, ob, oe = -float(R[:, 0] @ c), -float(R[:, 1] @ c), -float(R[:, 2] @ c)
    da = (a[0] * du)[None, :] + (a[1] * dv + a[2])[:, None]
    db = (b[0] * du)[None, :] + (b[1] * dv + b[2])[:, None]
    A = da * da + db * db
    t = _quadratic(-(oa * da + ob * db), A, oa * oa + ob * ob - r * r)
    zl = (e[0] * du)[None, :] + (e[1] * dv + e[2])[:, None]
    zl *= t
    zl += oe
    return np.where(np.abs(zl) <= half, t, _INF)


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
    it = _items(prims_cam)
    boxes = _screen_boxes(it.R, it.c, it.half, camera, it.radius)
    for j in np.flatnonzero((boxes[:, 2] > boxes[:, 0]) & (boxes[:, 3] > boxes[:, 1])):
        u0, v0, u1, v1 = boxes[j].tolist()
        sl = (slice(v0, v1), slice(u0, u1))
        du, dv = g.du[u0:u1], g.dv[v0:v1]
        kind, R, c, s = it.kind[j], it.R[j], it.c[j], it.size[j]
        if kind == _SPH:
            t = _sphere(g, sl, c.tolist(), float(s[0]), du, dv)
        elif kind == _ELL:
            t = _ellipsoid(g, sl, R, c, s, du, dv)
        elif kind == _TUBE:
            t = _tube(g, sl, R, c, float(s[0]), float(s[1]), du, dv)
        elif kind == _DISC:
            t = _disc(R, c, float(s[0]), du, dv)
        else:
            t = _box(R, c, s, du, dv)
        zs = zbuf[sl]
        hit = (t < zs) & (t > NEAR)
        np.copyto(zs, t, where=hit)
        np.copyto(ibuf[sl], np.int32(it.prim[j]), where=hit)
    return zbuf, ibuf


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
