"""Unseen space is not free: the cells of the workspace no frame's depth rays carved.

A depth camera proves space empty only along its rays, up to the surface each one hit. The
planner may move through:
  - the cells some frame saw in front of its measured surface (the whole cell nearer than the
    nearest depth over the cell's footprint in the image, so a cell that holds a surface is
    never called free);
  - the aisle: the cells nearer to the first (far) camera's image plane than the nearest
    surface it measured (``aisle_depth``): the platform and the aisle are there, and the plant
    row, the nearest thing it saw, stands beyond (a camera mounted behind the arm sees little
    of the space the arm swings through near its base, all of it aisle);
  - the robot's own body where it stands (``free``: known free space).
Every other cell within the workspace (behind a surface, outside every view, or where no ray
returned) is unseen (:func:`classify`, :func:`unseen_cells`). Two uses (``configs/pipeline.yaml``):
  - ``hidden_stems`` (default): every vertical line the cloud shows continues through unseen
    cells as a widening stem capsule (:func:`hidden_stems`): a stem hidden behind a leaf or
    below the picture is an obstacle where it may be;
  - ``unseen_space``: all unseen cells are obstacles for the arm (a second octree of
    ``unseen_voxel`` cells, minus those near the cut: ``harvest.motion.motion.filter_unseen``,
    since the jaws close behind the peduncle, where no camera sees). Off by default: from one
    far view it leaves few ways in (docs/pipeline.md, "Unseen space").
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from harvest.types import Frame, Primitive


@dataclass(frozen=True)
class Unseen:
    """The workspace cells no frame carved (base frame)."""

    cells: np.ndarray
    """(N, 3) cell centres [m]."""
    in_view: np.ndarray
    """(N,) whether some frame has the cell in its picture (behind a surface it saw), else it
    lies outside every view."""
    cell_size: float
    """[m]"""


LEVELS = (2, 4, 8, 16, 32, 64, 128)
"""[px] block sizes of the min-depth pyramid: a cell's footprint is looked up in the smallest
block that holds it."""


def _min_pool(depth: np.ndarray, block: int) -> np.ndarray:
    """(ceil(h/block), ceil(w/block)) nearest depth [m] per block, a pixel without a return
    counting as 0: it carves nothing (a 2 mm leaf stalk or twine at 0.6 m returns no depth,
    and the background seen past it would otherwise carve the space it hangs in)."""
    h, w = depth.shape
    H, W = -(-h // block), -(-w // block)
    d = np.zeros((H * block, W * block))  # past the border: nothing seen
    d[:h, :w] = np.where(np.isfinite(depth) & (depth > 0), depth, 0.0)
    return d.reshape(H, block, W, block).min(axis=(1, 3))


def _seen_free(frame: Frame, cells: np.ndarray, half_diag: float, min_range: float) -> tuple[np.ndarray, np.ndarray]:
    """(N,) whether each cell (centres (N, 3), base frame) lies wholly in front of the surface
    ``frame`` measured: its far corner nearer than the nearest depth over the image blocks
    around its projection, blocks at least as wide as the cell's footprint; and (N,) whether
    the cell is in the view at all (its footprint in the picture)."""
    cam = frame.camera
    T = np.asarray(frame.T_base_camera, float)
    p = (cells - T[:3, 3]) @ T[:3, :3]  # camera coordinates (OpenCV axes)
    z = p[:, 2]
    out, view = np.zeros(len(cells), bool), np.zeros(len(cells), bool)
    ok = z - half_diag > 1e-3
    if not ok.any():
        return out, view
    idx = np.flatnonzero(ok)
    z = z[idx]
    u = cam.fx * p[idx, 0] / z + cam.cx
    v = cam.fy * p[idx, 1] / z + cam.cy
    r_px = np.maximum(cam.fx, cam.fy) * half_diag / (z - half_diag)  # the footprint's radius
    # the whole footprint in the picture: a cell partly outside the view is partly unseen
    inside = (u - r_px >= 0) & (u + r_px < cam.width) & (v - r_px >= 0) & (v + r_px < cam.height)
    depth = np.asarray(frame.depth, float)
    nearest = np.full(len(idx), -np.inf)  # outside the view: not seen
    level = np.searchsorted(np.asarray(LEVELS), 2 * r_px)
    for li, block in enumerate(LEVELS):
        sel = np.flatnonzero(inside & (level == li))
        if not len(sel):
            continue
        pool = _min_pool(depth, block)
        H, W = pool.shape
        # the 2x2 blocks around the projection cover [u - block/2, u + block/2] at least
        b0u = np.floor(u[sel] / block - 0.5).astype(int)
        b0v = np.floor(v[sel] / block - 0.5).astype(int)
        m = np.full(len(sel), np.inf)
        for du in (0, 1):
            for dv in (0, 1):
                bu, bv = b0u + du, b0v + dv
                valid = (bu >= 0) & (bu < W) & (bv >= 0) & (bv < H)
                m[valid] = np.minimum(m[valid], pool[bv[valid], bu[valid]])
        nearest[sel] = m
    far_corner = z + half_diag
    seen = np.isfinite(nearest) & (far_corner < nearest)
    out[idx] = seen & (z - half_diag >= min_range)  # the stereo blind zone is not seen
    view[idx] = inside
    return out, view


# 7 parameters: the frames, the cells, the sensor, known free space and the aisle
def classify(
    frames: Sequence[Frame],
    cells: np.ndarray,
    voxel: float,
    min_range: float = 0.0,
    free: Callable[[np.ndarray, np.ndarray | float], np.ndarray] | None = None,
    aisle_depth: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """(N,) whether each ``voxel``-sized cell (centres (N, 3), base frame) is unseen: not seen
    in front of a surface (and past ``min_range`` [m], the sensor's blind zone) by any frame,
    not wholly nearer than ``aisle_depth`` [m] to the first frame's image plane (the aisle; 0:
    only behind the camera), not touching ``free`` (the robot's body where it stands); and
    (N,) whether some frame has it in its picture."""
    c = np.asarray(cells, float).reshape(-1, 3)
    unseen, in_view = np.zeros(len(c), bool), np.zeros(len(c), bool)
    if not frames or not len(c):
        return unseen, in_view
    half_diag = voxel * np.sqrt(3.0) / 2
    T = np.asarray(frames[0].T_base_camera, float)
    unseen[:] = (c - T[:3, 3]) @ T[:3, 2] + half_diag >= aisle_depth  # the aisle the robot stands in
    for f in frames:
        idx = np.flatnonzero(unseen)
        carved, view = _seen_free(f, c[idx], half_diag, min_range)
        unseen[idx[carved]] = False
        in_view[idx[view]] = True
    if free is not None and unseen.any():
        idx = np.flatnonzero(unseen)
        unseen[idx[free(c[idx], half_diag)]] = False
    return unseen, in_view & unseen


def cell_centres(points: np.ndarray, voxel: float) -> np.ndarray:
    """(N, 3) centres of the ``voxel``-sized grid cells holding ``points`` (N, 3)."""
    return (np.floor(np.asarray(points, float) / voxel) + 0.5) * voxel


# 8 parameters: the frames, the grid (cell size, workspace ball, height range), the sensor and known free space
def unseen_cells(
    frames: Sequence[Frame],
    voxel: float,
    radius: float,
    z_range: tuple[float, float],
    min_range: float = 0.0,
    free: Callable[[np.ndarray, np.ndarray | float], np.ndarray] | None = None,
    centre: np.ndarray | None = None,
    aisle_depth: float = 0.0,
) -> Unseen:
    """The unseen ``voxel``-sized cells (:func:`classify`) within ``radius`` [m] of ``centre``
    (default the base origin) and ``z_range`` [m], and which of them some frame has in its
    picture (the rest lie outside every view)."""
    none = Unseen(np.zeros((0, 3)), np.zeros(0, bool), voxel)
    if not frames:
        return none
    c0 = np.zeros(3) if centre is None else np.asarray(centre, float)
    lo = np.floor((c0 - radius) / voxel).astype(int)
    hi = np.ceil((c0 + radius) / voxel).astype(int)
    lo[2] = max(lo[2], int(np.floor(z_range[0] / voxel)))
    hi[2] = min(hi[2], int(np.ceil(z_range[1] / voxel)))
    axes = [(np.arange(a, b) + 0.5) * voxel for a, b in zip(lo, hi)]
    if any(len(a) == 0 for a in axes):
        return none
    g = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    g = g[np.linalg.norm(g - c0, axis=1) <= radius]
    unseen, view = classify(frames, g, voxel, min_range, free, aisle_depth)
    return Unseen(g[unseen], view[unseen], voxel)


def _vertical_line_points(pts: np.ndarray, voxel: float) -> np.ndarray:
    """(N,) True for cloud points (one per ``voxel``) on a vertical line: another point within a
    voxel sideways both above and below (0.5-2.5 voxels), and at most one beside it at its own
    height (a leaf hanging upright is a sheet: several)."""
    from harvest.geometry import ball_pairs

    q, i = ball_pairs(pts, pts, 2.6 * voxel)
    d = pts[i] - pts[q]
    side = np.hypot(d[:, 0], d[:, 1])
    dz = d[:, 2]
    n = len(pts)
    above = np.zeros(n, bool)
    below = np.zeros(n, bool)
    np.logical_or.at(above, q, (side <= voxel) & (dz > 0.5 * voxel) & (dz < 2.5 * voxel))
    np.logical_or.at(below, q, (side <= voxel) & (dz < -0.5 * voxel) & (dz > -2.5 * voxel))
    beside = np.bincount(q, weights=((np.abs(dz) <= 0.5 * voxel) & (side > 0.5 * voxel)).astype(float), minlength=n)
    return above & below & (beside <= 1)


def _chains(pts: np.ndarray, voxel: float) -> list[np.ndarray]:
    """Index arrays of the connected groups of vertical-line points (linked within 1.5 voxels
    sideways and 2.5 voxels in height)."""
    from harvest.geometry import ball_pairs

    q, i = ball_pairs(pts, pts, 2.6 * voxel)
    d = pts[i] - pts[q]
    link = (np.hypot(d[:, 0], d[:, 1]) <= 1.5 * voxel) & (np.abs(d[:, 2]) <= 2.5 * voxel)
    parent = np.arange(len(pts))

    def root(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = int(parent[a])
        return a

    for a, b in zip(q[link], i[link]):
        ra, rb = root(int(a)), root(int(b))
        if ra != rb:
            parent[max(ra, rb)] = min(ra, rb)
    roots = np.array([root(k) for k in range(len(pts))])
    return [np.flatnonzero(roots == r) for r in np.unique(roots)]


STEM_MIN_SPAN = 0.08
"""[m] a vertical line in the cloud this tall (or taller) is a stem or twine that goes on."""
STEM_MAX_LEAN = 0.5
"""Horizontal metres per metre of height: steeper lines are no stem (a leaf's midrib, a wire)."""
STEM_GROWTH, STEM_MAX_GROWTH = 0.05, 0.02
"""A continued stem's capsule widens by this much [m per m] from the evidence, to at most this [m]."""
STEM_JOIN = 0.02
"""[m] a line this close to a modelled stem axis (plus its widening, once continued) is that stem."""


# 7 parameters: the cloud and its voxel, what is unseen, the stem prior, heights, what is modelled
def hidden_stems(
    points: np.ndarray,
    unseen: Callable[[np.ndarray], np.ndarray],
    voxel: float,
    radius: float,
    z_range: tuple[float, float],
    modelled: Sequence[np.ndarray] = (),
    step: float = 0.02,
) -> list[Primitive]:
    """Capsules (part 'stem', bunch -1, uninflated) continuing every vertical line the cloud
    shows (``points``, one per ``voxel`` [m]; at least STEM_MIN_SPAN tall) up and down through
    the space no frame carved (``unseen(points)`` -> (N,) bool, :func:`classify` of the cells
    holding them): a stem or support twine runs floor to
    wire, so where a leaf hides it or the picture ends it goes on, until the rays prove a cell
    empty or ``z_range`` [m] ends. ``radius`` [m]: the stem's, widened by STEM_GROWTH per metre
    from the evidence. Lines whose points lie (median) within 2 cm of a ``modelled`` stem axis
    (points (K, 3)) are left alone: the detected bunches' stems are followed already
    (``cloud.fit_stems``), and continuing them again along their own straight lean closed the
    corridor at their cut zones (held-out labels picks 25 -> 21 of 40, UR5; 23 -> 17, Panda).
    For the same reason a continuation ends where it comes within STEM_JOIN (plus its widening)
    of a modelled axis: a stem seen below a truss and continued straight up reaches the truss's
    own stem, which the skeleton models there, and a stem that bends is not where the straight
    line goes (held-out 200003: 3 cm beside the real stem at the cut zone).
    """
    from harvest.geometry import capsule_between

    pts = np.asarray(points, float).reshape(-1, 3)
    out: list[Primitive] = []
    if len(pts) < 4:
        return out
    mask = _vertical_line_points(pts, voxel)
    cand = pts[mask]
    if len(cand) < 4:
        return out
    axes = [np.asarray(m, float).reshape(-1, 3) for m in modelled if len(m)]
    known = np.concatenate(axes) if axes else np.zeros((0, 3))
    lines = []  # (chain number, (a_x, b_x, a_y, b_y), z0, z1) of the lines that may go on
    for n, idx in enumerate(_chains(cand, voxel)):
        c = cand[idx]
        z0, z1 = float(c[:, 2].min()), float(c[:, 2].max())
        if len(c) < 4 or z1 - z0 < STEM_MIN_SPAN:
            continue
        if len(known) and np.median(np.min(np.linalg.norm(c[:, None] - known[None], axis=2), axis=1)) < STEM_JOIN:
            continue
        A = np.column_stack([np.ones(len(c)), c[:, 2]])
        (ax, bx), (ay, by) = (np.linalg.lstsq(A, c[:, k], rcond=None)[0] for k in (0, 1))
        if np.hypot(bx, by) <= STEM_MAX_LEAN:
            lines.append((n, (ax, bx, ay, by), z0, z1))

    def at(line: tuple[float, float, float, float], z: np.ndarray | float) -> np.ndarray:
        ax, bx, ay, by = line
        z = np.asarray(z, float)
        return np.stack([ax + bx * z, ay + by * z, z], axis=-1)

    # every line's samples up and down, classified in one call
    runs = []
    for n, line, z0, z1 in lines:
        for sign, start, stop in ((1.0, z1, z_range[1]), (-1.0, z0, z_range[0])):
            zs = start + sign * step * np.arange(1, max(int(np.floor(abs(stop - start) / step)), 0) + 1)
            runs.append((n, line, sign, start, zs))
    if not runs:
        return out
    samples = np.concatenate([at(line, zs) for _, line, _, _, zs in runs if len(zs)] or [np.zeros((0, 3))])
    hidden_all = unseen(samples) if len(samples) else np.zeros(0, bool)
    if len(known) and len(samples):
        from harvest.geometry import ball_pairs

        grow = np.concatenate([np.minimum(STEM_GROWTH * step * np.arange(1, len(zs) + 1), STEM_MAX_GROWTH)
                               for *_, zs in runs if len(zs)])
        qi, ki = ball_pairs(known, samples, STEM_JOIN + STEM_MAX_GROWTH)  # candidates, then each its own reach
        d = np.full(len(samples), np.inf)
        np.minimum.at(d, qi, np.linalg.norm(samples[qi] - known[ki], axis=1))
        hidden_all &= d > STEM_JOIN + grow
    offset = 0
    for n, line, sign, start, zs in runs:
        hidden = hidden_all[offset : offset + len(zs)]
        offset += len(zs)
        n_on = int(np.argmin(hidden)) if not hidden.all() else len(zs)  # up to the first carved cell
        length = abs(float(zs[n_on - 1]) - start) if n_on else 0.0
        k = 0
        while k * 0.1 < length:  # 10 cm pieces, each as wide as its far end needs
            za = start + sign * k * 0.1
            zb = start + sign * min((k + 1) * 0.1, length)
            r = radius + min(STEM_GROWTH * abs(zb - start), STEM_MAX_GROWTH)
            out.append(capsule_between(f"hidden_stem{n}_{'up' if sign > 0 else 'down'}{k}", at(line, za), at(line, zb), r,
                                       "stem", -1))
            k += 1
    return out
