"""Exact discretisation of a linear system over a step, written once for the simulator and the rig.

``x' = A x + B v(t)`` with ``v`` held over the step (zero-order hold) or, with ``foh``, moving
linearly from ``v_k`` to ``v_k + dv_k`` over it (first-order hold) has the exact one-step map

    x_{k+1} = Phi x_k + Gamma0 v_k + Gamma1 dv_k

from one matrix exponential, ``expm([[A h, B h, 0], [0, 0, I], [0, 0, 0]])``. Used by
``beamnlp.sim.engine`` (the simulator's linear part) and ``beamnlp.rigs.ist.simulate_linear``.
"""
from __future__ import annotations

import numpy as np
from scipy.linalg import expm

__all__ = ["discretise"]


def discretise(A: np.ndarray, B: np.ndarray, h: float, foh: bool = True) -> tuple:
    """(Phi, Gamma0, Gamma1) of the exact discretisation over ``h``; Gamma1 is None without ``foh``.

    ``A``: (N, N); ``B``: (N, nv) (a 1-D B is one input column, and the Gammas come back 1-D).
    """
    B = np.asarray(B, dtype=float)
    one = B.ndim == 1
    if one:
        B = B[:, None]
    N, nv = B.shape
    size = N + nv * (2 if foh else 1)
    E = np.zeros((size, size))
    E[:N, :N] = A * h
    E[:N, N:N + nv] = B * h
    if foh:
        E[N:N + nv, N + nv:] = np.eye(nv)
    X = expm(E)
    g0 = X[:N, N:N + nv]
    g1 = X[:N, N + nv:] if foh else None
    if one:
        g0 = g0[:, 0]
        g1 = g1[:, 0] if g1 is not None else None
    return X[:N, :N], g0, g1
