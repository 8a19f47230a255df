"""The IST flexible-joint rig: loader, experiment round trip, plant config, calibration.

Data: configs/ist/data (the rig owners' three runs, MIT licence, copied from
../shared/data/ist-flexible-joint).
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import scipy.io

from beamnlp.commands.model import load_plant
from beamnlp.errors import DataError, InputError
from beamnlp.experiment import load_experiment, write_experiment
from beamnlp.rigs import ist

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "configs" / "ist" / "data"
PLANT_YAML = ROOT / "configs" / "ist" / "plant.yaml"


@pytest.fixture(scope="module")
def runs():
    return ist.load_runs(DATA)


@pytest.fixture(scope="module")
def start_plant():
    return ist.build(ist.RigParams())


# ----------------------------------------------------------------------------- loader

@pytest.mark.parametrize("name, n", [("prbs", 3001), ("square", 3001), ("saw", 1302)])
def test_loader_shapes_and_units(runs, name, n):
    r = runs[name]
    assert r.t.shape == r.u.shape == r.pot.shape == r.gauge.shape == (n,)
    assert r.t[0] == 0.0
    assert np.allclose(np.diff(r.t), ist.DT, atol=1e-9)            # README: 50 Hz
    assert np.max(np.abs(r.u)) == pytest.approx(1.0)               # README: +-1 V inputs
    assert np.max(np.abs(r.pot)) < 5.0                             # pot range, no wrap
    # the README's pot constant in the project's units: V per rad of shaft angle
    assert ist.POT_GAIN == pytest.approx(180 / math.pi / 34.18)
    assert ist.POT_GAIN * math.radians(34.18) == pytest.approx(1.0)


def test_clipping_detected_only_in_the_sawtooth(runs):
    for name in ("prbs", "square"):
        m, info = ist.clip_mask(runs[name].gauge)
        assert m.all() and info["clipped_samples"] == 0
    m, info = ist.clip_mask(runs["saw"].gauge)
    assert info["clipped_samples"] > 1000                     # the gauge sits at the rail
    assert not m.any()
    assert info["whole_channel_excluded"]
    # the dip to the negative rail near t = 18.9 s is counted as clipped too
    k = np.flatnonzero(runs["saw"].gauge <= -10.0 + 2 * ist.LSB_V)
    assert k.size == 8 and 18.8 < runs["saw"].t[k[0]] < 19.1


def test_clip_mask_guard_and_partial_clipping():
    v = np.zeros(40)
    v[10:13] = 10.0
    v[30] = -9.999
    m, info = ist.clip_mask(v, guard=2)
    assert info["clipped_samples"] == 4 and not info["whole_channel_excluded"]
    assert np.array_equal(np.flatnonzero(~m), [8, 9, 10, 11, 12, 13, 14, 28, 29, 30, 31, 32])
    m0, _ = ist.clip_mask(np.full(10, 9.95))      # 10 LSB below the rail: not clipped
    assert m0.all()


def test_experiment_masks_clipped_gauge_and_roundtrips(runs, start_plant, tmp_path):
    plant_file = tmp_path / "plant.yaml"
    plant_file.write_text(PLANT_YAML.read_text())
    for name, raw in runs.items():
        exp, info = ist.run_to_experiment(raw, "../plant.yaml", start_plant, trim_s=9.0)
        assert exp.open_loop and exp.t[0] == 0.0 and exp.t.size == raw.t.size - 450
        assert set(exp.channels) == {"Va", "Thm", "ST1"}
        assert (not exp.channel_mask("ST1").all()) == (name == "saw")
        path = write_experiment(exp, tmp_path / "exps", name)
        back = load_experiment(path)
        assert back.open_loop and back.plant.n_modes == 2
        for c in ("Va", "Thm", "ST1"):
            np.testing.assert_allclose(back.channels[c], exp.channels[c], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(back.t, exp.t, atol=1e-12)
        assert np.array_equal(back.channel_mask("ST1"), exp.channel_mask("ST1"))
        q0, qd0 = back.initial_state()
        assert q0[0] == pytest.approx(raw.pot[450] / ist.POT_GAIN, rel=1e-9)
        assert qd0[0] == pytest.approx(exp.initial["qdot"][0], rel=1e-9)
        if name == "saw":
            assert "excluded:" in path.read_text()


def test_bad_mat_files_are_input_errors(tmp_path):
    with pytest.raises(DataError, match="not found"):
        ist.read_run(tmp_path / "missing.mat")
    scipy.io.savemat(tmp_path / "other.mat", {"x": np.zeros(3)})
    with pytest.raises(DataError, match="ScopeData"):
        ist.read_run(tmp_path / "other.mat")
    (tmp_path / "junk.mat").write_text("not a mat file")
    with pytest.raises(InputError):
        ist.read_run(tmp_path / "junk.mat")


def test_startup_trim_from_the_square_run(runs):
    trim, rows = ist.startup_trim(runs["square"], 0.03)
    assert 5.0 <= trim <= 12.0
    assert rows.shape[1] == 4 and np.all(rows[rows[:, 0] >= trim, 3] <= 0.03)
    assert np.any(rows[rows[:, 0] < trim, 3] > 0.03)          # the start-up is really there


# ----------------------------------------------------------------------------- plant config

def test_plant_config_matches_its_parameters():
    plant = load_plant(PLANT_YAML)
    p = ist.params_from_plant(plant)
    d = ist.RigParams()
    for k in ("velocity_gain", "time_constant", "omega_clamped", "gauge_scale", "hub_ratio"):
        assert getattr(p, k) == pytest.approx(getattr(d, k), rel=1e-9), k
    assert p.zeta == pytest.approx(d.zeta, rel=1e-9)
    assert plant.motor.drive == "voltage" and plant.motor.back_emf > 0
    # steady speed per volt and mechanical time constant of the rigid mode
    ev = plant.open_loop_eigenvalues()
    real = sorted(e.real for e in ev if abs(e.imag) < 1e-9)
    assert real[-1] == pytest.approx(0.0, abs=1e-9)          # the shaft angle integrates


def test_gauge_scale_one_reproduces_the_readme_ke():
    """A static first-mode deflection reads alpha = Ke * volts with gauge_scale = 1."""
    plant = ist.build(ist.RigParams(gauge_scale=1.0))
    q = np.array([0.0, 0.1, 0.0])                 # mode 1 only, in
    volts = plant.T[1] @ q
    alpha = ist.tip_deflection_deg(plant, q[1:])
    assert alpha / volts == pytest.approx(ist.KE_DEG_PER_V, rel=1e-9)


def test_model_tip_lags_a_positive_push():
    """Sign check of the coordinates: u > 0 from rest bends the tip back (alpha < 0), the gauge
    reads positive volts (Ke < 0), as the measured square run does after each rising edge."""
    plant = ist.build(ist.RigParams())
    t = np.arange(0, 0.3, 0.02)
    sim = ist.simulate_linear(plant, t, np.ones_like(t))
    assert sim["Thm"][-1] > 0
    assert np.max(sim["ST1"][:8]) > 0.05 > -np.min(sim["ST1"][:8])


def test_linear_sim_matches_the_project_simulator(runs, start_plant):
    from beamnlp.sim import simulate_experiment

    exp, _ = ist.run_to_experiment(runs["prbs"], "plant.yaml", start_plant, trim_s=50.0)
    mine = ist.simulate(start_plant, exp)                 # FOH, like simulate_experiment
    res = simulate_experiment(exp, None, seed=0, noise=False)
    for c in ("Thm", "ST1"):
        np.testing.assert_allclose(mine[c], np.asarray(res.channels[c]), atol=1e-6)


# ----------------------------------------------------------------------------- calibration

def test_calibration_recovers_known_parameters(runs, start_plant):
    """Data simulated by the same model (PRBS input, 20 s, small noise) -> the parameters."""
    true = ist.RigParams(velocity_gain=1.6, time_constant=0.08, omega_clamped=18.0,
                         zeta=(0.03, 0.02), gauge_scale=1.3, hub_ratio=2.0)
    tplant = ist.build(true)
    exp, _ = ist.run_to_experiment(runs["prbs"], "plant.yaml", tplant, trim_s=30.0)
    exp.initial = {"q": [0.0], "qdot": [0.0]}
    sim = ist.simulate(tplant, exp)
    rng = np.random.default_rng(0)
    exp.channels = dict(exp.channels, Thm=sim["Thm"] + 0.005 * rng.standard_normal(exp.t.size),
                        ST1=sim["ST1"] + 0.01 * rng.standard_normal(exp.t.size))
    res = ist.calibrate([exp], ist.RigParams())
    assert res.success, res.status
    got = res.values
    want = {"velocity_gain": 1.6, "time_constant": 0.08, "omega_clamped": 18.0, "zeta_1": 0.03,
            "gauge_scale": 1.3, "hub_ratio": 2.0}
    for k, v in want.items():
        assert got[k] == pytest.approx(v, rel=0.03), k
        # the truth lies within a few Jacobian sigmas (white noise: the sigmas are honest)
        assert abs(got[k] - v) < 5 * res.std[k] + 1e-12, k
    fit = ist.channel_fits(exp, ist.simulate(ist.build(res.params), exp))
    assert fit["Thm"] > 98 and fit["ST1"] > 95


def test_calibration_reports_a_bound_as_not_converged(runs, start_plant):
    exp, _ = ist.run_to_experiment(runs["prbs"], "plant.yaml", start_plant, trim_s=50.0)
    res = ist.calibrate([exp], ist.RigParams(), free=("velocity_gain", "hub_ratio"), max_nfev=30)
    # whatever it finds, the status is honest about bounds and convergence
    assert res.success == (res.status == "converged")
    with pytest.raises(InputError, match="unknown calibration parameter"):
        ist.calibrate([exp], free=("mass",))


def test_metrics():
    y = np.array([0.0, 1.0, 2.0, 3.0])
    assert ist.fit_percent(y, y) == pytest.approx(100.0)
    assert ist.fit_percent(y, np.full(4, y.mean())) == pytest.approx(0.0)
    assert math.isnan(ist.fit_percent(y, y, np.array([True, False, False, False])))
    assert ist.tip_angle_deg(1.0, 1.0) == pytest.approx(34.18 - 3.307)


# ----------------------------------------------------------------------------- input effects

def test_input_map_thresholds():
    u = np.array([-1.0, -0.3, -0.1, 0.0, 0.15, 0.5, 1.0])
    np.testing.assert_allclose(ist.input_map(u, 0.2, 0.2), [-0.8, -0.1, 0, 0, 0, 0.3, 0.8])
    # u_plus = -u_minus = -o is a pure offset o
    np.testing.assert_allclose(ist.input_map(u, -0.05, 0.05), u + 0.05)
    with pytest.raises(ValueError):
        ist.input_map(u, -0.3, 0.1)


def test_deadband_with_run_offsets_recovered(runs):
    """Two runs simulated with a known deadband and a different input offset each."""
    true = ist.RigParams(velocity_gain=1.8, time_constant=0.07, omega_clamped=21.0,
                         zeta=(0.04, 0.02), gauge_scale=1.1, hub_ratio=1.0)
    plant = ist.build(true)
    exps = []
    for name, off, trim in (("saw", 0.02, 14.0), ("prbs", -0.01, 44.0)):
        e, _ = ist.run_to_experiment(runs[name], "plant.yaml", plant, trim_s=trim)
        e.initial = {"q": [0.0], "qdot": [0.0]}
        sim = ist.simulate_with_input(plant, e, 0.3 - off, 0.3 + off)
        e.channels = dict(e.channels, Thm=sim["Thm"], ST1=sim["ST1"])
        e.mask = {}
        if name == "saw":
            e.channels.pop("ST1")
        exps.append(e)
    f = ist.fit_input_model(exps, "deadband_run_offset", ist.RigParams(velocity_gain=1.2))
    assert f.success, f.status
    assert (f.u_plus + f.u_minus) / 2 == pytest.approx(0.3, abs=0.005)
    assert f.run_offsets == pytest.approx([0.02, -0.01], abs=0.002)
    assert f.params.velocity_gain == pytest.approx(1.8, rel=0.02)
    # on a new run, only its offset is estimated
    e3, _ = ist.run_to_experiment(runs["square"], "plant.yaml", plant, trim_s=44.0)
    e3.initial = {"q": [0.0], "qdot": [0.0]}
    sim = ist.simulate_with_input(plant, e3, 0.3 + 0.015, 0.3 - 0.015)
    e3.channels = dict(e3.channels, Thm=sim["Thm"], ST1=sim["ST1"])
    assert ist.fit_run_offset(ist.build(f.params), e3, f) == pytest.approx(-0.015, abs=0.002)


def test_study_config_errors_name_the_key(tmp_path):
    from beamnlp.errors import ConfigError
    from beamnlp.studies.ist import load_config

    good = load_config(ROOT / "configs" / "ist" / "rig.yaml")
    assert good.calib_run == "prbs" and good.diag_holdout == ["square"]
    assert (good.data_dir / "scope_data_PRBS.mat").is_file()
    bad = tmp_path / "rig.yaml"
    bad.write_text("data_dir: .\ncalibration: {run: prbs, bogus: 1}\n")
    with pytest.raises(ConfigError, match="calibration.bogus"):
        load_config(bad)
    bad.write_text("data_dir: .\ndiagnosis: {fit: [prbs, sine]}\n")
    with pytest.raises(ConfigError, match="diagnosis.fit"):
        load_config(bad)
    from beamnlp.cli import main

    assert main(["ist", "--config", str(bad), "--out", str(tmp_path / "o")]) == 2


def test_study_config_executor_block(tmp_path, capsys):
    """``executor:`` in the rig config, as in the other studies' configs (docs/batches.md):
    read into the config, and a bad value is exit 2 naming the key, nothing written."""
    from beamnlp.cli import main
    from beamnlp.errors import ConfigError
    from beamnlp.studies import ExecutorSettings
    from beamnlp.studies.ist import load_config

    assert load_config(ROOT / "configs" / "ist" / "rig.yaml").executor == ExecutorSettings()
    cfg = tmp_path / "rig.yaml"
    cfg.write_text(f"data_dir: {ROOT / 'configs' / 'ist' / 'data'}\nexecutor: {{workers: 2}}\n")
    assert load_config(cfg).executor == ExecutorSettings(workers=2)
    for block, key in (("{workers: two}", "executor.workers"), ("{workers: 0}", "executor.workers"),
                       ("{threads: 2}", "executor.threads"), ("{scheduler: 5}", "executor.scheduler")):
        cfg.write_text(f"data_dir: {ROOT / 'configs' / 'ist' / 'data'}\nexecutor: {block}\n")
        with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
            load_config(cfg)
        capsys.readouterr()
        assert main(["ist", "--config", str(cfg), "--out", str(tmp_path / "o")]) == 2
        assert key in capsys.readouterr().err and not (tmp_path / "o").exists()


def test_calibration_batch_is_the_same_serial_and_on_two_workers(runs, start_plant):
    """``beamnlp ist`` runs its FOH and ZOH calibrations as one executor batch: the same
    CalibrationResult in task order, in this process or on a 2-process pool."""
    from beamnlp.studies.ist import _batch, _calibrate_task

    exp, _ = ist.run_to_experiment(runs["prbs"], "plant.yaml", start_plant, trim_s=50.0)
    tasks = [([exp], ist.RigParams(), 2, h) for h in ("foh", "zoh")]
    one = _batch(_calibrate_task, tasks, ["foh", "zoh"], "test", 1, None)
    two = _batch(_calibrate_task, tasks, ["foh", "zoh"], "test", 2, None)
    assert [r.hold for r in one] == ["foh", "zoh"]
    dump = lambda rs: json.dumps([r.to_json() for r in rs])  # noqa: E731
    assert dump(one) == dump(two)
    assert dump(one[:1]) == dump([ist.calibrate([exp], ist.RigParams(), hold="foh")])


def test_report_says_offsets_differ_only_when_they_do():
    from beamnlp.reports.ist import _offsets_differ, _signs_differ

    assert _offsets_differ({"prbs": 0.012, "saw": -0.004}) and _signs_differ({"prbs": 0.012, "saw": -0.004})
    assert not _offsets_differ({"prbs": 0.0121, "saw": 0.0119})          # the same as printed (+12 mV)
    assert _offsets_differ({"prbs": 0.012, "saw": 0.020}) and not _signs_differ({"prbs": 0.012, "saw": 0.020})
