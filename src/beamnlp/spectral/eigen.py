"""Eigenpairs, exact first and second eigenvalue derivatives, the normalised sensitivity PI.

For z' = A(G) z with right eigenvectors V (A V = V diag(lambda)) and left eigenvectors the
rows of W = V^{-1} (so W A = diag(lambda) W and W V = I, the normalisation of eq. 4.3 with
the mass matrix taken to the right-hand side), let A_k = dA/dG_k and
Ã_k = W A_k V. Then (eq. 4.5 and the corrected eq. 4.6)

    d lambda_i / dG_k         = Ã_k[i, i]
    d2 lambda_i / dG_k dG_l   = (W A_kl V)[i, i]
                                + sum_{m != i} (Ã_k[i, m] Ã_l[m, i] + Ã_l[i, m] Ã_k[m, i])
                                               / (lambda_i - lambda_m)

(the second follows from differentiating A v_i = lambda_i v_i with the eigenvector
derivative dv_i/dG_l = sum_{m != i} Ã_l[m, i] / (lambda_i - lambda_m) v_m). Both need
simple eigenvalues: where two eigenvalues (nearly) coincide the derivatives do not exist;
this module reports them in ``Spectrum.repeated`` and returns NaN for those eigenvalues
instead of numbers that look fine but are not.

Sensitivity matrix (SEED-FACTS.md, Table 7.3): S[i, j] = (G_i / Re lambda_j) d Re lambda_j / dG_i,
j over the distinct eigenvalues with each conjugate pair counted once; PI = sum S^2.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: relative separation below which two eigenvalues count as repeated
REPEAT_TOL = 1e-7


@dataclass
class Spectrum:
    """Eigenvalues (ordered by real part, then imaginary part) and their eigenvectors."""

    values: np.ndarray          # (N,) complex
    right: np.ndarray           # (N, N) columns
    left: np.ndarray            # (N, N) rows, left @ right = I
    repeated: list              # index pairs (i, m) of (nearly) coincident eigenvalues

    @property
    def max_real(self) -> float:
        return float(np.max(self.values.real))

    @property
    def distinct(self) -> np.ndarray:
        """Indices of the distinct eigenvalues: real ones and the Im > 0 member of each pair."""
        return np.flatnonzero(self.values.imag >= 0)


def eigen(A: np.ndarray, tol: float = REPEAT_TOL) -> Spectrum:
    """Eigen-decomposition of a real matrix with left eigenvectors and a repeat check."""
    lam, V = np.linalg.eig(A)
    order = np.lexsort((lam.imag, lam.real))
    lam, V = lam[order], V[:, order]
    try:
        W = np.linalg.inv(V)
    except np.linalg.LinAlgError:
        W = np.full_like(V, np.nan)
    scale = np.maximum(1.0, np.abs(lam))
    gap = np.abs(lam[:, None] - lam[None, :]) / np.maximum(scale[:, None], scale[None, :])
    np.fill_diagonal(gap, np.inf)
    ii, mm = np.nonzero(np.triu(gap < tol))
    # an ill-conditioned eigenvector basis means a (near) defective matrix, also repeated
    if not np.all(np.isfinite(W)) or np.linalg.cond(V) > 1e12:
        extra = [(int(i), int(m)) for i, m in zip(*np.nonzero(np.triu(gap < 1e-4)))]
    else:
        extra = []
    rep = sorted(set([(int(i), int(m)) for i, m in zip(ii, mm)] + extra))
    return Spectrum(lam, V, W, rep)


@dataclass
class Derivatives:
    """Eigenvalue derivatives: d1[i, k] = d lambda_i/dG_k, d2[i, k, l] (complex)."""

    spectrum: Spectrum
    d1: np.ndarray
    d2: np.ndarray | None

    @property
    def ok(self) -> bool:
        return not self.spectrum.repeated


def derivatives(spec: Spectrum, dA: np.ndarray, d2A_pairs=(), second: bool = True) -> Derivatives:
    """First (and second) derivatives of every eigenvalue w.r.t. every gain.

    Parameters
    ----------
    dA : (p, N, N) stack of dA/dG_k.
    d2A_pairs : iterable of (k, l, d2A/dG_k dG_l), the nonzero second derivatives of A.
    """
    # plain matrix products (not einsum path searches): the solvers call this thousands of times
    lam, V, W = spec.values, spec.right, spec.left
    At = W[None] @ dA @ V[None]                                   # (p, N, N)
    d1 = np.diagonal(At, axis1=1, axis2=2).T.copy()               # (N, p)
    d2 = None
    if second:
        diff = lam[:, None] - lam[None, :]
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = np.where(np.eye(len(lam), dtype=bool), 0.0, 1.0 / diff)
        with np.errstate(invalid="ignore", over="ignore"):
            B = At * inv[None]                                    # B_k[i, m] = At_k[i, m] inv[i, m]
            # T[i, k, l] = sum_m At_k[i, m] inv[i, m] At_l[m, i]
            T = np.einsum("kim,iml->ikl", B, np.transpose(At, (2, 1, 0)))
        d2 = T + T.transpose(0, 2, 1)
        for k, l, Akl in d2A_pairs:
            diag = np.einsum("in,ni->i", W, Akl @ V)
            d2[:, k, l] += diag
            if k != l:
                d2[:, l, k] += diag
    if spec.repeated:
        bad = sorted({i for pair in spec.repeated for i in pair})
        d1 = d1.copy()
        d1[bad] = np.nan
        if d2 is not None:
            d2[bad] = np.nan
    return Derivatives(spec, d1, d2)


@dataclass
class Sensitivity:
    """Normalised sensitivity matrix and PI of one gain set."""

    S: np.ndarray               # (n_gains, n_distinct) real
    pi: float
    grad: np.ndarray | None     # dPI/dG (n_gains,)
    eig_index: np.ndarray       # which eigenvalues the columns are
    repeated: list


def sensitivity(G, spec: Spectrum, der: Derivatives, gradient: bool = True) -> Sensitivity:
    """S[i, j] = (G_i / Re lambda_j) d Re lambda_j/dG_i and PI = sum S^2, with dPI/dG.

    dPI/dG_k = 2 sum_ij S_ij [ delta_ik d_ij / r_j + G_i D_jik / r_j - G_i d_ij d_kj / r_j^2 ]
    with r_j = Re lambda_j, d_ij = d r_j/dG_i, D_jik = d2 r_j / dG_i dG_k. The last term
    (the derivative of the normalising 1/Re lambda_j) is missing from the seed's eq. 4.16.
    """
    G = np.asarray(G, dtype=float)
    idx = spec.distinct
    r = spec.values.real[idx]                 # (J,)
    d = der.d1.real[idx].T                    # (p, J): d[i, j] = d r_j / d G_i
    S = G[:, None] * d / r[None, :]
    pi = float(np.sum(S ** 2))
    grad = None
    if gradient and der.d2 is not None:
        D = der.d2.real[idx]                   # (J, p, p): D[j, i, k]
        term = np.einsum("i,jik->ijk", G, D) / r[None, :, None]        # (p, J, p)
        term -= (G[:, None] * d / r[None, :] ** 2)[:, :, None] * d.T[None, :, :]
        ii = np.arange(len(G))
        term[ii, :, ii] += (d / r[None, :])
        grad = 2.0 * np.einsum("ij,ijk->k", S, term)
    return Sensitivity(S, pi, grad, idx, list(spec.repeated))


def analyse(loop, G, second: bool = True):
    """Spectrum, derivatives and sensitivity of a ClosedLoop at gains G (convenience)."""
    spec = eigen(loop.A(G))
    der = derivatives(spec, loop.dA(G), loop.d2A_pairs(), second=second)
    sens = sensitivity(G, spec, der, gradient=second)
    return spec, der, sens
