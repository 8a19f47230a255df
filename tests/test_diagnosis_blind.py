"""Blind benchmark plumbing: seeded generation, answers kept apart, scoring arithmetic."""
from __future__ import annotations

import hashlib
from pathlib import Path
import json

import pytest
import yaml

from beamnlp.diagnosis import blind
from beamnlp.errors import InputError
from beamnlp.experiment import load_experiment


def _cfg(tmp_path, **kw):
    d = {"name": "tiny", "seed": 7, "cases": 3, "none": 1, "pairs": 1, "duration_s": 2.0,
         "sample_rate_hz": 100.0, "three_experiment_fraction": 0.0}
    d.update(kw)
    p = tmp_path / "tiny.yaml"
    p.write_text(yaml.safe_dump(d))
    return blind.load_config(p)


def _digest(folder):
    h = hashlib.sha256()
    for p in sorted(folder.rglob("*")):
        if p.is_file():
            h.update(p.name.encode() + p.read_bytes())
    return h.hexdigest()


def test_generation_is_seeded_and_keeps_the_answers_apart(tmp_path):
    cfg = _cfg(tmp_path)
    blind.generate(cfg, tmp_path / "a" / "cases", tmp_path / "a" / "answers.json")
    blind.generate(cfg, tmp_path / "b" / "cases", tmp_path / "b" / "answers.json")
    assert _digest(tmp_path / "a" / "cases") == _digest(tmp_path / "b" / "cases")
    ans = json.loads((tmp_path / "a" / "answers.json").read_text())["cases"]
    assert sorted(a["kind"] for a in ans.values()) == ["none", "pair", "single"]
    for name, a in ans.items():
        cdir = tmp_path / "a" / "cases" / name
        files = sorted(p.name for p in cdir.iterdir())
        assert "answers.json" not in files and not any("answer" in f for f in files)
        spec = yaml.safe_load((cdir / "case.yaml").read_text())
        assert set(spec) == {"fit", "holdout"} and len(spec["holdout"]) == 1
        for f in spec["fit"] + spec["holdout"]:
            e = load_experiment(cdir / f)             # valid docs/formats.md section 3 files
            assert set(e.outputs) == {"Thm", "ST1", "ST2", "ST3"}
        assert len(a["effects"]) == {"none": 0, "single": 1, "pair": 2}[a["kind"]]
    with pytest.raises(ValueError):
        blind.generate(cfg, tmp_path / "c", tmp_path / "c" / "sub" / "answers.json")


def test_a_different_seed_gives_different_cases(tmp_path):
    blind.generate(_cfg(tmp_path), tmp_path / "a", tmp_path / "a.json")
    blind.generate(_cfg(tmp_path, seed=8), tmp_path / "b", tmp_path / "b.json")
    assert _digest(tmp_path / "a") != _digest(tmp_path / "b")


def test_config_errors_name_the_key(tmp_path):
    with pytest.raises(InputError, match="cases"):
        _cfg(tmp_path, cases=1, none=1, pairs=1)
    with pytest.raises(InputError, match="colour"):
        _cfg(tmp_path, colour="red")


def test_scoring_arithmetic(tmp_path):
    answers = {"cases": {
        "c0": {"kind": "none", "verdict": [], "effects": {}},
        "c1": {"kind": "single", "verdict": ["hub_damping"], "effects": {"hub_damping": {}}},
        "c2": {"kind": "single", "verdict": ["time_delay"], "effects": {"time_delay": {}}},
        "c3": {"kind": "pair", "verdict": ["input_offset", "modal_damping"], "effects": {}}}}
    p = tmp_path / "ans.json"
    p.write_text(json.dumps(answers))
    g = lambda b, a: {"holdout_before": b, "holdout_after": a}  # noqa: E731
    results = {"c0": {"verdict": [], "gap": g(0.01, 0.01)},
               "c1": {"verdict": ["hub_damping"], "gap": g(0.4, 0.1)},
               "c2": {"verdict": ["hub_damping"], "gap": g(0.4, 0.3)},
               "c3": {"verdict": ["modal_damping", "input_offset"], "gap": g(0.5, 0.02)}}
    s = blind.score(results, p)
    assert s["right"] == 3 and s["accuracy"] == 0.75
    assert s["by_kind"] == {"none": [1, 1], "single": [1, 2], "pair": [1, 1]}
    assert s["confusion"]["time_delay"]["hub_damping"] == 1
    assert s["confusion"]["none"]["none"] == 1
    assert s["singles_halved"] == 1 and s["single_holdout_ratio_max"] == pytest.approx(0.75)
    txt = blind.format_score(s)
    assert "3/4" in txt and "confusion matrix" in txt


def test_scoring_per_simulator_delays_and_out_of_vocabulary(tmp_path):
    answers = {"cases": {
        "c0": {"kind": "single", "verdict": ["time_delay"], "simulator": "ivp",
               "effects": {"time_delay": {"seconds": 0.008}}},
        "c1": {"kind": "pair", "verdict": ["coulomb_friction", "time_delay"], "simulator": "engine",
               "effects": {"time_delay": {"seconds": 0.01}, "coulomb_friction": {"torque_lb_in": 0.2}}},
        "c2": {"kind": "oov", "verdict": [], "simulator": "ivp", "out_of_vocabulary": True,
               "effects": {"backlash": {"rad": 0.02}}},
        "c3": {"kind": "oov", "verdict": [], "simulator": "ivp", "out_of_vocabulary": True,
               "effects": {"slew_rate_limit": {"volts_per_s": 20.0}}},
        "c4": {"kind": "oov", "verdict": [], "simulator": "ivp", "out_of_vocabulary": True,
               "effects": {"mount_resonance": {"freq_hz": 20.0}}}}}
    p = tmp_path / "ans.json"
    p.write_text(json.dumps(answers))
    g = lambda b, a: {"holdout_before": b, "holdout_after": a}  # noqa: E731
    results = {
        "c0": {"verdict": ["time_delay"], "gap": g(0.08, 0.01), "explained": True,
               "verdict_parameters": {"time_delay": {"seconds": 0.009}}},
        "c1": {"verdict": ["coulomb_friction"], "gap": g(0.5, 0.1), "explained": False,
               "verdict_parameters": {"coulomb_friction": {"torque_lb_in": 0.2}}},
        "c2": {"verdict": [], "gap": g(0.1, 0.1), "explained": False},                 # right: not explained
        "c3": {"verdict": ["actuator_saturation"], "gap": g(0.2, 0.05), "explained": True},  # right: halves
        "c4": {"verdict": ["modal_damping"], "gap": g(0.2, 0.15), "explained": True}}      # wrong
    s = blind.score(results, p)
    assert s["cases"] == 2 and s["right"] == 1                 # the vocabulary cases only
    assert s["by_simulator"] == {"engine": [0, 1], "ivp": [1, 1]}
    assert s["out_of_vocabulary"] == {"cases": 3, "right": 2}
    d = {x["case"]: x for x in s["delay_cases"]}
    assert d["c0"]["rel_error"] == pytest.approx(0.125) and d["c1"]["fitted_s"] is None
    txt = blind.format_score(s)
    assert "simulator ivp: verdict right 1/1" in txt and "out-of-vocabulary" in txt


def test_forced_delay_and_out_of_vocabulary_cases_config(tmp_path):
    with pytest.raises(InputError, match="out_of_vocabulary"):
        _cfg(tmp_path, out_of_vocabulary=["gremlins"])
    with pytest.raises(InputError, match="ivp_cases"):
        _cfg(tmp_path, cases=4, out_of_vocabulary=["backlash"], ivp_cases=0)
    with pytest.raises(InputError, match="delay_ms"):
        _cfg(tmp_path, delay_ms=[15, 5])


@pytest.mark.slow
def test_independent_mini_set_delay_and_out_of_vocabulary(tmp_path):
    """Reduced CI version of the `independent` blind set: a delay alone (5-15 ms) and a
    backlash case, both made by the second simulator, diagnosed blind."""
    cfg = _cfg(tmp_path, cases=2, none=0, pairs=0, duration_s=3.0, sample_rate_hz=200.0,
               delay_ms=[5, 15], delay_alone=1, out_of_vocabulary=["backlash"], ivp_cases=2, seed=11)
    blind.generate(cfg, tmp_path / "cases", tmp_path / "answers.json")
    ans = json.loads((tmp_path / "answers.json").read_text())["cases"]
    assert sorted(v["simulator"] for v in ans.values()) == ["ivp", "ivp"]
    res = blind.diagnose_all(tmp_path / "cases", tmp_path / "results", progress=None)
    s = blind.score(res, tmp_path / "answers.json")
    (d,) = s["delay_cases"]
    assert d["right"] and d["rel_error"] <= 0.25
    assert s["out_of_vocabulary"] == {"cases": 1, "right": 1}


def _no_wall(x):
    if isinstance(x, dict):
        return {k: _no_wall(v) for k, v in x.items() if k != "wall_time_s"}
    if isinstance(x, list):
        return [_no_wall(v) for v in x]
    return x


def test_blind_diagnosis_is_the_same_on_1_and_2_workers_and_a_local_cluster(tmp_path):
    """Each case is one executor task: identical JSON (wall times aside), in case order, and the
    same per-case files, whether the cases ran serially, on a 2-process pool or on Dask."""
    blind.generate(_cfg(tmp_path), tmp_path / "cases", tmp_path / "answers.json")
    backends = {"1": {"workers": 1}, "2": {"workers": 2}}
    try:
        import dask.distributed  # noqa: F401
        backends["local2"] = {"scheduler": "local:2"}
    except ImportError:  # pragma: no cover - CI installs the dask extra
        pass
    out = {}
    for name, kw in backends.items():
        res = blind.diagnose_all(tmp_path / "cases", tmp_path / f"res_{name}", progress=None, **kw)
        assert list(res) == ["case_00", "case_01", "case_02"]
        files = {p.stem: _no_wall(json.loads(p.read_text())) for p in sorted((tmp_path / f"res_{name}").iterdir())}
        assert files == {k: _no_wall(v) for k, v in res.items()}
        out[name] = json.dumps(_no_wall(res))
    assert len(set(out.values())) == 1, "results depend on the backend"
    assert json.loads(out["1"])["case_00"]["case"] == "case_00"


def test_a_failing_case_does_not_stop_the_others(tmp_path):
    blind.generate(_cfg(tmp_path), tmp_path / "cases", tmp_path / "answers.json")
    (tmp_path / "cases" / "case_01" / "case.yaml").write_text("fit: [missing.yaml]\nholdout: [missing.yaml]\n")
    with pytest.raises(RuntimeError, match="1 of 3 blind cases failed: task case_01"):
        blind.diagnose_all(tmp_path / "cases", tmp_path / "res", progress=None, workers=1)
    assert sorted(p.name for p in (tmp_path / "res").iterdir()) == ["case_00.json", "case_02.json"]


def test_diagnosis_fits_in_a_batch_give_the_serial_result(monkeypatch):
    """The single fits, the pairs' screening and refinement run as executor batches on copies
    of the diagnosis (Diagnosis._map): the result, simulation counts included, is the serial one."""
    import json as _json

    from beamnlp.diagnosis.core import Options, diagnose
    from beamnlp.executor import shutdown_pool
    from test_diagnosis_standin import standin_simulate, synthetic

    examples = Path(__file__).resolve().parents[2] / "shared" / "examples" / "nominal"
    a, b = (load_experiment(examples / "p45.yaml"), load_experiment(examples / "pd30.yaml"))
    eff = {"hub_damping": {"c_lb_in_s": 2.0}, "input_offset": {"volts": 0.1}}
    fa, fb = synthetic(a, eff, seed=3), synthetic(b, eff, seed=4)
    out = {}
    for w in ("1", "2"):
        monkeypatch.setenv("BEAMNLP_WORKERS", w)
        r = diagnose([fa], [fb], simulate=standin_simulate,
                     options=Options(include=("hub_damping", "modal_damping", "input_offset", "sensor_gain"),
                                     uncertainty=False)).result()
        r.pop("wall_time_s")
        out[w] = _json.dumps(r, sort_keys=True, default=str)
    shutdown_pool()
    assert sorted(_json.loads(out["1"])["verdict"]) == ["hub_damping", "input_offset"]
    assert out["1"] == out["2"]
