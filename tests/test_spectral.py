"""Eigenvalue derivatives and the PI against central finite differences and hand-built cases."""
import numpy as np
import pytest

from beamnlp.loop.closedloop import ClosedLoop, Structure
from beamnlp.plant.model import preset
from beamnlp.spectral.eigen import analyse, derivatives, eigen, sensitivity, third_derivatives

TABLE_7_6_MIN_SENS = [5.064, 0.1036, 5.846, 1.379, -1.735, 0.3819, 1.598, 1.136, 4.517, 4.521, 5.325]


def _fd4(f, x, k, h):
    """Fourth-order central difference of f along coordinate k."""
    e = np.zeros_like(x)
    e[k] = h
    return (-f(x + 2 * e) + 8 * f(x + e) - 8 * f(x - e) + f(x - 2 * e)) / (12 * h)


def _match(lam_ref, lam):
    """Reorder lam to follow lam_ref (nearest neighbour), for FD across orderings."""
    idx = [int(np.argmin(np.abs(lam - l))) for l in lam_ref]
    return lam[idx]


def _close(a, b, rel=1e-6, abs_=1e-9):
    a, b = np.asarray(a), np.asarray(b)
    return np.all(np.abs(a - b) <= np.maximum(abs_, rel * np.abs(b)))


def _loops():
    return [
        ("experimental-full", ClosedLoop(preset("experimental"), Structure.named("full")),
         np.array(TABLE_7_6_MIN_SENS)),
        ("experimental-partial", ClosedLoop(preset("experimental"), Structure.named("partial")),
         np.array([0.651, 0.4813, 7.979, 30.12, 21.20, 1.798, 3.389])),
        ("example-full", ClosedLoop(preset("example"), Structure.named("full")),
         np.array([30.23, 1.805, 3.423, -15.30, 13.67, -0.8265, 18.63, 17.93, 4.977, 5.309, 4.885])),
    ]


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("case", range(3))
def test_first_and_second_derivatives_fd(case, seed):
    """Analytic d lambda/dG and d2 lambda/dG2 vs 4th-order central FD (1e-6 rel / 1e-9 abs)."""
    name, loop, G0 = _loops()[case]
    rng = np.random.default_rng(seed)
    G = G0 * (1 + 0.2 * rng.standard_normal(G0.size))
    spec = eigen(loop.A(G))
    assert not spec.repeated
    der = derivatives(spec, loop.dA(G), loop.d2A_pairs())
    lam0 = spec.values
    lam = lambda g: _match(lam0, np.linalg.eigvals(loop.A(g)))
    d1 = lambda g: derivatives(eigen(loop.A(g)), loop.dA(g), (), second=False)
    for k in range(G.size):
        h = 1e-4 * max(1.0, abs(G[k]))
        fd = _fd4(lam, G, k, h)
        assert _close(der.d1[:, k], fd, rel=1e-6, abs_=1e-9 * max(1, np.abs(fd).max())), (name, k)
        # second derivatives: FD of the analytic first derivatives, eigenvalues matched.
        # FD itself has truncation and round-off error; an entry passes when it agrees
        # with the FD at one of three step sizes (a wrong formula agrees with none).
        def col(g, k=k):
            dd = d1(g)
            order = [int(np.argmin(np.abs(dd.spectrum.values - l))) for l in lam0]
            return dd.d1[order, :]
        an2 = der.d2[:, :, k]
        ok = np.zeros(an2.shape, dtype=bool)
        for mult in (1.0, 10.0, 100.0):
            fd2 = _fd4(col, G, k, mult * h)
            ok |= np.abs(an2 - fd2) <= np.maximum(1e-9, 1e-6 * np.abs(fd2))
        assert ok.all(), (name, k, np.argwhere(~ok)[:3])


@pytest.mark.parametrize("case", range(3))
def test_pi_gradient_fd(case):
    name, loop, G0 = _loops()[case]
    G = G0 * (1 + 0.1 * np.random.default_rng(3).standard_normal(G0.size))
    _, _, sens = analyse(loop, G)
    pi = lambda g: analyse(loop, g, second=False)[2].pi
    for k in range(G.size):
        h = 1e-4 * max(1.0, abs(G[k]))
        fd = _fd4(pi, G, k, h)
        assert abs(sens.grad[k] - fd) <= max(1e-9, 1e-6 * abs(fd)) or abs(sens.grad[k] - fd) <= 1e-6 * np.abs(sens.grad).max(), (name, k, sens.grad[k], fd)


@pytest.mark.parametrize("case", range(3))
def test_third_derivatives_and_exact_pi_hessian_fd(case):
    """d3 lambda/dG3 against 4th-order FD of the analytic second derivatives, and the exact PI
    Hessian against 4th-order FD of the analytic PI gradient (same step rule as above)."""
    name, loop, G0 = _loops()[case]
    G = G0 * (1 + 0.1 * np.random.default_rng(5).standard_normal(G0.size))
    spec = eigen(loop.A(G))
    assert not spec.repeated
    idx = spec.distinct
    d3 = third_derivatives(spec, loop.dA(G), loop.d2A_pairs(), idx)
    der = derivatives(spec, loop.dA(G), loop.d2A_pairs())
    H = sensitivity(G, spec, der, d3=d3).hess
    assert np.allclose(H, H.T, rtol=1e-10, atol=1e-12 * np.abs(H).max())
    lam0 = spec.values[idx]

    def d2(g):
        dd = derivatives(eigen(loop.A(g)), loop.dA(g), loop.d2A_pairs())
        order = [int(np.argmin(np.abs(dd.spectrum.values - l))) for l in lam0]
        return dd.d2[order]

    grad = lambda g: analyse(loop, g)[2].grad
    for k in range(G.size):
        h = 1e-4 * max(1.0, abs(G[k]))
        ok3 = np.zeros(d3[..., k].shape, dtype=bool)
        okh = np.zeros(H[:, k].shape, dtype=bool)
        for mult in (1.0, 10.0, 100.0):
            fd3 = _fd4(d2, G, k, mult * h)
            ok3 |= np.abs(d3[..., k] - fd3) <= np.maximum(1e-9, 1e-6 * np.abs(fd3).max())
            fdh = _fd4(grad, G, k, mult * h)
            okh |= np.abs(H[:, k] - fdh) <= np.maximum(1e-9, 1e-6 * np.abs(fdh).max())
        assert ok3.all(), (name, k, np.argwhere(~ok3)[:3])
        assert okh.all(), (name, k, H[:, k], fdh)


class _Toy:
    """A(G) built from explicit matrices, for hand-built PI cases."""

    def __init__(self, A_fn, dA_fn, d2_pairs):
        self.A, self.dA, self.d2 = A_fn, dA_fn, d2_pairs


def test_pi_hand_built_real_and_complex_pair():
    """PI = sum of squares of S, each conjugate pair counted once (hand computation).

    Block 1: real eigenvalues -g1 and -g1 g2: S rows (g1: [1, 1], g2: [0, 1]) -> 3.
    Block 2: complex pair -g1 +/- i g2: S (g1: 1, g2: 0), counted once -> 1. PI = 4.
    """
    g = np.array([2.0, 3.0])
    A = np.zeros((4, 4))
    A[0, 0] = -g[0]
    A[1, 1] = -g[0] * g[1]
    A[2:, 2:] = [[-g[0], g[1]], [-g[1], -g[0]]]
    dA = np.zeros((2, 4, 4))
    dA[0, 0, 0] = -1
    dA[0, 1, 1] = -g[1]
    dA[0, 2, 2] = dA[0, 3, 3] = -1
    dA[1, 1, 1] = -g[0]
    dA[1, 2, 3], dA[1, 3, 2] = 1, -1
    d2 = np.zeros((4, 4))
    d2[1, 1] = -1
    spec = eigen(A)
    der = derivatives(spec, dA, [(0, 1, d2)])
    sens = sensitivity(g, spec, der)
    assert sens.S.shape == (2, 3)            # 2 gains x (2 real + 1 pair)
    assert sens.pi == pytest.approx(4.0, rel=1e-12)
    assert sens.pi == pytest.approx(np.sum(sens.S ** 2))
    # dPI/dG is zero: every entry is a constant (1 or 0)
    np.testing.assert_allclose(sens.grad, 0.0, atol=1e-12)


def test_repeated_eigenvalues_reported():
    A = np.diag([-1.0, -1.0, -2.0])
    spec = eigen(A)
    assert spec.repeated == [(1, 2)]            # sorted by real part: -2, -1, -1
    der = derivatives(spec, np.eye(3)[None], ())
    assert np.all(np.isnan(der.d1[1:])) and np.all(np.isfinite(der.d1[0]))
    # a Jordan block (defective) is also caught
    J = np.array([[-1.0, 1.0], [0.0, -1.0 - 1e-12]])
    assert eigen(J).repeated


def test_closed_loop_dimensions_and_law():
    full = ClosedLoop(preset("experimental"), Structure.named("full"))
    part = ClosedLoop(preset("experimental"), Structure.named("partial"))
    assert (full.n_gains, full.n_states) == (11, 11)
    assert (part.n_gains, part.n_states) == (7, 9)
    assert full.names == ("G_sys", "G_th", "G_ST1", "G_ST2", "G_ST3", "G_thdot", "G_ST2dot",
                          "G_ST3dot", "G_est_th", "G_est_ST2", "G_est_ST3")
    G = np.array(TABLE_7_6_MIN_SENS)
    # Ch. 8 check: V_a = -G_sys G_th theta ... stiffness B1 G_sys G_th G_pot
    assert G[0] * G[1] == pytest.approx(0.5246, rel=1e-3)
    # dA matches FD of A (polynomial: exact)
    dA = full.dA(G)
    for k in range(11):
        e = np.zeros(11)
        e[k] = 1e-3
        np.testing.assert_allclose((full.A(G + e) - full.A(G - e)) / 2e-3, dA[k], atol=1e-9)


def test_closed_loop_statespace_interop():
    control = pytest.importorskip("control")
    loop = ClosedLoop(preset("experimental"), Structure.named("full"))
    G = np.array(TABLE_7_6_MIN_SENS)
    sys = loop.to_statespace(G)
    np.testing.assert_allclose(np.sort_complex(control.poles(sys)),
                               np.sort_complex(np.linalg.eigvals(loop.A(G))), atol=1e-8)


def test_va_row_matches_the_law():
    """V_a = G_sys (r - GP m - GV w) read off the closed loop equals the law written out."""
    loop = ClosedLoop(preset("experimental"), Structure.named("full"))
    G = np.array(TABLE_7_6_MIN_SENS)
    c, d = loop.va_row(G)
    n = loop.plant.n
    expect = np.zeros(loop.n_states)
    expect[:n] = -G[0] * G[loop.i_pos] @ loop.Tp
    expect[2 * n:] = -G[0] * G[loop.i_rate]
    np.testing.assert_allclose(c, expect, rtol=1e-12, atol=1e-12)
    assert d == G[0]


def test_extended_structure_integral_and_lowpass():
    """Integral action removes the steady-state error; low-pass states have poles -G_lp."""
    s = Structure(("Thm", "ST1"), ("Thm",), integral=True, lowpass=("ST1",))
    loop = ClosedLoop(preset("experimental"), s)
    assert loop.names == ("G_sys", "G_th", "G_ST1", "G_thdot", "G_int", "G_est_th", "G_lp_ST1")
    G = loop.gains_vector({"G_sys": 1.0, "G_th": 2.0, "G_ST1": 0.5, "G_thdot": 5.0, "G_int": 1.0,
                           "G_est_th": 4.0, "G_lp_ST1": 30.0})
    A = loop.A(G)
    assert np.max(np.linalg.eigvals(A).real) < 0
    # steady state for theta_ref = 0.3 rad: theta -> 0.3 exactly (integrator)
    z = np.linalg.solve(A, -loop.b_theta_ref(G) * 0.3)
    assert z[0] == pytest.approx(0.3, rel=1e-10)
    # derivatives of A are exact for the new gains too
    dA = loop.dA(G)
    for k in range(loop.n_gains):
        e = np.zeros(loop.n_gains)
        e[k] = 1e-3
        np.testing.assert_allclose((loop.A(G + e) - loop.A(G - e)) / 2e-3, dA[k], atol=1e-9)
    d2 = loop.d2A()
    for k in range(loop.n_gains):
        e = np.zeros(loop.n_gains)
        e[k] = 1e-3
        np.testing.assert_allclose((loop.dA(G + e) - loop.dA(G - e)) / 2e-3, d2[k], atol=1e-9)


def test_lowpass_law_equals_thesis_law_equivalent():
    """The low-pass law and its thesis-law rewrite have the same closed-loop eigenvalues."""
    from beamnlp.loop.closedloop import thesis_law_equivalent

    s = Structure(("Thm", "ST1", "ST2", "ST3"), ("Thm",), lowpass=("ST1", "ST2", "ST3"))
    p = preset("experimental", integrals="exact", count=6)
    loop = ClosedLoop(p, s)
    rng = np.random.default_rng(5)
    G = rng.uniform(0.5, 3, loop.n_gains)
    G[loop.i_lp] = [20.0, 35.0, 50.0]
    s2, gains = thesis_law_equivalent(s, G)
    loop2 = ClosedLoop(p, s2)
    G2 = loop2.gains_vector(gains)
    e1 = np.sort_complex(np.linalg.eigvals(loop.A(G)))
    e2 = np.sort_complex(np.linalg.eigvals(loop2.A(G2)))
    np.testing.assert_allclose(e1, e2, rtol=1e-8, atol=1e-8)


def test_noise_gain_lowpass_structure_gradient():
    """H2 noise gain for a low-pass law: finite, below the thesis law's, gradient matches FD."""
    from beamnlp.design.nlp_noise import noise_gain

    full = ClosedLoop(preset("experimental"), Structure.named("full"))
    g_thesis = noise_gain(full, np.array(TABLE_7_6_MIN_SENS))
    s = Structure(("Thm", "ST1", "ST2", "ST3"), ("Thm",), lowpass=("ST1", "ST2", "ST3"))
    loop = ClosedLoop(preset("experimental"), s)
    G = np.array([1, 16.48, 13.43, -9.27, -8.09, 99.98, 0.546, 5.0, 55.4, 60.0])
    v, g = noise_gain(loop, G, gradient=True)
    assert np.isfinite(v) and v < g_thesis
    for k in range(G.size):
        h = 1e-4 * max(1, abs(G[k]))
        fd = _fd4(lambda x: noise_gain(loop, x), G, k, h)
        assert abs(g[k] - fd) <= max(1e-7, 1e-6 * abs(fd))
