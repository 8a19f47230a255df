"""The simulator's fast step loops against the reference ``_step`` loop.

``_Sim.run()`` goes through the numba kernel (``beamnlp.sim._kernel``) or, without numba, the
numpy loop ``_run_fast``; ``run(fast=False)`` is the reference ``_step`` loop. The numpy loop
does the same operations in the same order (bit for bit); the kernel sums its products in
another order (agreement to rounding). Both must give the same stick-slip events.
"""
import numpy as np
import pytest

from beamnlp.blas import single_thread_blas
from beamnlp.experiment import Experiment
from beamnlp.plant.model import preset
from beamnlp.sim import engine
from beamnlp.sim.effects import parse_effects

SLEW = {"G_sys": 0.6269307861836689, "G_th": 0.6180812043546424, "G_ST1": 2.407560088031861,
        "G_ST2": -8.799649424807656, "G_ST3": 3.898837758204557, "G_thdot": 4.07624507834364,
        "G_est_th": 19.93130816400773}
PD = {"G_sys": 1.0, "G_th": 1.8, "G_thdot": 12.0, "G_est_th": 4.0}

EFFECTS = [
    {},
    {"hub_damping": {"c_lb_in_s": 1.0}, "input_offset": {"volts": 0.1}},
    {"coulomb_friction": {"torque_lb_in": 0.25, "stiction_lb_in": 0.3}},
    {"coulomb_friction": {"torque_lb_in": 0.9}},                    # long sticks
    {"time_delay": {"seconds": 0.0125}},                             # off the 1 ms lattice
    {"actuator_saturation": {"volts": 0.8}},
    {"time_delay": {"seconds": 0.02}, "coulomb_friction": {"torque_lb_in": 0.3}},
    {"actuator_saturation": {"volts": 0.8}, "coulomb_friction": {"torque_lb_in": 0.15},
     "input_offset": {"volts": -0.05}},
    {"sensor_noise": {"volts_rms": 0.02, "hum_60hz_volts": 0.01}, "coulomb_friction": {"torque_lb_in": 0.2}},
]


def _exp(kind):
    plant = preset("experimental")
    t = np.arange(801) / 200.0
    if kind == "ol":
        va = np.where((t >= 0.2) & (t < 0.8), 1.5, 0.0) - np.where((t >= 0.8) & (t < 1.4), 1.5, 0.0)
        return Experiment(name="ol", plant=plant, plant_spec="experimental", gains=None, g2=10.0, t=t,
                          channels={"Va": va}, initial={}, reference_deg=0.0)
    gains, th0, ref = (SLEW, 0.0, 30.0) if kind == "slew" else (PD, 30.0, 0.0)
    return Experiment(name=kind, plant=plant, plant_spec="experimental", gains=gains, g2=10.0, t=t,
                      channels={}, initial={"theta_deg": th0}, reference_deg=ref)


def _run(exp, eff, how, monkeypatch):
    monkeypatch.setattr(engine, "_KERNEL", False if how == "numpy" else None)
    e = parse_effects(eff)
    with single_thread_blas():
        sim = engine._Sim(exp, e, 7, 0.002, False, engine.DEFAULT_STEP_S, None)
        return sim.run(fast=how != "reference")


def _arrays(r):
    return [r.channels[c] for c in sorted(r.channels)] + [r.states, r.torque, r.friction]


@pytest.mark.parametrize("kind", ["slew", "pd", "ol"])
def test_fast_loops_match_the_reference_loop(kind, monkeypatch):
    exp = _exp(kind)
    for eff in EFFECTS:
        ref = _run(exp, eff, "reference", monkeypatch)
        fast = _run(exp, eff, "numpy", monkeypatch)
        # the numpy loop: the same operations, bit for bit
        assert all(np.array_equal(a, b) for a, b in zip(_arrays(fast), _arrays(ref))), eff
        assert np.array_equal(fast.stuck, ref.stuck) and fast.info == ref.info, eff
        if engine._kernel() is None:
            continue
        kern = _run(exp, eff, "kernel", monkeypatch)
        assert np.array_equal(kern.stuck, ref.stuck) and kern.info == ref.info, eff
        for a, b in zip(_arrays(kern), _arrays(ref)):
            scale = max(float(np.max(np.abs(b))), 1e-12)
            assert float(np.max(np.abs(a - b))) <= 1e-10 * scale, eff
    monkeypatch.setattr(engine, "_KERNEL", None)


def test_events_are_exercised(monkeypatch):
    """The friction cases above do stick, break away and reverse (else the test proves little)."""
    r = _run(_exp("pd"), EFFECTS[3], "kernel", monkeypatch)
    ev = r.info["events"]
    assert ev["stick"] > 0 and ev["reversal"] + ev["breakaway"] > 0 and r.stuck.any()
    monkeypatch.setattr(engine, "_KERNEL", None)


def test_kernel_can_be_switched_off(monkeypatch):
    monkeypatch.setenv("BEAMNLP_SIM_KERNEL", "python")
    monkeypatch.setattr(engine, "_KERNEL", None)
    assert engine._kernel() is None
    monkeypatch.setattr(engine, "_KERNEL", None)
