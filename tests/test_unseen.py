"""pick/unseen.py: the space no depth ray carved is an obstacle; checked on synthetic walls and
against the generator's exact geometry (every real part, seen or hidden, lies in an unseen cell)."""

import numpy as np
import pytest

from harvest.motion.collision import build_scene, points_in_robot
from harvest.motion.motion import filter_unseen, load_motion_config
from harvest.motion.motion_config import SceneConfig
from harvest.motion.robot import load_robot
from harvest.pick.pipeline import _aisle_depth, load_pipeline_config
from harvest.pick.unseen import cell_centres, classify, unseen_cells
from harvest.scene.dataset import make_scene
from harvest.types import CameraIntrinsics, Frame

CAM = CameraIntrinsics(width=160, height=120, fx=100.0, fy=100.0, cx=80.0, cy=60.0)
VOXEL = 0.04


def _wall(depth_m: float, T: np.ndarray | None = None, hole: bool = False) -> Frame:
    """A camera at the base origin looking along base +x (OpenCV axes) at a flat wall."""
    if T is None:
        T = np.eye(4)
        T[:3, :3] = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # z_cam = +x
    depth = np.full((CAM.height, CAM.width), depth_m, np.float32)
    if hole:
        depth[:, :] = 0.0
    return Frame(np.zeros((CAM.height, CAM.width, 3), np.uint8), depth, CAM, T)


def _keys(cells: np.ndarray) -> set[tuple[int, int, int]]:
    return {tuple(k) for k in np.floor(cells / VOXEL).astype(int)}


def _in(u, p) -> bool:
    return tuple(np.floor(np.asarray(p, float) / VOXEL).astype(int)) in _keys(u.cells)


def _in_view(u, p) -> bool:
    k = np.floor(u.cells / VOXEL).astype(int)
    return bool(u.in_view[np.all(k == np.floor(np.asarray(p, float) / VOXEL).astype(int), axis=1)].any())


def test_in_front_of_a_wall_is_free_behind_it_and_outside_the_view_is_not():
    cells = unseen_cells([_wall(1.0)], VOXEL, 1.6, (-1.0, 1.0))
    assert not _in(cells, [0.5, 0.0, 0.0])  # seen empty
    assert _in(cells, [1.0, 0.0, 0.0])  # holds the surface
    assert _in(cells, [1.3, 0.0, 0.0])  # behind it
    assert _in(cells, [0.5, 0.0, 0.5])  # in front, but above the view (half-angle 31 deg vertically)
    assert not _in(cells, [-0.3, 0.0, 0.5])  # behind the camera: the aisle
    assert _in_view(cells, [1.3, 0.0, 0.0]) and not _in_view(cells, [0.5, 0.0, 0.5])


def test_the_aisle_reaches_to_the_nearest_measured_surface():
    cells = unseen_cells([_wall(1.0)], VOXEL, 1.6, (-1.0, 1.0), aisle_depth=0.8)
    assert not _in(cells, [0.5, 0.0, 0.7])  # outside the view, nearer than the wall: aisle
    assert _in(cells, [0.95, 0.0, 0.9])  # outside the view at the wall's depth: unknown


def test_no_return_blind_zone_and_the_robot_body():
    assert _in(unseen_cells([_wall(1.0, hole=True)], VOXEL, 1.6, (-1.0, 1.0)), [0.5, 0.0, 0.0])
    cells = unseen_cells([_wall(1.0)], VOXEL, 1.6, (-1.0, 1.0), min_range=0.3)
    assert _in(cells, [0.1, 0.0, 0.0]) and not _in(cells, [0.5, 0.0, 0.0])

    def body(c, r):  # a robot standing 1.2 m out, behind the wall
        return np.linalg.norm(c - [1.2, 0.0, 0.0], axis=1) < 0.1 + r

    assert not _in(unseen_cells([_wall(1.0)], VOXEL, 1.6, (-1.0, 1.0), free=body), [1.2, 0.0, 0.0])


def test_a_second_view_carves_what_the_first_could_not_see():
    T2 = np.eye(4)  # from the side: at y = -1.5 looking along +y, past the wall's edge
    T2[:3, :3] = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])  # z_cam = +y
    T2[:3, 3] = [1.3, -1.5, 0.0]
    far = _wall(1.0)
    side = _wall(3.0, T2)
    behind = [1.3, 0.0, 0.0]
    assert _in(unseen_cells([far], VOXEL, 1.6, (-1.0, 1.0)), behind)
    assert not _in(unseen_cells([far, side], VOXEL, 1.6, (-1.0, 1.0)), behind)


@pytest.mark.parametrize("seed,split", [(21, "all"), (200003, "heldout"), (200018, "heldout")])
def test_every_real_part_seen_or_hidden_lies_in_an_unseen_cell(seed, split):
    """The safety property: no cell called free holds any of the plant (stems, twine, peduncles,
    stalks, fruits, leaves: their axes and centres), whether the camera saw it or not; only the
    aisle (nearer than the nearest measured surface) and the robot's body are assumed empty.
    200018: a 2.4 mm twine the depth camera does not see, beside the cut where a labels plan
    touches it (most of it beyond the aisle; a quarter leans into it)."""
    plant, rf = make_scene(seed, split=split)
    frame = rf.frame
    robot = load_robot("ur5")
    cfg, mcfg = load_pipeline_config(), load_motion_config()
    sc = mcfg.scene
    q = robot.q_home

    def free(c, r):
        return points_in_robot(robot, q, c, r)

    aisle = _aisle_depth(frame, cfg, robot, q)
    cells = unseen_cells([frame], sc.unseen_voxel, sc.workspace_radius, (sc.floor_z, cfg.stem_z_range[1]),
                         cfg.cloud_min_range, free, aisle_depth=aisle).cells
    pts = []
    for p in plant.scene.primitives:
        T = p.T_base_prim
        half = p.size[1] / 2 if p.kind in ("capsule", "cylinder") else 0.0
        n = max(2, int(np.ceil(2 * half / 0.01)) + 1)
        pts.append(T[:3, 3] + np.linspace(-half, half, n)[:, None] * T[:3, 2])
    pts = np.concatenate(pts)
    T = np.asarray(frame.T_base_camera, float)
    zc = (pts - T[:3, 3]) @ T[:3, 2]
    h = sc.unseen_voxel * np.sqrt(3) / 2
    keep = ((np.linalg.norm(pts, axis=1) < sc.workspace_radius - h) & (pts[:, 2] > sc.floor_z + h)
            & (pts[:, 2] < cfg.stem_z_range[1] - h) & (zc > aisle + h) & ~free(pts, h))
    pts = pts[keep]
    assert len(pts) > 500
    keys = {tuple(k) for k in np.floor(cells / sc.unseen_voxel).astype(int)}
    missing = [p for p in pts if tuple(np.floor(p / sc.unseen_voxel).astype(int)) not in keys]
    assert not missing, f"{len(missing)} of {len(pts)} real points in free cells, e.g. {np.round(missing[:3], 3)}"
    assert 0.0 < aisle < 1.5  # the nearest surface the far camera measured


def test_unseen_cells_block_the_arm_but_not_the_cut():
    robot = load_robot("ur5")
    mcfg = load_motion_config()
    q = robot.q_home
    wrist = np.asarray(robot.fk_flange(q), float)[:3, 3]  # the flange sits inside the wrist
    cfg = SceneConfig(margin=0.0, target_fruit_margin=0.0, floor_z=None, workspace_radius=np.inf)
    cell = (np.floor(wrist / cfg.unseen_voxel) + 0.5) * cfg.unseen_voxel
    assert not build_scene(robot, [], -1, cfg).collides(q)
    assert build_scene(robot, [], -1, cfg, unseen=cell[None]).collides(q)
    # the cut's neighbourhood is exempt: the jaws close behind the peduncle, where no view sees
    assert len(filter_unseen(cell[None], cell, mcfg)) == 0
    assert len(filter_unseen(cell[None], cell + [0.5, 0.0, 0.0], mcfg)) == 1


def _column(x: float, y: float, z0: float, z1: float, step: float = 0.02, lean: float = 0.0) -> np.ndarray:
    z = np.arange(z0, z1 + 1e-9, step)
    return np.column_stack([np.full_like(z, x) + lean * (z - z0), np.full_like(z, y), z])


def _cells(lo, hi, size=VOXEL) -> np.ndarray:
    axes = [(np.arange(np.floor(a / size), np.ceil(b / size)) + 0.5) * size for a, b in zip(lo, hi)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)


def _lookup(cells: np.ndarray):
    keys = _keys(cells)
    return lambda p: np.array([tuple(k) in keys for k in np.floor(np.asarray(p) / VOXEL).astype(int)], bool)


def test_classify_agrees_with_the_grid_and_answers_for_any_point():
    frame = _wall(1.0)
    u = unseen_cells([frame], VOXEL, 1.6, (-1.0, 1.0), aisle_depth=0.2)
    rng = np.random.default_rng(0)
    p = rng.uniform([-0.5, -1.0, -1.0], [1.5, 1.0, 1.0], (2000, 3))
    p = p[np.linalg.norm(cell_centres(p, VOXEL), axis=1) <= 1.6]
    hidden, _ = classify([frame], cell_centres(p, VOXEL), VOXEL, aisle_depth=0.2)
    assert np.array_equal(hidden, _lookup(u.cells)(p))


def test_a_stem_seen_above_a_leaf_goes_on_through_the_space_behind_it():
    from harvest.pick.unseen import hidden_stems

    stem = _column(0.61, 0.01, 0.50, 0.70)  # what the camera saw of it
    hidden = _cells([0.4, -0.2, 0.21], [0.8, 0.2, 0.49])  # a leaf's shadow below it; below that, seen empty
    caps = hidden_stems(stem, _lookup(hidden), 0.02, 0.007, (0.0, 0.7))
    assert caps and all(c.part == "stem" for c in caps)
    lo = min(min(c.T_base_prim[2, 3] - c.size[1] / 2 * abs(c.T_base_prim[2, 2]) for c in caps), 1.0)
    assert 0.18 <= lo <= 0.26  # down through the shadow, ending where the rays saw nothing
    from harvest.geometry import segment_distance

    axis = [(c.T_base_prim[:3, 3] - c.size[1] / 2 * c.T_base_prim[:3, 2],
             c.T_base_prim[:3, 3] + c.size[1] / 2 * c.T_base_prim[:3, 2], c.size[0]) for c in caps]
    hidden_part = _column(0.61, 0.01, 0.25, 0.48)
    assert all(any(segment_distance(p[None], a, b)[0] <= r for a, b, r in axis) for p in hidden_part)


def test_sheets_steep_lines_stubs_and_modelled_stems_are_not_continued():
    from harvest.pick.unseen import hidden_stems

    hidden = _cells([0.3, -0.3, 0.0], [0.9, 0.3, 0.49])
    sheet = np.concatenate([_column(0.6, y, 0.5, 0.7) for y in (-0.04, -0.02, 0.0, 0.02, 0.04)])  # an upright leaf
    assert not hidden_stems(sheet, _lookup(hidden), 0.02, 0.007, (0.0, 0.7))
    wire = _column(0.5, 0.0, 0.5, 0.7, lean=1.0)  # 45 degrees: a midrib or a guy wire, not a stem
    assert not hidden_stems(wire, _lookup(hidden), 0.02, 0.007, (0.0, 0.7))
    short = _column(0.61, 0.01, 0.50, 0.56)  # a 6 cm stub: a petiole, a stalk
    assert not hidden_stems(short, _lookup(hidden), 0.02, 0.007, (0.0, 0.7))
    stem = _column(0.61, 0.01, 0.50, 0.70)
    assert hidden_stems(stem, _lookup(hidden), 0.02, 0.007, (0.0, 0.7))
    assert not hidden_stems(stem, _lookup(hidden), 0.02, 0.007, (0.0, 0.7), modelled=[stem + [0.005, 0.0, 0.0]])


def test_a_continued_stem_ends_where_it_reaches_a_modelled_stem():
    from harvest.pick.unseen import STEM_JOIN, hidden_stems

    hidden = _cells([0.3, -0.3, 0.0], [0.9, 0.3, 0.99])  # all unseen: only the join can stop it
    seen = _column(0.61, 0.01, 0.20, 0.40)  # the stem, seen below a truss
    # the truss's stem, modelled from 0.6 m up, 25 mm beside the straight line: the stem bent
    modelled = np.linspace([0.635, 0.01, 0.60], [0.635, 0.01, 0.95], 36)
    free = hidden_stems(seen, _lookup(hidden), 0.02, 0.007, (0.0, 0.95))
    joined = hidden_stems(seen, _lookup(hidden), 0.02, 0.007, (0.0, 0.95), modelled=[modelled])

    def top(caps):
        return max(c.T_base_prim[2, 3] + c.size[1] / 2 * abs(c.T_base_prim[2, 2]) for c in caps)

    assert top(free) >= 0.93  # on through the unseen space to the wire
    # up until the widened line reaches the modelled stem (25 mm = STEM_JOIN + 5 mm of widening,
    # 0.1 m past the evidence), not through the truss
    assert 0.40 < top(joined) <= 0.62
    assert STEM_JOIN < 0.025
    # below the evidence nothing is modelled: it goes on down to the floor either way
    assert min(c.T_base_prim[2, 3] - c.size[1] / 2 * abs(c.T_base_prim[2, 2]) for c in joined) <= 0.02


def test_a_plan_that_may_not_enter_unseen_space_never_does():
    """With ``unseen_space`` on, the returned trajectory (every sample) stays out of every cell
    no ray carved, but those around the cut (the cut point slides along the peduncle by at most
    the config's largest offset, so a ball that much wider around it holds the exempt ones)."""
    from dataclasses import replace

    from harvest.pick.pipeline import plan_pick
    from harvest.types import PlanStatus

    plant, rf = make_scene(200010, split="heldout")
    robot = load_robot("ur5")
    cfg, mcfg = replace(load_pipeline_config(), unseen_space=True), load_motion_config()
    plan = plan_pick(rf.frame, robot, robot.q_home, cfg, use_labels=True)
    assert plan.status == PlanStatus.OK, plan.reason
    sc = mcfg.scene
    u = unseen_cells([rf.frame], sc.unseen_voxel, sc.workspace_radius, (sc.floor_z, cfg.stem_z_range[1]),
                     cfg.cloud_min_range, lambda c, r: points_in_robot(robot, robot.q_home, c, r),
                     aisle_depth=_aisle_depth(rf.frame, cfg, robot, robot.q_home))
    slide = max(abs(o) for o in mcfg.cut_distance_offsets) + 0.005
    cells = filter_unseen(u.cells, plan.motion.cut.point, mcfg.with_(points_clear_radius=mcfg.points_clear_radius + slide))
    assert len(cells) > 1000
    only = build_scene(robot, [], -1, SceneConfig(margin=0.0, floor_z=None, workspace_radius=np.inf), unseen=cells)
    assert only.first_collision(plan.motion.trajectory.q) < 0
    # without the rule this plant's plan goes through space no ray saw: the rule kept it out
    free = plan_pick(rf.frame, robot, robot.q_home, replace(cfg, unseen_space=False), use_labels=True)
    assert free.status == PlanStatus.OK
    near_its_cut = filter_unseen(u.cells, free.motion.cut.point,
                                 mcfg.with_(points_clear_radius=mcfg.points_clear_radius + slide))
    seen_only = build_scene(robot, [], -1, SceneConfig(margin=0.0, floor_z=None, workspace_radius=np.inf),
                            unseen=near_its_cut)
    assert seen_only.first_collision(free.motion.trajectory.q) >= 0
