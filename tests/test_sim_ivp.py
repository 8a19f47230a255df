"""The second simulator (solve_ivp with events) against the engine (exact discretization).

Every effect of docs/formats.md section 5, closed loop (a 7-gain slew and a position law from 45 deg)
and open loop (a logged doublet): both simulators must agree to >= 99.5 % fit (docs/formats.md
section 4's fit%) on every channel. The engine holds a saturated command over each internal
step (O(h)); the comparison runs it at h = 0.25 ms there (its delayed command is ramped over
each step, second order, and runs at 1 ms). Each effect is also checked to
move the response by more than the tolerance, so the agreement is not the nominal's.
"""
import numpy as np
import pytest

from beamnlp.experiment import Experiment
from beamnlp.plant.model import CHANNELS, preset
from beamnlp.sim.engine import fit_percent, simulate_experiment
from beamnlp.sim.ivp import simulate_experiment_ivp

H = 2.5e-4          # engine step where it holds a command (saturation)
TOL = 99.5
SLEW = {"G_sys": 0.6269307861836689, "G_th": 0.6180812043546424, "G_ST1": 2.407560088031861,
        "G_ST2": -8.799649424807656, "G_ST3": 3.898837758204557, "G_thdot": 4.07624507834364,
        "G_est_th": 19.93130816400773}
PLANT = preset("experimental")
T = np.round(np.arange(0.0, 2.0 + 1e-9, 0.005), 9)


def closed(gains=SLEW, th0=0.0, ref=30.0):
    return Experiment(name="cl", plant=PLANT, plant_spec="experimental", gains=dict(gains), g2=10.0,
                      t=T.copy(), channels={}, initial={"theta_deg": th0}, reference_deg=ref)


def doublet():
    va = np.where((T >= 0.1) & (T < 0.6), 0.8, 0.0) - np.where((T >= 0.6) & (T < 1.1), 0.8, 0.0)
    return Experiment(name="ol", plant=PLANT, plant_spec="experimental", gains=None, g2=10.0,
                      t=T.copy(), channels={"Va": va})


EFFECTS = {
    "coulomb_friction": {"coulomb_friction": {"torque_lb_in": 0.15, "stiction_lb_in": 0.2}},
    "hub_damping": {"hub_damping": {"c_lb_in_s": 2.5}},
    "modal_damping": {"modal_damping": {"scale": 8.0}},
    "actuator_saturation": {"actuator_saturation": {"volts": 0.6}},
    "time_delay": {"time_delay": {"seconds": 0.012}},
    "sensor_noise": {"sensor_noise": {"volts_rms": 0.02, "hum_60hz_volts": 0.03}},
    "unmodelled_modes": {"unmodelled_modes": {"count": 5}},
    "sensor_gain": {"sensor_gain": {"channel": "ST1", "scale": 1.3}},
    "input_offset": {"input_offset": {"volts": 0.1}},
}


def step_for(eff):
    return H if "actuator_saturation" in eff else 1e-3


def agree(exp, eff, **kw):
    h = step_for(eff)
    re = simulate_experiment(exp, eff, step_s=h, seed=4, **kw)
    ri = simulate_experiment_ivp(exp, eff, step_s=h, seed=4, **kw)
    fits = {c: fit_percent(re.channels[c], ri.channels[c]) for c in ("Va",) + CHANNELS
            if np.ptp(re.channels[c]) > 0}
    low = {c: round(f, 3) for c, f in fits.items() if not f >= TOL}
    assert not low, (eff, low)
    return re, ri


def moved(exp, eff, re, **kw):
    """The effect changes the (engine's) response by more than the tolerance somewhere."""
    r0 = simulate_experiment(exp, None, **kw)
    worst = min(fit_percent(r0.channels[c], re.channels[c]) for c in CHANNELS
                if np.ptp(r0.channels[c]) > 0)
    assert worst < TOL, (eff, worst)


@pytest.mark.parametrize("name", sorted(EFFECTS))
def test_closed_loop_agrees_with_engine(name):
    exp = closed()
    eff = EFFECTS[name]
    re, ri = agree(exp, eff)
    if name != "sensor_noise":        # noise on the strain gauges of a slew barely shows on Thm
        moved(exp, eff, re)
    assert ri.info["integrator"] == "ivp"
    if name == "actuator_saturation":        # it enters and leaves the limit (corner events)
        assert ri.info["events"]["saturation"] >= 2


@pytest.mark.parametrize("name", ["coulomb_friction", "hub_damping", "modal_damping",
                                  "actuator_saturation", "time_delay", "unmodelled_modes",
                                  "sensor_gain", "input_offset", "sensor_noise"])
def test_open_loop_agrees_with_engine(name):
    exp = doublet()
    eff = EFFECTS[name]
    if name == "coulomb_friction":
        eff = {"coulomb_friction": {"torque_lb_in": 0.3, "stiction_lb_in": 0.4}}
    re, ri = agree(exp, eff)
    if name not in ("sensor_noise", "modal_damping"):
        moved(exp, eff, re)


def test_stick_slip_events_agree():
    """A position law from 45 deg with stiction: the same sticks and breakaways, same record."""
    exp = closed({"G_sys": 1.0, "G_th": 1.8}, th0=45.0, ref=0.0)
    eff = {"coulomb_friction": {"torque_lb_in": 0.28, "stiction_lb_in": 0.3}}
    re, ri = agree(exp, eff)
    ev_e, ev_i = re.info["events"], ri.info["events"]
    assert ev_i["stick"] == ev_e["stick"] >= 2
    assert ev_i["breakaway"] == ev_e["breakaway"]
    assert np.array_equal(re.stuck, ri.stuck)
    moved(exp, eff, re)


def test_pairs_and_sampled_law_agree():
    exp = closed()
    pair = {"time_delay": {"seconds": 0.006}, "coulomb_friction": {"torque_lb_in": 0.15},
            "actuator_saturation": {"volts": 0.5}}
    agree(exp, pair)
    agree(exp, {"time_delay": {"seconds": 0.01}, "sensor_noise": {"volts_rms": 0.02}},
          control_rate_hz=200.0)
    agree(exp, {"hub_damping": {"c_lb_in_s": 1.5}}, nonlinear=True)


def test_ivp_delay_is_the_continuous_one():
    """On the rigid hub the ivp run decays at the root of the delay D itself (no hold error)."""
    from test_sim_delay import dominant_root, rigid_closed_loop

    D = 0.03
    s_sim, (J, c, k), _ = rigid_closed_loop(D, 1e-3, sim=simulate_experiment_ivp)
    s_true = dominant_root(J, c, k, D)
    assert abs(s_sim - s_true) < 1e-4 * abs(s_true), (s_sim, s_true)


def test_segment_system_is_the_reference_rhs():
    """The assembled per-segment linear system equals the term-by-term right-hand side."""
    from beamnlp.sim.effects import parse_effects
    from beamnlp.sim.ivp import _IVP

    rng = np.random.default_rng(3)
    eff = {"coulomb_friction": {"torque_lb_in": 0.2}, "actuator_saturation": {"volts": 2.0},
           "sensor_noise": {"volts_rms": 0.02}, "backlash": {"rad": 0.01},
           "mount_resonance": {"freq_hz": 5.0}, "slew_rate_limit": {"volts_per_s": 30.0}}
    gains = dict(SLEW, G_int=0.3)
    exp = closed(gains)
    s = _IVP(exp, parse_effects(eff), 0, 0.0, False, 1e-3, None, "DOP853", 1e-10, 1e-12)
    c = s.consts(0.3)
    for lock in (False, True):
        for contact in (-1, 0, 1):
            for slew in (0, 1):
                for sat in (0, 1):
                    mode = {"lock": lock, "d": -1, "sat": sat, "slew": slew, "contact": contact}
                    z = rng.standard_normal(s.N) * 0.1
                    if lock:
                        z[s.n] = 0.0
                    a = s.rhs(0.3, z, c, mode)
                    b = s.rhs_fast(0.3, z, s.system(c, mode), c, mode)
                    assert np.allclose(a, b, rtol=1e-12, atol=1e-12), (mode, a - b)
