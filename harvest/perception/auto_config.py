"""Typed configuration of ``--method auto`` (``configs/auto.yaml``): how the two proposal
sources are merged and the fitted bunch score (``benchmarks/fit_auto_score.py`` writes it)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from harvest.config import CONFIG_DIR, load_config
from harvest.errors import ConfigError

SCORE_FEATURES = ("rpn_score", "geo_score", "geo_match", "head_conf", "trusted_share", "cut_fit", "close")
"""Inputs of the bunch score, in the order of ``score_weights`` (harvest.perception.auto)."""


@dataclass(frozen=True)
class AutoConfig:
    proposal_iou: float = 0.3
    """A geometric bunch box overlapping an RPN box by more than this (2D IoU) is the same bunch:
    it is not proposed again, it only measures that one."""
    match_iou: float = 0.3
    """A keypoint-network detection and a geometric one overlapping by more are the same bunch."""
    nms_iou: float = 0.5
    """Final detections overlapping by more: the lower-scoring one is dropped."""
    nms_p3: float = 0.03
    """[m] final detections whose P3 lie this close are one bunch too (two boxes of one truss,
    say the RPN's and a geometric one over part of it): the lower-scoring one is dropped; as an
    obstacle it would stand where the other is cut."""
    head_min_conf: float = 0.15
    """Below this mean structure-keypoint confidence the head did not see a bunch it knows; the
    geometric detection of the same box is kept instead (with the head's fitted cut zone)."""
    cut_agree: float = 0.04
    """[m] the head's fitted P3 replaces a geometric one only this close to it (a fit 7 cm off,
    on a bunch cut by the image border, sent a held-out plan into a fruit)."""
    score_weights: tuple[float, ...] = (3.0, 3.0, 1.0, 2.0, 1.0, 0.5, 0.0)
    """Logistic weights over ``SCORE_FEATURES``."""
    score_bias: float = -3.0
    keep_score: float = 0.3
    """Operating point: detections scoring below are dropped (chosen on validation frames)."""
    fitted_on: str = ""
    """What the score was fitted on (frames, split, seeds, revision): provenance."""

    def validate(self) -> None:
        for name in ("proposal_iou", "match_iou", "nms_iou", "head_min_conf", "keep_score"):
            if not 0 <= getattr(self, name) <= 1:
                raise ConfigError(f"must lie in [0, 1], got {getattr(self, name)}", field=name)
        if len(self.score_weights) != len(SCORE_FEATURES):
            raise ConfigError(f"needs {len(SCORE_FEATURES)} weights ({', '.join(SCORE_FEATURES)}), "
                              f"got {len(self.score_weights)}", field="score_weights")
        for name in ("cut_agree", "nms_p3"):
            if getattr(self, name) <= 0:
                raise ConfigError(f"must be > 0 [m], got {getattr(self, name)}", field=name)


DEFAULT_AUTO_YAML = CONFIG_DIR / "auto.yaml"


def load_auto_config(path: str | Path | None = None) -> AutoConfig:
    """Load ``configs/auto.yaml`` (or ``path``) into a validated :class:`AutoConfig` (the
    defaults where the packaged file is absent)."""
    if path is None:
        if not DEFAULT_AUTO_YAML.exists():
            return AutoConfig()
        path = DEFAULT_AUTO_YAML
    return load_config(path, AutoConfig)
