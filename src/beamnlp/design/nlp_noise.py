"""H2 gain from strain-measurement noise to the amplifier input V_a, its exact gradient and Hessian.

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

Derivatives. A_a, B_a and C_a are polynomials of degree <= 2 in the gains (bilinear G_sys G_j
terms, linear estimator and low-pass gains), so their coefficients are identified exactly (up
to rounding) from 1 + 2n + n(n-1)/2 evaluations of ``noise_system`` at unit gain vectors, once
per loop (``_poly``): then dA_a/dG_k and d2A_a/dG_k dG_l are cheap at any G. With Q = B_a B_a^T,
X (A_a X + X A_a^T + Q = 0), the adjoint Y (A_a^T Y + Y A_a + C_a^T C_a = 0), J = gain^2 = C_a X C_a^T
and X_k (A_a X_k + X_k A_a^T + M_k = 0, M_k = A_k X + X A_k^T + Q_k):

    J_k  = 2 C_k X C^T + tr(Y M_k)
    J_kl = 2 C_kl X C^T + 2 C_k X_l C^T + 2 C_l X_k C^T + 2 C_k X C_l^T
           + 2 tr(Y A_l X_k) + 2 tr(Y A_k X_l) + 2 tr(Y A_kl X) + tr(Y Q_kl)

and gain_k = J_k / (2 gain), gain_kl = J_kl / (2 gain) - J_k J_l / (4 gain^3). All Lyapunov
equations share one real Schur form of A_a (LAPACK trsyl per right-hand side): the gradient
costs about a quarter of the former 2n rebuilds of the system. The NLP (design/nlp.py) uses
the value and gradient, with limited-memory Hessians; the exact Hessian (``hessian=True``) was
measured as an exact-Hessian NLP on configs/robust.yaml and was slower for the same optimum
(docs/robust.md), so it is not wired in. tests/test_robust_noise.py checks both derivatives by
central differences.
"""
from __future__ import annotations

import weakref

import numpy as np
from scipy.linalg import schur
from scipy.linalg.lapack import dtrsyl

#: default sensor bandwidth of the strain channels (rad/s): 2 pi x 100 Hz, above the 60 Hz hum
NOISE_BANDWIDTH_RAD_S = 2 * np.pi * 100.0

STRAIN = ("ST1", "ST2", "ST3")
#: the hub potentiometer: ``max_pot_noise_gain`` bounds the H2 gain from its noise to V_a (the
#: same first-order sensor model; the hub-rate estimate differentiates it, so this gain grows
#: with the rate gain G_thdot, which no strain or command limit bounds on the example preset)
POT = ("Thm",)
#: the noise-gain limits of a design problem: (its field / config key, the recheck's detail key,
#: the noisy channels)
LIMITS = (("max_noise_gain", "noise_gain", STRAIN), ("max_pot_noise_gain", "pot_noise_gain", POT))


def limits(problem) -> list:
    """[(config key, detail key, bound, channels)] of the noise-gain limits ``problem`` sets."""
    return [(key, detail, float(getattr(problem, key)), channels) for key, detail, channels in LIMITS
            if getattr(problem, key, None) is not None]


def noise_system(loop, G, omega_n: float = NOISE_BANDWIDTH_RAD_S, channels=STRAIN):
    """(A_a, B_a, C_a) of the noise-to-V_a system described in the module docstring, the noise
    on ``channels`` (the strain channels by default; ``POT`` for the potentiometer)."""
    G = np.asarray(G, dtype=float)
    channels = tuple(channels)
    s = loop.structure
    p = loop.plant
    n = p.n
    N = loop.n_states
    ns = len(channels)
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
        if ch in channels and ch in lowpass:
            # low-passed channel: the noise enters the filter x' = G_lp (m + n - x), not V_a
            c = channels.index(ch)
            k = lowpass.index(ch)
            row = 2 * n + len(s.rate) + (1 if getattr(s, "integral", False) else 0) + k
            A[row, N + c] += G[loop.i_lp[k]]
        elif ch in channels:
            c = channels.index(ch)
            gj = G[loop.i_pos[j]]
            A[n:2 * n, N + c] += -gs * gj * Minv_b
            C[0, N + c] += -gs * gj
    for j, ch in enumerate(s.rate):
        if ch in channels:
            c = channels.index(ch)
            g0 = G[loop.i_est[j]]
            A[2 * n + j, N + c] += -g0 * omega_n
            B[2 * n + j, c] += g0 * omega_n
    return A, B, C


class _Poly:
    """Exact quadratic coefficients of (A_a, B_a, C_a) in the gains: f(G) = c + sum_k b_k G_k
    + 1/2 sum_kl H_kl G_k G_l for the three matrices (stacked as one flat vector), identified
    from ``noise_system`` at 0, e_k, 2 e_k and e_k + e_l."""

    def __init__(self, loop, omega_n: float, channels=STRAIN):
        ng = loop.n_gains
        A, B, C = noise_system(loop, np.zeros(ng), omega_n, channels)
        self.shapes = (A.shape, B.shape, C.shape)
        self.sizes = np.cumsum([0, A.size, B.size, C.size])

        def f(G):
            return np.concatenate([m.ravel() for m in noise_system(loop, G, omega_n, channels)])

        eye = np.eye(ng)
        c = f(np.zeros(ng))
        f1 = np.array([f(eye[k]) for k in range(ng)])
        f2 = np.array([f(2 * eye[k]) for k in range(ng)])
        H = np.zeros((ng, ng, c.size))
        for k in range(ng):
            H[k, k] = f2[k] - 2 * f1[k] + c
            for l in range(k + 1, ng):
                H[k, l] = H[l, k] = f(eye[k] + eye[l]) - f1[k] - f1[l] + c
        self.c = c
        self.b = f1 - c - 0.5 * np.einsum("kkv->kv", H)
        self.H = H
        #: the gains whose coefficients are all zero stay out of the derivative work
        self.active = np.array([k for k in range(ng) if np.any(self.b[k]) or np.any(H[k])], dtype=int)

    def split(self, v):
        """(A, B, C) views of one flat vector (or of a stack of them)."""
        return tuple(v[..., self.sizes[i]:self.sizes[i + 1]].reshape(v.shape[:-1] + self.shapes[i])
                     for i in range(3))

    def at(self, G):
        """((A, B, C) at G, their first derivatives d/dG_k stacked (ng, ...))."""
        HG = np.tensordot(G, self.H, axes=(0, 0))               # (ng, size): sum_k G_k H_kl
        d1 = self.b + HG
        v = self.c + G @ self.b + 0.5 * (G @ HG)
        return self.split(v), self.split(d1)

    def second(self):
        """d2(A, B, C)/dG_k dG_l (constant), each stacked (ng, ng, ...)."""
        return self.split(self.H)


#: per (loop, omega_n): the polynomial coefficients; dropped when the loop is collected
_POLY: dict = {}


def _poly(loop, omega_n: float, channels=STRAIN) -> _Poly:
    key = (id(loop), float(omega_n), tuple(channels))
    p = _POLY.get(key)
    if p is None:
        p = _POLY[key] = _Poly(loop, omega_n, channels)
        weakref.finalize(loop, _POLY.pop, key, None)
    return p


class _Lyap:
    """Solves A X + X A^T + M = 0 (and the transposed equation) for many M with one real
    Schur form A = U T U^T; ``max_real``: the largest real part of A's eigenvalues (the
    diagonal of T: LAPACK's 2 x 2 blocks are in standard form, equal diagonal entries)."""

    def __init__(self, A):
        self.T, self.U = schur(A, output="real", check_finite=False)
        self.max_real = float(np.max(np.diag(self.T)))

    def solve(self, M, transpose: bool = False):
        """X with A X + X A^T = -M (``transpose``: A^T X + X A = -M); M symmetric."""
        U, T = self.U, self.T
        F = -(U.T @ M @ U)
        Z, scale, info = dtrsyl(T, T, F, trana="T" if transpose else "N",
                                tranb="N" if transpose else "T", isgn=1)
        if info < 0:
            raise np.linalg.LinAlgError(f"trsyl: illegal argument {-info}")
        X = U @ (Z / scale) @ U.T
        return 0.5 * (X + X.T)


def noise_gain(loop, G, omega_n: float = NOISE_BANDWIDTH_RAD_S, gradient: bool = False,
               hessian: bool = False, channels=STRAIN):
    """H2 gain (V RMS per V/sqrt(Hz)) from the noise on ``channels`` (strain by default, ``POT``:
    the potentiometer) to V_a; with ``gradient``, also d/dG;
    with ``hessian``, also d2/dG2 (then the gradient too): (value, grad) or (value, grad, hess).

    Returns ``inf`` (and NaN derivatives) when the closed loop is not asymptotically stable
    or the gains are not finite.
    """
    G = np.asarray(G, dtype=float)
    ng = len(G)
    gradient = gradient or hessian

    def unstable():
        if not gradient:
            return np.inf
        nan_g = np.full(ng, np.nan)
        return (np.inf, nan_g, np.full((ng, ng), np.nan)) if hessian else (np.inf, nan_g)

    if not np.all(np.isfinite(G)):
        return unstable()
    P = _poly(loop, omega_n, channels)
    (A, B, C), (dA, dB, dC) = P.at(G)
    L = _Lyap(A)
    if not L.max_real < 0:
        return unstable()
    X = L.solve(B @ B.T)
    c = C[0]
    h2sq = float(max(c @ X @ c, 0.0))
    val = np.sqrt(h2sq)
    if not gradient:
        return val
    act = P.active
    Y = L.solve(np.outer(c, c), transpose=True)
    dA, dB, dC = dA[act], dB[act], dC[act][:, 0, :]            # (na, Na, Na), (na, Na, ns), (na, Na)
    XC, XY, YB = X @ c, X @ Y, Y @ B
    # J_k = 2 C_k X C^T + tr(Y M_k), tr(Y M_k) = 2 tr(Y A_k X) + 2 tr(Y B_k B^T)
    Jk_a = 2 * dC @ XC + 2 * np.einsum("kij,ji->k", dA, XY) + 2 * np.einsum("kia,ia->k", dB, YB)
    Jk = np.zeros(ng)
    Jk[act] = Jk_a
    grad = Jk / (2 * val) if val > 0 else np.zeros(ng)
    if not hessian:
        return val, grad
    H = np.zeros((ng, ng))
    if val <= 0:
        return val, grad, H
    d2A, d2B, d2C = (m[np.ix_(act, act)] for m in P.second())
    AX = dA @ X
    BBk = dB @ B.T
    Xk = np.array([L.solve(AX[a] + AX[a].T + BBk[a] + BBk[a].T) for a in range(len(act))])
    XkC = Xk @ c                                                # X_k C^T, (na, Na)
    a_ = dC @ XkC.T                                             # a[k, l] = C_k X_l C^T
    t = np.einsum("lij,kji->kl", Y @ dA, Xk)                    # tr(Y A_l X_k)
    q = np.einsum("kia,lia->kl", Y @ dB, dB)                    # tr(Y B_k B_l^T)
    J = (2 * np.einsum("kli,i->kl", d2C[:, :, 0, :], XC) + 2 * (a_ + a_.T) + 2 * dC @ X @ dC.T
         + 2 * (t + t.T) + 2 * np.einsum("klij,ji->kl", d2A, XY)
         + 2 * np.einsum("klia,ia->kl", d2B, YB) + (q + q.T))
    Ha = J / (2 * val) - np.outer(Jk_a, Jk_a) / (4 * val ** 3)
    H[np.ix_(act, act)] = 0.5 * (Ha + Ha.T)
    return val, grad, H
