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

_BANK = 1024  # bank side [px] for images of other widths than the bank's
_ROWS = 2560  # 3 x 720 colour rows fit (1280x720 capture)
_BANK_SEED = 20261212


def _readonly(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


@functools.cache
def _white_bank(kind: str, width: int) -> np.ndarray:
    rng = np.random.default_rng([_BANK_SEED, 0 if kind == "normal" else 1, width])
    shape = (_ROWS, width)
    if kind == "normal":
        return _readonly(rng.standard_normal(shape, dtype=np.float32))
    return _readonly(rng.random(shape, dtype=np.float32))


@functools.cache
def _smooth_bank(scale_px: float, uniform: bool, width: int) -> np.ndarray:
    """Zero-mean unit-std noise with blobs of ~scale_px (bicubic upsampling of an iid grid);
    with ``uniform`` mapped to a uniform [0, 1] marginal (so thresholds give blob masks)."""
    if uniform:
        return _readonly(ndtr(_smooth_bank(scale_px, False, width)).astype(np.float32))
    rng = np.random.default_rng([_BANK_SEED, 2, int(scale_px * 100), width])
    gh, gw = int(np.ceil(_ROWS / scale_px)) + 2, int(np.ceil(width / scale_px)) + 2
    coarse = rng.standard_normal((gh, gw)).astype(np.float32)
    big = Image.fromarray(coarse).resize((int(round(gw * scale_px)), int(round(gh * scale_px))), Image.Resampling.BICUBIC)
    f = np.asarray(big, dtype=np.float32)[:_ROWS, :width]
    f = (f - f.mean()) / max(float(f.std()), 1e-6)
    return _readonly(np.ascontiguousarray(f))


def _crop(bank: np.ndarray, rng: np.random.Generator, shape: tuple[int, int]) -> np.ndarray:
    """A random block of whole rows: contiguous in memory, so ``ravel()`` costs nothing."""
    H, W = shape
    if H > bank.shape[0] or W != bank.shape[1]:
        raise ValueError(f"noise fields are limited to {bank.shape[0]} rows, asked for {W}x{H}")
    oy = rng.integers(0, bank.shape[0] - H + 1)
    return bank[oy : oy + H]


def white_normal(rng: np.random.Generator, shape: tuple[int, int]) -> np.ndarray:
    """(H, W) standard-normal float32 noise (read-only view)."""
    return _crop(_white_bank("normal", shape[1]), rng, shape)


def white_uniform(rng: np.random.Generator, shape: tuple[int, int]) -> np.ndarray:
    """(H, W) uniform [0, 1) float32 noise (read-only view)."""
    return _crop(_white_bank("uniform", shape[1]), rng, shape)


def smooth_field(rng: np.random.Generator, shape: tuple[int, int], scale_px: float, uniform: bool = False) -> np.ndarray:
    """(H, W) float32 spatially correlated noise with blobs of about ``scale_px`` pixels:
    zero-mean unit-std, or with ``uniform`` a uniform [0, 1] marginal (read-only view)."""
    return _crop(_smooth_bank(float(scale_px), uniform, shape[1]), rng, shape)


def blur3(planes: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian-like blur of (C, H, W) float32 planes with std ``sigma`` [px] over H and W:
    one or two passes of the 3-tap kernel [a, 1 - 2a, a] (variance 2a per pass)."""
    if sigma <= 0.05:
        return planes
    passes = 1 if sigma <= 0.75 else 2
    a = np.float32(sigma * sigma / (2 * passes))
    b = np.float32(1.0) - 2 * a
    x = planes
    for _ in range(passes):
        for ax in (1, 2):
            y = x * b
            lo = [slice(None)] * 3
            hi = [slice(None)] * 3
            lo[ax], hi[ax] = slice(0, -1), slice(1, None)
            y[tuple(hi)] += a * x[tuple(lo)]
            y[tuple(lo)] += a * x[tuple(hi)]
            edge = [slice(None)] * 3
            for i in (0, -1):  # replicate the border
                edge[ax] = slice(i, i + 1) if i == 0 else slice(-1, None)
                y[tuple(edge)] += a * x[tuple(edge)]
            x = y
    return x
