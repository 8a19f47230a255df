"""The compiled kernels (spectral/_kernels.py) against the numpy forms they replace.

The design NLP takes its second eigenvalue derivatives, the PI's gradient and exact Hessian and
the estimator shares' gradients and Hessians from the kernels; the numpy forms
(``spectral.eigen.derivatives`` / ``third_derivatives`` / ``sensitivity`` and
``design.nlp_model._share_and_grad`` / ``_share_hessians``) stay the reference. Both paths of
one ``NLPModel`` (``kernels`` True / False) at random gain vectors of several presets, and the
kernels' PI Hessian against central differences of the PI gradient."""
from pathlib import Path

import numpy as np
import pytest

from beamnlp.design import nlp
from beamnlp.design.nlp_model import _share_and_grad, _share_hessians
from beamnlp.design.problem import problem_from_config
from beamnlp.spectral import _kernels as K
from beamnlp.spectral.eigen import derivatives, eigen, modal_derivatives, sensitivity, third_derivatives

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def _both(m, x):
    out = {}
    for flag in (False, True):
        m.kernels = flag
        m.reset_tracking()
        m._key = None
        out[flag] = {"eig_hess": m.eig_hess(x), "pi": np.array(m.pi(x)[0]), "pi_grad": m.pi(x)[1],
                     "pi_hess": m.pi_hess(x)[0], "share": m.share_rows(x)[0],
                     "share_grad": m.share_rows(x)[1], "share_hess": m.share_hess(x),
                     "imag_hess": m.imag_hess(x)}
    m.kernels = True
    return out


@pytest.mark.parametrize("cfg", ["experimental", "example", "partial_min_pi", "robust"])
def test_kernels_equal_the_numpy_forms(cfg):
    p = problem_from_config(str(CONFIGS / f"{cfg}.yaml"))
    if p.estimator_window is None:
        p.estimator_window = (-100.0, -10.0)
    if p.min_imag_lowest is None:
        p.min_imag_lowest = 0.1
    b, _ = nlp._builders(p, nlp.IpoptOptions())
    checked = 0
    for G in nlp.random_starts(p, 4, 3):
        x = G[b.free]
        out = _both(b.model, x)
        b.model._point(x)
        if not b.model._use_kernels(0):          # repeated eigenvalues: numpy on both sides
            continue
        for k, ref in out[False].items():
            got = out[True][k]
            scale = max(1e-300, float(np.max(np.abs(ref))))
            assert np.max(np.abs(got - ref)) <= 1e-8 * scale, (cfg, k)
        checked += 1
    assert checked >= 3


def test_pi_hessian_of_the_kernel_matches_finite_differences():
    """pi_parts' Hessian (third derivatives contracted, never formed) against central
    differences of its own gradient, over every gain."""
    p = problem_from_config(str(CONFIGS / "experimental.yaml"))
    lp = p.loop
    G = nlp.random_starts(p, 1, 5)[0]

    def parts(Gv, hessian):
        spec = eigen(lp.A(Gv))
        W, V = np.ascontiguousarray(spec.left), np.ascontiguousarray(spec.right)
        At = K.modal_pairs(W, V, lp.dA(Gv))
        pairs = lp.d2A_pairs()
        Ms = np.array([M for _, _, M in pairs])
        pk = np.array([k for k, _, _ in pairs], dtype=np.int64)
        pl = np.array([l for _, l, _ in pairs], dtype=np.int64)
        Mt = K.modal_pairs(W, V, Ms)
        d2 = K.second_all(spec.values, At, Mt, pk, pl)
        return K.pi_parts(Gv, spec.values, At, d2, Mt, pk, pl, spec.distinct.astype(np.int64), hessian)

    v, g, H = parts(G, True)
    spec = eigen(lp.A(G))
    sens = sensitivity(G, spec, derivatives(spec, lp.dA(G), lp.d2A_pairs()))
    assert v == pytest.approx(sens.pi, rel=1e-12)
    assert np.allclose(g, sens.grad, rtol=1e-9, atol=1e-12 * np.max(np.abs(g)))
    Hfd = np.zeros_like(H)
    for k in range(len(G)):
        h = 1e-6 * max(1.0, abs(G[k]))
        e = np.zeros_like(G)
        e[k] = h
        Hfd[:, k] = (parts(G + e, False)[1] - parts(G - e, False)[1]) / (2 * h)
    assert np.max(np.abs(H - Hfd)) <= 1e-4 * np.max(np.abs(H))
    assert np.allclose(H, H.T, rtol=1e-12, atol=1e-12 * np.max(np.abs(H)))


def test_repeated_pairs_find_coincident_and_defective_eigenvalues():
    assert eigen(np.diag([1.0, 2.0, 3.0, 3.0 + 1e-9])).repeated == [(2, 3)]
    assert eigen(np.array([[1.0, 1.0], [0.0, 1.0]])).repeated == [(0, 1)]       # a Jordan block
    assert eigen(np.diag([-1.0, -2.0])).repeated == []
    A = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])        # complex pair
    s = eigen(A)
    assert s.values.dtype == complex and s.repeated == []
    assert eigen(np.diag([1.0, 1.0005, 5.0]), tol=1e-3).repeated == [(0, 1)]


def _synthetic(real: bool, seed: int = 0, N: int = 7, p: int = 5):
    """A random A with a complex (or an all-real) spectrum, random dA and d2A pairs with a
    diagonal one (k == l) as well as off-diagonal ones."""
    rng = np.random.default_rng(seed)
    if real:
        S = rng.standard_normal((N, N))
        A = S @ np.diag(-np.arange(1.0, N + 1) * 1.3) @ np.linalg.inv(S)
    else:
        A = rng.standard_normal((N, N)) - 2.0 * np.eye(N)
    dA = rng.standard_normal((p, N, N))
    pairs = [(1, 1, rng.standard_normal((N, N))), (0, 2, rng.standard_normal((N, N))),
             (0, 3, rng.standard_normal((N, N)))]
    G = rng.uniform(0.5, 2.0, p)
    return A, dA, pairs, G


@pytest.mark.parametrize("real", [False, True])
def test_kernels_on_synthetic_matrices_with_diagonal_pairs_and_all_real_spectra(real):
    """Every kernel against its numpy form on a random matrix, with a k == l second
    derivative of A (the presets have only k < l) and, for ``real``, an all-real spectrum
    (LAPACK then returns float arrays; the kernels take them cast to complex)."""
    A, dA, pairs, G = _synthetic(real)
    spec = eigen(A)
    assert (spec.values.dtype == float) == real and not spec.repeated
    lam, V, W = K.complex_spectrum(spec)
    At = K.modal_pairs(W, V, dA)
    Ms = np.array([M for _, _, M in pairs])
    pk = np.array([k for k, _, _ in pairs], dtype=np.int64)
    pl = np.array([l for _, l, _ in pairs], dtype=np.int64)
    Mt = K.modal_pairs(W, V, Ms)
    der = derivatives(spec, dA, pairs)
    d2 = K.second_all(lam, At, Mt, pk, pl)
    assert np.allclose(d2, der.d2, rtol=1e-10, atol=1e-10 * np.max(np.abs(der.d2)))
    idx = spec.distinct.astype(np.int64)
    d3 = third_derivatives(spec, dA, pairs, spec.distinct)
    sens = sensitivity(G, spec, der, gradient=True, d3=d3)
    v, g, H = K.pi_parts(G, lam, At, d2, Mt, pk, pl, idx, True)
    assert v == pytest.approx(sens.pi, rel=1e-12)
    assert K.pi_value(G, lam, V, W, dA, idx) == pytest.approx(sens.pi, rel=1e-12)
    assert np.allclose(g, sens.grad, rtol=1e-9, atol=1e-10 * np.max(np.abs(g)))
    assert np.allclose(H, sens.hess, rtol=1e-8, atol=1e-9 * np.max(np.abs(H)))
    est = slice(4, 7)
    mask = np.zeros(len(lam), dtype=np.bool_)
    mask[est] = True
    js = np.array([0, 3, 6], dtype=np.int64)
    vals, grads, hess = K.shares(lam, V, W, At, Mt, pk, pl, js, mask, True)
    Href = _share_hessians(spec, js, est, modal_derivatives(spec, dA, pairs))
    for t, j in enumerate(js):
        v0, g0 = _share_and_grad(spec, int(j), est, dA)
        assert vals[t] == pytest.approx(v0, rel=1e-12)
        assert np.allclose(grads[t], g0, rtol=1e-9, atol=1e-10 * np.max(np.abs(g0)))
        assert np.allclose(hess[t], Href[t], rtol=1e-8, atol=1e-9 * np.max(np.abs(Href[t])))
