"""Damped least squares from many seeds at once: the serial chain's FK and Jacobian in numpy,
vectorised over the seeds, so one iteration costs about what one seed's did with Pinocchio.

Only for serial chains of revolute joints about a principal axis (Pinocchio's RX/RY/RZ: the
Panda, the UR family); ``SerialChain.of`` answers None for anything else and the caller keeps
the per-seed solver. Every converged seed is checked with Pinocchio FK by the caller.
"""

from __future__ import annotations

from typing import TypeVar

import numpy as np

_AXES = {"JointModelRX": 0, "JointModelRY": 1, "JointModelRZ": 2}


class SerialChain:
    """T_base_tcp(q) = M_1 R(q_1) M_2 R(q_2) ... M_n R(q_n) M_tcp with R about one principal axis each."""

    def __init__(self, placements: np.ndarray, axes: np.ndarray, M_tcp: np.ndarray):
        self.M = placements
        """(n, 4, 4) each joint's placement in its parent joint's frame."""
        self.axes = axes
        """(n,) 0, 1, 2: the joint's rotation axis x, y, z."""
        self.M_tcp = M_tcp
        """(4, 4) the TCP frame in the last joint's frame."""

    @classmethod
    def of(cls, model, tcp_id: int) -> SerialChain | None:
        """The chain of a Pinocchio model whose joints 1..n are serial and revolute about a
        principal axis, ending at the TCP frame; None otherwise."""
        n = model.njoints - 1
        if n < 1 or model.nq != n or model.frames[tcp_id].parentJoint != n:
            return None
        axes = []
        for j in range(1, n + 1):
            kind = model.joints[j].shortname()
            if model.parents[j] != j - 1 or kind not in _AXES:
                return None
            axes.append(_AXES[kind])
        M = np.stack([model.jointPlacements[j].homogeneous for j in range(1, n + 1)])
        return cls(M, np.array(axes), model.frames[tcp_id].placement.homogeneous.copy())

    def fk(self, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """For (N, n) configurations: T_base_tcp (N, 4, 4), joint origins (N, n, 3) and joint
        axes (N, n, 3), both in the base frame."""
        N, n = Q.shape
        T = np.broadcast_to(np.eye(4), (N, 4, 4)).copy()
        origins = np.empty((N, n, 3))
        axes = np.empty((N, n, 3))
        c, s = np.cos(Q), np.sin(Q)
        for j in range(n):
            T = T @ self.M[j]
            origins[:, j] = T[:, :3, 3]
            a = self.axes[j]
            axes[:, j] = T[:, :3, a]
            # right-multiply by the rotation about axis a: mixes the other two columns
            u, v = (a + 1) % 3, (a + 2) % 3
            cu, cv = T[:, :3, u].copy(), T[:, :3, v].copy()
            T[:, :3, u] = cu * c[:, j, None] + cv * s[:, j, None]
            T[:, :3, v] = cv * c[:, j, None] - cu * s[:, j, None]
        return T @ self.M_tcp, origins, axes


def _rotvec(R: np.ndarray) -> np.ndarray:
    """(N, 3) rotation vectors of (N, 3, 3) rotations (log map; exact near 0 and near pi)."""
    cos = np.clip((np.trace(R, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)
    th = np.arccos(cos)
    w = np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], 1)
    sin = np.sin(th)
    k = np.where(sin > 1e-6, th / np.maximum(2 * sin, 1e-12), 0.5 + th**2 / 12.0)
    out = w * k[:, None]
    near_pi = th > np.pi - 1e-3
    if near_pi.any():  # the skew part vanishes: the axis from the symmetric part
        for i in np.flatnonzero(near_pi):
            B = (R[i] + np.eye(3)) / 2.0
            col = int(np.argmax(np.diag(B)))
            axis = B[:, col] / np.sqrt(max(B[col, col], 1e-12))
            if w[i] @ axis < 0:
                axis = -axis
            out[i] = axis * th[i]
    return out


# The damped least squares' defaults, one set for the batched solver here and for
# harvest.motion.ik.solve_ik / batch_solutions, which must agree with it.
DLS_MAX_ITER = 80
DLS_TOL_POS = 1e-4
"""[m]"""
DLS_TOL_ROT = 1e-3
"""[rad]"""
DLS_DAMPING = 1e-4
DLS_MAX_STEP = 0.5
"""[rad] largest joint step per iteration."""


_E = TypeVar("_E", float, np.ndarray)


def dls_error(pe: _E, re: _E) -> _E:
    """The scalar error of a pose error (position [m], rotation [rad]) that both solvers damp
    by and judge progress on (works on floats and arrays)."""
    return pe + 0.1 * re


# 8 parameters: the damped least squares' settings, as solve_ik has them
def solve_batch(
    chain: SerialChain,
    T_target: np.ndarray,
    seeds: np.ndarray,
    *,
    max_iter: int = DLS_MAX_ITER,
    tol_pos: float = DLS_TOL_POS,
    tol_rot: float = DLS_TOL_ROT,
    damping: float = DLS_DAMPING,
    max_step: float = DLS_MAX_STEP,
) -> tuple[np.ndarray, np.ndarray]:
    """(Q (N, n), converged (N,)) of damped least squares on the world-frame pose error from
    every seed at once; ``T_target`` is one pose (4, 4) or one per seed (N, 4, 4). A seed that
    stopped converging (10 iterations without a 10 % gain) or ran out of iterations is not
    converged."""
    Q = np.array(seeds, dtype=float, ndmin=2)
    N, n = Q.shape
    Tt = np.broadcast_to(np.asarray(T_target, float), (N, 4, 4))
    p_all, R_all = Tt[:, :3, 3], Tt[:, :3, :3]
    done = np.zeros(N, bool)
    active = np.arange(N)
    checkpoint = np.full(N, np.inf)
    eye6 = np.eye(6)
    for it in range(max_iter + 1):
        if not len(active):
            break
        q = Q[active]
        T, origins, axes = chain.fk(q)
        p = T[:, :3, 3]
        ep = p_all[active] - p
        er = _rotvec(R_all[active] @ np.transpose(T[:, :3, :3], (0, 2, 1)))
        pe, re = np.linalg.norm(ep, axis=1), np.linalg.norm(er, axis=1)
        conv = (pe < tol_pos) & (re < tol_rot)
        done[active[conv]] = True
        keep = ~conv
        if it == max_iter:
            break
        if it % 10 == 0:
            e = dls_error(pe, re)
            if it:
                keep &= e <= 0.9 * checkpoint[active]
            checkpoint[active] = e
        if not keep.any():
            break
        active, q, p, origins, axes = active[keep], q[keep], p[keep], origins[keep], axes[keep]
        ep, er, pe, re = ep[keep], er[keep], pe[keep], re[keep]
        J = np.concatenate([np.cross(axes, p[:, None, :] - origins), axes], axis=2).transpose(0, 2, 1)  # (M, 6, n)
        err = np.concatenate([ep, er], axis=1)
        lam = damping + 0.1 * dls_error(pe, re) ** 2
        A = J @ J.transpose(0, 2, 1) + lam[:, None, None] * eye6
        dq = np.einsum("mji,mj->mi", J, np.linalg.solve(A, err[:, :, None])[:, :, 0])
        big = np.abs(dq).max(axis=1)
        dq *= np.minimum(1.0, max_step / np.maximum(big, 1e-12))[:, None]
        Q[active] = q + dq
    return Q, done
