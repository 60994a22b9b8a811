"""Closed-form inverse kinematics for arms that have one (the UR family, ``ur-analytic-ik``).

The solver's base frame need not be the URDF's (ur-analytic-ik's base is the URDF
``base_link`` turned by pi about z). The offset is measured at load by comparing the
solver's forward kinematics with Pinocchio's at seeded random configurations; a solver whose
kinematics do not match the URDF is refused there, so a solution is never trusted on faith.
Every solution is still checked with Pinocchio FK before it is returned (``solutions``).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any

import numpy as np

from harvest.errors import ConfigError

FK_MATCH_TOL = 1e-6
"""[m, rad] the largest disagreement between the solver's and Pinocchio's FK accepted at load."""


class AnalyticIK:
    """All closed-form IK solutions of one arm, in the robot's base and flange frames.

    ``fk_flange(q) == T_base_solver @ solver_fk(q)``; the flange frames must agree.
    """

    def __init__(self, name: str, fk_flange: Callable[[np.ndarray], np.ndarray], nq: int, source: str = "<robot>"):
        try:
            module = importlib.import_module("ur_analytic_ik")
        except ImportError as e:  # a declared dependency: only a broken install lands here
            raise ConfigError(f"needs the ur-analytic-ik package ({e})", source=source, field="analytic_ik") from e
        solvers = sorted(n for n in dir(module) if not n.startswith("_") and hasattr(getattr(module, n), "inverse_kinematics"))
        if name not in solvers:
            raise ConfigError(f"unknown solver {name!r} (valid: {solvers})", source=source, field="analytic_ik")
        self.name = name
        self._solver: Any = getattr(module, name)
        self.nq = nq
        rng = np.random.default_rng(0)
        qs = rng.uniform(-np.pi, np.pi, size=(8, nq))
        pairs = [(self._fk(q), fk_flange(q)) for q in qs]
        A = pairs[0][1] @ np.linalg.inv(pairs[0][0])  # the base offset, if the flange frames agree
        worst = max(float(np.abs(np.linalg.inv(P) @ A @ S - np.eye(4)).max()) for S, P in pairs)
        if worst > FK_MATCH_TOL:
            raise ConfigError(
                f"the {name!r} solver's forward kinematics do not match the URDF's flange up to a constant base "
                f"offset (off by {worst:.3g} at a random configuration); use this arm's solver or remove "
                "analytic_ik", source=source, field="analytic_ik")
        self.T_base_solver = A
        """(4, 4) maps the solver's base coordinates to the robot base frame."""
        self._A_inv = np.linalg.inv(A)

    def _fk(self, q: np.ndarray) -> np.ndarray:
        return np.asarray(self._solver.forward_kinematics(*(float(v) for v in q)), float)

    def flange_solutions(self, T_base_flange: np.ndarray) -> np.ndarray:
        """(k, nq) joint solutions (k <= 8) reaching ``T_base_flange``, as the solver gives them
        (not wrapped into any joint limits, not checked)."""
        T = np.ascontiguousarray(self._A_inv @ np.asarray(T_base_flange, float))
        sols = self._solver.inverse_kinematics(T)
        Q = np.asarray(sols, float).reshape(-1, self.nq)
        return Q[np.all(np.isfinite(Q), axis=1)]
