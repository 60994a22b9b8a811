"""Typed config of the pick pipeline (``configs/pipeline.yaml``): perception method, targets,
ripeness, perception margins, the cloud, the look (``look:``), and the cut-pose budget.

Its own module so that a config can be loaded and edited without importing the pipeline."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from harvest.config import CONFIG_DIR, load_config
from harvest.pick.look import LookConfig


@dataclass(frozen=True)
class PipelineConfig:
    """configs/pipeline.yaml"""

    method: str = "auto"
    """Perception method: auto | tpmv2 | geometric."""
    max_targets: int = 3
    """How many candidate bunches to try, best first, before giving up."""
    min_score: float = 0.3
    """Detections below this score are obstacles only, never targets."""
    reach: float = 1.0
    """Distance from the base origin beyond which a bunch counts as unreachable [m]."""
    comfort: float = 0.75
    """Bunches farther than this from the base origin rank lower, by w_reach per meter [m]."""
    w_reach: float = 2.0
    ripe_min: float = 0.5
    """The harvest rule: a truss is a target only if its ripeness - ripe_k * sigma >= ripe_min
    (0 green .. 1 red; 0.5 is half-way from green to red, harvest.perception.ripeness) ..."""
    ripe_k: float = 1.5
    """... measured with this many sigmas to spare (from labels sigma is 0) ..."""
    ripe_fruit_min: float = 0.2
    """... and every fruit whose colour was measured is past the breaker stage (>= this)."""
    w_ripeness: float = 1.0
    w_visibility: float = 0.5
    w_score: float = 0.5
    w_facing: float = 0.5
    """Weight of how much the peduncle points towards the robot (front poses are easier to reach)."""
    cloud_voxel: float = 0.02
    """Voxel size of the frame point cloud added as obstacles [m]."""
    cloud_min_range: float = 0.16
    """Depth nearer than this is junk: below a RealSense D4xx's minimum range at 640x480 [m]."""
    cloud_max_range: float = 1.2
    """Depth beyond which points are ignored (background rows, walls) [m]."""
    cloud_min_support: int = 8
    """Depth samples a voxel's 3x3x3 neighbourhood must hold to count (speckle, flying pixels)."""
    self_filter_pad: float = 0.04
    """Cloud points this close to the robot's body at q_start are the robot itself [m]; at
    least the motion margin plus the voxel, so no cloud voxel overlaps the start."""
    cloud_explain_k: float = 0.0
    """Cloud points within a fruit's (peduncle's) radius + cloud_explain_floor + this many
    sigma3d of its keypoint are explained by the skeleton and dropped; stem points never are.
    0: a skeleton explains its nominal geometry only; grown by its sigma, a skeleton misplaced
    by 2-3 cm explained away the real peduncle beside it (stage 9, validation 100005)."""
    cloud_explain_floor: float = 0.012
    """[m] depth noise plus the voxel centroid's offset from the surface."""
    cloud_explain_max: float = 0.02
    """[m] cap on the k * sigma3d part: a fruit placed 5-7 cm off (sigma3d of a 'sphere' or 'dc'
    keypoint) would otherwise explain away every point within ~15 cm of it, a neighbour's
    undetected fruit included."""
    use_cloud: bool = True
    unseen_space: bool = False
    """Unseen space is not free (``harvest.pick.unseen``): the workspace cells no frame's depth
    rays carved (behind surfaces, outside every view; not the aisle behind the far camera, not
    the robot where it stands) are obstacles for the arm, except near the cut."""
    hidden_stems: bool = True
    """Every vertical line the cloud shows (a stem or twine, detected bunch or not) continues up
    and down through the space no frame carved, as a widening stem capsule, until the rays
    prove a cell empty (``harvest.pick.unseen.hidden_stems``)."""
    unseen_outside_view: bool = True
    """With ``unseen_space``: the cells outside every frame's picture are unknown too (False:
    free; only the space behind the surfaces a frame saw is unknown)."""
    push_leaves: bool = True
    """When the arm finds no way in with every cloud point hard (IK or planner failure), plan
    once more with the cloud points on flat sheets (leaves; not stems, twine or wires, which
    are line-like, nor fruits, which are curved: ``harvest.pick.cloud.leaf_mask``) pushed aside,
    at ``leaf_speed``; the plan says so (``motion.info['pushes_leaves']``)."""
    leaf_speed: float = 0.5
    """Fraction of the velocity and acceleration limits when pushing through leaves."""
    labels_points_dilation: str = "vertical"
    """The motion scene's ``points_dilation`` when planning from labels (the motion config's
    from frames): the labelled skeletons explain the cloud's points away exactly, so only
    what may be a barely resolved twine or stem keeps the whole-voxel clearance; a perceived
    cut zone 3-4 cm off explains away parts of what the jaws then meet."""
    fit_stems: bool = True
    """Follow each detected bunch's stem through the cloud, from stem_z_range[0] (floor) to
    stem_z_range[1] (wire); the fitted capsules are obstacles beside the straight prior."""
    keep_verticals: bool = True
    """Cloud points near a cut zone that continue vertically (twine, stems) become obstacles
    the motion stage does not clear around the cut (it clears loose points, leaves, there)."""
    keep_verticals_reach: float = 0.1
    """[m] from a candidate's P3."""
    stem_z_range: tuple[float, float] = (-0.35, 1.25)
    """[m] base-frame heights between which a stem runs (floor to wire)."""
    perception_margin: float = 0.01
    """Fallback when detections carry no sigma3d: added to the motion margins (target fruits
    included) when the skeleton comes from perception rather than labels [m]."""
    margin_k: float = 1.0
    """With sigma3d: the extra motion margin for an attempted target is
    clip(margin_k * sigma, margin_lo, margin_hi), sigma the largest of its cut zone (P3, P4);
    the target's fruits get clip(margin_k * their median sigma, margin_lo, fruit_margin_hi)."""
    margin_lo: float = 0.002
    """[m]"""
    margin_hi: float = 0.01
    """[m]"""
    fruit_margin_hi: float = 0.006
    """[m] the target's fruits crowd the cut: a smaller cap than the other obstacles'."""
    cut_candidate_budget: tuple[int, ...] = (8, 3, 2)
    """max_cut_candidates for the 1st, 2nd, ... target tried (fail fast: lower-ranked targets
    get a smaller search); the last value repeats."""
    stem_radius: float = 0.007
    """Radius assumed for detected stems [m]."""
    peduncle_radius: float = 0.004
    """Radius assumed for detected peduncles [m]."""
    default_fruit_radius: float = 0.025
    """Used when a detection carries no fruit radius [m]."""
    look: LookConfig = field(default_factory=LookConfig)
    """Look, then cut: when and how the wrist camera takes a close look (harvest.pick.look)."""

    def validate(self) -> None:
        from harvest.perception import METHODS

        if self.method not in METHODS:
            raise ValueError(f"method '{self.method}' is not valid (valid: {', '.join(METHODS)})")
        if not 0.0 < self.leaf_speed <= 1.0:
            raise ValueError(f"leaf_speed must lie in (0, 1], got {self.leaf_speed}")
        if not (0.0 <= self.ripe_min <= 1.0 and 0.0 <= self.ripe_fruit_min <= 1.0):
            raise ValueError("ripe_min and ripe_fruit_min must lie in [0, 1]")
        if self.ripe_k < 0:
            raise ValueError(f"ripe_k must be >= 0, got {self.ripe_k}")
        if self.max_targets < 1:
            raise ValueError("max_targets must be >= 1")
        for name in ("reach", "cloud_voxel", "cloud_max_range", "stem_radius", "peduncle_radius", "default_fruit_radius"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be > 0")
        if not 0 <= self.cloud_min_range < self.cloud_max_range:
            raise ValueError(f"needs 0 <= cloud_min_range < cloud_max_range, got {self.cloud_min_range}, {self.cloud_max_range}")
        if not 0 <= self.margin_lo <= min(self.margin_hi, self.fruit_margin_hi):
            raise ValueError("needs 0 <= margin_lo <= margin_hi, fruit_margin_hi")
        self.look.validate()
        from harvest.motion.motion_config import POINTS_DILATIONS

        if self.labels_points_dilation not in POINTS_DILATIONS:
            raise ValueError(f"labels_points_dilation '{self.labels_points_dilation}' is not valid "
                             f"(valid: {', '.join(POINTS_DILATIONS)})")
        if not self.cut_candidate_budget or min(self.cut_candidate_budget) < 1:
            raise ValueError(f"cut_candidate_budget needs values >= 1, got {self.cut_candidate_budget}")


def load_pipeline_config(path: str | Path | None = None) -> PipelineConfig:
    return load_config(path or CONFIG_DIR / "pipeline.yaml", PipelineConfig)


