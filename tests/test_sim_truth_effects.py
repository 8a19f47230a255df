"""Truth-only effects of the second simulator (outside the diagnosis vocabulary).

Each must change the response the way its physics says: the slew-rate limit bounds the
amplifier's rate and delays the response; backlash hurts more the wider the gap; the mount
resonance shows on the pot at the mount's frequency and nowhere else in the open loop.
Bad values are a ConfigError naming the key (exit 2); the engine refuses these effects.
"""
import numpy as np
import pytest
import yaml

from beamnlp.cli import main
from beamnlp.experiment import Experiment, load_experiment
from beamnlp.plant.model import CHANNELS, preset
from beamnlp.sim.cases import write_experiment_ivp, write_ivp_experiment
from beamnlp.sim.config import load_sim_config
from beamnlp.sim.effects import parse_effects
from beamnlp.sim.engine import fit_percent, simulate_experiment
from beamnlp.sim.ivp import simulate_experiment_ivp as sim

P = preset("experimental")


def _t(T):
    return np.round(np.arange(0.0, T + 1e-9, 0.005), 9)


def p45(T=2.0):
    return Experiment(name="p45", plant=P, plant_spec="experimental", gains={"G_sys": 1.0, "G_th": 1.8},
                      g2=10.0, t=_t(T), channels={}, initial={"theta_deg": 45.0}, reference_deg=0.0)


def pd30(T=3.0):
    return Experiment(name="pd30", plant=P, plant_spec="experimental",
                      gains={"G_sys": 1.0, "G_th": 1.8, "G_thdot": 12.0, "G_est_th": 4.0}, g2=10.0,
                      t=_t(T), channels={}, initial={"theta_deg": 30.0}, reference_deg=0.0)


def doublet(T=3.0):
    t = _t(T)
    va = np.where((t >= 0.1) & (t < 0.6), 0.8, 0.0) - np.where((t >= 0.6) & (t < 1.1), 0.8, 0.0)
    return Experiment(name="ol", plant=P, plant_spec="experimental", gains=None, g2=10.0, t=t,
                      channels={"Va": va})


def fits(a, b):
    return {c: fit_percent(a.channels[c], b.channels[c]) for c in CHANNELS}


def test_slew_rate_limit_bounds_the_rate_and_delays_the_response():
    e = p45()
    r0 = sim(e, None)
    S = 20.0
    r = sim(e, {"slew_rate_limit": {"volts_per_s": S}})
    u = r.torque / P.B[0]                       # the amplifier output (torque drive)
    rate = np.abs(np.diff(u)) / np.diff(r.t)
    assert rate.max() <= S * (1 + 1e-6)
    assert rate.max() >= 0.99 * S               # it does slew
    assert abs(u[0]) == 0.0 and abs(r0.torque[0]) > 1.0    # the output starts from rest
    # the hub leaves 45 deg later than the nominal loop's
    i = np.searchsorted(e.t, 0.15)
    assert abs(r.theta[i] - r.theta[0]) < 0.8 * abs(r0.theta[i] - r0.theta[0])
    assert min(fits(r0, r).values()) < 95.0
    # a limit far above what the loop asks for is (nearly) no limit
    r_fast = sim(e, {"slew_rate_limit": {"volts_per_s": 1e5}})
    assert min(fits(r0, r_fast).values()) > 99.5


def test_backlash_hurts_more_the_wider_the_gap():
    e = pd30()
    r0 = sim(e, None)
    st1 = {}
    for b in (1e-6, 0.02, 0.05):
        r = sim(e, {"backlash": {"rad": b}})
        st1[b] = fit_percent(r0.channels["ST1"], r.channels["ST1"])
        assert r.info["events"]["contact"] > 0
    assert st1[1e-6] > 99.0, st1                 # a closed gap: only the small rotor inertia
    assert st1[1e-6] > st1[0.02] + 0.5 > st1[0.05] + 1.0, st1


def test_mount_resonance_shows_on_the_pot_at_its_frequency():
    e = doublet()
    r0 = sim(e, None)
    dev = {}
    for k in (0.5, 2.0):
        r = sim(e, {"mount_resonance": {"freq_hz": 4.0, "zeta": 0.02, "coupling": k}})
        f = fits(r0, r)
        assert min(f["ST1"], f["ST2"], f["ST3"]) > 99.99   # open loop: the hub itself is unmoved
        res = r.channels["Thm"] - r0.channels["Thm"]
        ring = res[e.t > 1.2]                   # after the doublet: the mount rings freely
        spec = np.abs(np.fft.rfft(ring * np.hanning(len(ring))))
        freq = np.fft.rfftfreq(len(ring), 0.005)
        assert abs(freq[1 + np.argmax(spec[1:])] - 4.0) < 0.4
        dev[k] = np.linalg.norm(res)
    assert dev[2.0] > 3.0 * dev[0.5] > 0.0
    # closed loop: the pot's view of the mount is fed back into the beam
    r0c = sim(pd30(2.0), None)
    rc = sim(pd30(2.0), {"mount_resonance": {"freq_hz": 4.0}})
    assert min(fits(r0c, rc).values()) < 99.9


@pytest.mark.parametrize("eff,key", [
    ({"slew_rate_limit": {"volts_per_s": 0.0}}, "effects.slew_rate_limit.volts_per_s"),
    ({"slew_rate_limit": {}}, "effects.slew_rate_limit.volts_per_s"),
    ({"backlash": {"rad": -0.01}}, "effects.backlash.rad"),
    ({"backlash": {"rad": 0.01, "mesh_hz": "fast"}}, "effects.backlash.mesh_hz"),
    ({"backlash": {"rad": 0.01, "gap": 1}}, "gap"),
    ({"mount_resonance": {"freq_hz": 5.0, "zeta": -1}}, "effects.mount_resonance.zeta"),
    ({"mount_resonance": {"freq_hz": 5.0, "coupling": 0}}, "effects.mount_resonance.coupling"),
])
def test_bad_truth_effect_values_exit_2(tmp_path, capsys, eff, key):
    cfg = {"plant": "experimental", "controller": {"gains": {"G_sys": 1.0, "G_th": 1.8}},
           "initial": {"theta_deg": 45.0}, "duration_s": 0.5, "effects": eff, "integrator": "ivp"}
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump(cfg))
    out = tmp_path / "out"
    assert main(["simulate", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert str(path) in err and key in err and "Traceback" not in err
    assert not out.exists()


def test_engine_refuses_truth_effects(tmp_path, capsys):
    with pytest.raises(ValueError, match="truth-only"):
        simulate_experiment(p45(0.5), {"backlash": {"rad": 0.01}})
    cfg = {"plant": "experimental", "controller": {"gains": {"G_sys": 1.0, "G_th": 1.8}},
           "duration_s": 0.5, "effects": {"mount_resonance": {"freq_hz": 5.0}}}
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump(cfg))
    assert main(["simulate", str(path), "--out", str(tmp_path / "o")]) == 2
    assert "effects.mount_resonance" in capsys.readouterr().err
    cfg["integrator"] = "ivp"
    path.write_text(yaml.safe_dump(cfg))
    assert main(["simulate", str(path), "--out", str(tmp_path / "o2"), "--integrator", "engine"]) == 2
    assert main(["simulate", str(path), "--out", str(tmp_path / "o3"), "--no-figures"]) == 0
    assert set(parse_effects({"backlash": {"rad": 0.01}}).truth_only) == {"backlash"}


def test_integrator_key_and_case_writers(tmp_path):
    cfg = {"plant": "experimental", "controller": {"gains": {"G_sys": 1.0, "G_th": 1.8}},
           "initial": {"theta_deg": 45.0}, "duration_s": 1.5, "sample_rate_hz": 200.0,
           "effects": {"coulomb_friction": {"torque_lb_in": 0.2}}, "seed": 2}
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump({**cfg, "integrator": {"kind": "ivp", "rtol": 1e-9}}))
    setup = load_sim_config(path)
    assert setup.integrator == "ivp" and setup.ivp_options == {"rtol": 1e-9}
    r_ivp = setup.run()
    r_eng = setup.run(integrator="engine")
    assert r_ivp.info["integrator"] == "ivp" and "integrator" not in r_eng.info
    assert min(fits(r_eng, r_ivp).values()) > 99.5
    # a case file from a config mapping: the truth stays out of the experiment file
    y = write_ivp_experiment({**cfg, "recording_noise": {"volts_rms": 0.002}}, tmp_path / "case", "p45")
    assert "effects" not in y.read_text() and "coulomb" not in y.read_text()
    e = load_experiment(y)
    re = simulate_experiment(e, cfg["effects"])
    assert min(fits(re, e).values()) > 99.0          # the engine explains it (noise aside)
    # and from an Experiment, with a truth-only effect
    y2 = write_experiment_ivp(doublet(1.0), {"backlash": {"rad": 0.02}}, tmp_path / "case", "ol",
                              seed=1)
    e2 = load_experiment(y2)
    assert np.array_equal(e2.channels["Va"], doublet(1.0).channels["Va"])
    assert set(e2.channels) == {"Va"} | set(CHANNELS)
