"""The shaped reference (prefilter) in the simulator and the experiment format."""
import numpy as np
from scipy.signal import lsim

from beamnlp.experiment import Experiment, load_experiment, write_experiment
from beamnlp.loop.closedloop import ClosedLoop, Structure
from beamnlp.loop.prefilter import shaped_reference
from beamnlp.plant.model import preset
from beamnlp.sim import simulate_experiment

GAINS = {"G_sys": 1.0, "G_th": 1.8, "G_thdot": 14.6, "G_est_th": 4.0}


def _exp(shaper, t):
    return Experiment(name="s", plant=preset("experimental"), plant_spec="experimental", gains=dict(GAINS),
                      g2=10.0, t=t, channels={}, initial={}, reference_deg=45.0, reference_shaper=shaper)


def test_shaped_reference_matches_lsim_of_the_closed_loop():
    t = np.arange(0, 6.0, 0.005)
    res = simulate_experiment(_exp(3.0, t))
    loop = ClosedLoop(preset("experimental"), Structure(("Thm",), ("Thm",)))
    G = loop.gains_vector(GAINS)
    tf = np.arange(0, 6.0, 0.0005)                 # lsim interpolates r linearly: a fine grid
    r = shaped_reference(tf, 0.0, np.radians(45.0), 3.0)
    A, b = loop.A(G), loop.b_theta_ref(G)
    C = np.zeros((1, loop.n_states))
    C[0, 0] = 1.0
    _, y, _ = lsim((A, b[:, None], C, np.zeros((1, 1))), r, tf)
    # the simulator holds r at each 1 ms step's midpoint: second-order accurate
    assert np.max(np.abs(res.theta - y[::10])) < 1e-7
    # and the step response differs (the shaper does something)
    step = simulate_experiment(_exp(None, t))
    assert np.max(np.abs(step.channels["Va"])) > 2 * np.max(np.abs(res.channels["Va"]))


def test_shaper_round_trips_through_experiment_files(tmp_path):
    t = np.arange(0, 1.0, 0.01)
    e = _exp(2.5, t)
    e.channels = {c: v for c, v in simulate_experiment(e).channels.items()}
    y = write_experiment(e, tmp_path, "shaped", digits=17)
    back = load_experiment(y)
    assert back.reference_shaper == 2.5
    again = simulate_experiment(back)
    for c in ("Va", "Thm", "ST1"):
        np.testing.assert_array_equal(again.channels[c], e.channels[c])
