"""Integral action on the angle in the simulator agrees with the closed loop's own matrices."""
import numpy as np
from scipy.linalg import expm

from beamnlp.experiment import Experiment
from beamnlp.loop.closedloop import ClosedLoop, Structure
from beamnlp.plant.model import preset
from beamnlp.sim import simulate_experiment

GAINS = {"G_sys": 1.0, "G_th": 1.8, "G_thdot": 14.6, "G_est_th": 4.0, "G_int": 0.8}


def _exp(t, **kw):
    return Experiment(name="i", plant=preset("experimental"), plant_spec="experimental", gains=dict(GAINS),
                      g2=10.0, t=t, channels={}, initial={}, reference_deg=30.0, **kw)


def test_integral_action_matches_expm_of_the_closed_loop():
    t = np.arange(0, 10.0, 0.01)
    res = simulate_experiment(_exp(t))
    loop = ClosedLoop(preset("experimental"), Structure(("Thm",), ("Thm",), integral=True))
    G = loop.gains_vector(GAINS)
    A, b = loop.A(G), loop.b_theta_ref(G) * np.radians(30.0)
    N = loop.n_states
    E = np.zeros((N + 1, N + 1))
    E[:N, :N], E[:N, N] = A, b
    z = np.zeros(N + 1)
    z[N] = 1.0
    th = []
    step = expm(E * 0.01)
    for _ in t:
        th.append(z[0])
        z = step @ z
    th = np.array(th)
    assert np.max(np.abs(res.theta - th)) <= 1e-8 * np.radians(30.0)


def test_integral_action_sampled_law_converges_to_the_continuous_one():
    t = np.arange(0, 6.0, 0.01)
    cont = simulate_experiment(_exp(t))
    samp = simulate_experiment(_exp(t), control_rate_hz=1000.0)
    assert np.max(np.abs(cont.theta - samp.theta)) < 2e-3 * np.radians(30.0)
