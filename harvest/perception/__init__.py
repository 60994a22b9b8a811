"""Perception: frame -> bunch detections (TPMv2 network, or the geometric fallback)."""

from __future__ import annotations

from pathlib import Path

from harvest.errors import HarvestError
from harvest.types import DetectionResult, Frame

METHODS = ("auto", "tpmv2", "geometric")


def detect(frame: Frame, method: str = "auto", model: str | Path | None = None) -> DetectionResult:
    """Detect every tomato bunch in ``frame``.

    ``auto`` runs the shipped TPMv2 model and falls back to the geometric method, with a warning,
    when the model is missing or corrupt (per-bunch and per-keypoint fallbacks live in
    ``harvest.perception.auto``). Every detection's ripeness (truss and fruits, with its sigma)
    is measured from colour by ``harvest.perception.ripeness``, whatever the method. ``model`` is the TPMv2 RPN ``.onnx`` (its KPN beside it) or a
    folder holding both; ``None`` means the shipped model.
    """
    if method not in METHODS:
        raise HarvestError(
            f"unknown detection method '{method}' (valid: {', '.join(METHODS)})", field="method"
        )
    from harvest.perception.ripeness import with_ripeness

    if method == "geometric":
        from harvest.perception.geometric import detect_geometric

        return with_ripeness(frame, detect_geometric(frame))
    if method == "tpmv2":
        from harvest.perception.tpmv2 import detect_tpmv2

        return with_ripeness(frame, detect_tpmv2(frame, Path(model) if model is not None else None))
    from harvest.perception.auto import detect_auto

    return with_ripeness(frame, detect_auto(frame, Path(model) if model is not None else None))


__all__ = ["METHODS", "detect"]
