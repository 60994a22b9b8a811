"""A harvest cycle: every ripe truss of a plant in turn, never the same truss twice.

A robot cell calls :meth:`HarvestCycle.plan` with each new frame (the look, then cut protocol
included: a ``look`` answer is followed by a call with the look frame) and
:meth:`HarvestCycle.cut_done` once the robot has executed a cut; the cycle remembers where each
cut truss was (its P3 in the base frame), so a truss already cut, or its stub, is never
targeted again. The cycle ends when a plan answers anything but ``ok`` or ``look``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from harvest.pick.pipeline import PickPlan, PipelineConfig, plan_pick, to_base
from harvest.types import Frame, PlanStatus


@dataclass
class HarvestCycle:
    robot: Any
    config: PipelineConfig | None = None
    use_labels: bool = False
    picked: list[np.ndarray] = field(default_factory=list)
    """Base-frame P3 of every truss cut so far."""

    def plan(self, frames: Frame | Sequence[Frame], q_start: np.ndarray | None = None, *,
             look_frame: bool | None = None) -> PickPlan:
        """The next answer (cut, look or the reason there is none) for a truss not cut yet."""
        return plan_pick(frames, self.robot, q_start, self.config, use_labels=self.use_labels, look_frame=look_frame,
                         picked=tuple(self.picked))

    def cut_done(self, plan: PickPlan) -> None:
        """Record that ``plan``'s cut was executed: its truss is gone."""
        if plan.status != PlanStatus.OK or plan.target is None:
            raise ValueError(f"only an executed cut can be recorded, got status {plan.status.value}")
        det = plan.detections[plan.target]
        self.picked.append(to_base(plan.T_base_camera, det.kpts3d["P3"]))
