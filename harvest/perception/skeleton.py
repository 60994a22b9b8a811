"""Bunch skeleton from fitted fruits and a stem line (TPMv2's 11 keypoints, camera frame).

The model, from tomato truss anatomy:
- fruits hang below the rachis on short pedicels, so each pedicel's attachment lies about
  ``0.9 r + pedicel`` above its fruit centre; the rachis is the line through those points;
- fruits are ordered along the rachis from the stem outwards (OA nearest the stem); flowers sit
  at nearly regular spacing, alternating sides, so gaps and same-side neighbours reveal missing
  fruits, whose letters are skipped (see :func:`fruit_slots`);
- the junction P3 sits on the stem about level with the uppermost fruit centre (the peduncle
  rises to the knee, the rachis then falls); the knee P4 lies a few cm out towards the fruits
  and a little higher; P5 ends the rachis at the last fruit's pedicel, above and inward of it;
- S2 is the junction on the stem axis, P3 one stem radius out along the peduncle (the label
  definition), S1 on the stem above S2 at the middle of the labellers' 7-11 cm;
- each fruit's pose axis (TPD: centre -> calyx) points at its pedicel attachment.
"""

from __future__ import annotations

import functools
import itertools
from typing import NamedTuple

import numpy as np

from harvest.geometry import closest_on_segment
from harvest.perception.fruits import Fruit
from harvest.perception.geometric_config import GeometricConfig
from harvest.perception.stem import StemLine
from harvest.types import FRUIT_NAMES


class Skeleton(NamedTuple):
    kpts3d: dict[str, np.ndarray]
    """name -> (3,) camera frame [m]."""
    fruit_radius: dict[str, float]
    fruit_axis: dict[str, np.ndarray]
    fruit_index: dict[str, int]
    """fruit name -> index into the bunch's fruit list."""


def _closest_on_line(p: np.ndarray, a: np.ndarray, d: np.ndarray) -> np.ndarray:
    return a + ((p - a) @ d) * d


def _horizontal(v: np.ndarray, up: np.ndarray) -> np.ndarray:
    return v - (v @ up) * up


def fruit_slots(t: np.ndarray, side: np.ndarray, cfg: GeometricConfig) -> tuple[list[int], float]:
    """Slot (letter) index of each fruit, given its distance ``t`` [m] from the knee along the
    rachis (ascending) and its side (+-1) of the rachis.

    Truss flowers sit at nearly regular spacing ``s`` along the rachis, the first about one
    spacing from the knee, alternating sides. A missing fruit leaves a gap; two neighbours on
    the same side also betray one. This picks the increasing slots and the spacing (within the
    physical range) that explain positions and sides best; returns (slots, spacing [m]).
    """
    n = len(t)
    n_slots = len(FRUIT_NAMES)
    best = list(range(n))
    if n == 0 or n >= n_slots:
        return best, float(np.mean(cfg.fruit_spacing))
    combos = _combos(n_slots, n)  # (M, n) increasing slot tuples
    sp = np.linspace(*cfg.fruit_spacing, 12)[:, None, None]  # (S, 1, 1)
    pos = ((t[None, None, :] - sp * (cfg.first_slot + combos[None])) ** 2).sum(-1) / sp[..., 0] ** 2  # (S, M)
    par = np.where(combos % 2 == 0, 1.0, -1.0)
    # relative parity: which side the first slot is on is not known
    mism = np.minimum((par != side).sum(1), (par != -side).sum(1))  # (M,)
    cost = pos + cfg.side_weight * mism[None]
    i, j = np.unravel_index(int(np.argmin(cost)), cost.shape)
    return combos[j].tolist(), float(sp[i, 0, 0])


@functools.cache
def _combos(n_slots: int, n: int) -> np.ndarray:
    return np.array(list(itertools.combinations(range(n_slots), n)))


def junction_prior(fruits: list[Fruit], stem: StemLine, up: np.ndarray, cfg: GeometricConfig):
    """(P3, P4, away): the junction on the stem level with the uppermost fruit centre, the knee
    out towards the fruits and up, and that horizontal unit direction."""
    C = np.array([f.centre for f in fruits])
    h_top = float(np.max(C @ up)) + cfg.junction_above_top
    du = float(stem.direction @ up)
    p3 = stem.point + stem.direction * ((h_top - stem.point @ up) / (du if abs(du) > 0.3 else 1.0))
    away = _horizontal(C.mean(0) - p3, up)
    if np.linalg.norm(away) < 1e-6:
        away = _horizontal(np.array([1.0, 0.0, 0.0]), up)
    away /= np.linalg.norm(away)
    return p3, p3 + up * cfg.knee_rise + away * cfg.knee_reach, away


def build_skeleton(
    fruits: list[Fruit],
    stem: StemLine,
    up: np.ndarray,
    cfg: GeometricConfig,
) -> Skeleton:
    """Keypoints of one bunch (see the module docstring)."""
    C = np.array([f.centre for f in fruits])
    R = np.array([f.radius for f in fruits])
    p3, p4, away = junction_prior(fruits, stem, up, cfg)
    # order along the rachis: projection on the knee -> farthest-fruit direction
    far = C[np.argmax(np.linalg.norm(C - p4, axis=1))]
    d_r = far - p4
    d_r = d_r / np.linalg.norm(d_r) if np.linalg.norm(d_r) > 1e-6 else away
    t = (C - p4) @ d_r
    order = np.argsort(t)
    lateral = np.cross(up, d_r)
    side = np.sign((C[order] - p4) @ lateral)
    slots, spacing = fruit_slots(t[order], side, cfg)
    last = order[-1]
    # rachis end: the last fruit's pedicel attachment, above and inward of the fruit
    p5 = C[last] + R[last] * (cfg.p5_up * up - cfg.p5_back * d_r)
    p5 = p5 + d_r * spacing * cfg.p5_extend * max(len(FRUIT_NAMES) - 1 - slots[-1], 0)
    # TPMv2's convention: the junction on the stem axis is S2, P3 is where the peduncle leaves
    # the stem surface (one measured stem radius along the knee direction), S1 further up
    s2 = p3
    knee = p4 - s2
    knee = knee / np.linalg.norm(knee) if np.linalg.norm(knee) > 1e-6 else away
    p3 = s2 + knee * max(stem.radius, 0.002)
    s1 = s2 + stem.direction * cfg.s1_offset
    kp = {"S1": s1, "S2": s2, "P3": p3, "P4": p4, "P5": p5}
    radius, axis, index = {}, {}, {}
    for k, i in enumerate(order):
        name = FRUIT_NAMES[k] if k < len(FRUIT_NAMES) else FRUIT_NAMES[-1]  # packed letters (the convention)
        if name in kp:
            continue
        kp[name] = C[i]
        radius[name] = float(R[i])
        index[name] = int(i)
        # pose axis: towards the pedicel's attachment on the rachis P4 -> P5
        ax = closest_on_segment(C[i], p4, p5) - C[i]
        n = np.linalg.norm(ax)
        ax = ax / n if n > 1e-6 else up.copy()
        # a hanging fruit's calyx also leans towards gravity-up: blend the two
        ax = ax + cfg.axis_up_blend * up
        axis[name] = ax / np.linalg.norm(ax)
    return Skeleton(kp, radius, axis, index)


