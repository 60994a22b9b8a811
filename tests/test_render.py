"""The renderer: exact ray casting, labels agreeing with geometry, the depth sensor model."""

from __future__ import annotations

import numpy as np
import pytest

from harvest.config import from_mapping
from harvest.errors import ConfigError
from harvest.geometry import inv_T, make_T
from harvest.scene.dataset import make_scene
from harvest.scene.plant import load_plant_config
from harvest.scene.raycast import KIND_CODES, PrimitiveArrays, cast, ray_grid
from harvest.scene.render import PART_IDS, RenderConfig, load_render_config
from harvest.scene.render_config import DEFAULT_RENDER_YAML
from harvest.scene.sensor import DepthParams, depth_sensor, stereo_shadow, thin_miss
from harvest.types import FRUIT_NAMES, CameraIntrinsics

SEEDS = (0, 1, 2, 3, 4, 5)
SMALL = CameraIntrinsics(160, 120, 150.0, 150.0, 80.0, 60.0)


@pytest.fixture(scope="module")
def scenes():
    pc, rc = load_plant_config(), load_render_config()
    return [make_scene(s, pc, rc) for s in SEEDS]


def test_yaml_matches_defaults():
    assert load_render_config() == RenderConfig(), f"{DEFAULT_RENDER_YAML} drifted from the RenderConfig defaults"


@pytest.mark.parametrize(
    ("key", "value", "field"),
    [("distance", [0.6, 0.4], "distance"), ("part_dropout", {"stalk": 0.5}, "part_dropout"),
     ("edge_hole", [0.5, 1.5], "edge_hole"), ("target", "highest", "target")],
)
def test_bad_render_config_names_field(key, value, field):
    with pytest.raises(ConfigError, match=field):
        from_mapping(RenderConfig, {key: value}, "render.yaml")


# --- exact ray casting ------------------------------------------------------------------------


def _implicit(kind: str, size, loc: np.ndarray) -> np.ndarray:
    """Signed distance-like residual of local points to the primitive's surface."""
    if kind == "sphere":
        return np.linalg.norm(loc, axis=1) - size[0]
    if kind == "ellipsoid":
        return np.linalg.norm(loc / np.array(size), axis=1) - 1.0
    if kind == "capsule":
        z = np.clip(loc[:, 2], -size[1] / 2, size[1] / 2)
        return np.linalg.norm(loc - np.column_stack([0 * z, 0 * z, z]), axis=1) - size[0]
    if kind == "cylinder":
        radial = np.linalg.norm(loc[:, :2], axis=1) - size[0]
        return np.maximum(radial, np.abs(loc[:, 2]) - size[1] / 2)
    return np.max(np.abs(loc) - np.array(size) / 2, axis=1)


@pytest.mark.parametrize(
    ("kind", "size"),
    [("sphere", (0.05,)), ("ellipsoid", (0.06, 0.04, 0.02)), ("capsule", (0.02, 0.12)),
     ("cylinder", (0.03, 0.1)), ("box", (0.08, 0.05, 0.1))],
)
def test_cast_hits_lie_on_the_surface(kind, size):
    rng = np.random.default_rng(1)
    R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    R *= np.sign(np.linalg.det(R))
    T = make_T(R, [0.01, -0.02, 0.4])
    s = np.zeros(3)
    s[: len(size)] = size
    prims = PrimitiveArrays(np.array([KIND_CODES[kind]]), T[None, :3, :3], T[None, :3, 3], s[None])
    z, ids = cast(prims, SMALL)
    hit = ids >= 0
    assert 50 < hit.sum() < hit.size
    du, dv = ray_grid(SMALL)
    d = np.stack(np.broadcast_arrays(du[None, :], dv[:, None], np.ones_like(z)), -1).astype(float)
    pts = d[hit] * z[hit][:, None].astype(float)
    loc = (pts - T[:3, 3]) @ T[:3, :3]
    assert np.abs(_implicit(kind, size, loc)).max() < 1e-4  # [m] float32 depth
    # nothing of the primitive lies in front of the hit, and missed rays miss it entirely
    for frac in (0.5, 0.9, 0.98):
        before = (d[hit] * (z[hit][:, None] * frac) - T[:3, 3]) @ T[:3, :3]
        assert (_implicit(kind, size, before) > -1e-5).all()
    ts = np.linspace(0.2, 0.6, 400)
    miss = d[~hit][::7]
    for t in ts[::4]:
        assert (_implicit(kind, size, (miss * t - T[:3, 3]) @ T[:3, :3]) > -1e-6).all()


@pytest.mark.parametrize("distance", [0.5, 2.2, 3.5])
def test_thin_far_leaflet_is_solid(distance):
    """A 1.6 mm thick leaflet covers its whole silhouette at any distance (float32 cancellation
    once turned far leaflets into speckle)."""
    a, b, c = 0.05, 0.02, 0.0008
    tilt = np.deg2rad(30)
    R = np.array([[1, 0, 0], [0, np.cos(tilt), -np.sin(tilt)], [0, np.sin(tilt), np.cos(tilt)]])
    T = make_T(R, [0.0, 0.0, distance])
    prims = PrimitiveArrays(np.array([KIND_CODES["ellipsoid"]]), T[None, :3, :3], T[None, :3, 3], np.array([[a, b, c]]))
    cam = CameraIntrinsics(640, 480, 615.0, 615.0, 320.0, 240.0)
    _, ids = cast(prims, cam)
    area = np.pi * a * b * np.cos(tilt) * (cam.fx / distance) ** 2  # projected ellipse [px]
    assert abs((ids == 0).sum() / area - 1) < 0.12


def test_cast_z_order():
    # a near sphere in front of a far box: the sphere wins where both cover the pixel
    T1, T2 = make_T(t=[0, 0, 0.5]), make_T(t=[0, 0, 1.0])
    prims = PrimitiveArrays(np.array([0, 4]), np.stack([T1[:3, :3], T2[:3, :3]]), np.stack([T1[:3, 3], T2[:3, 3]]),
                            np.array([[0.05, 0, 0], [1.0, 1.0, 0.1]]))
    z, ids = cast(prims, SMALL)
    assert ids[60, 80] == 0 and z[60, 80] == pytest.approx(0.45, abs=1e-4)
    assert ids[5, 5] == 1 and z[5, 5] == pytest.approx(0.95, abs=1e-4)


# --- labels agree with the geometry -----------------------------------------------------------


def test_projected_3d_keypoints_equal_2d(scenes):
    for plant, rf in scenes:
        cam, T_cb = rf.frame.camera, inv_T(rf.frame.T_base_camera)
        for truth, b in zip(plant.bunches, rf.frame.labels.bunches, strict=True):
            assert b.kpts3d.keys() == truth.keypoints.keys() == b.kpts2d.keys() == b.visibility.keys()
            for k, p in b.kpts3d.items():
                assert np.allclose(p, T_cb[:3, :3] @ truth.keypoints[k] + T_cb[:3, 3], atol=1e-9)
                if p[2] > 0:
                    assert np.allclose(cam.project(p), b.kpts2d[k], atol=1e-6)


def test_camera_frames_a_target_bunch(scenes):
    rc = load_render_config()
    for plant, rf in scenes:
        T = rf.frame.T_base_camera
        # looks from the robot's side (+x), and its optical axis passes near a target-plant bunch
        assert T[:3, 2] @ [1.0, 0.0, 0.0] > 0.3
        own = [np.mean(list(b.keypoints.values()), axis=0) for b in plant.bunches if b.plant == 0]
        miss = min(np.linalg.norm(np.cross(c - T[:3, 3], T[:3, 2])) for c in own)
        reach = max(rc.distance[1], 0.5) * np.tan(np.deg2rad(max(rc.pan_deg, rc.tilt_deg)))
        assert miss < reach + 3 * rc.aim_jitter + 0.1
        in_view = [sum(v != "out_of_view" for v in b.visibility.values())
                   for truth, b in zip(plant.bunches, rf.frame.labels.bunches, strict=True) if truth.plant == 0]
        assert max(in_view) >= 8


def test_boxes_enclose_keypoints(scenes):
    for _, rf in scenes:
        for b in rf.frame.labels.bunches:
            uv = np.stack(list(b.kpts2d.values()))
            xyz = np.stack(list(b.kpts3d.values()))
            cu, cv, w, h = b.bbox2d
            assert (uv >= [cu - w / 2 - 1e-6, cv - h / 2 - 1e-6]).all()
            assert (uv <= [cu + w / 2 + 1e-6, cv + h / 2 + 1e-6]).all()
            c, ext = b.bbox3d[:3], b.bbox3d[3:]
            assert (np.abs(xyz - c) <= ext / 2 + 1e-9).all()
            assert np.allclose(uv.min(0), [cu - w / 2, cv - h / 2]) and np.allclose(xyz.max(0), c + ext / 2)


def test_visibility_matches_pixels(scenes):
    counts = dict.fromkeys(("visible", "occluded", "out_of_view", "no_depth"), 0)
    for plant, rf in scenes:
        H, W = rf.part.shape
        for truth, b in zip(plant.bunches, rf.frame.labels.bunches, strict=True):
            for k, vis in b.visibility.items():
                counts[vis] += 1
                u, v = b.kpts2d[k]
                inside = b.kpts3d[k][2] > 0 and 0 <= u < W and 0 <= v < H
                assert (vis == "out_of_view") == (not inside)
                if not inside:
                    continue
                own = int(rf.primitive[int(v), int(u)]) in truth.owners[k]
                assert own == (vis in ("visible", "no_depth")), (k, vis)
                assert (rf.frame.depth[int(v), int(u)] == 0) == (vis == "no_depth") or not own
    assert all(n > 0 for n in counts.values()), counts


def test_depth_at_visible_fruit_centres(scenes):
    """The true depth at a visible fruit's centre pixel is the fruit's front surface, and the
    measured depth agrees with it within the z^2 noise model."""
    rc = load_render_config()
    checked = 0
    for _, rf in scenes:
        cam = rf.frame.camera
        for b in rf.frame.labels.bunches:
            for f in FRUIT_NAMES:
                if b.visibility.get(f) != "visible":
                    continue
                c, r = b.kpts3d[f], b.fruit_radius[f]
                u, v = (int(x) for x in b.kpts2d[f])
                # front surface along the centre ray lies between the polar and equatorial radius
                zt = float(rf.depth_true[v, u])
                near, far = c[2] * (1 - r / np.linalg.norm(c)), c[2] * (1 - 0.8 * r / np.linalg.norm(c))
                assert near - 1.5e-3 <= zt <= far + 1.5e-3, (f, zt, near, far)
                patch = rf.depth_true[max(v - 1, 0) : v + 2, max(u - 1, 0) : u + 2]
                if patch.max() - patch.min() > 0.01:
                    continue  # a depth edge: holes and flying pixels are allowed there
                sigma = zt**2 / (rc.stereo_focal * rc.baseline) * rc.disparity_noise[1]
                assert abs(rf.frame.depth[v, u] - zt) <= 5 * sigma + cam.depth_scale, (f, rf.frame.depth[v, u], zt)
                checked += 1
    assert checked >= 10


def test_masks_agree_with_primitives(scenes):
    for plant, rf in scenes:
        prims = plant.scene.primitives
        ids = rf.primitive
        assert ((ids >= 0) == (rf.depth_true > 0)).all()
        assert ((rf.part == 0) == (ids < 0)).all()
        for k in np.unique(ids[ids >= 0])[::5]:
            p = prims[k]
            m = ids == k
            assert (rf.part[m] == PART_IDS[p.part]).all()
            owned = p.bunch >= 0 and p.part in ("fruit", "calyx", "peduncle", "subpeduncle")
            assert (rf.instance[m] == (p.bunch + 1 if owned else 0)).all()
        assert ((rf.frame.depth > 0) <= (rf.depth_true > 0)).all()  # no depth out of nothing


def test_thin_parts_lose_more_depth():
    # one camera model at a fixed range, so that minimum-range losses do not mix in
    import dataclasses

    rc = dataclasses.replace(load_render_config(), cameras=("d435",), heldout_cameras=(), distance=(0.4, 0.6))
    valid = {name: [0, 0] for name in ("fruit", "peduncle", "subpeduncle")}
    for _, rf in (make_scene(s, load_plant_config(), rc) for s in SEEDS):
        for name in valid:
            m = (rf.part == PART_IDS[name]) & (rf.instance > 0)  # the labelled bunches, 0.3-0.8 m away
            valid[name][0] += int((rf.frame.depth[m] > 0).sum())
            valid[name][1] += int(m.sum())
    frac = {k: v[0] / max(v[1], 1) for k, v in valid.items()}
    assert frac["fruit"] > 0.6 and frac["peduncle"] < 0.6 * frac["fruit"] and frac["subpeduncle"] < frac["peduncle"]


# --- the depth sensor model -------------------------------------------------------------------


def _params(**kw) -> DepthParams:
    base = dict(fx=615.0, stereo_focal=385.0, baseline=0.05, disparity_noise=0.08, correlated=0.5, edge_hole=0.5,
                flying=0.2, dropout=0.0, min_depth=0.17, max_depth=4.0, shadow_band=True, specular_dropout=True,
                thin_width_px=6.0)
    base.update(kw)
    return DepthParams(**base)


def test_depth_noise_grows_with_z_squared():
    shape = (120, 160)
    stds = []
    for z0 in (0.5, 1.0):
        z = np.full(shape, z0, dtype=np.float32)
        out = depth_sensor(z, np.zeros(shape, np.float32), np.zeros(shape, np.float32), _params(),
                           np.random.default_rng(0))
        ok = out > 0
        assert ok.mean() > 0.95
        stds.append(float((out[ok] - z0).std()))
    expected = 0.5**2 / (385 * 0.05) * 0.08
    assert 0.5 * expected < stds[0] < 2 * expected
    assert 3.0 < stds[1] / stds[0] < 5.5


def test_stereo_shadow_band_left_of_foreground():
    z = np.full((4, 200), 2.0, dtype=np.float32)
    z[:, 120:160] = 0.5
    band = stereo_shadow(z, 615 * 0.05)
    width = 615 * 0.05 * (1 / 0.5 - 1 / 2.0)  # ~46 px
    cols = np.flatnonzero(band[0])
    assert cols.min() == pytest.approx(120 - width, abs=2) and cols.max() == 119
    assert not band[:, 160:].any()


def test_holes_at_depth_edges_and_thin_structures():
    shape = (120, 160)
    z = np.full(shape, 1.5, dtype=np.float32)
    z[:, 80:] = 0.6
    p_miss = np.zeros(shape, dtype=np.float32)
    p_miss[:60, 100:104] = thin_miss(np.float32(0.0), np.float32(2.0), 6.0)  # a 2 px wide stalk
    p_miss[60:, 100:104] = thin_miss(np.float32(0.0), np.float32(5.0), 6.0)  # a 5 px wide one
    out = depth_sensor(z, p_miss, np.zeros(shape, np.float32), _params(shadow_band=False, disparity_noise=0.0),
                       np.random.default_rng(3))
    edge = out[:, 79:81]
    assert (edge == 0).mean() > 0.3  # holes
    fly = (edge > 0.62) & (edge < 1.48)
    assert fly.any()  # flying pixels between the two surfaces
    assert (out[:60, 100:104] == 0).mean() > 0.9
    assert 0.05 < (out[60:, 100:104] == 0).mean() < 0.6
    assert (out[:, 10:70] > 0).mean() > 0.97


# --- appearance styles and close views (issue 26) ------------------------------------------------


def test_styles_change_appearance_not_geometry():
    from dataclasses import replace

    rc = load_render_config()
    _, plain = make_scene(3, render_config=rc)
    _, styled = make_scene(3, render_config=replace(rc, style_share=1.0))
    assert styled.info["shading"] in rc.shading_modes and plain.info["shading"] == "smooth"
    assert np.array_equal(plain.part, styled.part) and np.array_equal(plain.depth_true, styled.depth_true)
    for a, b in zip(plain.frame.labels.bunches, styled.frame.labels.bunches, strict=True):
        assert a.kpts2d.keys() == b.kpts2d.keys()
        assert all(np.array_equal(a.kpts2d[k], b.kpts2d[k]) for k in a.kpts2d)
    assert np.abs(plain.frame.rgb.astype(int) - styled.frame.rgb.astype(int)).mean() > 5


def test_style_split_draws_only_the_heldout_shading():
    from harvest.scene.dataset import split_configs

    pc, rc = load_plant_config(), load_render_config()
    train_rc = split_configs(0, pc, rc, "train")[1]
    style_rc = split_configs(0, pc, rc, "style")[1]
    assert not set(train_rc.shading_modes) & set(rc.heldout_shading)
    assert not set(split_configs(200000, pc, rc, "heldout")[1].shading_modes) & set(rc.heldout_shading)
    assert set(style_rc.shading_modes) == set(rc.heldout_shading) and style_rc.style_share == 1.0
    assert style_rc.distance == train_rc.distance  # geometry as training draws it
    _, rf = make_scene(4, render_config=rc, split="style")
    assert rf.info["shading"] in rc.heldout_shading


def test_close_views_frame_the_cut_zone():
    from dataclasses import replace

    rc = replace(load_render_config(), close_share=1.0)
    for seed in range(6):
        plant, rf = make_scene(seed, render_config=rc)
        cam_pos = rf.frame.T_base_camera[:3, 3]
        mids = [0.5 * (np.asarray(b.keypoints["P3"]) + np.asarray(b.keypoints["P4"])) for b in plant.bunches]
        d = min(float(np.linalg.norm(cam_pos - m)) for m in mids)
        assert rc.close_distance[0] - 0.04 <= d <= rc.close_distance[1] + 0.04, (seed, d)
        assert rf.frame.camera.width in (640, 848)  # the D405 models
        seen = [b for b in rf.frame.labels.bunches if "P3" in b.kpts2d and "P4" in b.kpts2d
                and b.visibility.get("P3") != "out_of_view"]
        assert seen, seed


def test_bad_style_config_names_field():
    with pytest.raises(ConfigError, match="shading_modes"):
        from_mapping(RenderConfig, {"shading_modes": ["cartoon"]}, "render.yaml")
    with pytest.raises(ConfigError, match="heldout_shading"):
        from_mapping(RenderConfig, {"shading_modes": ["toon"], "heldout_shading": ["toon"]}, "render.yaml")
