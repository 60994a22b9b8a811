"""The frame's depth as obstacle evidence: hygiene, self-filter, what the skeletons explain, stems.

``cloud_points`` (in ``pick.pipeline``) turns depth into base-frame obstacle points:
  1. the sensor's valid range (``cloud_min_range`` .. ``cloud_max_range``): nearer depth is
     junk (below the stereo minimum), farther is background;
  2. speckle removal: a voxel is kept only when its 3x3x3 neighbourhood holds at least
     ``cloud_min_support`` depth samples (flying pixels at depth edges and isolated speckle
     are sparse; a thin stem seen at 0.5 m gives dozens);
  3. the robot self-filter: points inside the robot's collision body at q_start, grown by
     ``self_filter_pad``, are the robot itself (MoveIt's occupancy-map self-filter);
  4. points explained by the modelled geometry are dropped: within a fruit's radius or the
     peduncle's radius plus ``k * sigma3d`` (the detection's own uncertainty), never points
     on the stem (they are the evidence ``fit_stems`` follows, and obstacles either way).

``fit_stems`` follows each detected bunch's stem through the cloud, slab by slab up and down
from the junction S2, from the floor to the wire: a leaning or bending stem is modelled where
it is seen, interpolated across gaps, and its capsules widen with the distance from the
evidence where it is not seen.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from harvest.geometry import (
    LEAF_FLATNESS,
    capsule_between,
    flat_sheet,
    line_like,
    segment_distance,
    shape_eigenvalues,
    unique_voxels,
    voxel_codes,
    voxel_downsample,
)
from harvest.types import FRUIT_NAMES, BunchSkeleton, Frame, Primitive

_NEIGHBOURS = np.stack(np.meshgrid(*[np.arange(-1, 2)] * 3, indexing="ij"), -1).reshape(-1, 3)


def _support(keys: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Samples in each voxel's 3x3x3 neighbourhood (keys (M, 3) unique, counts (M,))."""
    lo = keys.min(0) - 1  # the grid holds every neighbour, so no neighbour code aliases
    span = keys.max(0) - lo + 2
    c = voxel_codes(keys, lo, span)
    order = np.argsort(c)
    cs = c[order]
    total = np.zeros(len(keys), np.int64)
    for off in _NEIGHBOURS:
        q = voxel_codes(keys + off, lo, span)
        j = np.clip(np.searchsorted(cs, q), 0, len(cs) - 1)
        hit = cs[j] == q
        total[hit] += counts[order[j[hit]]]
    return total


def depth_points(frame: Frame, voxel: float, min_range: float, max_range: float, min_support: int) -> np.ndarray:
    """Base-frame points (one per ``voxel`` [m]) of the frame's depth within [min_range,
    max_range] [m] whose voxel neighbourhood holds at least ``min_support`` samples (and its
    own voxel two)."""
    d = np.nan_to_num(frame.depth, nan=0.0, posinf=0.0, neginf=0.0)
    # every 2nd pixel of a 640 px or wider image: at 0.5 m that is a 1.6 mm grid, far finer
    # than the voxel; every pixel of smaller ones, so the speckle support means the same
    step = 2 if frame.camera.width >= 600 else 1
    d = d[::step, ::step]
    v, u = np.nonzero((d >= max(min_range, 1e-6)) & (d <= max_range))
    if len(u) == 0:
        return np.zeros((0, 3))
    p_cam = frame.camera.deproject(np.stack([step * u + 0.5, step * v + 0.5], -1), d[v, u])
    pts = p_cam @ frame.T_base_camera[:3, :3].T + frame.T_base_camera[:3, 3]
    if min_support > 1:
        keys = np.floor(pts / voxel).astype(np.int64)
        uk, inverse, counts = unique_voxels(keys)
        # a lone sample beside a real surface borrows that surface's support: it also needs a
        # second sample in its own voxel
        keep = (_support(uk, counts) >= min_support) & (counts >= min(2, min_support))
        pts = pts[keep[inverse]]
    return voxel_downsample(pts, voxel)


def explained(points: np.ndarray, skeletons: Sequence[BunchSkeleton], sigmas: Sequence[dict[str, float]],
              k: float, floor: float, cap: float = np.inf) -> np.ndarray:
    """(N,) mask of the points (N, 3) the fruits and peduncles model: within a fruit's radius,
    or the peduncle radius (P3-P4-P5), plus ``floor`` + min(``k`` * the keypoints' 1-sigma,
    ``cap``) [m].
    Points near a stem axis S1-S2 (within stem radius + ``floor``) are never explained away."""
    pts = np.asarray(points, float).reshape(-1, 3)
    out = np.zeros(len(pts), bool)
    for sk, sg in zip(skeletons, sigmas):
        kp = sk.keypoints
        for f in FRUIT_NAMES:
            if f in kp:
                r = sk.fruit_radius.get(f, 0.025) + floor + min(k * sg.get(f, 0.0), cap)
                out |= np.linalg.norm(pts - kp[f], axis=1) <= r
        for a, b in (("P3", "P4"), ("P4", "P5")):
            if a in kp and b in kp:
                r = sk.peduncle_radius + floor + min(k * max(sg.get(a, 0.0), sg.get(b, 0.0)), cap)
                out |= segment_distance(pts, kp[a], kp[b]) <= r
    for sk in skeletons:
        kp = sk.keypoints
        if "S1" in kp and "S2" in kp:
            out &= segment_distance(pts, kp["S1"], kp["S2"]) > sk.stem_radius + floor
    return out


# 8 parameters: a numerical kernel: the cloud, the seed and the tracking tolerances
def _track(pts: np.ndarray, start: np.ndarray, slope: np.ndarray, z_end: float, slab: float, search: float,
           min_points: int, pinned) -> tuple[list[np.ndarray], list[bool]]:
    """Stem centres from ``start`` towards height ``z_end``, one per slab, and which were seen
    in the cloud; ``pinned(z)`` gives (point, slope) where a skeleton fixes the stem, else None."""
    sign = 1.0 if z_end > start[2] else -1.0
    c, slope = start.copy(), slope.copy()
    centres, seen = [c.copy()], [False]
    while sign * (z_end - c[2]) > 1e-9:
        dz = sign * min(slab, abs(z_end - c[2]))
        pred = c + slope * dz
        sel = (np.abs(pts[:, 2] - pred[2]) <= slab / 2) & (np.linalg.norm(pts[:, :2] - pred[:2], axis=1) <= search)
        pin = pinned(pred[2])
        if sel.sum() >= min_points:
            xy = np.median(pts[sel, :2], axis=0)
            new = np.array([xy[0], xy[1], pred[2]])
            slope = 0.5 * slope + 0.5 * (new - c) / dz  # follows lean and bend, smoothed
            slope[2] = 1.0
            c = new
            seen.append(True)
        elif pin is not None:
            c, slope = pin
            seen.append(False)
        else:
            c = pred
            seen.append(False)
        centres.append(c.copy())
    return centres, seen


# 12 parameters: the cloud, the detections, each stem-following tolerance from PipelineConfig, known free space
def fit_stems(points: np.ndarray, skeletons: Sequence[BunchSkeleton], z_range: tuple[float, float], *,
              slab: float = 0.05, search: float = 0.04, growth: float = 0.05, max_growth: float = 0.02,
              min_points: int = 2, tolerance: float = 0.004, near: float = 0.03,
              merge_tol: float = 0.002, free: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None) -> list[Primitive]:
    """Stem capsules (base frame, uninflated, part 'stem') of the skeletons with S1 and S2,
    one chain per stem (a bunch shares one when it and the chain's bunch nearest in height lie
    within ``search`` [m] of each other's stem line), followed through ``points`` slab by slab (``slab`` [m] high) from the lowest
    S2 up and down to ``z_range`` (floor, wire) [m]. In each slab the stem is the median of
    the points within ``search`` of where it was heading (radius + ``tolerance`` [m]: the
    median of one side's surface points, a bow between slab centres); within a bunch's S2-S1
    span (and ``near`` [m] beyond it) on its S2-S1 line, the skeleton's own stem; across a gap it is interpolated,
    beyond the evidence extrapolated, its radius growing by ``growth`` [m per m] of distance
    from the evidence (at most ``max_growth`` [m]). ``free(centres, radius)`` marks the
    (n, 3) centres where a stem of those (n,) radii would run through space known to be empty (the
    robot's body where it stands): an extrapolation ends before the first such centre, since a
    stem that far along a guessed lean would have met the robot (on held-out frames a
    mis-leaning detection's stem, extrapolated to the floor, ran through the robot's base)."""
    pts = np.asarray(points, float).reshape(-1, 3)
    out: list[Primitive] = []
    stems: list[list[tuple[np.ndarray, np.ndarray, float, float]]] = []  # per stem: (S2, slope per m of z, radius, S1 z)
    for sk in skeletons:
        kp = sk.keypoints
        if "S1" not in kp or "S2" not in kp:
            continue
        s1, s2 = np.asarray(kp["S1"], float), np.asarray(kp["S2"], float)
        if s1[2] - s2[2] <= 1e-6:
            continue
        up = (s1 - s2) / (s1[2] - s2[2])
        # the same stem when the chain's member nearest in height and this bunch lie on each
        # other's stem line, either way round (a leaning, bending stem drifts off its lowest
        # member's line within a few bunches, and a 9 cm S2-S1 span gives a direction that
        # is only roughly right 15 cm away)
        for st in stems:
            o2, oup, _, _ = min(st, key=lambda m: abs(float(m[0][2] - s2[2])))
            if min(np.linalg.norm(o2 + oup * (s2[2] - o2[2]) - s2), np.linalg.norm(s2 + up * (o2[2] - s2[2]) - o2)) < search:
                st.append((s2, up, sk.stem_radius, float(s1[2])))
                break
        else:
            stems.append([(s2, up, sk.stem_radius, float(s1[2]))])
    for si, st in enumerate(stems):
        st.sort(key=lambda m: float(m[0][2]))
        spans = [(s2[2] - near, z1 + near, s2, up) for s2, up, _, z1 in st]

        def pinned(z: float, spans=spans):
            for lo, hi, s2, up in spans:
                if lo - 1e-9 <= z <= hi + 1e-9:
                    return s2 + (z - s2[2]) * up, up.copy()
            return None

        s2, up, radius, _ = st[0]
        radius = max(m[2] for m in st)
        c_up, e_up = _track(pts, s2, up, z_range[1], slab, search, min_points, pinned)
        c_dn, e_dn = _track(pts, s2, up, z_range[0], slab, search, min_points, pinned)
        cs = np.array(c_dn[::-1] + c_up[1:])
        cloud_ev = np.array(e_dn[::-1] + e_up[1:])
        span = np.array([pinned(float(z)) is not None for z in cs[:, 2]])
        for k in np.flatnonzero(span):  # the bunch's keypoints beat the cloud's surface median there
            cs[k] = pinned(float(cs[k, 2]))[0]
        cloud_ev &= ~span
        ev = cloud_ev | span
        gr = np.where(cloud_ev, tolerance, 0.0)
        idx = np.flatnonzero(ev)
        for a, b in zip(idx, idx[1:]):
            if b - a > 1:  # a gap between evidence: interpolate; allow a bow growing to its middle
                w = np.linspace(0.0, 1.0, b - a + 1)[1:-1, None]
                cs[a + 1 : b] = (1 - w) * cs[a] + w * cs[b]
                gr[a + 1 : b] = tolerance + np.minimum(np.minimum(w, 1 - w)[:, 0] * abs(cs[b, 2] - cs[a, 2]) * growth, max_growth)
        for j in range(len(cs)):  # beyond the evidence at either end: extrapolated, widening
            if j < idx[0] or j > idx[-1]:
                gr[j] = tolerance + min(abs(cs[j, 2] - cs[idx[0] if j < idx[0] else idx[-1], 2]) * growth, max_growth)
        guess = np.r_[np.arange(idx[0]), np.arange(idx[-1] + 1, len(cs))]  # beyond the evidence
        if free is not None and len(guess):  # an extrapolation stops where it would run through known free space
            hit = guess[free(cs[guess], radius + gr[guess])]  # the guess with its widening
            lo = int(hit[hit < idx[0]].max(initial=-1)) + 1
            hi = int(hit[hit > idx[-1]].min(initial=len(cs)))
            cs, gr = cs[lo:hi], gr[lo:hi]
        # greedy merge: one capsule over consecutive slabs while their centres stay within
        # ``merge_tol`` [m] of its axis and their radii agree; the radius grows by that deviation
        i, n = 0, 0
        while i < len(cs) - 1:
            j = i + 1
            while j + 1 < len(cs):
                dev = segment_distance(cs[i + 1 : j + 1], cs[i], cs[j + 1]).max()
                if dev > merge_tol or abs(gr[j + 1] - gr[i]) > 5e-4:  # same radius only
                    break
                j += 1
            dev = segment_distance(cs[i : j + 1], cs[i], cs[j]).max() if j > i + 1 else 0.0
            r = radius + float(gr[i : j + 1].max()) + dev
            out.append(capsule_between(f"stem{si}_fit{n}", cs[i], cs[j], r, "stem", -1))
            i, n = j, n + 1
    return out


def thin_verticals(points: np.ndarray, centres: Sequence[np.ndarray], reach: float, voxel: float,
                   stems: Sequence[tuple[np.ndarray, np.ndarray, float]] = ()) -> list[Primitive]:
    """Capsules (part 'wire', uninflated) on the cloud points within ``reach`` [m] of any of
    ``centres`` that continue vertically both ways (another point within ``voxel`` [m]
    sideways, 0.5-2.5 voxels above, and one below): support twine, stems and wires next to a
    cut, kept as obstacles where the motion stage clears loose points around the cut. Points
    within ``stems`` (segment a, b and radius [m]: the modelled stems) are the stem's own."""
    pts = np.asarray(points, float).reshape(-1, 3)
    out: list[Primitive] = []
    if not len(pts) or not len(centres):
        return out
    d = np.min(np.stack([np.linalg.norm(pts - c, axis=1) for c in centres]), axis=0)
    cand = d <= reach
    for a, b, r in stems:
        cand &= segment_distance(pts, a, b) > r
    for k in np.flatnonzero(cand):
        p = pts[k]
        side = np.linalg.norm(pts[:, :2] - p[:2], axis=1) <= voxel
        dz = pts[:, 2] - p[2]
        above = side & (dz > 0.5 * voxel) & (dz < 2.5 * voxel)
        below = side & (dz < -0.5 * voxel) & (dz > -2.5 * voxel)
        if above.any() and below.any():
            a = pts[below][np.argmax(dz[below])]
            b = pts[above][np.argmin(dz[above])]
            out.append(capsule_between(f"vertical{k}_lo", a, p, voxel / 2, "wire", -1))
            out.append(capsule_between(f"vertical{k}_hi", p, b, voxel / 2, "wire", -1))
    return out



def linear_mask(points: np.ndarray, radius: float = 0.05, min_neighbours: int = 5, linearity: float = 0.8) -> np.ndarray:
    """(N,) True for cloud points that lie on something line-like: the points within
    ``radius`` [m] (at least ``min_neighbours``) spread along one direction, (l1 - l2) / l1 >=
    ``linearity`` for the eigenvalues l1 >= l2 of their covariance. Stems, twine and wires are
    line-like at this scale; leaves, fruits and clutter are not. Too few neighbours: True
    (unknown stays hard)."""
    ev = shape_eigenvalues(np.asarray(points, float).reshape(-1, 3), radius, min_neighbours)
    return np.isnan(ev[:, 0]) | line_like(ev, linearity)


def leaf_mask(points: np.ndarray, radius: float = 0.05, min_neighbours: int = 5, linearity: float = 0.8,
              flatness: float = LEAF_FLATNESS) -> np.ndarray:
    """(N,) True for cloud points that may be pushed aside like a leaf: neither line-like
    (stems, twine, wires: :func:`linear_mask`) nor curved (fruits, which are rigid whether or
    not perception found them), but a flat sheet, l3 / l2 < ``flatness``. Too few neighbours:
    False (unknown stays hard)."""
    ev = shape_eigenvalues(np.asarray(points, float).reshape(-1, 3), radius, min_neighbours)
    return ~np.isnan(ev[:, 0]) & ~line_like(ev, linearity) & flat_sheet(ev, flatness)
