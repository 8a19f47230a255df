"""H2 gain from strain-measurement noise to the amplifier input V_a, and its exact gradient.

Noise model (the thesis's audible hum came from strain noise, Ch. 8): each strain channel
c in ST1..ST3 reads m_c = T_c q + n_c, where n_c is white noise xi_c shaped by a first-order
sensor bandwidth omega_n (rad/s):

    n_c' = -omega_n n_c + omega_n xi_c,        E[xi(t) xi(s)^T] = I delta(t - s).

The noise enters the law through the position gains (V_a = G_sys(... - GP_c m_c ...)) and
through the rate estimators (w_j' = g0_j (m_j' - g2 w_j), which see n_c' = -omega_n n_c +
omega_n xi_c). With the augmented state [z, n] (z = [q, q', w] of ``ClosedLoop``),

    [z; n]' = A_a [z; n] + B_a xi,      V_a = C_a [z; n],

strictly proper, so the H2 norm is finite: A_a X + X A_a^T + B_a B_a^T = 0 and
gain = sqrt(C_a X C_a^T).

Units: V_a RMS in volts per unit-intensity white noise on every strain channel, i.e. volts
RMS per (V/sqrt(Hz)) of two-sided noise density on each strain channel. Sign: a gain, >= 0.

The gradient uses the adjoint Y (A_a^T Y + Y A_a + C_a^T C_a = 0):
d(gain^2) = 2 tr(Y dA_a X) + tr(Y d(B_a B_a^T)) + 2 C_a X dC_a^T. A_a, B_a and C_a are
polynomials of degree <= 2 in the gains, so their central differences with step 1 are exact
up to rounding; that is how their gain derivatives are formed.
"""
from __future__ import annotations

import numpy as np
from scipy.linalg import solve_continuous_lyapunov

#: default sensor bandwidth of the strain channels (rad/s): 2 pi x 100 Hz, above the 60 Hz hum
NOISE_BANDWIDTH_RAD_S = 2 * np.pi * 100.0

STRAIN = ("ST1", "ST2", "ST3")


def noise_system(loop, G, omega_n: float = NOISE_BANDWIDTH_RAD_S):
    """(A_a, B_a, C_a) of the noise-to-V_a system described in the module docstring."""
    G = np.asarray(G, dtype=float)
    s = loop.structure
    p = loop.plant
    n = p.n
    N = loop.n_states
    ns = len(STRAIN)
    Na = N + ns
    Minv_b = loop._mb
    A = np.zeros((Na, Na))
    A[:N, :N] = loop.A(G)
    A[N:, N:] = -omega_n * np.eye(ns)
    B = np.zeros((Na, ns))
    B[N:, :] = omega_n * np.eye(ns)
    C = np.zeros((1, Na))
    gs = G[0]
    C[0, :N] = loop.va_row(G)[0]           # V_a = G_sys (r - GP m - GV w [+ G_int x_I]) on the state
    lowpass = getattr(s, "lowpass", ())
    for j, ch in enumerate(s.position):
        if ch in STRAIN and ch in lowpass:
            # low-passed channel: the noise enters the filter x' = G_lp (m + n - x), not V_a
            c = STRAIN.index(ch)
            k = lowpass.index(ch)
            row = 2 * n + len(s.rate) + (1 if getattr(s, "integral", False) else 0) + k
            A[row, N + c] += G[loop.i_lp[k]]
        elif ch in STRAIN:
            c = STRAIN.index(ch)
            gj = G[loop.i_pos[j]]
            A[n:2 * n, N + c] += -gs * gj * Minv_b
            C[0, N + c] += -gs * gj
    for j, ch in enumerate(s.rate):
        if ch in STRAIN:
            c = STRAIN.index(ch)
            g0 = G[loop.i_est[j]]
            A[2 * n + j, N + c] += -g0 * omega_n
            B[2 * n + j, c] += g0 * omega_n
    return A, B, C


def noise_gain(loop, G, omega_n: float = NOISE_BANDWIDTH_RAD_S, gradient: bool = False):
    """H2 gain (V RMS per V/sqrt(Hz)) from strain noise to V_a; with ``gradient``, also d/dG.

    Returns ``inf`` (and a NaN gradient) when the closed loop is not asymptotically stable.
    """
    G = np.asarray(G, dtype=float)
    A, B, C = noise_system(loop, G, omega_n)
    if np.max(np.linalg.eigvals(A).real) >= 0:
        return (np.inf, np.full(len(G), np.nan)) if gradient else np.inf
    X = solve_continuous_lyapunov(A, -B @ B.T)
    h2sq = float(max((C @ X @ C.T)[0, 0], 0.0))
    val = np.sqrt(h2sq)
    if not gradient:
        return val
    Y = solve_continuous_lyapunov(A.T, -C.T @ C)
    grad = np.zeros(len(G))
    for k in range(len(G)):
        e = np.zeros(len(G))
        e[k] = 1.0
        Ap, Bp, Cp = noise_system(loop, G + e, omega_n)
        Am, Bm, Cm = noise_system(loop, G - e, omega_n)
        dA, dC = (Ap - Am) / 2, (Cp - Cm) / 2
        dBB = (Bp @ Bp.T - Bm @ Bm.T) / 2      # BB^T is degree <= 2 in g0: exact
        d = 2 * np.sum(Y * (dA @ X)) + np.sum(Y * dBB) + 2 * float((C @ X @ dC.T)[0, 0])
        grad[k] = d / (2 * val) if val > 0 else 0.0
    return val, grad
