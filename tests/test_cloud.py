"""pick/cloud.py: cloud hygiene, the robot self-filter, what the skeletons explain, stem fits,
each checked against the generator's exact geometry."""

from dataclasses import replace

import numpy as np
import pytest

from harvest.geometry import segment_distance
from harvest.motion.collision import points_in_robot
from harvest.motion.robot import load_robot
from harvest.pick.cloud import depth_points, explained, fit_stems
from harvest.pick.pipeline import load_pipeline_config
from harvest.scene.dataset import make_scene
from harvest.scene.plant import generate_plant, load_plant_config

CFG = load_pipeline_config()


def _pts(frame, cfg=CFG):
    return depth_points(frame, cfg.cloud_voxel, cfg.cloud_min_range, cfg.cloud_max_range, cfg.cloud_min_support)


def _new(pts, clean, voxel):
    """Points of ``pts`` farther than one voxel diagonal from every point of ``clean``."""
    if not len(pts):
        return pts
    d = np.min(np.linalg.norm(pts[:, None] - clean[None], axis=2), axis=1)
    return pts[d > voxel * np.sqrt(3)]


@pytest.fixture(scope="module")
def scene():
    return make_scene(21)


def test_near_range_junk_and_flying_pixels_become_no_obstacle(scene):
    _, rf = scene
    frame = rf.frame
    clean = _pts(frame)
    rng = np.random.default_rng(0)
    depth = frame.depth.copy()
    h, w = depth.shape
    # near-range junk: a blob below the sensor's minimum range
    blob = depth[h // 3 : h // 3 + h // 8, w // 2 : w // 2 + w // 8]
    blob[:] = rng.uniform(0.03, CFG.cloud_min_range - 0.01, blob.shape)
    # flying pixels: isolated samples anywhere between the camera and the background
    v, u = rng.integers(0, h, 1500), rng.integers(0, w, 1500)
    depth[v, u] = rng.uniform(0.25, 1.1, 1500)
    dirty = replace(frame, depth=depth)
    raw = replace(CFG, cloud_min_range=0.0, cloud_min_support=1)
    assert len(_new(_pts(dirty, raw), clean, CFG.cloud_voxel)) > 100  # without hygiene they are obstacles
    junk = _new(_pts(dirty), clean, CFG.cloud_voxel)
    # the blob hid a few true pixels: those may go, but nothing new may appear
    assert len(junk) <= 3, junk


def test_thin_real_structure_survives_the_speckle_filter(scene):
    plant, rf = scene
    pts = _pts(rf.frame)
    stems = [p for p in plant.scene.primitives if p.part == "stem" and p.plant == 0]
    raw = _pts(rf.frame, replace(CFG, cloud_min_support=1))

    def on_stem(q):
        d = np.full(len(q), np.inf)
        for p in stems:
            T, half = p.T_base_prim, p.size[1] / 2
            d = np.minimum(d, segment_distance(q, T[:3, 3] - half * T[:3, 2], T[:3, 3] + half * T[:3, 2]) - p.size[0])
        return d < 0.012

    stem_raw = raw[on_stem(raw)]
    assert len(stem_raw) > 5
    # raw stem voxels keep a neighbour (the dilated octree still covers them), but for lone samples
    assert len(_new(stem_raw, pts, CFG.cloud_voxel)) <= 0.05 * len(stem_raw)


def test_self_filter_drops_points_on_the_robot_only():
    robot = load_robot("ur5")
    q = robot.q_home
    tcp = robot.fk_tcp(q)[:3, 3]
    rng = np.random.default_rng(1)
    on = tcp + rng.normal(0, 0.005, (20, 3))
    far = tcp + np.array([0.0, 0.0, 0.6]) + rng.normal(0, 0.01, (20, 3))
    mask = points_in_robot(robot, q, np.vstack([on, far]), 0.03)
    assert mask[:20].all() and not mask[20:].any()


def test_explained_drops_fruit_and_peduncle_points_but_never_stem_points():
    plant = generate_plant(4, load_plant_config())
    sk = plant.skeletons()[0]
    kp = sk.keypoints
    rng = np.random.default_rng(2)
    fruit = [f for f in sk.fruit_radius][0]
    n = rng.normal(size=(50, 3))
    on_fruit = kp[fruit] + n / np.linalg.norm(n, axis=1, keepdims=True) * sk.fruit_radius[fruit]
    s = rng.uniform(0, 1, (50, 1))
    on_stem = kp["S2"] + s * (kp["S1"] - kp["S2"]) + rng.normal(0, 0.002, (50, 3))
    sig = {k: 0.01 for k in kp}
    pts = np.vstack([on_fruit, on_stem])
    mask = explained(pts, [sk], [sig], 2.0, 0.01)
    near_stem = segment_distance(pts, kp["S1"], kp["S2"]) <= sk.stem_radius + 0.01
    assert near_stem[50:].all() and not mask[50:].any()  # stem points stay, always
    assert (mask[:50] == ~near_stem[:50]).all()  # fruit points go, unless they touch the stem


def test_an_uncertain_fruit_does_not_explain_away_its_surroundings():
    """A fruit with sigma3d 6 cm (a 'sphere' keypoint) explains only its radius + floor + cap: a
    neighbour's fruit 7 cm from its centre stays an obstacle."""
    plant = generate_plant(4, load_plant_config())
    sk = plant.skeletons()[0]
    fruit = [f for f in sk.fruit_radius][0]
    c, r = sk.keypoints[fruit], sk.fruit_radius[fruit]
    others = [sk.keypoints[f] for f in sk.fruit_radius if f != fruit] + [sk.keypoints["P4"]]
    d = c - np.mean(others, axis=0)  # away from the rest of the bunch
    d = d / np.linalg.norm(d)
    pts = np.array([c + d * (r * 0.5), c + d * (r + 0.04)])
    sig = {k: 0.06 for k in sk.keypoints}
    assert explained(pts, [sk], [sig], 2.0, 0.012).all()  # uncapped: both are "the fruit"
    assert explained(pts, [sk], [sig], 2.0, 0.012, 0.02).tolist() == [True, False]


def test_fit_stems_follows_a_leaning_bending_stem_the_straight_prior_misses():
    pc = replace(load_plant_config(), stem_lean_deg=(14.0, 16.0), stem_bend=(0.045, 0.05), neighbours=(0, 0))
    rng = np.random.default_rng(3)
    worst_fit, worst_prior = 0.0, 0.0
    for seed in range(6):
        plant = generate_plant(seed, pc)
        sk = plant.skeletons()[0]
        stems = [p for p in plant.scene.primitives if p.part == "stem" and p.plant == 0]
        axis = np.vstack([np.linspace(p.T_base_prim[:3, 3] - p.size[1] / 2 * p.T_base_prim[:3, 2],
                                      p.T_base_prim[:3, 3] + p.size[1] / 2 * p.T_base_prim[:3, 2], 10) for p in stems])
        # the evidence: the camera sees the stem's surface, with a gap (a leaf in front)
        seen = axis[(np.abs(axis[:, 2] - sk.keypoints["S2"][2]) < 0.5) & (np.abs(axis[:, 2] - sk.keypoints["S2"][2] - 0.2) > 0.05)]
        cloud = seen + rng.normal(0, 0.002, seen.shape)
        fit = fit_stems(cloud, [sk], (-0.35, 1.25))
        z2, z1 = sk.keypoints["S2"][2], sk.keypoints["S1"][2]
        # the fit's part: beyond the bunch's own S2-S1 span (there the skeleton is the stem)
        near = axis[(np.abs(axis[:, 2] - z2) < 0.45) & ((axis[:, 2] < z2 - 0.03) | (axis[:, 2] > z1 + 0.03))]
        d_fit = np.min(np.stack([segment_distance(near, p.T_base_prim[:3, 3] - p.size[1] / 2 * p.T_base_prim[:3, 2],
                                                  p.T_base_prim[:3, 3] + p.size[1] / 2 * p.T_base_prim[:3, 2]) - (p.size[0] - sk.stem_radius)
                                 for p in fit]), axis=0)
        up = (sk.keypoints["S1"] - sk.keypoints["P3"]) / np.linalg.norm(sk.keypoints["S1"] - sk.keypoints["P3"])
        d_prior = segment_distance(near, sk.keypoints["P3"] - 0.6 * up, sk.keypoints["S1"] + 0.6 * up)
        worst_fit, worst_prior = max(worst_fit, d_fit.max()), max(worst_prior, d_prior.max())
    assert worst_fit < 0.004, worst_fit  # the true axis lies within the fitted radius, less most of the motion margin
    assert worst_prior > 0.02  # the reason for the fit


def test_fit_stems_stops_an_extrapolation_at_known_free_space():
    """A stem seen only around its bunch is extrapolated down along its lean; where that guess
    would run through space known to be empty (the robot's body where it stands, given as
    ``free``), it ends before it: no fitted capsule reaches into that space, the seen part and
    the extrapolation up to it stay, and without ``free`` the guess runs on through it."""
    from harvest.types import BunchSkeleton

    lean = np.array([0.5, 0.0, 1.0]) / np.linalg.norm([0.5, 0.0, 1.0])
    s2 = np.array([0.6, 0.0, 0.5])
    sk = BunchSkeleton({"S2": s2, "S1": s2 + 0.09 * lean, "P3": s2 + [0.006, 0.0, 0.0],
                        "P4": s2 + [0.05, 0.0, -0.01], "P5": s2 + [0.1, 0.0, -0.05]}, {})
    rng = np.random.default_rng(0)
    seen = s2 + np.linspace(-0.1, 0.15, 60)[:, None] * lean + rng.normal(0, 0.001, (60, 3))
    box_lo, box_hi = np.array([0.2, -0.2, -0.3]), np.array([0.45, 0.2, 0.15])  # "the robot"

    def free(c: np.ndarray, radius: np.ndarray | float) -> np.ndarray:
        r = np.broadcast_to(np.asarray(radius, float), (len(c),))[:, None]
        return np.all((c >= box_lo - r) & (c <= box_hi + r), axis=1)

    def reaches_box(fit) -> bool:
        for p in fit:
            a = p.T_base_prim[:3, 3] - p.size[1] / 2 * p.T_base_prim[:3, 2]
            b = p.T_base_prim[:3, 3] + p.size[1] / 2 * p.T_base_prim[:3, 2]
            if free(np.linspace(a, b, 50), 0.0).any():
                return True
        return False

    unbounded = fit_stems(seen, [sk], (-0.35, 1.25))
    bounded = fit_stems(seen, [sk], (-0.35, 1.25), free=free)
    assert reaches_box(unbounded)
    assert not reaches_box(bounded)
    low = min(min(p.T_base_prim[2, 3] - p.size[1] / 2 * abs(p.T_base_prim[2, 2]) for p in bounded), 1.0)
    assert low < float(seen[:, 2].min()) - 0.05  # the extrapolation short of the robot stays
    top = max(p.T_base_prim[2, 3] + p.size[1] / 2 * abs(p.T_base_prim[2, 2]) for p in bounded)
    assert top > 1.2  # the other end is untouched


def test_fit_stems_keeps_one_chain_for_all_bunches_of_a_bending_stem():
    """Bunches up a leaning, bending stem share one fitted chain: each joins the chain whose
    bunch nearest in height has it on its stem line. Joined by the lowest bunch's line alone, a
    second chain started at the upper bunches and crossed the first one's junction as a widening,
    extrapolated capsule (it closed every cut corridor there)."""
    pc = replace(load_plant_config(), stem_lean_deg=(14.0, 16.0), stem_bend=(0.045, 0.05), neighbours=(0, 0),
                 bunches=(4, 4))
    for seed in range(4):
        plant = generate_plant(seed, pc)
        sks = [s for s, b in zip(plant.skeletons(), plant.bunches) if b.plant == 0]
        stems = [p for p in plant.scene.primitives if p.part == "stem" and p.plant == 0]
        axis = np.vstack([np.linspace(p.T_base_prim[:3, 3] - p.size[1] / 2 * p.T_base_prim[:3, 2],
                                      p.T_base_prim[:3, 3] + p.size[1] / 2 * p.T_base_prim[:3, 2], 10) for p in stems])
        fit = fit_stems(axis, sks, (-0.35, 1.25))
        chains = {p.name.split("_")[0] for p in fit}
        assert chains == {"stem0"}, (seed, chains)


def test_linear_mask_keeps_stems_and_twine_hard_and_lets_leaves_go():
    """Points along a line (a stem, a twine) are line-like and stay hard; a leaf-like patch
    (a bent sheet) is not; a lone point has too few neighbours to tell and stays hard."""
    from harvest.pick.cloud import linear_mask

    rng = np.random.default_rng(0)
    z = np.arange(0.0, 0.4, 0.02)
    stem = np.column_stack([0.5 + rng.normal(0, 0.002, len(z)), rng.normal(0, 0.002, len(z)), z])
    u, v = np.meshgrid(np.arange(0.0, 0.16, 0.02), np.arange(0.0, 0.12, 0.02))
    leaf = np.column_stack([0.3 + u.ravel(), 0.3 + v.ravel(), 0.5 + 0.3 * u.ravel() ** 2])
    lone = np.array([[1.0, -1.0, 1.0]])
    m = linear_mask(np.vstack([stem, leaf, lone]))
    assert m[: len(stem)].all()
    assert not m[len(stem) : len(stem) + len(leaf)].any()
    assert m[-1]


def test_leaf_mask_lets_flat_leaves_go_and_keeps_fruits_stems_and_unknowns_hard():
    """Only flat sheets may be pushed aside: a leaf is; the camera-facing cap of a fruit no
    detection names (a 2.5 cm sphere seen as 2 cm voxels) is curved and stays hard, as do a
    stem (line-like) and a lone point (too few neighbours)."""
    from harvest.pick.cloud import leaf_mask

    rng = np.random.default_rng(1)
    z = np.arange(0.0, 0.4, 0.02)
    stem = np.column_stack([0.5 + rng.normal(0, 0.002, len(z)), rng.normal(0, 0.002, len(z)), z])
    u, v = np.meshgrid(np.arange(0.0, 0.16, 0.02), np.arange(0.0, 0.12, 0.02))
    leaf = np.column_stack([0.3 + u.ravel(), 0.3 + v.ravel(), 0.5 + 0.3 * u.ravel() ** 2])
    # a fruit's visible half (the camera looks along +x), voxelised like the cloud
    d = rng.normal(size=(4000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    cap = np.array([0.8, -0.3, 0.6]) + 0.025 * d[d[:, 0] < 0]
    fruit = np.unique(np.floor(cap / 0.02), axis=0) * 0.02 + 0.01
    lone = np.array([[1.0, -1.0, 1.0]])
    m = leaf_mask(np.vstack([stem, leaf, fruit, lone]))
    n1, n2, n3 = len(stem), len(stem) + len(leaf), len(stem) + len(leaf) + len(fruit)
    assert not m[:n1].any()
    assert m[n1:n2].mean() > 0.8
    assert not m[n2:n3].any()
    assert not m[-1]
