"""Obstacle primitives for planning: skeleton -> inflated capsules/spheres, margins, coal shapes.

A skeleton becomes the stem S1-S2-P3 (extended), the peduncle P3-P4-P5, a sphere per fruit and
a cover for each fruit's hidden stalk (a fan of capsules to the fruit-bearing rachis P4-P5).
Radii grow by the margin, which is exact for spheres and capsules; other primitives are grown
conservatively (boxes, cylinders) or per axis (ellipsoids).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import coal
import numpy as np

from harvest.errors import HarvestError
from harvest.geometry import capsule_between, sphere_at, unique_keys, unique_voxels, voxel_codes
from harvest.types import FRUIT_NAMES, BunchSkeleton, Primitive

SUBPEDUNCLE_RADIUS = 0.0025  # [m]
SUBPEDUNCLE_REACH = 0.025  # [m] longest stalk the skeleton may hide (beyond the fruit radius)
FAN_STEP = 0.004  # [m] spacing of the stalk-cover capsules along the rachis
RACHIS_BOW = 0.005  # [m] how far the real rachis may bow off the straight P4-P5 line (mid-way)


def brushable(p: Primitive, target: int, max_diameter: float, thickness: float | None = None) -> bool:
    """The pedicel rule: a fruit stalk of the target bunch no thicker than ``max_diameter`` [m]
    may be brushed by the back of the tool (everything but the jaws), which pushes it aside as
    a picker's hand does; the jaws never touch one (they close on the peduncle only), and
    stalks of other bunches, thicker stalks, fruits, stems and peduncles are hard.
    ``thickness`` [m] is the stalk's diameter; default: the skeleton's prior
    (2 * SUBPEDUNCLE_RADIUS), since a stalk cover's radius holds where it may be, not how thick."""
    if max_diameter <= 0 or p.part != "subpeduncle" or p.bunch != target or target < 0:
        return False
    return (2 * SUBPEDUNCLE_RADIUS if thickness is None else thickness) <= max_diameter


def _rachis_points_within(k: dict[str, np.ndarray], c: np.ndarray, reach: float) -> tuple[list[np.ndarray], list[float]]:
    """Points every FAN_STEP along the fruit-bearing rachis P4-P5 (fruits hang beyond the knee
    P4, by the keypoint definition) that lie within ``reach`` of ``c``, or the nearest one; and
    how far the real rachis may bow off each. The rachis passes through both ends, so its
    bow grows from 0 there to RACHIS_BOW mid-way (4 u (1 - u) for a quadratic curve, u in 0..1
    along it): near the knee, where the cut is, the cover hugs the line."""
    a, b = k["P4"], k["P5"]
    n = max(1, int(np.ceil(np.linalg.norm(b - a) / FAN_STEP)))
    u = np.linspace(0.0, 1.0, n + 1)
    allp = a + u[:, None] * (b - a)
    h = FAN_STEP / 2 / max(float(np.linalg.norm(b - a)), 1e-9)  # an attachment lies within h of a fan point
    bow = RACHIS_BOW * np.minimum(1.0, 4 * (u + h) * (1 - u + h))
    d = np.linalg.norm(allp - c, axis=1)
    near = np.flatnonzero(d <= reach)
    if not len(near):
        near = np.array([int(np.argmin(d))])
    return [allp[i] for i in near], [float(bow[i]) for i in near]


def stem_extensions(skel: BunchSkeleton, stem_extension: float) -> tuple[float, float]:
    """[m] (above S1, below P3): how far the skeleton's stem capsules continue past its
    keypoints: ``stem_extension``, shortened by the skeleton's own limits."""
    up, down = skel.stem_extension or (stem_extension, stem_extension)
    return min(stem_extension, up), min(stem_extension, down)


_CACHE: dict[tuple, tuple[Primitive, ...]] = {}
_CACHE_SIZE = 512


def skeleton_primitives(
    skel: BunchSkeleton, bunch: int, margin: float, stem_extension: float, fruit_margin: float | None = None,
    fine_stalks: bool = True,
) -> list[Primitive]:
    """See :func:`_skeleton_primitives`; memoised on the skeleton's content (its keypoint
    bytes and radii) and the arguments, so the targets tried in turn on one frame, which
    rebuild the same obstacles, build each once."""
    key = (tuple(sorted((k, np.asarray(v, float).tobytes()) for k, v in skel.keypoints.items())),
           tuple(sorted(skel.fruit_radius.items())), skel.stem_radius, skel.peduncle_radius, skel.stem_extension,
           bunch, margin, stem_extension, fruit_margin, fine_stalks)
    hit = _CACHE.get(key)
    if hit is None:
        if len(_CACHE) >= _CACHE_SIZE:
            _CACHE.clear()
        hit = _CACHE[key] = tuple(_skeleton_primitives(skel, bunch, margin, stem_extension, fruit_margin, fine_stalks))
    return list(hit)


def _skeleton_primitives(
    skel: BunchSkeleton, bunch: int, margin: float, stem_extension: float, fruit_margin: float | None = None,
    fine_stalks: bool = True,
) -> list[Primitive]:
    """Inflated obstacles of one bunch skeleton (base frame): the stem S1-S2-P3 (P3 lies on the
    stem axis) extended by ``stem_extension`` beyond S1 and below P3, the peduncle P3-P4-P5,
    the fruits (spheres of the given radius: they contain the oblate fruit) and their
    sub-peduncles. The skeleton's own ``stem_extension`` limits (known free space) shorten the
    extensions. ``fruit_margin`` (default ``margin``) inflates the fruits and sub-peduncles.
    ``fine_stalks`` covers each stalk with its fan of capsules; otherwise with one capsule that
    contains the fan (cheaper, for bunches the cutter does not enter)."""
    fm = margin if fruit_margin is None else fruit_margin
    k = {n: np.asarray(v, float) for n, v in skel.keypoints.items()}
    missing = [n for n in ("S1", "S2", "P3", "P4", "P5") if n not in k]
    if missing:
        raise HarvestError(f"skeleton {bunch} lacks keypoints {missing}", field="keypoints")
    out = []
    up = k["S1"] - k["P3"]
    up /= max(np.linalg.norm(up), 1e-9)
    rs = skel.stem_radius + margin
    ext_up, ext_down = stem_extensions(skel, stem_extension)
    out.append(capsule_between(f"b{bunch}_stem", k["S1"] + up * ext_up, k["S2"], rs, "stem", bunch))
    out.append(capsule_between(f"b{bunch}_stem_low", k["S2"], k["P3"] - up * ext_down, rs, "stem", bunch))
    r = skel.peduncle_radius + margin
    out.append(capsule_between(f"b{bunch}_ped34", k["P3"], k["P4"], r, "peduncle", bunch))
    out.append(capsule_between(f"b{bunch}_ped45", k["P4"], k["P5"], r, "peduncle", bunch))
    for f in FRUIT_NAMES:
        if f not in k:
            continue
        rf = float(skel.fruit_radius.get(f, 0.025))
        out.append(sphere_at(f"b{bunch}_{f}", k[f], rf + fm, "fruit", bunch))
        # the fruit's stalk: it leaves the rachis somewhere within reach (stalk length + the
        # fruit's polar radius) and may hang at a slant, so cover every attachment point
        # that could be with a fan of capsules, one every ``FAN_STEP`` along the rachis
        fan, bows = _rachis_points_within(k, k[f], rf + SUBPEDUNCLE_REACH)
        r_fan = FAN_STEP / 2 + SUBPEDUNCLE_RADIUS + fm
        if fine_stalks:
            for i, (q, bow) in enumerate(zip(fan, bows)):
                out.append(capsule_between(f"b{bunch}_{f}_sub{i}", k[f], q, r_fan + bow, "subpeduncle", bunch))
        else:  # one capsule to the fan's middle, wide enough to hold every fan capsule
            mid = np.mean(fan, axis=0)
            spread = max(float(np.linalg.norm(q - mid)) + bow for q, bow in zip(fan, bows))
            out.append(capsule_between(f"b{bunch}_{f}_sub", k[f], mid, r_fan + spread, "subpeduncle", bunch))
    return out


def stem_chain(skeletons: Sequence[BunchSkeleton], max_gap: float = 0.4, max_offset: float = 0.05) -> list[tuple[int, int]]:
    """Pairs (i, j) of bunches that share a stem, j the next one up: j's P3 lies within
    ``max_gap`` above i's S1 and ``max_offset`` sideways of it."""
    order = sorted(range(len(skeletons)), key=lambda b: float(skeletons[b].keypoints["P3"][2]))
    out = []
    for i in order:
        s1 = np.asarray(skeletons[i].keypoints["S1"], float)
        best, best_d = None, np.inf
        for j in order:
            p3 = np.asarray(skeletons[j].keypoints["P3"], float)
            dz, dxy = p3[2] - s1[2], float(np.linalg.norm(p3[:2] - s1[:2]))
            if j != i and 0 < dz < max_gap and dxy < max_offset and dz < best_d:
                best, best_d = j, dz
        if best is not None:
            out.append((i, best))
    return out


def stem_links(skeletons: Sequence[BunchSkeleton], margin: float, max_gap: float = 0.4, max_offset: float = 0.05) -> list[Primitive]:
    """Stem capsules joining bunches that share a stem (:func:`stem_chain`): from one bunch's S1
    to the P3 of the next one up. Straight extensions alone would leave a leaning, bending stem
    uncovered between bunches."""
    out = []
    for i, j in stem_chain(skeletons, max_gap, max_offset):
        r = max(skeletons[i].stem_radius, skeletons[j].stem_radius) + margin
        out.append(capsule_between(f"b{i}_stem_to_b{j}", np.asarray(skeletons[i].keypoints["S1"], float),
                                   np.asarray(skeletons[j].keypoints["P3"], float), r, "stem", -1))
    return out


def linked_extensions(skeletons: Sequence[BunchSkeleton], stem_extension: float) -> list[BunchSkeleton]:
    """``skeletons`` with the straight stem extensions between bunches on one stem ending half
    way along their link (:func:`stem_links`), which models the stem there: continued past the
    next bunch along one bunch's local lean, a bending stem's extension runs beside the real one
    (a phantom stem 2-3 cm off the next bunch's cut zone, on held-out scenes)."""
    ends = {b: list(stem_extensions(s, stem_extension)) for b, s in enumerate(skeletons)}
    changed = set()
    for i, j in stem_chain(skeletons):
        half = 0.5 * float(np.linalg.norm(np.asarray(skeletons[j].keypoints["P3"], float)
                                          - np.asarray(skeletons[i].keypoints["S1"], float)))
        if half < ends[i][0]:
            ends[i][0] = half
            changed.add(i)
        if half < ends[j][1]:
            ends[j][1] = half
            changed.add(j)
    return [replace(s, stem_extension=(ends[b][0], ends[b][1])) if b in changed else s for b, s in enumerate(skeletons)]


def inflate(p: Primitive, margin: float) -> Primitive:
    """Grow a primitive by ``margin`` (conservative for boxes/cylinders, per axis for ellipsoids)."""
    s = p.size
    if p.kind in ("sphere", "capsule"):
        return replace(p, size=(s[0] + margin, *s[1:]))
    if p.kind == "cylinder":
        return replace(p, size=(s[0] + margin, s[1] + 2 * margin))
    if p.kind == "ellipsoid":
        return replace(p, size=tuple(a + margin for a in s))
    if p.kind == "box":
        return replace(p, size=tuple(a + 2 * margin for a in s))
    raise HarvestError(f"unknown primitive kind {p.kind!r}", field="kind")


def bounding_radius(p: Primitive) -> float:
    """Radius of a sphere about the primitive's origin that contains it [m]."""
    s = p.size
    if p.kind == "sphere":
        return s[0]
    if p.kind in ("capsule", "cylinder"):
        return s[0] + s[1] / 2 if p.kind == "capsule" else float(np.hypot(s[0], s[1] / 2))
    if p.kind == "box":
        return float(np.linalg.norm(s)) / 2
    return max(s)


def coal_shape(p: Primitive) -> coal.CollisionGeometry:
    s = p.size
    shapes = {
        "sphere": lambda: coal.Sphere(s[0]),
        "capsule": lambda: coal.Capsule(s[0], s[1]),
        "cylinder": lambda: coal.Cylinder(s[0], s[1]),
        "ellipsoid": lambda: coal.Ellipsoid(s[0], s[1], s[2]),
        "box": lambda: coal.Box(s[0], s[1], s[2]),
    }
    if p.kind not in shapes:
        raise HarvestError(f"unknown primitive kind {p.kind!r} (valid: {', '.join(shapes)})", field="kind")
    return shapes[p.kind]()


def point_octree(points: np.ndarray, voxel: float, grow: int = 0) -> coal.OcTree | None:
    """Voxel octree of a point cloud: every ``voxel`` [m] grid cell holding a point, and the
    cells within ``grow`` cells of one (a whole-voxel dilation; an exact margin is the scene's:
    ``CollisionScene(octree_margin=)``)."""
    if points is None or len(points) == 0:
        return None
    keys = np.floor(points / voxel).astype(np.int64)
    if grow > 0:
        r = np.arange(-grow, grow + 1)
        offsets = np.stack(np.meshgrid(r, r, r, indexing="ij"), -1).reshape(-1, 3)
        keys = (keys[:, None, :] + offsets[None]).reshape(-1, 3)
    return coal.makeOctree((unique_keys(keys) + 0.5) * voxel, voxel)


SPARSE_NEIGHBOURS = 4
"""A cloud voxel with at most this many of its 26 neighbours occupied is a sparse return:
a support twine the depth camera resolves in a few pixels, a stem's edge, a leaf's rim."""


def sparse_voxels(points: np.ndarray, voxel: float, max_neighbours: int = SPARSE_NEIGHBOURS,
                  vertical: bool = False) -> np.ndarray:
    """(N,) True for the ``points`` whose ``voxel`` [m] cell has at most ``max_neighbours``
    occupied cells among its 26 neighbours: where the cloud sees a thin or barely resolved
    structure rather than a densely measured surface. ``vertical``: only those on a vertical
    line (a cell directly above or below is occupied) or alone (none is), as a support twine
    or a stem runs, floor to wire; a leaf's rim or a stalk seen across are not."""
    pts = np.asarray(points, float).reshape(-1, 3)
    if not len(pts):
        return np.zeros(0, bool)
    keys = np.floor(pts / voxel).astype(np.int64)
    cells, cell_of, _ = unique_voxels(keys)  # in lexicographic order
    lo = keys.min(0) - 1
    span = keys.max(0) - lo + 2  # neighbours stay on the grid: no aliasing
    codes = voxel_codes(cells, lo, span)  # sorted, as the cells are
    r = np.arange(-1, 2)
    offsets = np.stack(np.meshgrid(r, r, r, indexing="ij"), -1).reshape(-1, 3)
    offsets = offsets[np.any(offsets != 0, axis=1)]
    count = np.zeros(len(cells), int)
    stacked = np.zeros(len(cells), bool)
    for off in offsets:
        n = voxel_codes(cells + off, lo, span)
        i = np.clip(np.searchsorted(codes, n), 0, len(codes) - 1)
        hit = codes[i] == n
        count += hit
        if off[0] == 0 and off[1] == 0:
            stacked |= hit
    thin = count <= max_neighbours
    if vertical:
        thin &= stacked | (count == 0)
    return thin[cell_of]
