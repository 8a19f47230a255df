"""Plant models against the thesis's Table 5.1 and the converged assumed-modes model."""
import numpy as np
import pytest

from beamnlp.plant import beam
from beamnlp.plant.model import preset


def test_table_5_1_experimental_undamped():
    """Table 5.1 / docs/presets.md: 13.81, 37.74, 68.90 rad/s to 0.01 rad/s."""
    f = preset("experimental", damping="none").frequencies()
    np.testing.assert_allclose(f, [13.81, 37.74, 68.90], atol=0.01)


def test_table_5_1_example_undamped():
    """Table 5.1 clamped-free column: 3.35, 21.01, 58.83 rad/s with back EMF 100."""
    f = preset("example", damping="none").frequencies()
    np.testing.assert_allclose(f, [3.35, 21.01, 58.83], atol=0.01)


@pytest.mark.parametrize("count,expected", [
    (3, [14.70, 47.80, 155.2]),
    (6, [14.70, 47.64, 99.43, 170.2, 261.0, 611.7]),
])
def test_exact_integrals_frequencies(count, expected):
    """docs/presets.md: exact integrals, undamped, torque-driven, to 0.1 %."""
    f = preset("experimental", damping="none", integrals="exact", count=count).frequencies()
    np.testing.assert_allclose(f, expected, rtol=1e-3)


def test_exact_converges_to_pinned_free_beam():
    """As N grows the low frequencies converge to the pinned-free beam's 14.70, 47.64, 99.40."""
    errs = []
    target = np.array([14.70, 47.64, 99.40])
    for n in (4, 6, 10, 20):
        f = preset("experimental", damping="none", integrals="exact", count=n).frequencies()[:3]
        errs.append(np.max(np.abs(f - target) / target))
    assert errs[-1] < 2e-4
    assert all(b <= a + 1e-12 for a, b in zip(errs, errs[1:]))


def test_pinned_free_frequencies_independently():
    """Pinned-free beam: tan(bL) = tanh(bL); omega = (bL)^2 sqrt(EI/(m L^4))."""
    from scipy.optimize import brentq

    L, EI, m = 44.5, 246.0, 6.9e-5
    roots = [brentq(lambda z: np.tan(z) - np.tanh(z), (k + 0.25) * np.pi - 0.3, (k + 0.25) * np.pi + 0.3)
             for k in (1, 2, 3)]
    w = np.array(roots) ** 2 * np.sqrt(EI / (m * L ** 4))
    f = preset("experimental", damping="none", integrals="exact", count=25).frequencies()[:3]
    np.testing.assert_allclose(f, w, rtol=2e-4)


def test_mode_shapes_stable_for_high_modes():
    """The stable form keeps int psi^2 = L and tip |psi| = 2 up to mode 40 (naive form fails)."""
    L = 44.5
    bl = beam.clamped_free_roots(40)
    xg, wg = np.polynomial.legendre.leggauss(400)
    x = 0.5 * L * (xg + 1)
    for b in bl[[0, 9, 19, 39]]:
        psi = beam.mode_shape(x, b, L)
        assert abs(0.5 * L * np.sum(wg * psi ** 2) / L - 1) < 1e-9
        assert abs(abs(beam.mode_shape(np.array([L]), b, L)[0]) - 2) < 1e-9
        # closed-form int x psi dx = 2/beta^2 against quadrature
        assert abs(beam.x_phi_quadrature(b, L) - 2 / (b / L) ** 2) < 1e-9 * L ** 2


def test_naive_form_cancels_catastrophically():
    """Demonstrates why the stable form exists: the textbook form loses the tip value by mode 20."""
    L = 1.0
    b = beam.clamped_free_roots(20)[-1]
    s = (np.sinh(b) - np.sin(b)) / (np.cosh(b) + np.cos(b))
    naive_tip = np.cosh(b) - np.cos(b) - s * (np.sinh(b) - np.sin(b))
    stable_tip = beam.mode_shape(np.array([L]), b, L)[0]
    assert abs(abs(stable_tip) - 2) < 1e-10
    assert abs(abs(naive_tip) - 2) > 1e-6


def test_pinned_instrumentation_rows():
    """docs/presets.md's T rows (V per unit modal amplitude) and the pot gain 10/pi."""
    T = preset("experimental").T
    np.testing.assert_allclose(T[0, 0], 10 / np.pi)
    np.testing.assert_allclose(T[1, 1:], [0.7545, 3.4086, 9.7285], atol=2e-4)
    np.testing.assert_allclose(T[2, 1:], [0.5306, 0.0022, -4.5469], atol=2e-4)
    np.testing.assert_allclose(T[3, 1:], [0.2593, -2.4267, -0.0028], atol=2e-4)


def test_damping_thesis_and_ratios():
    p = preset("experimental")
    np.testing.assert_allclose(np.diag(p.C), [0.72, 0.0005, 0.00008, 0.00003])
    zeta = np.diag(p.C)[1:] / (2 * np.sqrt(np.diag(p.K)[1:] * np.diag(p.M)[1:]))
    np.testing.assert_allclose(zeta, [0.0131, 0.00064, 0.000083], rtol=0.02)
    ex = preset("example")
    assert ex.C[0, 0] == pytest.approx(100.72)
    pe = preset("experimental", integrals="exact", count=6)
    z = np.diag(pe.C)[1:] / (2 * np.sqrt(np.diag(pe.K)[1:] * np.diag(pe.M)[1:]))
    np.testing.assert_allclose(z[:3], [0.0131, 0.00064, 0.000083])
    bl = pe.beta_l
    np.testing.assert_allclose(z[3:], 0.000083 * (bl[2] / bl[3:]) ** 4)


def test_hub_inertia_and_coupling():
    p = preset("experimental")
    assert p.M[0, 0] == pytest.approx(6.9e-5 * 44.5 ** 3 / 3)
    assert p.M[0, 0] == pytest.approx(2.02679, rel=1e-5)
    pe = preset("experimental", integrals="exact", count=3)
    # alpha_1 = -0.5688 L^2 per unit psi; times sqrt(1.855) = -0.7747 L^2 (docs/presets.md)
    assert pe.M[0, 1] / 6.9e-5 / 44.5 ** 2 * np.sqrt(1.855) == pytest.approx(-0.7747, abs=1e-4)


def test_example_back_emf_pole():
    ev = preset("example").open_loop_eigenvalues()
    assert -3800 < ev.real.min() < -3600


def test_statespace_interop():
    control = pytest.importorskip("control")
    p = preset("experimental")
    sys = p.to_statespace()
    np.testing.assert_allclose(np.sort_complex(control.poles(sys)), np.sort_complex(p.open_loop_eigenvalues()),
                               atol=1e-8)
