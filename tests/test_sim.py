"""The simulator: exactness, stick-slip, energy, effects, experiment files, examples."""
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy.linalg import expm

from beamnlp.cli import main
from beamnlp.errors import ConfigError
from beamnlp.experiment import Experiment, gains_for_structure, load_experiment
from beamnlp.loop.closedloop import ClosedLoop, Structure
from beamnlp.plant.model import preset
from beamnlp.sim import fit_percent, parse_effects, simulate_experiment
from beamnlp.sim.config import impulse_velocity, load_sim_config, round_sig

EXAMPLES = Path(__file__).resolve().parents[2] / "shared" / "examples"
SLEW_GAINS = {  # the partial-output-feedback design of ../shared/examples/friction/slew30.yaml
    "G_sys": 0.6269307861836689, "G_th": 0.6180812043546424, "G_ST1": 2.407560088031861,
    "G_ST2": -8.799649424807656, "G_ST3": 3.898837758204557, "G_thdot": 4.07624507834364,
    "G_est_th": 19.93130816400773}
FULL_GAINS = dict(SLEW_GAINS, G_ST2dot=0.05, G_ST3dot=-0.02, G_est_ST2=4.0, G_est_ST3=5.0)


def make_exp(gains=None, *, plant=None, duration=10.0, rate=200.0, theta0=0.0, ref=0.0,
             qdot=None, va=None):
    plant = plant or preset("experimental")
    t = np.arange(int(round(duration * rate)) + 1) / rate
    init = {"theta_deg": theta0}
    if qdot is not None:
        init["qdot"] = list(qdot)
    chans = {} if gains is not None else {"Va": np.zeros_like(t) if va is None else va}
    return Experiment(name="t", plant=plant, plant_spec="experimental", gains=gains, g2=10.0, t=t,
                      channels=chans, initial=init, reference_deg=ref)


# ----------------------------------------------------------------------------- exactness
@pytest.mark.parametrize("fine", [False, True], ids=["sample-to-sample", "1ms-grid"])
@pytest.mark.parametrize("gains", [SLEW_GAINS, FULL_GAINS], ids=["partial", "full"])
def test_linear_slew_matches_matrix_exponential(gains, fine):
    """Must show: a 10 s 45 deg slew agrees with expm(A t) of ClosedLoop.A to 1e-8 (relative),
    both stepping sample to sample and on the 1 ms internal grid that nonlinear runs use."""
    exp = make_exp(gains, ref=45.0)
    res = simulate_experiment(exp, sample_to_sample=not fine)
    assert res.info["sample_to_sample"] is (not fine)
    assert res.info["steps"] == (10000 if fine else 2000)
    pos, rate = gains_for_structure(gains)
    loop = ClosedLoop(exp.plant, Structure(position=pos, rate=rate, g2=10.0))
    G = loop.gains_vector(gains)
    A, b = loop.A(G), loop.b_ref(G)
    assert np.max(np.linalg.eigvals(A).real) < 0
    r = loop.reference_input(G, np.radians(45.0))
    zss = -np.linalg.solve(A, b * r)
    z0 = np.zeros(loop.n_states)
    Z = np.array([zss + expm(A * tk) @ (z0 - zss) for tk in exp.t])
    n = exp.plant.n
    Y = Z[:, :n] @ exp.plant.T.T
    va = G[0] * (r - Z[:, :n] @ (G[loop.i_pos] @ loop.Tp) - Z[:, 2 * n:] @ G[loop.i_rate])
    for i, c in enumerate(("Thm", "ST1", "ST2", "ST3")):
        err = np.linalg.norm(res.channels[c] - Y[:, i]) / np.linalg.norm(Y[:, i])
        assert err < 1e-8, (c, err)
    assert np.linalg.norm(res.channels["Va"] - va) / np.linalg.norm(va) < 1e-8
    np.testing.assert_allclose(res.theta[-1], np.radians(45.0), rtol=1e-3)


@pytest.mark.parametrize("fine", [False, True])
def test_open_loop_first_order_hold_is_exact(fine):
    """A ramp of Va is interpolated exactly: compare with the augmented-expm solution."""
    plant = preset("experimental")
    t = np.arange(201) / 100.0
    va = 0.3 * t
    res = simulate_experiment(make_exp(None, plant=plant, duration=2.0, rate=100.0, va=va),
                              sample_to_sample=not fine)
    A, bvec, _ = plant.state_matrices
    N = len(A)
    E = np.zeros((N + 2, N + 2))
    E[:N, :N], E[:N, N] = A, bvec
    E[N, N + 1] = 1.0            # Va' = 0.3: state [x, Va, slope]
    x = np.array([expm(E * tk)[:N, N + 1] * 0.3 for tk in t])
    np.testing.assert_allclose(res.states, x, rtol=1e-8, atol=1e-12)


def test_energy_conserved_free_vibration():
    """Must show: damping none, no nonlinear terms: energy constant to 1e-6 over 10 s."""
    for plant in (preset("experimental", damping="none"),
                  preset("experimental", damping="none", integrals="exact", count=6)):
        qd = impulse_velocity(plant, 0.002)
        res = simulate_experiment(make_exp(None, plant=plant, qdot=qd))
        n = plant.n
        q, v = res.states[:, :n], res.states[:, n:]
        E = 0.5 * np.einsum("ti,ij,tj->t", v, plant.M, v) + 0.5 * np.einsum("ti,ij,tj->t", q, plant.K, q)
        assert E[0] > 0
        assert np.max(np.abs(E - E[0])) / E[0] < 1e-6
        # every mode is excited by the tip impulse
        assert np.all(np.abs(qd[1:]) > 1e-3)


def test_damping_dissipates_energy():
    plant = preset("experimental")
    qd = impulse_velocity(plant, 0.002)
    res = simulate_experiment(make_exp(None, plant=plant, qdot=qd))
    n = plant.n
    q, v = res.states[:, :n], res.states[:, n:]
    E = 0.5 * np.einsum("ti,ij,tj->t", v, plant.M, v) + 0.5 * np.einsum("ti,ij,tj->t", q, plant.K, q)
    assert np.all(np.diff(E) <= 1e-15 * E[0])
    assert E[-1] < 0.5 * E[0]


# ----------------------------------------------------------------------------- stick-slip
@pytest.mark.parametrize("stiction", [0.28125, 0.4])
def test_coulomb_friction_sticks_within_band(stiction):
    """Must show: position-only feedback, friction f: a real stick phase, error <= f / stiffness."""
    f = 0.28125
    gains = {"G_sys": 1.0, "G_th": 1.8}
    exp = make_exp(gains, theta0=45.0)
    res = simulate_experiment(exp, {"coulomb_friction": {"torque_lb_in": f, "stiction_lb_in": stiction}})
    k = 0.7625 * 1.0 * 1.8 * 10 / np.pi            # B1 G_sys G_th G_pot (lb in / rad)
    assert res.stuck[-1]
    assert abs(res.theta[-1]) <= f / k + 1e-12 or abs(res.theta[-1]) <= stiction / k + 1e-12
    assert abs(res.theta[-1]) <= stiction / k + 1e-12
    # the final stuck interval: velocity exactly zero, angle exactly constant (no creep)
    last = np.flatnonzero(~res.stuck)[-1] + 1
    assert len(res.t) - last > 200                   # stuck for more than 1 s
    assert np.all(res.theta_dot[last:] == 0.0)
    assert np.ptp(res.theta[last:]) == 0.0
    # the constraint torque stayed below breakaway while stuck, and the beam kept moving
    assert np.max(np.abs(res.friction[res.stuck])) <= stiction
    assert np.ptp(res.channels["ST1"][last:]) > 1e-3
    # without friction the same test ends near zero error, moving
    res0 = simulate_experiment(exp)
    assert not np.any(res0.stuck)


def test_deadband_is_0_369_volts_open_loop():
    """docs/presets.md / Ch. 8: 4.5 oz in = 0.28125 lb in of friction is 0.369 V of amplifier input.

    A slow open-loop ramp of Va (0.05 V/s) keeps the hub stuck until B1 Va exceeds the
    breakaway torque, then it slips.
    """
    t = np.arange(4001) * 0.005
    va = 0.05 * t
    res = simulate_experiment(make_exp(None, duration=20.0, va=va),
                              {"coulomb_friction": {"torque_lb_in": 0.28125}})
    first = np.flatnonzero(~res.stuck)[0]
    assert va[first - 1] <= 0.28125 / 0.7625 <= va[first] + 1e-12
    assert np.all(res.theta[:first] == 0.0)
    assert res.theta[-1] > 0.1


def test_example_system_gauges_at_curvature_nodes():
    """Ch. 7 (Fig. 7.3): in the (nearly clamped) example system ST2 sees no mode 2 and ST3 no
    mode 3 after an impulse, while ST1 sees all three modes (Table 5.1 frequencies)."""
    plant = preset("example")
    res = simulate_experiment(make_exp(None, plant=plant, qdot=impulse_velocity(plant, 0.002),
                                       duration=20.0))
    win = np.hanning(len(res.t))

    def amp(c, w):
        y = res.channels[c]
        return abs(np.sum(win * (y - y.mean()) * np.exp(-1j * w * res.t)))

    w1, w2, w3 = 3.35, 21.01, 58.83
    assert amp("ST2", w2) < 0.02 * amp("ST1", w2)
    assert amp("ST3", w3) < 0.02 * amp("ST1", w3)
    assert amp("ST2", w1) > 0.3 * amp("ST1", w1) and amp("ST2", w3) > 0.3 * amp("ST1", w3)


def test_locked_hub_is_a_clamped_beam():
    """Stuck hub (huge stiction): the modes move as the clamped beam, exactly (expm check)."""
    plant = preset("experimental", damping="none")
    qd = np.array([0.0, 0.3, -0.2, 0.1])
    res = simulate_experiment(make_exp(None, plant=plant, duration=2.0, qdot=qd),
                              {"coulomb_friction": {"torque_lb_in": 0.1, "stiction_lb_in": 1e6}})
    assert np.all(res.stuck) and np.all(res.theta_dot == 0.0)
    M, K = plant.M[1:, 1:], plant.K[1:, 1:]
    A = np.block([[np.zeros((3, 3)), np.eye(3)], [-np.linalg.solve(M, K), np.zeros((3, 3))]])
    x0 = np.concatenate([np.zeros(3), qd[1:]])
    X = np.array([expm(A * tk) @ x0 for tk in res.t])
    np.testing.assert_allclose(res.states[:, 1:4], X[:, :3], rtol=1e-8, atol=1e-12)
    # clamped frequencies sqrt(k_i / m_i): the hub does not move at all
    assert np.all(res.theta == 0.0)


def test_stick_slip_step_independent():
    """Events are located inside steps: 1 ms and 0.25 ms internal steps agree closely."""
    exp = make_exp({"G_sys": 1.0, "G_th": 1.8}, theta0=45.0, duration=5.0)
    eff = {"coulomb_friction": {"torque_lb_in": 0.28125}}
    a = simulate_experiment(exp, eff, step_s=1e-3)
    b = simulate_experiment(exp, eff, step_s=2.5e-4)
    assert fit_percent(b.channels["Thm"], a.channels["Thm"]) > 99.9
    assert fit_percent(b.channels["ST1"], a.channels["ST1"]) > 99.5


# ----------------------------------------------------------------------------- effects
def test_effects_each_change_the_response_and_parse():
    exp = make_exp(SLEW_GAINS, ref=45.0, duration=4.0)
    base = simulate_experiment(exp)
    cases = {
        "hub_damping": {"c_lb_in_s": 3.0},
        "modal_damping": {"scale": 20.0},
        "actuator_saturation": {"volts": 0.5},
        "time_delay": {"seconds": 0.02},
        "sensor_noise": {"volts_rms": 0.02, "hum_60hz_volts": 0.03},
        "unmodelled_modes": {"count": 6},
        "sensor_gain": {"channel": "ST1", "scale": 1.3},
        "input_offset": {"volts": 0.1},
        "coulomb_friction": {"torque_lb_in": 0.28125},
    }
    for name, par in cases.items():
        res = simulate_experiment(exp, {name: par})
        d = max(np.max(np.abs(res.channels[c] - base.channels[c])) for c in res.channels)
        assert d > 1e-3, name
        assert all(np.all(np.isfinite(v)) for v in res.channels.values()), name
    both = simulate_experiment(exp, cases)          # all at once
    assert all(np.all(np.isfinite(v)) for v in both.channels.values())


def test_saturation_after_logged_command():
    exp = make_exp(SLEW_GAINS, ref=45.0, duration=3.0)
    res = simulate_experiment(exp, {"actuator_saturation": {"volts": 0.5}})
    assert np.max(np.abs(res.torque)) <= 0.5 * 0.7625 + 1e-12
    assert np.max(np.abs(res.channels["Va"])) > 0.5      # the log is before saturation


def test_delay_shifts_open_loop_response():
    """Open loop: a delay D shifts the response by D (exactly, on the grid)."""
    t = np.arange(401) / 200.0
    va = np.where(t >= 0.1, 1.0, 0.0)
    a = simulate_experiment(make_exp(None, duration=2.0, va=va))
    b = simulate_experiment(make_exp(None, duration=2.0, va=va), {"time_delay": {"seconds": 0.05}})
    np.testing.assert_allclose(b.channels["ST1"][10:], a.channels["ST1"][:-10], atol=1e-12)


def test_noise_is_seeded_and_switchable():
    exp = make_exp(SLEW_GAINS, ref=45.0, duration=2.0)
    eff = {"sensor_noise": {"volts_rms": 0.02, "hum_60hz_volts": 0.03}}
    a = simulate_experiment(exp, eff, seed=3)
    b = simulate_experiment(exp, eff, seed=3)
    c = simulate_experiment(exp, eff, seed=4)
    off = simulate_experiment(exp, eff, noise=False)
    clean = simulate_experiment(exp)
    for ch in a.channels:
        assert np.array_equal(a.channels[ch], b.channels[ch])
    assert not np.array_equal(a.channels["ST1"], c.channels["ST1"])
    assert np.array_equal(off.channels["ST1"], clean.channels["ST1"])
    # Thm carries no sensor noise; the command sees the strain noise (the law feeds it back)
    assert np.max(np.abs(a.channels["Va"] - clean.channels["Va"])) > 1e-3
    resid = a.channels["ST3"] - clean.channels["ST3"]
    assert 0.01 < np.std(resid) < 0.05


def test_sampled_law_converges_to_continuous():
    exp = make_exp(SLEW_GAINS, ref=45.0, duration=4.0)
    cont = simulate_experiment(exp)
    s1k = simulate_experiment(exp, control_rate_hz=1000.0)
    s50 = simulate_experiment(exp, control_rate_hz=50.0)
    assert s1k.info["law"] == "sampled"
    f1k = fit_percent(cont.channels["ST1"], s1k.channels["ST1"])
    f50 = fit_percent(cont.channels["ST1"], s50.channels["ST1"])
    assert f1k > 99.0 and f1k > f50


def test_unmodelled_modes_map_initial_state():
    exp = make_exp({"G_sys": 1.0, "G_th": 1.8}, theta0=30.0, duration=1.0)
    res = simulate_experiment(exp, {"unmodelled_modes": {"count": 8}})
    assert res.plant.n_modes == 8 and res.states.shape[1] == 18
    assert res.theta[0] == np.radians(30.0)


def test_unmodelled_modes_keep_custom_damping():
    from beamnlp.sim.effects import parse_effects
    from beamnlp.sim.truth import true_plant

    nom = preset("experimental", hub_damping=2.0, zeta=(0.05, 0.01, 0.002))
    tp = true_plant(nom, parse_effects({"unmodelled_modes": {"count": 5}}))
    assert tp.C[0, 0] == pytest.approx(2.0)
    z = np.diag(tp.C)[1:] / (2 * np.sqrt(np.diag(tp.K)[1:] * np.diag(tp.M)[1:]))
    np.testing.assert_allclose(z[:3], [0.05, 0.01, 0.002], rtol=1e-12)
    assert tp.n_modes == 5 and tp.integrals == "exact"


def test_nonlinear_terms_small_for_small_motion():
    exp = make_exp(SLEW_GAINS, ref=5.0, duration=3.0)
    lin = simulate_experiment(exp)
    nl = simulate_experiment(exp, nonlinear=True)
    assert fit_percent(lin.channels["ST1"], nl.channels["ST1"]) > 99.0
    assert np.max(np.abs(lin.channels["ST1"] - nl.channels["ST1"])) > 0


def test_nonlinear_energy_conserved_second_order():
    """App. A.2 terms on, damping off: the energy with the m sum(beta q^2) theta'^2 / 2 term is
    conserved, to second order in the step (a sign error in a term would break this)."""
    p = preset("experimental", damping="none", integrals="exact", count=3)
    qd = impulse_velocity(p, 0.002)
    qd[0] += 0.5                                   # a spinning hub: the q theta' terms matter
    n, m, beta = p.n, p.beam.mass_per_length, p.phi2
    drift = []
    for st in (1e-3, 2.5e-4):
        res = simulate_experiment(make_exp(None, plant=p, qdot=qd, duration=1.0), nonlinear=True,
                                  step_s=st)
        q, v = res.states[:, :n], res.states[:, n:]
        E = 0.5 * np.einsum("ti,ij,tj->t", v, p.M, v) + 0.5 * np.einsum("ti,ij,tj->t", q, p.K, q)
        Enl = E + 0.5 * m * np.sum(beta * q[:, 1:] ** 2, axis=1) * v[:, 0] ** 2
        drift.append(np.ptp(Enl) / Enl[0])
        assert np.ptp(E) / E[0] > 10 * drift[-1]     # the linear energy is not the invariant
    assert drift[0] < 2e-4
    assert drift[1] < drift[0] / 8                 # O(h^2)


def test_effect_errors_name_the_key():
    with pytest.raises(ConfigError, match="effects.coulomb_friction.stiction_lb_in"):
        parse_effects({"coulomb_friction": {"torque_lb_in": 0.3, "stiction_lb_in": 0.1}})
    with pytest.raises(ConfigError, match="effects.friction"):
        parse_effects({"friction": {}})
    with pytest.raises(ConfigError, match="effects.sensor_gain.channel"):
        parse_effects({"sensor_gain": {"channel": "ST9", "scale": 1.0}})


def test_gain_rounding():
    assert round_sig(4.07624507834364, 3) == 4.08 and round_sig(-8.7996, 3) == -8.8


# ----------------------------------------------------------------------------- configs, CLI, files
def _write(tmp_path, doc, name="sim.yaml"):
    p = tmp_path / name
    p.write_text(yaml.safe_dump(doc))
    return p


def test_config_unknown_key_is_exit_2(tmp_path, capsys):
    p = _write(tmp_path, {"plant": "experimental", "duration_s": 1.0, "bogus": 1})
    with pytest.raises(ConfigError, match="bogus"):
        load_sim_config(p)
    assert main(["simulate", str(p), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "sim.yaml" in err and "bogus" in err and "Traceback" not in err


def test_experiment_round_trip_and_exact_resimulation(tmp_path):
    """Must show: --experiment files load back, and re-simulating them reproduces them exactly."""
    doc = {"plant": "experimental", "controller": {"gains": FULL_GAINS, "g2": 10.0},
           "manoeuvre": "slew", "duration_s": 3.0, "sample_rate_hz": 200.0, "seed": 7,
           "recording_noise": {"volts_rms": 0.002}, "gain_rounding": 3,
           "effects": {"coulomb_friction": {"torque_lb_in": 0.2, "stiction_lb_in": 0.25},
                       "time_delay": {"seconds": 0.005},
                       "sensor_noise": {"volts_rms": 0.01, "hum_60hz_volts": 0.01}}}
    p = _write(tmp_path, doc)
    out = tmp_path / "out"
    assert main(["simulate", str(p), "--out", str(out), "--experiment", "run1",
                 "--json", str(tmp_path / "s.json"), "--no-figures"]) == 0
    summ = json.loads((tmp_path / "s.json").read_text())
    assert summ["peak_torque_lb_in"] > 0 and summ["rms_torque_lb_in"] > 0
    exp = load_experiment(out / "run1.yaml")
    assert exp.gains["G_thdot"] == 4.08                     # rounded to 3 significant digits
    setup = load_sim_config(p)
    res = simulate_experiment(exp, setup.effects, seed=setup.seed,
                              recording_noise=setup.recording_noise)
    for c in ("Va", "Thm", "ST1", "ST2", "ST3"):
        assert np.array_equal(res.channels[c], exp.channels[c]), c
    np.testing.assert_array_equal(res.t, exp.t)


def test_gains_file_from_design_json(tmp_path):
    (tmp_path / "design.json").write_text(json.dumps({"status": "optimal", "gains": dict(SLEW_GAINS, G_ST2dot=None)}))
    p = _write(tmp_path, {"plant": "experimental", "manoeuvre": "slew", "duration_s": 1.0,
                          "controller": {"gains_file": "design.json", "gains": {"G_th": 0.7}}})
    setup = load_sim_config(p)
    assert setup.experiment.gains["G_ST1"] == SLEW_GAINS["G_ST1"] and setup.experiment.gains["G_th"] == 0.7
    assert "G_ST2dot" not in setup.experiment.gains
    bad = _write(tmp_path, {"plant": "experimental", "controller": {"gains_file": "nope.json"}}, "bad.yaml")
    with pytest.raises(ConfigError, match="controller.gains_file"):
        load_sim_config(bad)


def test_manoeuvre_configs_run(tmp_path):
    root = Path(__file__).resolve().parents[1] / "configs" / "sim"
    files = sorted(root.glob("*.yaml"))
    assert len(files) >= 3
    for f in files:
        assert main(["simulate", str(f), "--out", str(tmp_path / f.stem), "--no-figures"]) == 0, f
    s = json.loads((tmp_path / "slew45_p" / "summary.json").read_text())
    assert s["reference_deg"] == 45.0


def test_diverging_gains_exit_1(tmp_path):
    p = _write(tmp_path, {"plant": "experimental", "controller": {"gains": {"G_th": -3.0}},
                          "initial": {"theta_deg": 1.0}, "duration_s": 10.0})
    assert main(["simulate", str(p), "--out", str(tmp_path / "o"), "--json", str(tmp_path / "s.json")]) == 1
    assert json.loads((tmp_path / "s.json").read_text())["diverged"] is True


def test_excluded_samples_do_not_count(tmp_path):
    src = EXAMPLES / "nominal"
    shutil.copy(src / "p45.csv", tmp_path)
    doc = yaml.safe_load((src / "p45.yaml").read_text())
    doc["excluded"] = {"ST1": [[0, 1000]]}
    p = _write(tmp_path, doc, "p45.yaml")
    setup = load_sim_config(p)
    assert setup.experiment.channel_mask("ST1").sum() == 1000
    assert main(["simulate", str(p), "--out", str(tmp_path / "o"), "--no-figures"]) == 0


def test_figure_written(tmp_path):
    p = _write(tmp_path, {"plant": "experimental", "controller": "open_loop",
                          "manoeuvre": "impulse", "duration_s": 2.0})
    assert main(["simulate", str(p), "--out", str(tmp_path / "o")]) == 0
    assert (tmp_path / "o" / "response.png").stat().st_size > 10_000
    assert (tmp_path / "o" / "strains.png").stat().st_size > 10_000


# ----------------------------------------------------------------------------- independent data
CASES = [("nominal", "p45"), ("nominal", "pd30"), ("friction", "p45"), ("friction", "slew30")]


@pytest.mark.parametrize("case,name", CASES)
def test_examples_reproduced_by_simulate(case, name, tmp_path):
    """Must show: ../shared/examples reproduced from their YAML files with fit > 95 % per channel.

    The true plant's effects come from the case's answer.json; the records carry 0.002 V rms
    recording noise, so the residual should be that noise and nothing else.
    """
    src = EXAMPLES / case
    if not src.is_dir():
        pytest.fail(f"missing {src}")
    answer = json.loads((src / "answer.json").read_text())
    shutil.copy(src / f"{name}.csv", tmp_path)
    doc = yaml.safe_load((src / f"{name}.yaml").read_text())
    doc["effects"] = answer["effects"]
    p = _write(tmp_path, doc, f"{name}.yaml")
    assert main(["simulate", str(p), "--out", str(tmp_path / "o"), "--json",
                 str(tmp_path / "s.json"), "--no-figures"]) == 0
    fits = json.loads((tmp_path / "s.json").read_text())["fit_percent"]
    assert set(fits) == {"Va", "Thm", "ST1", "ST2", "ST3"}
    for c, v in fits.items():
        assert v > 95.0, (c, v)
    exp = load_experiment(src / f"{name}.yaml")
    res = simulate_experiment(exp, answer["effects"], noise=False)
    for c in ("Thm", "ST1", "ST2", "ST3"):
        resid = np.std(exp.channels[c] - res.channels[c])
        assert resid < 1.3 * answer["recording_noise_volts_rms"], (c, resid)
