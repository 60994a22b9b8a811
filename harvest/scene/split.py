"""Train / held-out splits by whole parameter regions, not by seed.

A config's ``heldout`` maps a range field to a sub-range at one end of it, e.g.
``knee_length: [0.065, 0.08]`` inside ``knee_length: [0.03, 0.08]``. The **train** split samples
every such field from what is left (``[0.03, 0.065]``), so training never sees the region. The
**heldout** split puts each frame's chosen dimensions (at least one, each with probability 1/2)
inside their regions and draws the rest as training does. **all** uses the full ranges.

Categorical knobs (the camera model) work the same way through ``RenderConfig.heldout_cameras``.

The **style** split holds out appearance, not geometry: it draws the train split's ranges, but
every frame is styled (``RenderConfig.style_share`` 1) with a shading mode from
``RenderConfig.heldout_shading``, which the train and held-out splits never draw.
"""

from __future__ import annotations

import dataclasses
from typing import Any, TypeVar

import numpy as np

from harvest.errors import ConfigError

SPLITS = ("all", "train", "heldout", "style")
T = TypeVar("T")


def check_heldout(cfg: Any, heldout: dict[str, tuple[float, float]]) -> None:
    """Each held-out region is a proper sub-range at one end of its field's range."""
    names = {f.name for f in dataclasses.fields(cfg)}
    for name, region in heldout.items():
        if name not in names or not isinstance(getattr(cfg, name), tuple):
            valid = sorted(n for n in names if isinstance(getattr(cfg, n), tuple))
            raise ConfigError(f"'{name}' is not a range field (valid: {', '.join(valid)})", field=f"heldout.{name}")
        lo, hi = getattr(cfg, name)
        a, b = region
        at_end = (np.isclose(a, lo) and b < hi) or (np.isclose(b, hi) and a > lo)
        ordered = a <= b if isinstance(lo, int) else a < b  # integer ranges are inclusive
        if not (lo <= a and ordered and b <= hi and at_end):
            raise ConfigError(f"must be a sub-range at one end of {name} {[lo, hi]}, got {[a, b]}",
                              field=f"heldout.{name}")


def _rest(full: tuple[float, float], region: tuple[float, float]) -> tuple[float, float]:
    lo, hi = full
    a, b = region
    step = 1 if isinstance(lo, int) else 0  # integer ranges are inclusive
    return (b + step, hi) if np.isclose(a, lo) else (lo, a - step)


def _typed(full: tuple, value: tuple[float, float]) -> tuple:
    return tuple(type(f)(v) for f, v in zip(full, value))


def split_dims(*cfgs: Any) -> list[tuple[int, str]]:
    """(config index, name) of every held-out dimension of ``cfgs`` (cameras count as one)."""
    dims = [(i, n) for i, c in enumerate(cfgs) for n in sorted(c.heldout)]
    dims += [(i, "camera") for i, c in enumerate(cfgs) if getattr(c, "heldout_cameras", ())]
    return dims


def choose_heldout(rng: np.random.Generator, dims: list[tuple[int, str]]) -> set[tuple[int, str]]:
    """The dimensions a held-out frame draws from their regions: each with p = 1/2, at least one."""
    if not dims:
        return set()
    pick = rng.random(len(dims)) < 0.5
    if not pick.any():
        pick[int(rng.integers(len(dims)))] = True
    return {d for d, p in zip(dims, pick) if p}


def apply_split(cfg: T, split: str, chosen: set[str] | None = None) -> T:
    """``cfg`` with its ranges restricted for ``split``; ``chosen`` names the dimensions a
    held-out frame draws inside their regions (see :func:`choose_heldout`)."""
    if split not in SPLITS:
        raise ConfigError(f"'{split}' is not a split (valid: {', '.join(SPLITS)})", field="split")
    heldout: dict[str, tuple[float, float]] = getattr(cfg, "heldout", {})
    if split == "all":
        return cfg
    chosen = chosen or set()
    out: dict[str, Any] = {}
    for name, region in heldout.items():
        full = getattr(cfg, name)
        inside = split == "heldout" and name in chosen
        out[name] = _typed(full, region if inside else _rest(full, region))
    cams = getattr(cfg, "heldout_cameras", ())
    if cams:
        all_cams = cfg.cameras  # type: ignore[attr-defined]
        if split == "heldout" and "camera" in chosen:
            out["cameras"] = tuple(c for c in all_cams if c in cams)
        else:
            out["cameras"] = tuple(c for c in all_cams if c not in cams)
    held_styles = getattr(cfg, "heldout_shading", ())
    if held_styles:
        modes = cfg.shading_modes  # type: ignore[attr-defined]
        if split == "style":
            out["shading_modes"], out["style_share"] = tuple(held_styles), 1.0
        else:
            out["shading_modes"] = tuple(m for m in modes if m not in held_styles)
    return dataclasses.replace(cfg, **out)  # type: ignore[type-var]
