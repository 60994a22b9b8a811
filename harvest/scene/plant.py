"""Procedural greenhouse tomato plants with exact geometry and 11-keypoint ground truth.

Everything is in the robot base frame: z up, the robot at the origin, the plant row along y at
x = ``row_x`` (0.55-0.75 m) in front of it. The target plant (plant 0) stands near y = 0 with 1-4
bunches whose junctions P3 are at z = 0.2-0.7 m; neighbours (plants 1, 2, ...) stand in the same
row and have labelled bunches too; the row behind (plant >= 100) and the greenhouse are
unlabelled clutter.

Keypoints (TPMv2 convention): S2 on the stem axis at the junction, where the peduncle axis meets
it ("the end point of the stem"); S1 on the stem axis 7-11 cm (a labeller's choice, drawn per
bunch) above S2; P3 on the peduncle axis where it leaves the stem surface; P4 the knee; P5 the
end of the fruit-bearing rachis; OA..OF the centres of the six fruits nearest the stem, ordered
along the rachis outwards (a bunch has 2-8 fruits; those past the sixth carry no keypoint).
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass, field

import numpy as np

from harvest.scene import plant_parts as pp
from harvest.scene.plant_config import PlantConfig, load_plant_config
from harvest.scene.raycast import KIND_CODES, PrimitiveArrays
from harvest.types import FRUIT_NAMES, BunchSkeleton, SceneGeometry

__all__ = ["POSE_CLASSES", "BunchTruth", "Plant", "PlantConfig", "generate_plant", "load_plant_config", "pose_class"]

POSE_CLASSES: tuple[str, ...] = ("back", "back-left", "left", "front-left", "front", "front-right", "right", "back-right")
"""Bunch pose as seen by a camera looking along +x: the direction the bunch hangs from the stem
(+x away from the camera = 'back', +y = image left = 'left', -x = 'front', -y = 'right')."""


def pose_class(direction_xy: np.ndarray) -> str:
    """The 45-degree pose sector of a horizontal direction (base frame)."""
    ang = np.arctan2(direction_xy[1], direction_xy[0])
    return POSE_CLASSES[int(np.round(ang / (np.pi / 4))) % 8]


@dataclass(frozen=True)
class BunchTruth:
    """Ground truth of one bunch, base frame."""

    keypoints: dict[str, np.ndarray]
    """name -> (3,) [m]: S1, S2 on the stem axis, P3 (stem surface), P4, P5 on the peduncle axis, fruit centres."""
    fruit_radius: dict[str, float]
    """fruit name -> equatorial radius [m]."""
    ripeness: float
    """0 green .. 1 red (bunch mean)."""
    pose_class: str
    """One of POSE_CLASSES."""
    stem_radius: float
    """[m]"""
    peduncle_radius: float
    """[m]"""
    plant: int = 0
    """Plant index (0 = target plant)."""
    azimuth: float = 0.0
    """Direction the bunch hangs from the stem, atan2(y, x) in the base frame [rad]."""
    owners: dict[str, tuple[int, ...]] = field(default_factory=dict)
    """name -> indices into Plant.scene.primitives whose surface shows that keypoint (visibility)."""
    fruit_ripeness: dict[str, float] = field(default_factory=dict)
    """fruit name -> 0 green .. 1 red (the colour it is painted with)."""


@dataclass(frozen=True)
class Plant:
    """A synthetic scene: target plant, neighbours, the row behind and the greenhouse."""

    scene: SceneGeometry
    """All primitives, base frame."""
    bunches: tuple[BunchTruth, ...]
    """Labelled bunches: the target plant's first (by height, top first), then the neighbours'."""
    albedo: np.ndarray
    """(N, 3) linear-RGB albedo per primitive."""
    seed: int
    row_x: float
    """x of the target row [m]."""
    floor_z: float
    """[m]"""

    def skeletons(self) -> tuple[BunchSkeleton, ...]:
        """Ground-truth skeletons (base frame) for the motion stage, same order as ``bunches``."""
        return tuple(
            BunchSkeleton({k: v.copy() for k, v in b.keypoints.items()}, dict(b.fruit_radius), b.stem_radius,
                          b.peduncle_radius)
            for b in self.bunches
        )

    @functools.cached_property
    def arrays(self) -> PrimitiveArrays:
        """The primitives stacked as arrays (base frame), for the ray caster."""
        prims = self.scene.primitives
        T = np.stack([p.T_base_prim for p in prims])
        size = np.zeros((len(prims), 3))
        for i, p in enumerate(prims):
            size[i, : len(p.size)] = p.size
        kind = np.array([KIND_CODES[p.kind] for p in prims], dtype=np.int64)
        hidden = np.array([p.part == "subpeduncle" for p in prims])
        return PrimitiveArrays(kind, T[:, :3, :3].copy(), T[:, :3, 3].copy(), size, hidden)


MAX_STALK = 0.024
"""[m] longest a crowded fruit's sub-peduncle may stretch (real pedicels are 1-2.5 cm)."""


@dataclass
class _BunchSpec:
    plant: int
    stem: pp.Stem
    kp: dict[str, np.ndarray]
    rachis: np.ndarray  # (n, 3) dense peduncle polyline P3 -> P4 -> P5
    ped_r: float
    ripeness: float
    slots: list[int]
    attach: np.ndarray  # (m, 3)
    centre: np.ndarray  # (m, 3)
    hang: np.ndarray  # (m,) attach -> centre distance
    radius: np.ndarray  # (m,) equatorial
    polar: np.ndarray  # (m,)


def _peduncle_root(curve: np.ndarray, stem: pp.Stem, step: float) -> np.ndarray:
    """P3: where the peduncle axis ``curve`` (from the junction on the stem axis) leaves the stem surface."""
    off = np.array([np.linalg.norm(c - stem.on_chain(c, step)) for c in curve[:48]])
    i = int(np.argmax(off >= stem.radius)) if (off >= stem.radius).any() else len(off) - 1
    if i == 0:
        return curve[0].copy()
    t = (stem.radius - off[i - 1]) / max(off[i] - off[i - 1], 1e-12)
    return curve[i - 1] + np.clip(t, 0, 1) * (curve[i] - curve[i - 1])


def _bunch(rng: np.random.Generator, cfg: PlantConfig, stem: pp.Stem, z: float, plant: int) -> _BunchSpec:
    az = rng.uniform(-np.pi, np.pi)
    h = np.array([np.cos(az), np.sin(az), 0.0])
    junction = stem.on_chain(stem.at(z)[0], cfg.stem_segment)  # S2: the peduncle axis meets the stem axis
    rise = np.deg2rad(rng.uniform(*cfg.knee_rise_deg))
    L1 = rng.uniform(*cfg.knee_length)
    p4 = junction + L1 * (np.cos(rise) * h + np.array([0, 0, np.sin(rise)]))
    az2 = az + np.deg2rad(rng.uniform(-cfg.rachis_twist_deg, cfg.rachis_twist_deg))
    h2 = np.array([np.cos(az2), np.sin(az2), 0.0])
    drop = np.deg2rad(rng.uniform(*cfg.rachis_drop_deg))
    L2 = rng.uniform(*cfg.rachis_length)
    p5 = p4 + L2 * (np.cos(drop) * h2 - np.array([0, 0, np.sin(drop)]))
    d1 = (p4 - junction) / np.linalg.norm(p4 - junction)
    side1 = pp.cross((0.0, 0.0, 1.0), d1)
    bulge_dir = np.array([0, 0, 1.0]) + rng.normal(0, 0.6) * side1
    bulge_dir /= pp.norm(bulge_dir)
    mid = (junction + p4) / 2 + rng.uniform(*cfg.peduncle_curvature) * L1 * bulge_dir
    seg1 = pp.bezier(junction, mid, p4, 5)
    p3 = _peduncle_root(pp.bezier(junction, mid, p4, 80), stem, cfg.stem_segment)
    ctrl = p4 + 0.3 * L2 * (0.5 * d1 + 0.5 * (p5 - p4) / L2)
    seg2 = pp.bezier(p4, ctrl, p5, 6)
    s1 = stem.on_chain(stem.above(z, rng.uniform(*cfg.s1_offset)), cfg.stem_segment)
    kp = {"S1": s1, "S2": junction.copy(), "P3": p3, "P4": p4, "P5": p5}
    n = int(rng.integers(cfg.fruits[0], cfg.fruits[1] + 1))
    first, last = rng.uniform(0.05, 0.3), rng.uniform(0.75, 1.0)
    gap = (last - first) / max(n - 1, 1)
    pos = np.sort(np.clip(np.linspace(first, last, n) + rng.uniform(-0.25, 0.25, n) * gap, 0.03, 1.0))
    alternation = rng.uniform(*cfg.fruit_alternation)
    side = 1.0 if rng.random() < 0.5 else -1.0
    r_mean = rng.uniform(*cfg.fruit_radius)
    dense = pp.bezier(p4, ctrl, p5, 60)
    attach, centre, hang, radius, polar = [], [], [], [], []
    for k in range(n):
        i = min(max(round(pos[k] * 59), 1), 59)
        a, tan = dense[i], dense[i] - dense[i - 1]
        tan /= pp.norm(tan)
        lat = pp.cross((0.0, 0.0, 1.0), tan)
        lat /= max(pp.norm(lat), 1e-9)
        if k > 0 and rng.random() < alternation:
            side = -side
        u = np.array([0, 0, -1.0]) + side * rng.uniform(0.3, 0.9) * lat + 0.2 * h2 + rng.normal(0, 0.2, 3)
        u /= pp.norm(u)
        r = r_mean * (1 + cfg.fruit_radius_spread * (0.5 - k / max(n - 1, 1))) * (1 + rng.normal(0, 0.03))
        r = min(max(float(r), cfg.fruit_radius[0]), cfg.fruit_radius[1])
        pol = r * rng.uniform(*cfg.fruit_oblateness)
        lsub = rng.uniform(*cfg.subpeduncle_length)
        attach.append(a)
        hang.append(lsub + 0.9 * pol)
        centre.append(a + u * hang[-1])
        radius.append(r)
        polar.append(pol)
    return _BunchSpec(plant, stem, kp, np.vstack([seg1, seg2[1:]]), rng.uniform(*cfg.peduncle_radius),
                      rng.uniform(*cfg.ripeness), list(range(n)), np.array(attach), np.array(centre), np.array(hang),
                      np.array(radius), np.array(polar))


def _relax(specs: list[_BunchSpec], stems: list[pp.Stem], iters: int = 150) -> None:
    """Let fruits swing on their sub-peduncles until they no longer overlap each other, stems or
    peduncles (a cheap pendulum relaxation; gravity pulls them down)."""
    if not specs:
        return
    C = np.vstack([s.centre for s in specs])
    A = np.vstack([s.attach for s in specs])
    hang = np.concatenate([s.hang for s in specs])
    r = np.concatenate([s.radius for s in specs])
    seg_a, seg_b, seg_r = [], [], []
    for st in stems:
        pts = st.segments(0.05)
        seg_a.append(pts[:-1])
        seg_b.append(pts[1:])
        seg_r.append(np.full(len(pts) - 1, st.radius))
    for s in specs:
        seg_a.append(s.rachis[:-1])
        seg_b.append(s.rachis[1:])
        seg_r.append(np.full(len(s.rachis) - 1, s.ped_r))
    sa, sb, sr = np.vstack(seg_a), np.vstack(seg_b), np.concatenate(seg_r)
    # only segments a fruit can reach while swinging on its sub-peduncle matter
    reach = (np.abs((sa + sb)[None] / 2 - A[:, None]).max(2) < (hang + r)[:, None] + 0.06).any(0)
    sa, sb, sr = sa[reach], sb[reach], sr[reach]
    clear = r[:, None] + sr[None] + 0.001
    # a stalk stretches at most to MAX_STALK (the planner's physical bound on hidden stalks)
    hang_max = np.maximum(hang, 0.9 * np.concatenate([s.polar for s in specs]) + MAX_STALK)
    for it in range(iters):
        d = C[:, None] - C[None]
        dist = np.linalg.norm(d, axis=2) + np.eye(len(C))
        pen = np.clip(r[:, None] + r[None] + 0.001 - dist, 0, None)
        np.fill_diagonal(pen, 0.0)
        push = 0.5 * (d / dist[..., None] * pen[..., None]).sum(1)
        seg = pp.segment_push(C, sa, sb, clear)
        if pen.max(initial=0.0) < 2e-4 and np.abs(seg).max(initial=0.0) < 2e-4 and it > 20:
            break  # settled
        C = C + push + seg + np.array([0, 0, -0.001])
        # crowded fruits stretch their sub-peduncles instead of interpenetrating
        hang = np.minimum(hang + 0.5 * pen.max(1), hang_max)
        u = C - A
        C = A + u / np.linalg.norm(u, axis=1, keepdims=True) * hang[:, None]
    i = 0
    for s in specs:
        n = len(s.centre)
        s.centre = C[i : i + n]
        i += n


def _build_plant_structure(sb: pp.SceneBuilder, rng, cfg: PlantConfig, stem: pp.Stem, plant: int) -> list[int]:
    pts = stem.segments(cfg.stem_segment)
    ids = sb.chain(f"plant{plant}/stem", pts, stem.radius, "stem", pp.jitter_colour(rng, pp.GREEN_STEM, 0.2),
                   plant=plant)
    if cfg.twine_radius > 0:
        off = np.array([np.cos(a := rng.uniform(-np.pi, np.pi)), np.sin(a), 0.0]) * (stem.radius + cfg.twine_radius)
        top = stem.at(cfg.stem_z[1])[0] + off
        bot = stem.at(cfg.stem_z[0])[0] + off
        sb.cylinder(f"plant{plant}/twine", bot, top, cfg.twine_radius, "wire", pp.TWINE, plant=plant)
    n_leaves = int(rng.integers(cfg.leaves[0], cfg.leaves[1] + 1))
    for j in range(n_leaves):
        z = rng.uniform(*cfg.leaf_z)
        pp.add_leaf(sb, rng, stem.at(z)[0], rng.uniform(-np.pi, np.pi), rng.uniform(*cfg.leaf_length),
                    int(rng.integers(cfg.leaflets[0], cfg.leaflets[1] + 1)), cfg.leaflet_length, plant,
                    f"plant{plant}/leaf{j}")
    return ids


def _build_bunch(sb: pp.SceneBuilder, rng, s: _BunchSpec, index: int, stem_ids: list[int]) -> BunchTruth:
    tag = f"plant{s.plant}/bunch{index}"
    ped = sb.chain(f"{tag}/peduncle", s.rachis, s.ped_r, "peduncle", pp.jitter_colour(rng, pp.GREEN_STEM * 1.1, 0.15),
                   bunch=index, plant=s.plant)
    kp = dict(s.kp)
    owners: dict[str, tuple[int, ...]] = {k: tuple(stem_ids) for k in ("S1", "S2")}
    owners["P3"] = tuple(stem_ids) + tuple(ped[:2])
    owners["P4"] = owners["P5"] = tuple(ped)
    radius: dict[str, float] = {}
    fruit_ripe: dict[str, float] = {}
    for j, k in enumerate(s.slots):
        labelled = k < len(FRUIT_NAMES)  # fruits past the sixth hang there but carry no keypoint
        name = FRUIT_NAMES[k] if labelled else f"X{k}"
        c, a, r, pol = s.centre[j], s.attach[j], s.radius[j], s.polar[j]
        u = (c - a) / pp.norm(c - a)
        top = c - u * pol * 0.92
        R = pp.frame_from_axes(u, rng.normal(size=3))
        ripe = float(np.clip(s.ripeness + 0.3 * (0.5 - k / 5) * min(s.ripeness, 1 - s.ripeness) * 2
                             + rng.normal(0, 0.04), 0, 1))
        sb.capsule(f"{tag}/subpeduncle_{name}", a, top, 0.0018, "subpeduncle", pp.GREEN_STEM, index, s.plant)
        fid = sb.ellipsoid(f"{tag}/fruit_{name}", c, R, (r, r, pol), "fruit",
                           pp.jitter_colour(rng, pp.ripeness_colour(ripe), 0.06), index, s.plant)
        cid = sb.ellipsoid(f"{tag}/calyx_{name}", top + u * 0.002, R, (0.5 * r, 0.5 * r, 0.1 * r), "calyx",
                           pp.jitter_colour(rng, pp.GREEN_CALYX, 0.15), index, s.plant)
        if labelled:
            kp[name] = c.copy()
            radius[name] = float(r)
            fruit_ripe[name] = ripe
            owners[name] = (fid, cid)
    d = np.mean(s.centre, axis=0)[:2] - kp["P3"][:2] if len(s.centre) else kp["P5"][:2] - kp["P3"][:2]
    return BunchTruth(kp, radius, float(s.ripeness), pose_class(d), float(s.stem.radius), float(s.ped_r),
                      s.plant, float(np.arctan2(d[1], d[0])), owners, fruit_ripe)


def _bunch_heights(rng, cfg: PlantConfig, n: int, lo: float, hi: float) -> np.ndarray:
    slack = max(hi - lo - (n - 1) * cfg.bunch_spacing, 0.0)
    return np.sort(rng.uniform(0, slack, n)) + lo + np.arange(n) * cfg.bunch_spacing


def generate_plant(seed: int, config: PlantConfig | None = None) -> Plant:
    """One deterministic scene (target plant, neighbours, back row, greenhouse) from ``seed``."""
    from harvest.scene.surroundings import add_back_row, add_greenhouse

    cfg = config if config is not None else load_plant_config()
    rng = np.random.default_rng([int(seed), 1])
    row_x = rng.uniform(*cfg.row_x)
    floor_z = rng.uniform(*cfg.floor_z)
    z_mid = float(np.mean(cfg.bunch_z))
    ys = [rng.uniform(*cfg.target_y)]
    left = right = ys[0]
    for k in range(int(rng.integers(cfg.neighbours[0], cfg.neighbours[1] + 1))):
        if k % 2 == 0:
            right -= rng.uniform(*cfg.neighbour_spacing)
            ys.append(right)
        else:
            left += rng.uniform(*cfg.neighbour_spacing)
            ys.append(left)
    stems = [pp.Stem(rng, cfg, row_x + rng.uniform(-0.03, 0.03) * (i > 0), y, z_mid) for i, y in enumerate(ys)]
    specs: list[_BunchSpec] = []
    for i, st in enumerate(stems):
        lo, hi = cfg.bunches if i == 0 else cfg.neighbour_bunches
        n = int(rng.integers(lo, hi + 1))
        zs = _bunch_heights(rng, cfg, n, *cfg.bunch_z)[::-1]  # top first
        specs += [_bunch(rng, cfg, st, float(z), i) for z in zs]
    _relax(specs, stems)
    sb = pp.SceneBuilder()
    stem_ids = [_build_plant_structure(sb, rng, cfg, st, i) for i, st in enumerate(stems)]
    bunches = tuple(_build_bunch(sb, rng, s, j, stem_ids[s.plant]) for j, s in enumerate(specs))
    back_x = add_back_row(sb, rng, cfg, row_x)
    add_greenhouse(sb, rng, cfg, row_x, back_x, floor_z)
    return Plant(SceneGeometry(tuple(sb.prims)), bunches, np.array(sb.albedo), int(seed), float(row_x), float(floor_z))


TRUSS_PARTS = ("peduncle", "subpeduncle", "fruit", "calyx")
"""The parts a cut removes with its truss (the stem stays)."""


def remove_bunch(plant: Plant, index: int) -> Plant:
    """``plant`` after bunch ``index`` was cut: its peduncle, stalks, fruits and calyxes are gone,
    the bunches after it move down by one (primitive ``bunch`` fields and ``owners`` follow)."""
    if not 0 <= index < len(plant.bunches):
        raise ValueError(f"bunch index {index} outside 0..{len(plant.bunches) - 1}")
    prims = plant.scene.primitives
    keep = [i for i, p in enumerate(prims) if not (p.bunch == index and p.part in TRUSS_PARTS)]
    new_index = {old: new for new, old in enumerate(keep)}
    moved = tuple(dataclasses.replace(prims[i], bunch=prims[i].bunch - (prims[i].bunch > index)) for i in keep)
    bunches = tuple(
        dataclasses.replace(b, owners={k: tuple(new_index[o] for o in v if o in new_index) for k, v in b.owners.items()})
        for j, b in enumerate(plant.bunches) if j != index
    )
    return dataclasses.replace(plant, scene=dataclasses.replace(plant.scene, primitives=moved), bunches=bunches,
                               albedo=plant.albedo[keep])


def shift_plant(plant: Plant, offset: np.ndarray) -> Plant:
    """``plant`` moved by ``offset`` (3,) [m] in the base frame: what the robot sees after its
    platform moved by -offset (a rail shift along the row). Everything moves: plants,
    structure and greenhouse."""
    off = np.asarray(offset, float).reshape(3)

    def moved(T: np.ndarray) -> np.ndarray:
        T = np.array(T, float)
        T[:3, 3] += off
        return T

    prims = tuple(dataclasses.replace(p, T_base_prim=moved(p.T_base_prim)) for p in plant.scene.primitives)
    bunches = tuple(dataclasses.replace(b, keypoints={k: np.asarray(v, float) + off for k, v in b.keypoints.items()})
                    for b in plant.bunches)
    return dataclasses.replace(plant, scene=dataclasses.replace(plant.scene, primitives=prims), bunches=bunches,
                               row_x=plant.row_x + float(off[0]), floor_z=plant.floor_z + float(off[2]))

