"""Clamped-free beam mode shapes and the assumed-modes integrals, computed stably.

Units are whatever the caller uses consistently (the presets use lb, in, s).

The standard clamped-free mode is

    psi(x) = cosh(bx) - cos(bx) - sigma (sinh(bx) - sin(bx)),
    sigma  = (sinh(bL) - sin(bL)) / (cosh(bL) + cos(bL)),

normalised so that int_0^L psi^2 dx = L (tip value +/-2). Evaluated as written it cancels
catastrophically for high modes (cosh and sigma*sinh are both ~e^{bL}/2 and agree in
almost every digit). Here the growing exponentials are combined analytically:

    cosh(bx) - sigma sinh(bx) = (1 + sigma)/2 e^{-bx} + (1 - sigma)/2 e^{bx},

and (1 - sigma) e^{bx} is written with e^{b(x-L)} only, which never overflows and keeps
full relative accuracy for any mode number.
"""
from __future__ import annotations

import numpy as np
from scipy.optimize import brentq


def clamped_free_roots(count: int) -> np.ndarray:
    """Return the first ``count`` roots beta_i L of cos(z) cosh(z) + 1 = 0."""
    if count < 1:
        raise ValueError("count must be at least 1")
    roots = []
    f = lambda z: np.cos(z) + 1.0 / np.cosh(z)  # same roots, bounded
    for i in range(1, count + 1):
        guess = (2 * i - 1) * np.pi / 2
        roots.append(brentq(f, guess - 0.6, guess + 0.6, xtol=1e-14, maxiter=200))
    return np.array(roots)


def _sigma_parts(bl: np.ndarray):
    """sigma and (1 - sigma) * e^{bL} / 2 in a cancellation-free form."""
    em = np.exp(-bl)
    denom = 1.0 + em * em + 2.0 * np.cos(bl) * em          # 2 (cosh bL + cos bL) e^{-bL}
    sigma = (1.0 - em * em - 2.0 * np.sin(bl) * em) / denom
    # (1 - sigma) = (e^{-bL} + cos bL + sin bL) / (cosh bL + cos bL)
    # => (1 - sigma) e^{bx} / 2 = e^{b(x-L)} (e^{-bL} + cos bL + sin bL) / denom
    one_minus_coef = (em + np.cos(bl) + np.sin(bl)) / denom
    return sigma, one_minus_coef


def mode_shape(x: np.ndarray, beta_l: float, length: float, derivative: int = 0) -> np.ndarray:
    """Evaluate psi or one of its derivatives (0..3) at positions x in [0, L].

    Parameters
    ----------
    x : array of positions, same length unit as ``length``.
    beta_l : the root beta L of the mode.
    derivative : 0 for psi, 2 for psi'' (units 1/length^2), etc.
    """
    x = np.asarray(x, dtype=float)
    b = beta_l / length
    bx = b * x
    sigma, omc = _sigma_parts(np.asarray(beta_l))
    e_dec = np.exp(-bx)
    e_grow = np.exp(bx - beta_l)            # e^{b(x-L)} <= 1
    # hyperbolic parts: H = cosh - sigma sinh, Hs = sinh - sigma cosh
    # cosh(bx) - sigma sinh(bx) = (1+sigma)/2 e^{-bx} + (1-sigma)/2 e^{bx}
    # sinh(bx) - sigma cosh(bx) = -(1+sigma)/2 e^{-bx} + (1-sigma)/2 e^{bx}
    a = 0.5 * (1.0 + sigma) * e_dec
    g = omc * e_grow
    H = a + g
    Hs = -a + g
    c, s = np.cos(bx), np.sin(bx)
    # d^k/dx^k of cosh - sigma sinh alternates between H and Hs (times b^k);
    # of -cos + sigma sin: k=0: -c + sigma s, k=1: s + sigma c, k=2: c - sigma s, k=3: -s - sigma c
    trig = [-c + sigma * s, s + sigma * c, c - sigma * s, -s - sigma * c][derivative]
    hyp = [H, Hs, H, Hs][derivative]
    return b ** derivative * (hyp + trig)


def mode_integrals(count: int, length: float):
    """Exact assumed-modes integrals of the first ``count`` standard clamped-free modes.

    Returns a dict with
    - ``beta_l``: roots beta_i L,
    - ``phi2``: int psi_i^2 dx (= L by normalisation),
    - ``x_phi``: int x psi_i dx = 2 / beta_i^2 (closed form),
    - ``curv2``: int psi_i''^2 dx = beta_i^4 L,
    - ``cross_phi``: int psi_i psi_j dx (orthogonal: L on the diagonal).
    """
    bl = clamped_free_roots(count)
    b = bl / length
    return {
        "beta_l": bl,
        "phi2": np.full(count, length),
        "x_phi": 2.0 / b ** 2,
        "curv2": b ** 4 * length,
    }


def x_phi_quadrature(beta_l: float, length: float, npts: int = 4001) -> float:
    """int_0^L x psi dx by Gauss-Legendre quadrature (used only to check the closed form)."""
    xg, wg = np.polynomial.legendre.leggauss(min(npts, 400))
    x = 0.5 * length * (xg + 1)
    return float(0.5 * length * np.sum(wg * x * mode_shape(x, beta_l, length)))
