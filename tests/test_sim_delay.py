"""time_delay against analytic cases (docs/formats.md section 5: the delay's pre-history is zero).

- open loop: the response to a logged Va with delay D is the undelayed response shifted by D;
- closed loop: a proportional law on a rigid hub, J theta'' + c theta' = b0 u(t - D), decays
  at the dominant root of J s^2 + c s + k e^{-sD} = 0 (k = b0 G_sys G_th G_pot);
- the first command reaches the amplifier D late (zero torque before t0 + D), the log does not.
"""
import numpy as np
import pytest

from beamnlp.experiment import Experiment
from beamnlp.plant.model import CHANNELS, Plant, preset
from beamnlp.sim.engine import simulate_experiment

POT = 10.0 / np.pi


def _open_exp(plant, t, va):
    return Experiment(name="ol", plant=plant, plant_spec="experimental", gains=None, g2=10.0,
                      t=np.asarray(t, float), channels={"Va": np.asarray(va, float)})


def _logged_va(t):
    """A logged command: a 1 V step at t = 0, a pulse and a ramp (corners at sample times)."""
    va = np.ones_like(t)
    va[(t >= 0.2) & (t < 0.35)] = -0.5
    va += np.where(t > 0.5, 0.8 * (t - 0.5), 0.0)
    return va


@pytest.mark.parametrize("D", [0.010, 0.0073])
def test_open_loop_delay_is_a_shift(D):
    plant = preset("experimental")
    t = np.round(np.arange(0.0, 1.2 + 1e-12, 0.002), 12)
    va = _logged_va(t)
    rd = simulate_experiment(_open_exp(plant, t, va), {"time_delay": {"seconds": D}})
    # the undelayed run on the shifted times (with the original sample times, so that the
    # logged Va is the same piecewise-linear function)
    late = t >= D - 1e-12
    ts = np.unique(np.round(np.concatenate([t, t[late] - D]), 12))
    r0 = simulate_experiment(_open_exp(plant, ts, np.interp(ts, t, va)), None)
    idx = np.searchsorted(ts, np.round(t[late] - D, 12))
    assert np.allclose(ts[idx], t[late] - D, atol=1e-12)
    for c in CHANNELS:
        err = np.max(np.abs(rd.channels[c][late] - r0.channels[c][idx]))
        assert err < 1e-9, (c, err)
        # before D the plant has seen nothing (zero pre-history), so it is still at rest
        assert np.max(np.abs(rd.channels[c][~late])) < 1e-12
    assert np.array_equal(rd.channels["Va"], va)               # the log is undelayed
    # the check can fail: the delay moves the response by far more than the tolerance
    same = np.searchsorted(ts, t)
    assert np.max(np.abs(rd.channels["ST1"] - r0.channels["ST1"][same])) > 1e-3


def _rigid(J=0.5):
    T = np.zeros((4, 1))
    T[0, 0] = POT
    return Plant(name="rigid", M=np.array([[J]]), C=np.array([[0.4]]), K=np.array([[0.0]]),
                 B=np.array([0.7625]), T=T, integrals="exact", damping="custom",
                 phi2=np.zeros(0), beta_l=np.zeros(0))


def dominant_root(J, c, k, D, steps=50):
    """The root of J s^2 + c s + k exp(-s D) = 0 continued from D = 0 (Newton at each step)."""
    s = np.roots([J, c, k])
    s = s[np.argmax(s.imag)]
    for Dk in np.linspace(0.0, D, steps + 1)[1:]:
        for _ in range(30):
            e = k * np.exp(-s * Dk)
            s = s - (J * s * s + c * s + e) / (2 * J * s + c - Dk * e)
    f = J * s * s + c * s + k * np.exp(-s * D)
    assert abs(f) < 1e-9 * k
    return complex(s)


def fitted_root(x, dt):
    """The oscillatory root of a sampled damped sine (order-2 linear prediction)."""
    A = np.column_stack([x[1:-1], x[:-2]])
    a = np.linalg.lstsq(A, x[2:], rcond=None)[0]
    z = np.roots([1.0, -a[0], -a[1]]).astype(complex)
    s = np.log(z) / dt
    return complex(s[np.argmax(s.imag)])


def rigid_closed_loop(D, step_s, sim=simulate_experiment, **kw):
    J, c, Gth, ref = 0.5, 2.0, 20.0, 10.0
    p = _rigid(J)
    t = np.arange(0.0, 2.5, 0.001)
    exp = Experiment(name="p", plant=p, plant_spec="rigid", gains={"G_sys": 1.0, "G_th": Gth},
                     g2=10.0, t=t, channels={}, initial={"theta_deg": 0.0}, reference_deg=ref)
    eff = {"hub_damping": {"c_lb_in_s": c}}
    if D:
        eff["time_delay"] = {"seconds": D}
    r = sim(exp, eff, step_s=step_s, **kw)
    e = r.channels["Thm"] - POT * np.radians(ref)
    m = t > 0.3                       # the far-left roots of the delay equation have died out
    k = 0.7625 * Gth * POT
    return fitted_root(e[m], 0.001), (J, c, k), r


def test_closed_loop_delay_dominant_root():
    D = 0.03
    s_true = dominant_root(0.5, 2.0, 0.7625 * 20.0 * POT, D)
    s_nodelay = dominant_root(0.5, 2.0, 0.7625 * 20.0 * POT, 0.0)
    # the delay matters: it takes the decay rate from -2 to about -0.54 1/s
    assert abs(s_true.real - s_nodelay.real) > 1.0
    err = {}
    for h in (1e-3, 2.5e-4):
        s_sim, _, _ = rigid_closed_loop(D, h)
        assert abs(s_sim.real - s_true.real) < 1e-4 * abs(s_true.real), (h, s_sim, s_true)
        assert abs(s_sim.imag - s_true.imag) < 1e-5 * abs(s_true.imag), (h, s_sim, s_true)
        err[h] = abs(s_sim - s_true)
    # the engine ramps the delayed command over each step (first-order hold): second order
    # in h (a zero-order hold would be first order, an extra h/2 of delay: -0.517 at 1 ms)
    assert err[2.5e-4] < err[1e-3] / 8, err


def test_first_step_reaches_the_amplifier_late():
    D = 0.012
    _, _, r = rigid_closed_loop(D, 1e-3)
    t = r.t
    before = t < D - 1e-9
    assert np.all(r.torque[before] == 0.0)
    assert np.all(r.channels["Thm"][t <= D + 1e-9] == 0.0)
    assert abs(r.torque[np.searchsorted(t, D + 1e-9)]) > 0.1
    assert r.channels["Va"][0] > 0.1                 # the logged command is undelayed
    # the experimental plant, slewing with a 7-gain law: the same rule
    plant = preset("experimental")
    gains = {"G_sys": 0.627, "G_th": 0.618, "G_ST1": 2.41, "G_ST2": -8.80, "G_ST3": 3.90,
             "G_thdot": 4.08, "G_est_th": 19.9}
    ts = np.arange(0.0, 0.1, 0.002)
    exp = Experiment(name="s", plant=plant, plant_spec="experimental", gains=gains, g2=10.0,
                     t=ts, channels={}, initial={"theta_deg": 0.0}, reference_deg=30.0)
    r = simulate_experiment(exp, {"time_delay": {"seconds": 0.01}})
    assert np.all(r.torque[ts < 0.01 - 1e-9] == 0.0)
    assert abs(r.torque[ts > 0.01 + 1e-9][0]) > 0.1
