"""Cheap random fields for textures and sensor artefacts.

Generating ~2 M fresh random numbers and several smooth fields per frame would cost more than
the ray casting, so every field is a random crop (offset drawn from the frame's rng) of a fixed
bank built once per process from a constant seed: deterministic, and the crops are views.
"""

from __future__ import annotations

import functools

import numpy as np
from PIL import Image
from scipy.special import ndtr

_BANK = 1024  # bank side [px]; crops are at most 640x480
_BANK_SEED = 20261212


def _readonly(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


@functools.cache
def _white_bank(kind: str) -> np.ndarray:
    rng = np.random.default_rng([_BANK_SEED, 0 if kind == "normal" else 1])
    if kind == "normal":
        return _readonly(rng.standard_normal((_BANK, _BANK), dtype=np.float32))
    return _readonly(rng.random((_BANK, _BANK), dtype=np.float32))


@functools.cache
def _smooth_bank(scale_px: float, uniform: bool) -> np.ndarray:
    """Zero-mean unit-std noise with blobs of ~scale_px (bicubic upsampling of an iid grid);
    with ``uniform`` mapped to a uniform [0, 1] marginal (so thresholds give blob masks)."""
    if uniform:
        return _readonly(ndtr(_smooth_bank(scale_px, False)).astype(np.float32))
    rng = np.random.default_rng([_BANK_SEED, 2, int(scale_px * 100)])
    g = int(np.ceil(_BANK / scale_px)) + 2
    coarse = rng.standard_normal((g, g)).astype(np.float32)
    big = int(round(g * scale_px))
    f = np.asarray(Image.fromarray(coarse).resize((big, big), Image.Resampling.BICUBIC), dtype=np.float32)
    f = f[:_BANK, :_BANK]
    f = (f - f.mean()) / max(float(f.std()), 1e-6)
    return _readonly(np.ascontiguousarray(f))


def _crop(bank: np.ndarray, rng: np.random.Generator, shape: tuple[int, int]) -> np.ndarray:
    H, W = shape
    if H > _BANK or W > _BANK:
        raise ValueError(f"noise fields are limited to {_BANK}x{_BANK} px, asked for {W}x{H}")
    oy, ox = rng.integers(0, _BANK - H + 1), rng.integers(0, _BANK - W + 1)
    return bank[oy : oy + H, ox : ox + W]


def white_normal(rng: np.random.Generator, shape: tuple[int, int]) -> np.ndarray:
    """(H, W) standard-normal float32 noise (read-only view)."""
    return _crop(_white_bank("normal"), rng, shape)


def white_uniform(rng: np.random.Generator, shape: tuple[int, int]) -> np.ndarray:
    """(H, W) uniform [0, 1) float32 noise (read-only view)."""
    return _crop(_white_bank("uniform"), rng, shape)


def smooth_field(rng: np.random.Generator, shape: tuple[int, int], scale_px: float, uniform: bool = False) -> np.ndarray:
    """(H, W) float32 spatially correlated noise with blobs of about ``scale_px`` pixels:
    zero-mean unit-std, or with ``uniform`` a uniform [0, 1] marginal (read-only view)."""
    return _crop(_smooth_bank(float(scale_px), uniform), rng, shape)
