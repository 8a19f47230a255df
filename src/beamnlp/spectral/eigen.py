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

Third derivatives (``third_derivatives``; A is quadratic in the gains, so A_klm = 0), in
the modal basis with the gauge w_i dv_i = 0: c_k = dv_i/dG_k has components
c_k[m] = Ã_k[m, i] / (lambda_i - lambda_m) (m != i, 0 for m = i), and

    d2 v_i / dG_k dG_l [m] = (Ã_kl[m, i] + (Ã_k c_l)[m] + (Ã_l c_k)[m]
                              - lambda_i,k c_l[m] - lambda_i,l c_k[m]) / (lambda_i - lambda_m)
    d3 lambda_i / dG_j dG_k dG_l = e_i^T [Ã_jk c_l + Ã_jl c_k + Ã_kl c_j
                                        + Ã_j v_kl + Ã_k v_jl + Ã_l v_jk]

(differentiate A v = lambda v three times and multiply by the left eigenvector). They give
the exact Hessian of the PI (``sensitivity(..., hessian=True)``).

Sensitivity matrix (docs/presets.md, Table 7.3): S[i, j] = (G_i / Re lambda_j) d Re lambda_j / dG_i,
j over the distinct eigenvalues with each conjugate pair counted once; PI = sum S^2.
"""
from __future__ import annotations

import functools
import warnings
from dataclasses import dataclass

import numpy as np

from . import _kernels

#: relative separation below which two eigenvalues count as repeated
REPEAT_TOL = 1e-7


class NonFinitePIWarning(RuntimeWarning):
    """``analyse`` found PI = nan or inf; the message names the cause (``Sensitivity.reason``)."""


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
    # (nearly) coincident pairs: relative gap below tol, or below 1e-4 when the basis is
    # ill-conditioned (a near defective matrix): kappa_1(V) = ||V||_1 ||V^-1||_1 > 1e12 (W is
    # V^-1 already, so no SVD is needed); one compiled pass over the pairs
    rep = [(int(i), int(m)) for i, m in _kernels.repeated_pairs(lam, V, W, float(tol))]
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


def derivatives(spec: Spectrum, dA: np.ndarray, d2A_pairs=(), second: bool = True,
                modal=None) -> Derivatives:
    """First (and second) derivatives of every eigenvalue w.r.t. every gain.

    Parameters
    ----------
    dA : (p, N, N) stack of dA/dG_k.
    d2A_pairs : iterable of (k, l, d2A/dG_k dG_l), the nonzero second derivatives of A.
    modal : optional (At, Akl) of ``modal_derivatives`` for the same spectrum, dA and pairs
        (a caller that needs them anyway passes them instead of having them recomputed);
        Akl may be None (then the second derivatives of A come from ``d2A_pairs``).
    """
    # plain matrix products (not einsum path searches): the solvers call this thousands of times
    lam, V, W = spec.values, spec.right, spec.left
    At = W[None] @ dA @ V[None] if modal is None else modal[0]    # (p, N, N)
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
        given = modal is not None and modal[1] is not None
        if given:
            d2 += np.diagonal(modal[1], axis1=2, axis2=3).transpose(2, 0, 1)
        for k, l, Akl in (() if given else d2A_pairs):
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


def modal_derivatives(spec: Spectrum, dA: np.ndarray, d2A_pairs=()):
    """(At, Akl): the first and second derivatives of A in the eigenvector basis,
    At[k] = W dA_k V, shape (p, N, N), and Akl[k, l] = W d2A_kl V, shape (p, p, N, N) complex,
    from the nonzero second derivatives ``d2A_pairs`` = [(k, l, d2A/dG_k dG_l), ...] (k <= l)."""
    W, V = spec.left, spec.right
    return W[None] @ dA @ V[None], modal_second(spec, dA.shape[0], d2A_pairs)


def modal_second(spec: Spectrum, p: int, d2A_pairs=()) -> np.ndarray:
    """Akl[k, l] = W d2A_kl V, shape (p, p, N, N) complex, the second half of
    ``modal_derivatives`` (for a caller that has At already), from the pairs numbered 0..p-1."""
    W, V = spec.left, spec.right
    N = len(spec.values)
    Akl = np.zeros((p, p, N, N), dtype=complex)
    for k, l, M in d2A_pairs:
        T = W @ M @ V
        Akl[k, l] += T
        if k != l:
            Akl[l, k] += T
    return Akl


def third_derivatives(spec: Spectrum, dA: np.ndarray, d2A_pairs=(), index=None, modal=None) -> np.ndarray:
    """d3 lambda_i / dG_j dG_k dG_l, shape (len(index), p, p, p) complex, for the eigenvalues
    ``index`` (default all); the formula is in the module docstring. NaN for repeated ones."""
    lam, V, W = spec.values, spec.right, spec.left
    N, p = len(lam), dA.shape[0]
    idx = np.arange(N) if index is None else np.asarray(index, dtype=int)
    At, Akl = modal_derivatives(spec, dA, d2A_pairs) if modal is None else modal   # Ã_k[m, n], Ã_kl[m, n]
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        inv = 1.0 / (lam[idx, None] - lam[None, :])               # (J, N): 1/(lambda_i - lambda_m)
        inv[np.arange(len(idx)), idx] = 0.0
        d1 = np.diagonal(At, axis1=1, axis2=2).T[idx]             # (J, p)
        # c[i, k, m] = Ã_k[m, i] / (lambda_i - lambda_m)
        C = np.transpose(At[:, :, idx], (2, 0, 1)) * inv[:, None, :]
        J = len(idx)
        # AC[i, k, l, m] = (Ã_k c_l)[m]  (batched matrix products, not 4-index einsums)
        AC = (C.reshape(1, J * p, N) @ np.transpose(At, (0, 2, 1))).reshape(p, J, p, N).transpose(1, 0, 2, 3)
        Aklm = np.transpose(Akl[:, :, :, idx], (3, 0, 1, 2))      # (J, p, p, N): Ã_kl[m, i]
        Vkl = (Aklm + AC + np.transpose(AC, (0, 2, 1, 3))
               - d1[:, :, None, None] * C[:, None, :, :] - d1[:, None, :, None] * C[:, :, None, :])
        Vkl = Vkl * inv[:, None, None, :]
        rows = np.transpose(At[:, idx, :], (1, 0, 2))             # (J, p, N): Ã_j[i, m]
        rows2 = np.transpose(Akl[:, :, idx, :], (2, 0, 1, 3))     # (J, p, p, N): Ã_jk[i, m]
        # X[i, j, k, l] = Ã_jk[i,:] c_l,  Y[i, j, k, l] = Ã_j[i,:] v_kl
        X = (rows2.reshape(J, p * p, N) @ np.transpose(C, (0, 2, 1))).reshape(J, p, p, p)
        Y = (rows @ np.transpose(Vkl.reshape(J, p * p, N), (0, 2, 1))).reshape(J, p, p, p)
        d3 = (X + np.transpose(X, (0, 1, 3, 2)) + np.transpose(X, (0, 3, 1, 2))
              + Y + np.transpose(Y, (0, 2, 1, 3)) + np.transpose(Y, (0, 2, 3, 1)))
    if spec.repeated:
        bad = {i for pair in spec.repeated for i in pair}
        for r, i in enumerate(idx):
            if i in bad:
                d3[r] = np.nan
    return d3


@dataclass
class Sensitivity:
    """Normalised sensitivity matrix and PI of one gain set."""

    S: np.ndarray               # (n_gains, n_distinct) real
    pi: float
    grad: np.ndarray | None     # dPI/dG (n_gains,)
    eig_index: np.ndarray       # which eigenvalues the columns are
    repeated: list
    hess: np.ndarray | None = None   # d2PI/dG2 (n_gains, n_gains), exact (third derivatives)
    #: why PI is not finite (None when it is): repeated eigenvalues, a zero real part, ...
    reason: str | None = None


def _fmt(z) -> str:
    z = complex(z)
    return f"{z.real:.4g}" if z.imag == 0 else f"{z.real:.4g}{z.imag:+.4g}j"


def nonfinite_reason(G, spec: Spectrum) -> str:
    """Why the PI of gains ``G`` with spectrum ``spec`` is not finite, in one sentence."""
    G = np.asarray(G, dtype=float)
    if not np.all(np.isfinite(G)):
        return "some gains are not finite"
    if not np.all(np.isfinite(spec.values)):
        return "the closed-loop matrix has non-finite eigenvalues"
    causes = []
    if spec.repeated:
        pairs = ", ".join(f"{_fmt(spec.values[i])} (#{i}) = {_fmt(spec.values[m])} (#{m})"
                          for i, m in spec.repeated)
        causes.append(f"repeated eigenvalues {pairs}: their derivatives do not exist")
    zero = [i for i in spec.distinct if spec.values[i].real == 0.0]
    if zero:
        causes.append("eigenvalues with zero real part (" + ", ".join(_fmt(spec.values[i]) for i in zero)
                      + "): S divides by Re(lambda)")
    return "; ".join(causes) or "the eigenvalue derivatives are not finite (an ill-conditioned eigenbasis)"


def _named_not_floating_point_noise(fn):
    """numpy's divide/invalid/overflow warnings off: a non-finite PI is reported by its cause
    (``Sensitivity.reason``, and ``analyse``'s warning) instead."""
    @functools.wraps(fn)
    def wrapper(*args, **kw):
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            return fn(*args, **kw)
    return wrapper


@_named_not_floating_point_noise
def sensitivity(G, spec: Spectrum, der: Derivatives, gradient: bool = True, d3=None) -> Sensitivity:
    """S[i, j] = (G_i / Re lambda_j) d Re lambda_j/dG_i and PI = sum S^2, with dPI/dG.

    dPI/dG_k = 2 sum_ij S_ij [ delta_ik d_ij / r_j + G_i D_jik / r_j - G_i d_ij d_kj / r_j^2 ]
    with r_j = Re lambda_j, d_ij = d r_j/dG_i, D_jik = d2 r_j / dG_i dG_k. The last term
    (the derivative of the normalising 1/Re lambda_j) is missing from the seed's eq. 4.16.

    With ``d3`` (``third_derivatives`` of the distinct eigenvalues, ``spec.distinct`` order)
    also the exact Hessian: with S_ij = G_i u_ij, u_ij = d_ij / r_j,

        d2PI/dG_k dG_l = 2 sum_ij (dS_ij/dG_k dS_ij/dG_l + S_ij d2S_ij/dG_k dG_l),
        d2S_ij/dG_k dG_l = delta_ik u_ij,l + delta_il u_ij,k + G_i u_ij,kl,
        u_ij,kl = T_jikl / r_j - (D_jik d_lj + D_jil d_kj + d_ij D_jkl) / r_j^2
                  + 2 d_ij d_kj d_lj / r_j^3,       T = Re d3.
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
        if d3 is not None:
            # uk[i, j, k] = u_ij,k = D_jik / r_j - d_ij d_kj / r_j^2
            uk = D.transpose(1, 0, 2) / r[None, :, None] - (d / r[None, :] ** 2)[:, :, None] * d.T[None, :, :]
            H = np.einsum("ijk,ijl->kl", term, term)
            H += np.einsum("kj,kjl->kl", S, uk) + np.einsum("lj,ljk->kl", S, uk)
            a = S * G[:, None]                                           # (p, J)
            H += np.einsum("ij,jikl->kl", a / r[None, :], np.real(d3))
            M = np.einsum("ij,jik->jk", a, D) / r[:, None] ** 2          # (J, p)
            H -= M.T @ d.T + (M.T @ d.T).T
            b = np.sum(a * d, axis=0) / r ** 2                           # (J,)
            H -= np.einsum("j,jkl->kl", b, D)
            H += 2.0 * (d * (b / r)[None, :]) @ d.T
            hess = 2.0 * H
        else:
            hess = None
        return Sensitivity(S, pi, grad, idx, list(spec.repeated), hess,
                           None if np.isfinite(pi) else nonfinite_reason(G, spec))
    return Sensitivity(S, pi, grad, idx, list(spec.repeated),
                       reason=None if np.isfinite(pi) else nonfinite_reason(G, spec))


def analyse(loop, G, second: bool = True, warn: bool = True):
    """Spectrum, eigenvalue derivatives and sensitivity of a closed loop at one gain vector.

    Parameters
    ----------
    loop : beamnlp.loop.ClosedLoop
        The plant and control structure.
    G : array_like
        Gains ordered as ``loop.names`` (``loop.gains_vector(mapping)`` builds it).
    second : bool, optional
        Also the second eigenvalue derivatives and the PI's gradient (default True).
    warn : bool, optional
        Warn (``NonFinitePIWarning``) when PI is not finite, naming the cause (default True).

    Returns
    -------
    spec : Spectrum
        Eigenvalues ``spec.values`` (ordered by real part), right/left eigenvectors,
        ``spec.repeated`` index pairs, ``spec.max_real``.
    der : Derivatives
        ``der.d1[i, k]`` = d lambda_i / dG_k and ``der.d2[i, k, l]`` (None unless ``second``).
    sens : Sensitivity
        ``sens.S`` the normalised sensitivity matrix, ``sens.pi`` = sum S^2, ``sens.grad`` =
        dPI/dG (None unless ``second``), ``sens.reason`` when PI is not finite.

    Warns
    -----
    NonFinitePIWarning
        PI is nan or inf: repeated eigenvalues (e.g. zero estimator gains: each leaves its
        estimator state at lambda = 0), a zero real part, or non-finite gains.

    Examples
    --------
    >>> from beamnlp.plant import preset
    >>> from beamnlp.loop import ClosedLoop, Structure
    >>> loop = ClosedLoop(preset("experimental"), Structure.named("position"))
    >>> spec, der, sens = analyse(loop, loop.gains_vector({"G_th": 1.8}))
    >>> bool(spec.max_real < 0)
    True
    """
    spec = eigen(loop.A(G))
    der = derivatives(spec, loop.dA(G), loop.d2A_pairs(), second=second)
    sens = sensitivity(G, spec, der, gradient=second)
    if sens.reason is not None:
        zero = [loop.names[i] for i in np.concatenate([loop.i_est, loop.i_lp]).astype(int)
                if float(np.asarray(G, dtype=float)[i]) == 0.0]
        if zero:
            sens.reason += (f" (zero filter gains {', '.join(zero)}: each leaves its filter state at"
                            " lambda = 0; give them values, e.g. a design's, or use a structure"
                            " without those filters)")
        if warn:
            warnings.warn(f"PI is not finite: {sens.reason}", NonFinitePIWarning, stacklevel=2)
    return spec, der, sens
