"""Render items: primitives split into ray-castable pieces, with their screen-space boxes.

Capsules become an open tube plus end spheres (shared joints of a chain are drawn once), cylinders
a tube plus two discs, boxes stay boxes. Each item gets a pixel box from its projected oriented
box (cut to the exact projection of a bounding sphere for round items, and to the part in front
of the near plane for long items passing beside the camera).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harvest.types import CameraIntrinsics

KIND_CODES = {"sphere": 0, "ellipsoid": 1, "capsule": 2, "cylinder": 3, "box": 4}
"""Primitive.kind -> PrimitiveArrays.kind."""
NEAR = 0.02  # [m] nothing closer than this is rendered
SPHERE, ELLIPSOID, TUBE, DISC, BOX = range(5)  # render item kinds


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
    hidden_caps: np.ndarray | None = None
    """(N,) bool: capsules whose end spheres are known to lie inside other primitives (not
    drawn: a sub-peduncle ends inside its fruit and inside the thicker peduncle)."""

    def transformed(self, T: np.ndarray) -> PrimitiveArrays:
        """The same primitives expressed in another frame (``T`` maps their frame to the new one)."""
        R = np.matmul(T[:3, :3], self.R)
        c = self.c @ T[:3, :3].T + T[:3, 3]
        return PrimitiveArrays(self.kind, R, c, self.size, self.hidden_caps)

    def subset(self, mask: np.ndarray) -> PrimitiveArrays:
        caps = None if self.hidden_caps is None else self.hidden_caps[mask]
        return PrimitiveArrays(self.kind[mask], self.R[mask], self.c[mask], self.size[mask], caps)


_CORNERS = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float)


def screen_boxes(R: np.ndarray, c: np.ndarray, half: np.ndarray, camera: CameraIntrinsics,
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
class Items:
    """Render items (camera frame), one row each."""

    kind: np.ndarray  # (n,) SPHERE, ELLIPSOID, TUBE, DISC or BOX
    prim: np.ndarray  # (n,) index of the primitive it belongs to
    R: np.ndarray  # (n, 3, 3)
    c: np.ndarray  # (n, 3) [m]
    size: np.ndarray  # (n, 3) sphere (r), ellipsoid (a, b, c), tube (r, half), disc (r), box (half extents) [m]
    half: np.ndarray  # (n, 3) local half extents for culling [m]
    radius: np.ndarray  # (n,) bounding-sphere radius for round items, 0 for others [m]


def build_items(p: PrimitiveArrays) -> Items:
    """Split camera-frame primitives into render items."""
    k, R, c, s = p.kind, p.R, p.c, p.size
    idx = np.arange(len(k))
    out = []

    def add(kind, m, Rm, cm, sm, hm, rad=None):
        out.append((np.full(len(m), kind), m, Rm, cm, sm, hm, np.zeros(len(m)) if rad is None else rad))

    eye = np.broadcast_to(np.eye(3), (len(k), 3, 3))
    m = idx[k == 0]
    add(SPHERE, m, eye[m], c[m], np.repeat(s[m, :1], 3, 1), np.repeat(s[m, :1], 3, 1), s[m, 0])
    m = idx[k == 1]
    add(ELLIPSOID, m, R[m], c[m], s[m], s[m], s[m].max(1))
    m = idx[(k == 2) | (k == 3)]
    r = s[m, 0]
    cm, hl = _clip_tubes(R[m], c[m], r, s[m, 1] / 2)
    m, cm, r, hl = m[hl > 0], cm[hl > 0], r[hl > 0], hl[hl > 0]
    add(TUBE, m, R[m], cm, np.column_stack([r, hl, hl]), np.column_stack([r, r, hl]))
    m = idx[(k == 2) if p.hidden_caps is None else (k == 2) & ~p.hidden_caps]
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
    add(SPHERE, em[first], np.broadcast_to(np.eye(3), (len(first), 3, 3)), ends[first], np.column_stack([er[first]] * 3),
        np.column_stack([er[first]] * 3), er[first])
    m = idx[k == 3]
    for sign in (1.0, -1.0):
        cc = c[m] + sign * R[m, :, 2] * (s[m, 1:2] / 2)
        add(DISC, m, R[m], cc, s[m], np.column_stack([s[m, 0], s[m, 0], np.zeros(len(m))]))
    m = idx[k == 4]
    add(BOX, m, R[m], c[m], s[m] / 2, s[m] / 2)
    cat = [np.concatenate([o[i] for o in out]) for i in range(7)]
    return Items(*cat)
