"""Typed training configuration (``configs/train.yaml``); importable without torch."""

from __future__ import annotations

from dataclasses import dataclass, field, fields

from harvest.errors import ConfigError


@dataclass(frozen=True)
class TrainConfig:
    seed: int = 0
    """Seeds torch, numpy and the batch order."""
    train_seeds: tuple[int, int] = (0, 3000)
    """Generator seeds [low, high) of the training frames."""
    val_seeds: tuple[int, int] = (100000, 100060)
    """Held-out generator seeds [low, high) for the per-epoch validation loss."""
    train_split: str = "train"
    """Generator split of the training frames (harvest.scene.split): never the held-out regions."""
    val_split: str = "heldout"
    """Generator split of the validation frames."""
    epochs: int = 15
    phases: tuple[float, float] = (0.34, 0.67)
    """Ends of phases 1 and 2 as fractions of ``epochs`` (paper: 40/120 and 80/120)."""
    batch: int = 16
    """Frames per step."""
    max_patches: int = 32
    """ZCF patches per step (sampled from the batch's bunches)."""
    lr: float = 2.0e-3
    weight_decay: float = 1.0e-4
    threads: int = 2
    render_workers: int = 2
    device: str = "cpu"
    """torch device: 'cpu' (default, what CI and this machine run) or 'cuda' (a GPU machine)."""
    bf16: bool = True
    """bf16 autocast + channels_last (1.7-2.4x faster on this AMX CPU)."""
    rpn_width: int = 48
    kpn_width: int = 64
    kfp: bool = True
    """Keypoint-focused processing in the KPN (ablation switch)."""
    cache: str = ""
    """Rendered training set (.npz); empty: ``<out>/train_cache.npz``, rendered if missing."""
    aug_color: float = 1.0
    """Strength of image-space colour augmentation (0 = off)."""
    aug_depth: float = 1.0
    """Strength of image-space depth noise / hole augmentation (0 = off)."""
    aug_style: float = 0.0
    """Strength (a probability scale, 0-1) of appearance augmentation past any one renderer:
    tone curves, any hue, channel permutations, grey (``harvest.train.augment``; 0 = off)."""
    aug_style_patches: bool | float = True
    """Whether ``aug_style`` recolours the keypoint head's patches too (else the RPN's frame only:
    the head keeps the colour cue that tells a green peduncle from a red fruit); a number in
    [0, 1]: the share of frames whose patches take their frame's style."""
    render: dict[str, float] = field(default_factory=dict)
    """Overrides of ``configs/render.yaml`` for the training frames (not the validation ones), e.g.
    ``{style_share: 0.6, close_share: 0.35}``: appearance styles and close views."""
    init: str = ""
    """A ``checkpoint.pt`` whose RPN/KPN weights start this run (fine-tuning: a fresh optimiser and
    schedule), or a ``tpmv2_rpn.onnx`` (its ``tpmv2_kpn.onnx`` beside it: the shipped graphs, whose
    folded BatchNorms then stay frozen, ``harvest.train.onnx_init``); empty: random initialisation."""

    def validate(self) -> None:
        for name in ("train_seeds", "val_seeds"):
            lo, hi = getattr(self, name)
            if not 0 <= lo < hi:
                raise ConfigError(f"must be [low, high) with 0 <= low < high, got {[lo, hi]}", field=name)
        if self.train_seeds[1] > self.val_seeds[0] and self.val_seeds[1] > self.train_seeds[0]:
            raise ConfigError("training and validation seeds overlap", field="val_seeds")
        if not 0 < self.phases[0] <= self.phases[1] <= 1:
            raise ConfigError(f"need 0 < p1 <= p2 <= 1, got {list(self.phases)}", field="phases")
        for name in ("epochs", "batch", "max_patches", "threads", "render_workers", "rpn_width", "kpn_width"):
            if getattr(self, name) < 1:
                raise ConfigError("must be >= 1", field=name)
        from harvest.scene.split import SPLITS

        for name in ("train_split", "val_split"):
            if getattr(self, name) not in SPLITS:
                raise ConfigError(f"'{getattr(self, name)}' is not a split (valid: {', '.join(SPLITS)})", field=name)
        if self.device not in ("cpu", "cuda") and not self.device.startswith("cuda:"):
            raise ConfigError(f"'{self.device}' is not valid (valid: cpu, cuda, cuda:N)", field="device")
        from harvest.scene.render_config import RenderConfig

        known = {f.name for f in fields(RenderConfig)}
        for k in self.render:
            if k not in known:
                raise ConfigError(f"'{k}' is not a render.yaml field", field=f"render.{k}")
        if self.lr <= 0:
            raise ConfigError("must be > 0", field="lr")
        if not 0.0 <= self.aug_style <= 1.0:
            raise ConfigError(f"must be within [0, 1] (a probability scale), got {self.aug_style}", field="aug_style")
        if not 0.0 <= float(self.aug_style_patches) <= 1.0:
            raise ConfigError(
                f"must be true, false or a share within [0, 1], got {self.aug_style_patches}", field="aug_style_patches"
            )


PHASE_WEIGHTS = ((1.0, 0.1, 0.1), (0.5, 1.0, 0.5), (0.1, 0.1, 1.0))
"""(box, 3D box delta, keypoint) loss weights of the three phases (paper §2.4); the RPN is frozen
in phase 3. Phase 1 gives the delta head 0.1 (the paper does not name it there)."""


def phase_of(epoch: int, cfg: TrainConfig) -> int:
    """0, 1 or 2 for a 0-based epoch."""
    f = (epoch + 0.5) / cfg.epochs
    return 0 if f < cfg.phases[0] else (1 if f < cfg.phases[1] else 2)
