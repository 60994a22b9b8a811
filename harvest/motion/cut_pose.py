"""Cut pose: where on the peduncle to cut and how the cutter comes in.

The cut point lies on P3-P4 near ``cut_distance`` from the stem (P3), slid along it when
crowded and kept inside the segment. The TCP frame at the cut has x along the local peduncle
tangent (so the blades close in the plane perpendicular to it), z along the approach and y
across the open jaws. Approach directions are the cutter's rolls about the tangent (leaned
towards it by the tilts), kept inside a cone about the horizontal robot-to-plant direction (the
plant faces the robot). A candidate is rejected when a tool piece's box, swept from the pre-cut
pose to the cut, hits a fruit, a stem or another bunch's peduncle; the target's own peduncle is
what the cutter closes on and is exempt, and under the pedicel rule its thin stalks block only
the jaws. Where nothing on the grid is free (fruits touching the knee), a finer local grid about
the least-blocked poses finds the pockets between its points.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from harvest import kernels
from harvest.motion.collision_shapes import brushable
from harvest.motion.motion_config import CutPoseConfig
from harvest.motion.robot import Robot
from harvest.types import BunchSkeleton, CutPose, Primitive


def cut_point(skel: BunchSkeleton, distance: float, fraction_range: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """(point, unit tangent) on P3->P4 at ``distance`` [m] from P3 (on the stem axis),
    clamped to ``fraction_range`` of |P3P4|."""
    p3, p4 = (np.asarray(skel.keypoints[n], float) for n in ("P3", "P4"))
    seg = p4 - p3
    length = float(np.linalg.norm(seg))
    t = seg / max(length, 1e-9)
    s = np.clip(distance, fraction_range[0] * length, fraction_range[1] * length)
    return p3 + s * t, t


def tool_boxes(robot: Robot) -> np.ndarray:
    """(M, 2, 3) per-piece axis-aligned bounds (lo, hi) [m] of the tool geometry (cutter
    primitives and fingers) in the TCP frame; each piece's box contains that piece."""
    gm = robot.collision_model
    T_joint_tcp = robot.model.frames[robot.tcp_id].placement
    out = []
    for i in robot.tool_geometry_ids:
        g = gm.geometryObjects[i]
        geom = g.geometry
        geom.computeLocalAABB()
        lo, hi = np.asarray(geom.aabb_local.min_), np.asarray(geom.aabb_local.max_)
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        T = (T_joint_tcp.inverse() * g.placement).homogeneous
        c = corners @ T[:3, :3].T + T[:3, 3]
        out.append([c.min(0), c.max(0)])
    return np.array(out)


def _axis_form(p: Primitive) -> tuple[np.ndarray, np.ndarray, float, float]:
    """A capsule that contains the primitive: (centre, unit axis, half-length, radius)."""
    T, s = p.T_base_prim, p.size
    c = T[:3, 3]
    if p.kind == "sphere":
        return c, T[:3, 2], 0.0, s[0]
    if p.kind in ("capsule", "cylinder"):
        return c, T[:3, 2], s[1] / 2, (s[0] if p.kind == "capsule" else float(np.hypot(s[0], 0.0)))
    if p.kind == "ellipsoid":  # inside the capsule of radius b along the major axis a, |x| <= a - b
        order = np.argsort(s)[::-1]
        a, b = s[order[0]], s[order[1]]
        return c, T[:3, order[0]], a - b, b
    half = np.asarray(s) / 2  # box: a capsule along its longest side (boxes get a grid instead)
    order = np.argsort(half)[::-1]
    return c, T[:3, order[0]], half[order[0]], float(np.hypot(half[order[1]], half[order[2]]))


def _box_samples(p: Primitive, centre: np.ndarray, reach: float, step: float) -> tuple[np.ndarray, np.ndarray]:
    """Spheres covering the part of a box within ``reach`` of ``centre``: a grid over its two
    longest sides, radius covering a grid cell and the thickness."""
    T, half = p.T_base_prim, np.asarray(p.size) / 2
    local = T[:3, :3].T @ (centre - T[:3, 3])
    if np.linalg.norm(np.maximum(np.abs(local) - half, 0.0)) > reach:
        return np.zeros((0, 3)), np.zeros(0)
    a, b, c = np.argsort(half)[::-1]
    s = max(step, 2 * half[c])
    axes = []
    for k in (a, b):
        lo, hi = max(-half[k], local[k] - reach), min(half[k], local[k] + reach)
        n = max(1, int(np.ceil((hi - lo) / s)) + 1)
        axes.append(np.linspace(lo, hi, n))
    ga, gb = np.meshgrid(*axes, indexing="ij")
    pts = np.zeros((ga.size, 3))
    pts[:, a], pts[:, b] = ga.ravel(), gb.ravel()
    da = (axes[0][1] - axes[0][0]) / 2 if len(axes[0]) > 1 else 0.0
    db = (axes[1][1] - axes[1][0]) / 2 if len(axes[1]) > 1 else 0.0
    r = float(np.sqrt(da**2 + db**2 + half[c] ** 2))
    return pts @ T[:3, :3].T + T[:3, 3], np.full(len(pts), r)


def _obstacle_samples(
    prims: Sequence[Primitive], centre: np.ndarray, reach: float, step: float = 0.003
) -> tuple[np.ndarray, np.ndarray]:
    """Spheres (centres (N, 3), radii (N,)) covering the parts of ``prims`` within ``reach`` [m]
    of ``centre``: each primitive's containing capsule (radius r) sampled along its axis every
    max(``step``, r/2), radius grown to hypot(r, spacing/2) (<= 3 % more) so the spheres still
    cover it. All capsules at once (a scene has hundreds of stalk capsules)."""
    centres, radii = [], []
    forms = []
    for p in prims:
        if p.kind == "box":
            bc, br = _box_samples(p, centre, reach, step * 3)
            centres.append(bc)
            radii.append(br)
        else:
            forms.append(_axis_form(p))
    if forms:
        c = np.array([f[0] for f in forms])
        d = np.array([f[1] for f in forms])
        h = np.array([f[2] for f in forms], float)
        r = np.array([f[3] for f in forms], float)
        # the axis interval whose points lie within reach + r of the centre
        w = c - centre
        b = np.einsum("ij,ij->i", w, d)
        disc = b * b - (np.einsum("ij,ij->i", w, w) - (reach + r) ** 2)
        root = np.sqrt(np.clip(disc, 0.0, None))
        lo, hi = np.maximum(-h, -b - root), np.minimum(h, -b + root)
        keep = (disc >= 0) & (lo <= hi)
        c, d, r, lo, hi = c[keep], d[keep], r[keep], lo[keep], hi[keep]
        n = np.ceil((hi - lo) / np.maximum(step, r / 2)).astype(int) + 1
        k = np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n)  # index within each capsule
        g = np.repeat(np.arange(len(n)), n)
        spacing = np.where(n > 1, (hi - lo) / np.maximum(n - 1, 1), 0.0)
        z = lo[g] + k * spacing[g]
        centres.append(c[g] + z[:, None] * d[g])
        radii.append(np.hypot(r, spacing / 2)[g])
    if not centres:
        return np.zeros((0, 3)), np.zeros(0)
    c, r = np.concatenate(centres), np.concatenate(radii)
    # a sample inside one of the spheres (a fruit) adds nothing: every stalk cover starts
    # at its fruit's centre, so this drops a third of the samples of a crowded truss
    balls = [(p.T_base_prim[:3, 3], p.size[0]) for p in prims if p.kind == "sphere"]
    if balls and len(r):
        bc = np.array([b[0] for b in balls])
        br = np.array([b[1] for b in balls])
        inside = np.zeros(len(r), bool)
        for k in range(len(br)):  # few spheres, many samples
            inside |= np.linalg.norm(c - bc[k], axis=1) + r < br[k] - 1e-9  # not the sphere itself
        c, r = c[~inside], r[~inside]
    return c, r


# 9 parameters: a vectorised kernel over the candidate frames and the obstacle samples
def _penetration(P, A, X, Y, centres, radii, swept, hull, reach) -> np.ndarray:
    """(B,) how deep [m] the swept tool of candidate b (TCP axes X[b], Y[b], A[b] at the cut
    point P, one (3,) for all or (B, 3)) reaches into the covering spheres: 0 where it clears
    every one. A union-box test for all, then per piece for the touching."""
    P = np.asarray(P, float)
    p = P if P.ndim == 1 else P.mean(axis=0)
    spread = 0.0 if P.ndim == 1 else float(np.linalg.norm(P - p, axis=1).max())
    near = np.einsum("ij,ij->i", centres - p, centres - p) < (reach + spread + radii) ** 2
    c0, r = centres[near] - p, radii[near]
    B = len(A)
    if not len(r):
        return np.zeros(B)
    # every (sphere, candidate): the sphere's centre in the candidate's TCP frame against the
    # tools' union box, then piece by piece where it touches; one compiled pass (numpy's
    # (N, B) temporaries were 60 % of the search)
    D = np.zeros((B, 3)) if P.ndim == 1 else P - p  # each candidate's own cut point: its frame's origin
    f8 = np.ascontiguousarray
    return kernels.tool_penetration(f8(D, float), f8(A, float), f8(X, float), f8(Y, float), f8(c0, float), f8(r, float),
                                    f8(swept, float), f8(np.array(hull, float)))


GROUPS_ENOUGH = 3
"""Cut points searched at most once the candidate pool is full (each costs ~2 ms)."""


def _swept(boxes: np.ndarray, backoff: float) -> tuple[np.ndarray, np.ndarray]:
    """Tool piece boxes (M, 2, 3) swept back along the approach (TCP -z) by ``backoff`` to the
    pre-cut pose, together with their half turn about z (x = +-tangent are both offered); and
    the union box (2, 3) of them all."""
    swept = boxes.copy()
    swept[:, 0, 2] -= backoff
    turned = swept * np.array([-1.0, -1.0, 1.0])
    turned = np.stack([np.minimum(turned[:, 0], turned[:, 1]), np.maximum(turned[:, 0], turned[:, 1])], 1)
    swept = np.unique(np.round(np.concatenate([swept, turned]), 9), axis=0)
    return swept, np.array([swept[:, 0].min(0), swept[:, 1].max(0)])


REFINE_SIDE = 5
"""Points per axis of the local grid about each seed (offset, roll, tilt): 5^3 = 125 poses."""
REFINE_BATCH = REFINE_SIDE**3


def _refine_steps(offsets: Sequence[float], n_angles: int, tilts: np.ndarray) -> np.ndarray:
    """Local grid spacing (offset [m], roll, tilt [rad]): the coarse grid's spacing split so the
    local grid about a point reaches half way to its neighbours."""
    def gap(v: np.ndarray, default: float) -> float:
        d = np.diff(np.unique(np.round(v, 9)))
        return float(d.min()) if len(d) else default

    return np.array([gap(np.asarray(offsets, float), 0.004), 2 * np.pi / n_angles,
                     gap(tilts, np.radians(20.0))]) / (REFINE_SIDE - 1)


def _local_grid(seeds: np.ndarray, steps: np.ndarray) -> np.ndarray:
    """(len(seeds) * REFINE_SIDE^3, 3) grid points about each seed (offset, roll, tilt)."""
    k = np.arange(REFINE_SIDE) - REFINE_SIDE // 2
    g = np.stack(np.meshgrid(k, k, k, indexing="ij"), axis=-1).reshape(-1, 3) * steps
    return (seeds[:, None, :] + g[None]).reshape(-1, 3)


def _frames(skel: BunchSkeleton, grid: np.ndarray, config: CutPoseConfig, p0: np.ndarray, t: np.ndarray,
            cos_cone: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Cut points P, approaches A, TCP x axes X, costs and the in-cone mask of the grid points
    (offset, roll, tilt), built as the coarse search builds its own (the cut on the straight
    P3-P4, roll about the tangent from the robot-facing side). A vectorised twin of the coarse
    loop's per-cut-point frames, kept apart: sharing it moves their last bits (path lengths of
    the --deterministic plans)."""
    p3, p4 = (np.asarray(skel.keypoints[n], float) for n in ("P3", "P4"))
    length = float(np.linalg.norm(p4 - p3))
    lo, hi = config.cut_fraction_range
    P = p3 + np.clip(config.cut_distance + grid[:, :1], lo * length, hi * length) * t  # as cut_point
    axis = np.column_stack([P[:, 0], P[:, 1], np.zeros(len(P))])
    axis /= np.maximum(np.linalg.norm(axis, axis=1, keepdims=True), 1e-9)
    u = axis - (axis @ t)[:, None] * t
    flat = np.linalg.norm(u, axis=1) < 1e-6  # tangent along the cone axis: any perpendicular will do
    u[flat] = np.cross(t, [0.0, 0.0, 1.0])
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    w = np.cross(t, u)
    th, ph = grid[:, 1], grid[:, 2]
    A = np.cos(ph)[:, None] * (np.cos(th)[:, None] * u + np.sin(th)[:, None] * w) + np.sin(ph)[:, None] * t
    X = t - (A @ t)[:, None] * A
    X /= np.linalg.norm(X, axis=1, keepdims=True)
    cos_axis = np.einsum("ij,ij->i", A, axis)
    cost = (config.offset_weight * np.linalg.norm(P - p0, axis=1) + np.arccos(np.clip(cos_axis, -1, 1))
            + config.tilt_weight * np.abs(ph))
    return P, A, X, cost, cos_axis >= cos_cone - 1e-9


def cut_candidates(
    robot: Robot,
    skel: BunchSkeleton,
    target: int,
    prims: Sequence[Primitive],
    config: CutPoseConfig,
    brush_diameter: float = 0.0,
) -> tuple[list[CutPose], dict[str, int]]:
    """Up to ``config.max_cut_candidates`` free cut poses, best first, and counts of what was
    dropped.

    ``prims`` are the (inflated) planning obstacles in the base frame. ``approach_tilts_deg``
    lean the approach towards the tangent by these angles (0 = cutter exactly perpendicular),
    ``approach_angles`` directions around it, inside ``approach_cone_deg`` of the horizontal
    robot-to-plant axis. A candidate's cost is its angle to that axis, plus ``tilt_weight``
    times its tilt, plus ``offset_weight`` [1/m] times how far its cut point moved from
    ``cut_distance`` (the cut slides along P3-P4 by ``cut_distance_offsets`` [m] when fruits or
    the stem crowd it, within ``cut_fraction_range``).
    Cut points are taken in order of their offset cost, and all approaches at one cut point
    are checked at once (vectorised); later cut points are skipped once they cannot beat the
    candidates already found. ``brush_diameter`` > 0 applies the pedicel rule
    (:func:`harvest.motion.collision.brushable`): the target's thin fruit stalks block only the
    jaws, not the back of the tool. ``cut_separation_deg`` > 0 spreads the candidates: each
    next one is the cheapest free approach at least that far from every one taken (the rest by
    cost after), since an arm that cannot reach one approach rarely reaches its neighbour.
    When no grid pose is free, ``refine_seeds`` > 0 searches a finer local grid (slide, roll,
    lean; half way to the grid's neighbours) about that many least-blocked poses, those whose
    swept tool enters the obstacles least, for ``refine_rounds`` rounds at halving spacing
    (counts['refined']: the poses it checked).
    """
    cut_distance, fraction_range, backoff = config.cut_distance, config.cut_fraction_range, config.backoff
    distance_offsets, n_angles, tilts_deg = config.cut_distance_offsets, config.approach_angles, config.approach_tilts_deg
    max_candidates, min_separation_deg = config.max_cut_candidates, config.cut_separation_deg
    boxes = tool_boxes(robot)
    is_jaw = np.isin(np.asarray(robot.tool_geometry_ids), np.asarray(robot.jaw_geometry_ids))
    swept_all, hull = _swept(boxes, backoff)
    swept_jaw, hull_jaw = _swept(boxes[is_jaw], backoff)
    p0, tangent = cut_point(skel, cut_distance, fraction_range)  # the chord's: the same at every cut point
    # only obstacles that can reach the swept tool matter: cull by distance before sampling
    tool_reach = float(np.linalg.norm(np.maximum(np.abs(swept_all[:, 0]), np.abs(swept_all[:, 1])), axis=1).max())
    reach = tool_reach + max(np.abs(distance_offsets), default=0.0)
    blockers = [q for q in prims if not (q.bunch == target and q.part == "peduncle")]
    soft = [brushable(q, target, brush_diameter) for q in blockers]
    centres, radii = _obstacle_samples([q for q, b in zip(blockers, soft) if not b], p0, reach)
    s_centres, s_radii = _obstacle_samples([q for q, b in zip(blockers, soft) if b], p0, reach)
    counts = {"outside_cone": 0, "corridor_blocked": 0, "unchecked": 0}
    cos_cone = np.cos(np.radians(config.approach_cone_deg))
    tilts = np.radians(np.unique(np.concatenate([tilts_deg, np.negative(tilts_deg)])))
    groups = []
    seen: list[np.ndarray] = []
    for off in distance_offsets:
        p, t = cut_point(skel, cut_distance + off, fraction_range)
        if any(np.linalg.norm(p - q) < 1e-4 for q in seen):
            continue  # clamped onto a point already tried
        seen.append(p)
        axis = np.array([p[0], p[1], 0.0])  # from the robot base (the origin) towards the plant
        axis /= max(np.linalg.norm(axis), 1e-9)
        u = axis - np.dot(axis, t) * t
        if np.linalg.norm(u) < 1e-6:  # tangent along the cone axis: any perpendicular will do
            u = np.cross(t, [0.0, 0.0, 1.0])
        u /= np.linalg.norm(u)
        w = np.cross(t, u)
        th = np.linspace(-np.pi, np.pi, n_angles, endpoint=False)
        a_perp = np.cos(th)[:, None] * u + np.sin(th)[:, None] * w  # (n_angles, 3)
        a = (np.cos(tilts)[None, :, None] * a_perp[:, None] + np.sin(tilts)[None, :, None] * t).reshape(-1, 3)
        tilt = np.tile(np.abs(tilts), n_angles)
        inside = a @ axis >= cos_cone - 1e-9
        counts["outside_cone"] += 2 * int((~inside).sum())
        a, tilt = a[inside], tilt[inside]
        x = t - (a @ t)[:, None] * a
        x /= np.linalg.norm(x, axis=1, keepdims=True)
        base = config.offset_weight * float(np.linalg.norm(p - p0))
        cost = base + np.arccos(np.clip(a @ axis, -1, 1)) + config.tilt_weight * tilt
        grid = np.column_stack([np.full(len(th) * len(tilts), off), np.repeat(th, len(tilts)), np.tile(tilts, n_angles)])
        groups.append((base, p, a, x, cost, grid[inside]))
    groups.sort(key=lambda g: g[0])
    found: list[tuple[float, int, np.ndarray, np.ndarray, np.ndarray]] = []
    blocked: list[tuple[np.ndarray, np.ndarray]] = []  # (grid (k, 3): offset, roll, tilt; penetration (k,))
    need = (max_candidates + 1) // 2  # each free approach gives two poses
    pool = need * (2 if min_separation_deg > 0 else 1)  # free approaches to choose the spread ones from
    for gi, (base, p, a, x, cost, grid) in enumerate(groups):
        # enough spread approaches in hand: stop once later cut points cannot beat the best
        # ``need``, or after GROUPS_ENOUGH cut points (the budget: nearer cut points rank first)
        if len(found) >= pool and (base >= found[need - 1][0] or gi >= GROUPS_ENOUGH):
            counts["unchecked"] += 2 * sum(len(g[2]) for g in groups[gi:])
            break
        if not len(a):
            continue
        y = np.cross(a, x)
        pen = _penetration(p, a, x, y, centres, radii, swept_all, hull, tool_reach)
        if len(s_radii) and (pen <= 0).any():
            pen = np.maximum(pen, _penetration(p, a, x, y, s_centres, s_radii, swept_jaw, hull_jaw, tool_reach))
        free = pen <= 0
        counts["corridor_blocked"] += 2 * int((~free).sum())
        blocked.append((grid, pen))
        for k in np.flatnonzero(free):
            found.append((float(cost[k]), len(found), p, a[k], np.column_stack([x[k], y[k], a[k]])))
        found.sort(key=lambda f: f[:2])
    if not found and config.refine_seeds > 0 and blocked:
        # nothing free on the grid: crowded trusses leave narrow pockets between its points,
        # so search finer about the least-blocked poses (ranked by the same cost once free)
        steps = _refine_steps(distance_offsets, n_angles, tilts)
        extra = 2.0 * float(np.sum(steps[0] * 2.0 ** -np.arange(config.refine_rounds)))
        obstacles = (_obstacle_samples([q for q, b in zip(blockers, soft) if not b], p0, reach + extra),
                     _obstacle_samples([q for q, b in zip(blockers, soft) if b], p0, reach + extra))
        grid = np.concatenate([g for g, _ in blocked])
        pen = np.concatenate([q for _, q in blocked])
        seeds = grid[np.argsort(pen, kind="stable")[: config.refine_seeds]]
        for rnd in range(config.refine_rounds):
            local = _local_grid(seeds, steps / 2.0**rnd)
            P, A, X, cost, inside = _frames(skel, local, config, p0, tangent, cos_cone)
            local, P, A, X, cost = local[inside], P[inside], A[inside], X[inside], cost[inside]
            counts["refined"] = counts.get("refined", 0) + 2 * len(local)
            if not len(local):
                break
            Y = np.cross(A, X)
            pen = np.zeros(len(local))
            for i in range(0, len(local), REFINE_BATCH):  # near one seed each: a tight obstacle cull
                sl = slice(i, i + REFINE_BATCH)
                pen[sl] = _penetration(P[sl], A[sl], X[sl], Y[sl], *obstacles[0], swept_all, hull, tool_reach)
                if len(obstacles[1][1]):
                    pen[sl] = np.maximum(pen[sl], _penetration(P[sl], A[sl], X[sl], Y[sl], *obstacles[1], swept_jaw,
                                                               hull_jaw, tool_reach))
            for k in np.flatnonzero(pen <= 0):
                found.append((float(cost[k]), len(found), P[k], A[k], np.column_stack([X[k], Y[k], A[k]])))
            if found:
                found.sort(key=lambda f: f[:2])
                break
            seeds = local[np.argsort(pen, kind="stable")[: config.refine_seeds]]
    if min_separation_deg > 0:
        cos_sep = np.cos(np.radians(min_separation_deg))
        spread: list[int] = []
        for i, f in enumerate(found):
            if len(spread) < need and all(float(f[3] @ found[j][3]) < cos_sep for j in spread):
                spread.append(i)
        taken = set(spread)
        found = [found[i] for i in spread] + [f for i, f in enumerate(found) if i not in taken]
    out: list[CutPose] = []
    for _, _, p, a, R in found[: (max_candidates + 1) // 2]:  # two poses each; the rest are never returned
        # the tool is symmetric under a half turn about the approach (checked as a union above):
        # x = +-tangent share the corridor, and both go to IK (different wrist configurations)
        for sign in (1.0, -1.0):
            T = np.eye(4)
            T[:3, :3], T[:3, 3] = R * np.array([sign, sign, 1.0]), p
            Tp = T.copy()
            Tp[:3, 3] = p - backoff * a
            out.append(CutPose(point=p.copy(), T_base_tcp=T, T_base_precut=Tp, approach=a.copy()))
    return out[:max_candidates], counts
