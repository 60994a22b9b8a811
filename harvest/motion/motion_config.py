"""Typed config of the motion stage (configs/motion.yaml)."""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from harvest.config import CONFIG_DIR, load_config
from harvest.errors import ConfigError

PLANNERS: tuple[str, ...] = (
    "RRTConnect", "RRT", "RRTstar", "InformedRRTstar", "BITstar", "KPIECE1", "BKPIECE1", "LBKPIECE1", "FMT", "BFMT",
)
"""OMPL planners that work with several goal states and a Python checker (PRM/PRMstar
deadlock and AORRTC spins with GoalStates in OMPL 2.0.1, see LIBRARY_NOTES). Listed here, not
in harvest.motion.planning, so that loading motion.yaml does not import OMPL."""


@dataclass(frozen=True)
class SceneConfig:
    """Building the planning scene: obstacle margins, the pedicel rule, the cloud."""

    margin: float = 0.005
    """[m] safety margin added to every obstacle radius/half-size."""
    target_fruit_margin: float = 0.0
    """[m] margin of the target bunch's own fruits and sub-peduncles, which crowd the cut: the
    fruit spheres (equatorial radius) already contain the oblate fruits by 2-5 mm at the top,
    and a 5 mm margin there leaves half of the bunches without a free cut (see README)."""
    pedicel_brush_diameter: float = 0.006
    """[m] the pedicel rule: the target's own fruit stalks no thicker than this may be brushed by
    the back of the tool (all but its jaws, which never touch one); thicker ones, every other
    bunch's stalks, fruits, stems and peduncles are hard. Real pedicels are 2-5 mm thick and
    bend aside. 0: every stalk is hard."""
    stem_extension: float = 0.6
    """[m] how far the stem capsule continues beyond S1 and below the junction (bunches that
    share a stem are also joined S1 -> next P3)."""
    workspace_radius: float = 1.3
    """[m] obstacles and points farther than this from the base origin are dropped."""
    floor_z: float | None = -0.05
    """[m] top of a floor slab in the base frame (None: no floor)."""
    points_voxel: float = 0.02
    """[m] voxel size of the optional point-cloud obstacles."""
    points_dilation: str = "sparse"
    """How a cloud voxel keeps the margin: 'voxel', grown by whole voxels (at 2 cm, a 5 mm
    margin becomes 2 cm); 'exact', by the margin alone (coal's security margin on the octree's
    pairs); 'sparse', by whole voxels where the voxel has at most SPARSE_NEIGHBOURS occupied
    neighbours (a support twine the depth camera resolves in a few returns, a stem's edge), by
    the margin alone where the cloud measured a surface densely; 'vertical', as 'sparse' but
    only sparse voxels on a vertical line or alone grow (twine and stems run floor to wire).
    All voxels exact let labels plans through twine the camera barely sees, and frame plans
    into what a wrongly placed skeleton explained away; 'vertical' frame plans too, once in
    80 runs (a peduncle): plans from labels use it (the pipeline's labels_points_dilation)."""
    points_clear_radius: float = 0.05
    """[m] cloud points this close to the cut point are dropped: the cutter pushes leaves aside."""
    points_skeleton_clear: float = 0.01
    """[m] cloud points this close to a skeleton primitive are dropped (already modelled)."""
    unseen_voxel: float = 0.04
    """[m] cell size of the unseen space (``harvest.pick.unseen``): with the pipeline's
    ``unseen_space``, the cells no frame's depth rays carved are obstacles, except within
    ``points_clear_radius`` of the cut."""
    unseen_reach: float | None = None
    """[m] unseen cells farther than this from the cut point are dropped (None: none are)."""

    def validate(self) -> None:
        _check(self)


@dataclass(frozen=True)
class CutPoseConfig:
    """The cut-pose search (harvest.motion.cut_pose): where on the peduncle, from where, and the rail."""

    cut_distance: float = 0.03
    """[m] cut point distance from the stem (P3) along P3-P4."""
    cut_fraction_range: tuple[float, float] = (0.15, 0.85)
    """The cut stays within these fractions of |P3P4|."""
    cut_distance_offsets: tuple[float, ...] = (0.0, -0.008, 0.008, -0.016, 0.016, -0.024, 0.024)
    """[m] alternative cut points along P3-P4 when fruits or the stem crowd the preferred one."""
    offset_weight: float = 30.0
    """[1/m] ranking cost of moving the cut point (30: 1 cm costs like 0.3 rad off the cone axis)."""
    approach_cone_deg: float = 90.0
    """[deg] half-angle of the approach cone about the horizontal robot->plant direction
    (90: any approach that does not come back towards the robot, from above or below too)."""
    approach_angles: int = 16
    """Approach directions sampled around the peduncle tangent."""
    approach_tilts_deg: tuple[float, ...] = (0.0, 20.0, 40.0)
    """[deg] leans of the approach towards the peduncle tangent (0 = cutter perpendicular);
    each is tried both ways."""
    tilt_weight: float = 1.0
    """Cost of a tilt relative to the same angle off the cone axis when ranking cut poses."""
    backoff: float = 0.10
    """[m] pre-cut pose distance back along the approach."""
    approach_step: float = 0.01
    """[m] Cartesian step of the straight approach (IK waypoints)."""
    approach_tolerance: float = 0.001
    """[m] the approach's joint-space segments keep the TCP this close to the straight line
    (IK waypoints are merged while they do; 0.01 rad of orientation)."""
    max_cut_candidates: int = 8
    """Cut poses tried with IK, best first."""
    more_cut_candidates: int = 0
    """When IK reaches some of those poses but none with a collision-free arm and a free straight
    approach: search this many and try the ones not tried yet (0: no second round)."""
    cut_separation_deg: float = 0.0
    """[deg] the cut poses given to IK are spread: each next one is the cheapest free approach at
    least this far from those taken (0: by cost alone)."""
    refine_seeds: int = 4
    """When no grid pose is free: the least-blocked ones searched about on a finer local grid
    (0: no refinement)."""
    refine_rounds: int = 1
    """Local grids, each about the least-blocked poses of the one before at half its spacing."""
    retreat: bool = True
    """Back out along the approach to the pre-cut pose after the cut."""
    rail_axis: tuple[float, float, float] = (0.0, 1.0, 0.0)
    """Direction of the platform's rail (along the plant row) in the base frame."""
    rail_range: float = 0.6
    """[m] farthest rail shift searched when no cut pose is reachable (0: no search)."""
    rail_step: float = 0.05
    """[m] spacing of the rail shifts tried, nearest first."""

    def validate(self) -> None:
        _check(self)


@dataclass(frozen=True)
class IKConfig:
    """Inverse kinematics of the pre-cut and cut poses."""

    ik_random_seeds: int = 6
    """Random seeds per pose, after q_start and q_home."""
    ik_max_solutions: int = 2
    """Distinct pre-cut solutions kept per cut pose."""
    max_goals: int = 6
    """Stop collecting pre-cut goals when this many are valid."""

    def validate(self) -> None:
        _check(self)


@dataclass(frozen=True)
class PlannerConfig:
    """OMPL planning of the approach, and the start state."""

    name: str = "RRTConnect"
    """OMPL planner, one of PLANNERS (the flat name of earlier releases: ``planner``)."""
    planner_time: float = 3.0
    """[s] planner time limit: a guard for a slow machine (``planner_iterations`` ends a search
    first on this one)."""
    planner_iterations: int = 1000
    """OMPL planner loop iterations per search (0: the time limit alone). Iterations, not
    seconds, so that a run repeats exactly under any machine load; ~0.3-0.8 s here."""
    simplify_time: float = 0.05
    """[s] OMPL path simplification budget."""
    planner_range: float = 0.0
    """[rad] RRT step size (0: OMPL default)."""
    plan_resolution: float = 0.03
    """[rad] OMPL's motion-check step."""
    repairs: int = 2
    """Replans with finer motion checks when a path fails the dense check."""
    seed: int = 0
    """Seeds the IK random seeds and OMPL."""
    start_escape: float = 0.3
    """[rad] when q_start overlaps only soft or perceived obstacles (cloud voxels, leaves,
    non-target fruits), the first motion may pass through them for at most this far (max
    |dq| from q_start) on a straight line towards a goal or home; 0: such a start is
    start_invalid. Hard geometry (stems, peduncles, structure, floor) at q_start always is."""

    def validate(self) -> None:
        _check(self)


@dataclass(frozen=True)
class TimingConfig:
    """Ruckig time parameterisation."""

    dt: float = 0.004
    """[s] trajectory sample period."""
    blend: bool = True
    """Blend through waypoints with via-velocities (re-checked), else stop at each."""
    speed_scale: float = 1.0
    """Fraction of the robot's velocity and acceleration limits the trajectory is timed with
    (< 1 when the arm pushes through leaves, ``PipelineConfig.leaf_speed``)."""
    timing_repairs: int = 5
    """Re-timings after a failed dense check (halve, then zero the via-speeds at the failing
    segment's ends); the last one is stop-and-go."""

    def validate(self) -> None:
        _check(self)


@dataclass(frozen=True)
class ValidateConfig:
    """The dense re-check of every trajectory before it is returned."""

    check_resolution: float = 0.01
    """[rad] max joint step between dense validation checks."""
    margin_repair: float = 0.003
    """[m] when even the stop-and-go trajectory fails the dense check (the path grazes an
    obstacle between check points), plan once more with the margin grown by this (0: off)."""

    def validate(self) -> None:
        _check(self)


@dataclass(frozen=True)
class MotionConfig:
    """Every knob of the motion stage, in one section per step (``configs/motion.yaml``).

    The flat names of earlier releases (``config.margin``, ``config.planner_time``) still read
    through to their section; ``config.with_(margin=...)`` replaces them by name."""

    scene: SceneConfig = field(default_factory=SceneConfig)
    cut_pose: CutPoseConfig = field(default_factory=CutPoseConfig)
    ik: IKConfig = field(default_factory=IKConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    timing: TimingConfig = field(default_factory=TimingConfig)
    validate: ValidateConfig = field(default_factory=ValidateConfig)

    def __post_init__(self) -> None:
        if self.planner.plan_resolution < self.validate.check_resolution:
            raise ConfigError("must be >= validate.check_resolution", field="planner.plan_resolution")

    def __getattr__(self, name: str) -> Any:
        section = _SECTION_OF.get(name)
        if section is None:
            raise AttributeError(f"MotionConfig has no field or section {name!r}")
        return getattr(getattr(self, section), name)

    def with_(self, **changes: Any) -> MotionConfig:
        """A copy with fields replaced by their (flat) names, each in its own section."""
        by_section: dict[str, dict[str, Any]] = {}
        for name, value in changes.items():
            section = _SECTION_OF.get(name)
            if section is None:
                raise ConfigError(f"unknown motion field {name!r}", field=name)
            by_section.setdefault(section, {})["name" if name == "planner" else name] = value
        return replace(self, **{s: replace(getattr(self, s), **kw) for s, kw in by_section.items()})


POINTS_DILATIONS = ("voxel", "exact", "sparse", "vertical")

SECTIONS: dict[str, type] = {"scene": SceneConfig, "cut_pose": CutPoseConfig, "ik": IKConfig,
                             "planner": PlannerConfig, "timing": TimingConfig, "validate": ValidateConfig}
_SECTION_OF: dict[str, str] = {f.name: s for s, cls in SECTIONS.items() for f in fields(cls)}
_SECTION_OF["planner"] = "planner"  # the flat name of PlannerConfig.name


def _check(section: Any) -> None:
    """Each section's own range checks (the one across sections is MotionConfig.__post_init__)."""
    have = {f.name for f in fields(section)}

    def get(name: str) -> Any:
        return getattr(section, name)

    # the checks of the flat config, each where its fields live
    if "margin_repair" in have and get("margin_repair") < 0:
        raise ConfigError(f"must be >= 0, got {get('margin_repair')}", field="margin_repair")
    if "pedicel_brush_diameter" in have and get("pedicel_brush_diameter") < 0:
        raise ConfigError(f"must be >= 0 [m], got {get('pedicel_brush_diameter')}", field="pedicel_brush_diameter")
    if "target_fruit_margin" in have and get("target_fruit_margin") < 0:
        raise ConfigError(f"must be >= 0, got {get('target_fruit_margin')}", field="target_fruit_margin")
    for name in ("margin", "points_voxel", "unseen_voxel", "backoff", "approach_step", "planner_time", "check_resolution",
                 "plan_resolution", "dt", "approach_cone_deg"):
        if name in have and get(name) <= 0:
            raise ConfigError(f"must be > 0, got {get(name)}", field=name)
    if "points_dilation" in have and get("points_dilation") not in POINTS_DILATIONS:
        raise ConfigError(f"unknown points_dilation {get('points_dilation')!r} (valid: {', '.join(POINTS_DILATIONS)})",
                          field="points_dilation")
    if "unseen_reach" in have and get("unseen_reach") is not None and get("unseen_reach") <= 0:
        raise ConfigError(f"must be > 0 [m] or null (no limit), got {get('unseen_reach')}", field="unseen_reach")
    if "planner_iterations" in have and get("planner_iterations") < 0:
        raise ConfigError(f"must be >= 0 (0: the time limit alone), got {get('planner_iterations')}",
                          field="planner_iterations")
    if isinstance(section, PlannerConfig) and section.name not in PLANNERS:
        raise ConfigError(f"unknown planner {section.name!r} (valid: {', '.join(PLANNERS)})", field="name")
    if "cut_fraction_range" in have:
        lo, hi = get("cut_fraction_range")
        if not 0.0 <= lo <= hi <= 1.0:
            raise ConfigError(f"needs 0 <= lo <= hi <= 1, got {get('cut_fraction_range')}", field="cut_fraction_range")
    if "approach_cone_deg" in have and get("approach_cone_deg") > 90:
        raise ConfigError(f"must be <= 90 (the approach faces the robot), got {get('approach_cone_deg')}",
                          field="approach_cone_deg")
    for name in ("approach_angles", "max_cut_candidates", "ik_max_solutions", "max_goals"):
        if name in have and get(name) < 1:
            raise ConfigError(f"must be >= 1, got {get(name)}", field=name)
    if "more_cut_candidates" in have and get("more_cut_candidates") < 0:
        raise ConfigError(f"must be >= 0, got {get('more_cut_candidates')}", field="more_cut_candidates")
    if "speed_scale" in have and not 0 < get("speed_scale") <= 1:
        raise ConfigError(f"must be in (0, 1], got {get('speed_scale')}", field="speed_scale")
    if "rail_range" in have:
        if get("rail_range") < 0 or get("rail_step") <= 0:
            raise ConfigError(f"needs rail_range >= 0 and rail_step > 0 [m], got {get('rail_range')}, {get('rail_step')}",
                              field="rail_range")
        if float(np.linalg.norm(get("rail_axis"))) < 1e-9:
            raise ConfigError(f"must be a nonzero direction, got {list(get('rail_axis'))}", field="rail_axis")
    if "start_escape" in have and get("start_escape") < 0:
        raise ConfigError(f"must be >= 0, got {get('start_escape')}", field="start_escape")
    for name in ("ik_random_seeds", "repairs", "timing_repairs", "refine_seeds", "refine_rounds"):
        if name in have and get(name) < 0:
            raise ConfigError(f"must be >= 0, got {get(name)}", field=name)


def _nest_flat(data: Any, path: Path) -> Any:
    """The parsed motion.yaml with the flat keys of earlier releases moved into their sections
    (a warning names the file); anything else as it is."""
    if not isinstance(data, dict):
        return data
    flat = [k for k in data if k in _SECTION_OF and not (k == "planner" and isinstance(data[k], dict))]
    if not flat:
        return data
    import warnings

    # stacklevel: this, load_config, load_motion_config, its caller
    warnings.warn(f"{path}: flat motion keys {flat} are read into their sections "
                  f"({', '.join(sorted({_SECTION_OF[k] for k in flat}))}); nest them", stacklevel=4)
    nested = {k: dict(v) if isinstance(v, dict) else v for k, v in data.items() if k not in flat}
    for k in flat:
        section = _SECTION_OF[k]
        if not isinstance(nested.get(section, {}), dict):
            break
        nested.setdefault(section, {})["name" if k == "planner" else k] = data[k]
    return nested


def load_motion_config(path: str | Path | None = None) -> MotionConfig:
    """configs/motion.yaml (or ``path``) -> MotionConfig. Raises ConfigError.

    A file in the flat layout of earlier releases (``margin: 0.005`` at the top level) still
    loads: each flat key goes into its section, with a warning naming the file."""
    return load_config(path if path is not None else CONFIG_DIR / "motion.yaml", MotionConfig, prepare=_nest_flat)
