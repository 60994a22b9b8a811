"""Training of the TPMv2 network (optional extra ``[train]``: torch is imported lazily).

``train(config, out_dir, resume)`` renders the generator frames, runs the three-phase schedule
and exports the two ONNX graphs; ``TrainConfig`` is loaded from ``configs/train.yaml``.
"""

from __future__ import annotations

from pathlib import Path

from harvest.train.train_config import TrainConfig


def train(config: TrainConfig, out_dir: Path, resume: bool = False) -> Path:
    """See :func:`harvest.train.train.train`; raises MissingDependencyError without torch."""
    from harvest.train.train import train as _train

    return _train(config, out_dir, resume)


__all__ = ["TrainConfig", "train"]
