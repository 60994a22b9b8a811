"""Certificates that configurations are collision-free, so that only the rest get coal's exact
check (``CollisionScene.collides`` and ``first_collision``).

A dense validation checks hundreds of configurations 0.01 rad apart and an OMPL search
thousands, and one exact check (FK, the robot tree's refit, tree against tree, the cloud's
octrees) costs 30-90 us. Most of them are centimetres from every obstacle. Here the robot is
boxes and the scene an occupancy grid, both conservative, so a configuration they call free is
free under every collision mode; one they cannot call free is checked exactly. The answers are
the exact check's, bit for bit. One compiled kernel (``harvest.kernels.certify``) does it all.

- **Robot** (:class:`RobotBoxes`, once per robot): each collision geometry cut along its
  principal axis into slabs at most ``SLAB`` long; each slab's box, in its joint's frame, holds
  the geometry's part within the slab (the vertices there and the hull edges' crossings of the
  slab's planes span it). Posed, a box's world AABB is its centre +- |R A| 1.
- **Scene** (:class:`OccupancyGrid`, once per scene): every obstacle's world AABB (primitives,
  long ones in pieces; the octrees' cells one by one, the margin-keeping cloud's grown by its
  margin) marks the cells of a ``CELL`` grid it touches; a summed-volume table answers "is this
  box of cells empty" in eight lookups. The floor is a plane test.
- **Self-collision**: each geometry is also one capsule along its principal axis (the
  vertices' span along it, their farthest distance from it); an SRDF pair is certified apart
  when its capsules are, or else when no box of one meets a box of the other (separating axes).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import coal
import numpy as np

from harvest import kernels
from harvest.motion.batch_ik import SerialChain
from harvest.types import Primitive

SLAB = 0.03
"""[m] longest slab along a geometry's principal axis (6 cm certified 2 % of one trajectory
that stays a few cm from a cloud, 3 cm 50 %)."""
CELL = 0.02
"""[m] occupancy grid cell (1 cm certifies a few per cent more configurations and costs 8x the
cells to build)."""
PAD = 1e-4
"""[m] every box grows by this much: coal reports contact within its solvers' tolerance."""


def _geometry_points(geom: coal.CollisionGeometry) -> np.ndarray:
    """Points whose convex hull contains the shape, in its own frame."""
    if isinstance(geom, coal.Convex):
        return np.asarray(geom.points(), float)
    if isinstance(geom, coal.Box):
        h = np.asarray(geom.halfSide, float)
    elif isinstance(geom, coal.Sphere):
        h = np.full(3, geom.radius)
    elif isinstance(geom, coal.Capsule):
        h = np.array([geom.radius, geom.radius, geom.halfLength + geom.radius])
    elif isinstance(geom, coal.Cylinder):
        h = np.array([geom.radius, geom.radius, geom.halfLength])
    else:
        geom.computeLocalAABB()
        lo, hi = np.asarray(geom.aabb_local.min_), np.asarray(geom.aabb_local.max_)
        return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    return np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float) * h


def _geometry_edges(geom: coal.CollisionGeometry, n: int, triangles: np.ndarray | None = None) -> np.ndarray:
    """(E, 2) index pairs of ``_geometry_points`` that include every edge of their convex hull:
    a convex mesh's triangle edges (``triangles`` (T, 3) where known: reading them from coal
    costs ~1.5 ms a mesh), else all pairs."""
    if triangles is None and isinstance(geom, coal.Convex) and geom.num_polygons:
        triangles = np.array([[t[0], t[1], t[2]] for t in (geom.polygons(i) for i in range(geom.num_polygons))])
    if triangles is not None:
        e = np.sort(np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]]), axis=1)
        code = np.unique(e[:, 0] * n + e[:, 1])  # each edge once (two triangles share it)
        return np.stack([code // n, code % n], axis=1)
    return np.stack(np.triu_indices(n, 1), axis=1)


def slab_boxes(points: np.ndarray, edges: np.ndarray, slab: float = SLAB) -> list[tuple[np.ndarray, np.ndarray]]:
    """Boxes covering the convex hull of ``points`` (M, 3), slab by slab along its principal
    axis: [(centre (3,), half axes (3, 3): the box's axes as columns, scaled by its half
    extents)], in the points' frame. ``edges`` (E, 2) must include the hull's edges: a slab's
    part of the hull is spanned by the vertices in it and the edges' crossings of its planes."""
    c0 = points.mean(0)
    _, _, vt = np.linalg.svd(points - c0)
    R = vt.T
    p = (points - c0) @ R
    lo, hi = p.min(0), p.max(0)
    n = max(1, int(np.ceil((hi[0] - lo[0]) / slab)))
    cuts = np.linspace(lo[0], hi[0], n + 1)
    # every (edge, plane) crossing, as a point of both slabs beside the plane
    a, b = p[edges[:, 0]], p[edges[:, 1]]
    ei, ki = np.nonzero((a[:, None, 0] - cuts) * (b[:, None, 0] - cuts) <= 0)
    den = b[ei, 0] - a[ei, 0]
    t = np.divide(cuts[ki] - a[ei, 0], den, out=np.zeros(len(den)), where=np.abs(den) > 1e-12)
    cross = a[ei] + t[:, None] * (b[ei] - a[ei])
    # and every vertex, in each slab that holds it (both, on a plane)
    vi, si = np.nonzero((p[:, None, 0] >= cuts[:-1]) & (p[:, None, 0] <= cuts[1:]))
    q = np.concatenate([cross, cross, p[vi]])
    slab_of = np.concatenate([ki - 1, ki, si])
    keep = (slab_of >= 0) & (slab_of < n)
    q, slab_of = q[keep], slab_of[keep]
    qlo, qhi = np.full((n, 3), np.inf), np.full((n, 3), -np.inf)
    np.minimum.at(qlo, slab_of, q)
    np.maximum.at(qhi, slab_of, q)
    qlo[:, 0], qhi[:, 0] = cuts[:-1], cuts[1:]
    centres = c0 + ((qlo + qhi) / 2) @ R.T
    return [(c, R * ((h - l) / 2 + PAD)) for c, l, h in zip(centres, qlo, qhi)]


def principal_capsule(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """(a, b, radius): a capsule containing the convex hull of ``points`` (M, 3), its segment
    a-b along their principal axis."""
    c0 = points.mean(0)
    u = np.linalg.svd(points - c0)[2][0]
    t = (points - c0) @ u
    radius = float(np.linalg.norm(points - c0 - t[:, None] * u, axis=1).max())
    return c0 + t.min() * u, c0 + t.max() * u, radius


@dataclass(frozen=True)
class RobotBoxes:
    """The robot's collision geometries (G) as boxes (K: the scene test, and the self-collision
    test's second level) and one capsule each (its first level), all in their joints' frames. Box k belongs to geometry g for ``first_box[g] <= k < first_box[g + 1]``."""

    joint: np.ndarray
    """(K,) the box's joint (0: the base, which never moves)."""
    centre: np.ndarray
    """(K, 3) [m] box centres in the joint frame."""
    half_axes: np.ndarray
    """(K, 3, 3) [m] box axes as columns, scaled by the half extents, in the joint frame."""
    first_box: np.ndarray
    """(G + 1,) the boxes of each geometry."""
    capsule_joint: np.ndarray
    """(G,) each geometry's joint."""
    capsules: np.ndarray
    """(G, 7) [m] a capsule holding each geometry: segment end a (3), end b (3), radius."""
    reach: float
    """[m] no point of the robot is farther than this from the base origin, in any configuration."""


def robot_boxes(geometry_model, chain: SerialChain, triangles: Mapping[int, np.ndarray] | None = None,
                slab: float = SLAB) -> RobotBoxes:
    """Boxes and capsules of every geometry of ``geometry_model`` (Pinocchio), for ``chain``'s
    joints; ``triangles``: geometry index -> its convex mesh's triangles, where known."""
    triangles = triangles or {}
    joint, centre, axes, first, cjoint, caps, reach = [], [], [], [0], [], [], 0.0
    to_joint = np.concatenate([[0.0], np.cumsum(np.linalg.norm(chain.M[:, :3, 3], axis=1))])
    for i, g in enumerate(geometry_model.geometryObjects):
        T = g.placement.homogeneous
        local = _geometry_points(g.geometry)
        pts = local @ T[:3, :3].T + T[:3, 3]
        sweep = float(g.geometry.getSweptSphereRadius())
        a, b, r = principal_capsule(pts)
        cjoint.append(g.parentJoint)
        caps.append(np.concatenate([a, b, [r + sweep + PAD]]))
        reach = max(reach, to_joint[g.parentJoint] + float(np.linalg.norm(pts, axis=1).max()) + sweep)
        for c, A in slab_boxes(pts, _geometry_edges(g.geometry, len(local), triangles.get(i)), slab):
            joint.append(g.parentJoint)
            centre.append(c)
            axes.append(A + _swept(A, sweep))
        first.append(len(joint))
    return RobotBoxes(np.array(joint, np.int64), np.array(centre), np.array(axes), np.array(first, np.int64),
                      np.array(cjoint, np.int64), np.array(caps), reach + PAD)


def _swept(A: np.ndarray, sweep: float) -> np.ndarray:
    """Half axes grown by a swept-sphere radius ``sweep`` along each of their directions."""
    if sweep <= 0:
        return np.zeros_like(A)
    return A / np.maximum(np.linalg.norm(A, axis=0), 1e-12) * sweep


@dataclass(frozen=True)
class OccupancyGrid:
    """Cells of ``cell`` [m] from ``origin`` that an obstacle touches, as a summed-volume table."""

    origin: np.ndarray
    """(3,) [m] the grid's lower corner in the base frame."""
    cell: float
    table: np.ndarray
    """(nx + 1, ny + 1, nz + 1) int32 summed-volume table (:func:`harvest.kernels.occupancy_table`)."""
    floor_z: float | None
    """[m] the floor's top (a plane test, not cells); None: no floor."""


PIECE = 0.04
"""[m] capsules and cylinders are cut into pieces this long, each with its own AABB (a long
leaning stem's one AABB would hide the space beside it)."""


def primitive_boxes(prims: Sequence[Primitive]) -> tuple[np.ndarray, np.ndarray]:
    """Base-frame AABBs (lo, hi), each (M, 3), that contain ``prims``."""
    if not prims:
        return np.zeros((0, 3)), np.zeros((0, 3))
    T = np.array([p.T_base_prim for p in prims], float)
    size = np.array([(tuple(p.size) + (0.0, 0.0))[:3] for p in prims], float)
    kind = np.array([p.kind for p in prims])
    R, c = T[:, :3, :3], T[:, :3, 3]
    h = np.abs(R) @ (size / 2)[:, :, None]  # boxes
    h = h[:, :, 0]
    sphere, ell = kind == "sphere", kind == "ellipsoid"
    h[sphere] = size[sphere, :1]
    h[ell] = np.sqrt(((R[ell] * size[ell, None, :]) ** 2).sum(2))
    rod = np.flatnonzero((kind == "capsule") | (kind == "cylinder"))
    solid = np.flatnonzero(~np.isin(kind, ("capsule", "cylinder")))
    n = np.maximum(1, np.ceil(size[rod, 1] / PIECE)).astype(int)
    m = np.repeat(np.arange(len(rod)), n)  # piece -> rod
    i = np.arange(len(m)) - np.repeat(np.cumsum(n) - n, n)  # piece number within its rod
    k, L = rod[m], size[rod[m], 1]
    z0, z1 = L * (i / n[m] - 0.5), L * ((i + 1) / n[m] - 0.5)
    e0, e1 = c[k] + z0[:, None] * R[k, :, 2], c[k] + z1[:, None] * R[k, :, 2]
    r = size[k, :1]
    lo = np.concatenate([c[solid] - h[solid], np.minimum(e0, e1) - r])
    hi = np.concatenate([c[solid] + h[solid], np.maximum(e0, e1) + r])
    return lo, hi


def octree_boxes(tree: coal.OcTree, margin: float) -> tuple[np.ndarray, np.ndarray]:
    """AABBs (lo, hi) of an octree's occupied cells (in its own frame), grown by ``margin`` [m]."""
    b = np.asarray(tree.toBoxes(), float).reshape(-1, 6)
    h = b[:, 3:4] / 2 + margin
    return b[:, :3] - h, b[:, :3] + h


def occupancy_grid(lo: np.ndarray, hi: np.ndarray, reach: float, floor_z: float | None,
                   cell: float = CELL) -> OccupancyGrid:
    """The grid of obstacle AABBs (lo, hi) within ``reach`` [m] of the base (nothing beyond it
    can touch the robot); every box grows by ``PAD``."""
    lo, hi = lo - PAD, hi + PAD
    box_lo, box_hi = np.full(3, -reach), np.full(3, reach)
    keep = np.all(hi >= box_lo, 1) & np.all(lo <= box_hi, 1)
    lo, hi = np.maximum(lo[keep], box_lo), np.minimum(hi[keep], box_hi)
    if not len(lo):
        return OccupancyGrid(np.zeros(3), cell, np.zeros((1, 1, 1), np.int32), floor_z)
    origin = lo.min(0)
    dims = np.floor((hi.max(0) - origin) / cell).astype(np.int64) + 1
    a = np.floor((lo - origin) / cell).astype(np.int64)
    b = np.floor((hi - origin) / cell).astype(np.int64)
    return OccupancyGrid(origin, cell, kernels.occupancy_table(a, b, dims), floor_z)


def certify(boxes: RobotBoxes, chain: SerialChain, grid: OccupancyGrid, pairs: np.ndarray, qs: np.ndarray) -> np.ndarray:
    """(N, 2) bools for configurations ``qs`` (N, n): the robot is certified clear of every
    obstacle of ``grid`` and, where it is, of self-collision over the geometry ``pairs``
    (2, P) (its capsules apart, or its boxes pair by pair; False where not tested). A False is
    no certificate, not a collision."""
    floor = -np.inf if grid.floor_z is None else grid.floor_z + PAD
    return kernels.certify(np.ascontiguousarray(qs, float).reshape(-1, chain.M.shape[0]), chain.M,
                           np.asarray(chain.axes, np.int64), boxes.joint, boxes.centre, boxes.half_axes, grid.table,
                           grid.origin, grid.cell, floor, boxes.capsule_joint, boxes.capsules, boxes.first_box,
                           pairs[0], pairs[1])
