"""The noise-gain row: its exact derivatives (design/nlp_noise.py) and its place in the KKT test.

Fast (seconds): no multistart, one IPOPT polish from a point near the robust design.
"""
from dataclasses import replace

import numpy as np
import pytest
from scipy.linalg import solve_continuous_lyapunov

from beamnlp.design.kkt import kkt_check
from beamnlp.design.nlp_noise import noise_gain, noise_system
from beamnlp.design.problem import problem_from_config
from beamnlp.design.solvers import solve

#: a start near the robust design of configs/robust.yaml (its gains to four digits); the test
#: solves from here, so the point it certifies is the solver's, not this one
NEAR_ROBUST = {"G_sys": 1.0, "G_th": 16.48, "G_ST1": 13.80, "G_ST2": -13.25, "G_ST3": 3.449,
               "G_thdot": 100.0, "G_est_th": 0.5254, "G_lp_ST1": 5.0, "G_lp_ST2": 20.0, "G_lp_ST3": 5.0}


@pytest.fixture(scope="module")
def problem():
    return problem_from_config("configs/robust.yaml")


@pytest.mark.parametrize("cfg", ["configs/robust.yaml", "configs/robust_integral.yaml"])
def test_noise_gain_value_gradient_hessian_against_definitions(cfg):
    """Value against scipy's Lyapunov solver; gradient and Hessian against central differences
    of the value and of the gradient, on a nominal and an exact-model plant."""
    pr = problem_from_config(cfg)
    for lp in (pr.loops[0], pr.loops[-1]):
        G = lp.gains_vector({**NEAR_ROBUST, "G_int": 3.0} if "G_int" in lp.names else NEAR_ROBUST)
        A, B, C = noise_system(lp, G)
        X = solve_continuous_lyapunov(A, -B @ B.T)
        v, g, H = noise_gain(lp, G, hessian=True)
        assert v == pytest.approx(np.sqrt((C @ X @ C.T)[0, 0]), rel=1e-10)
        assert noise_gain(lp, G) == pytest.approx(v, rel=1e-12)
        assert np.allclose(noise_gain(lp, G, gradient=True)[1], g, rtol=1e-12, atol=0)
        eye = np.eye(len(G))
        for h in (1e-4, 1e-5):
            g_fd = np.array([(noise_gain(lp, G + h * e) - noise_gain(lp, G - h * e)) / (2 * h) for e in eye])
            H_fd = np.array([(noise_gain(lp, G + h * e, gradient=True)[1]
                              - noise_gain(lp, G - h * e, gradient=True)[1]) / (2 * h) for e in eye])
            assert np.max(np.abs(g - g_fd)) <= 1e-5 * max(1.0, np.max(np.abs(g))), h
            assert np.max(np.abs(H - H_fd)) <= 1e-4 * max(1.0, np.max(np.abs(H))), h
        assert np.array_equal(H, H.T)
        assert np.any(g != 0) and np.any(H != 0)


def test_noise_gain_unstable_loop_is_inf(problem):
    lp = problem.loop
    G = lp.gains_vector(NEAR_ROBUST)
    G[lp.names.index("G_th")] = -50.0               # positive feedback on the angle: unstable
    v, g, H = noise_gain(lp, G, hessian=True)
    assert v == np.inf and np.all(np.isnan(g)) and np.all(np.isnan(H))


@pytest.fixture(scope="module")
def polished(problem):
    """IPOPT from near the robust design, one start, no phase 1 (the start is feasible)."""
    pr = replace(problem, start=dict(NEAR_ROBUST), multistart=0)
    return pr, solve(pr, "ipopt", phase1=False)


def test_kkt_test_of_a_noise_bounded_design_uses_the_noise_row(polished):
    """The robust design is certified only with the noise-gain row: the same gains tested
    without it (the row skipped) leave a stationarity residual far above the tolerance.
    Fails if kkt_check skips the noise row (then both would be the second)."""
    pr, res = polished
    G = pr.loop.gains_vector(res.gains)
    gb = res.extra.get("gain_bound")
    noise = [noise_gain(lp, G) for lp in pr.loops]
    assert max(noise) == pytest.approx(pr.max_noise_gain, rel=1e-6)     # the row is active
    with_row = kkt_check(pr, G, gb)
    without = kkt_check(replace(pr, max_noise_gain=None), G, gb)
    assert with_row.certified, with_row
    assert with_row.n_active > without.n_active
    assert not without.certified and without.residual > 100 * with_row.residual
    assert res.status == "optimal" and res.extra["kkt"]["certified"], (res.status, res.message)


def test_kkt_test_rejects_a_point_off_the_optimum(polished):
    """Moved along the active noise row's gradient, the same constraints are active but the
    point is not stationary: no certificate."""
    pr, res = polished
    G = pr.loop.gains_vector(res.gains)
    Gm = G.copy()
    i = pr.names.index("G_ST2")
    Gm[i] *= 1.02
    kc = kkt_check(pr, Gm, res.extra.get("gain_bound"))
    assert not kc.certified
