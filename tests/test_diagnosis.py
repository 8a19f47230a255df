"""Diagnosis machinery on cases whose answer is known by construction (stand-in linear sim).

The stand-in (tests/test_diagnosis_standin.py) is independent of ``beamnlp.sim``; the
examples with the project's simulator are in test_diagnose_cli.py.
"""
from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import pytest

from beamnlp.diagnosis import metrics, noise, residuals
from beamnlp.diagnosis.core import Options, diagnose
from beamnlp.experiment import load_experiment
from test_diagnosis_standin import standin_simulate, synthetic

EXAMPLES = Path(__file__).resolve().parents[2] / "shared" / "examples"
LINEAR = ("hub_damping", "modal_damping", "input_offset", "sensor_gain", "sensor_noise")


@pytest.fixture(scope="module")
def base():
    return (load_experiment(EXAMPLES / "nominal" / "p45.yaml"),
            load_experiment(EXAMPLES / "nominal" / "pd30.yaml"))


def run(base, effects, seed=3, **kw):
    a, b = base
    fa, fb = synthetic(a, effects, seed=seed), synthetic(b, effects, seed=seed + 1)
    return diagnose([fa], [fb], simulate=kw.pop("simulate", standin_simulate),
                    options=Options(include=kw.pop("include", LINEAR), **kw))


# ---------------------------------------------------------------- gap metric
def test_nrmse_fit_percent_and_gap_by_hand(base):
    e = copy.copy(base[0])
    y = np.sin(np.linspace(0, 20, len(e.t)))
    y -= y.mean()
    e.channels = {"Thm": y + 1.0, "ST1": 2 * y}
    sim = {"Thm": 1.0 + 0.9 * y, "ST1": 2 * y}
    nr = metrics.nrmse(e, sim)
    assert nr["Thm"] == pytest.approx(0.1, rel=1e-9)      # ||0.1 y|| / ||y - mean||
    assert nr["ST1"] == 0.0
    assert metrics.fit_percent(nr)["Thm"] == pytest.approx(90.0)
    assert metrics.gap(nr) == pytest.approx(0.05)
    # the stochastic-effect form: predicted noise energy is subtracted from the residual energy
    den = metrics.channel_energy(e, "Thm")
    ne = {"Thm": 0.75 * 0.01 * den}
    assert metrics.nrmse(e, sim, ne)["Thm"] == pytest.approx(0.05, rel=1e-9)


def test_masked_samples_are_left_out_of_every_score(base):
    e = copy.copy(base[0])
    y = np.sin(np.linspace(0, 20, len(e.t)))
    e.channels = {"Thm": y.copy()}
    sim = {"Thm": y.copy()}
    sim["Thm"][100:200] += 5.0                  # a clipped stretch, excluded below
    assert metrics.nrmse(e, sim)["Thm"] > 0.5
    m = np.ones(len(e.t), bool)
    m[100:200] = False
    e.mask = {"Thm": m}
    assert metrics.nrmse(e, sim)["Thm"] == pytest.approx(0.0, abs=1e-12)


# ---------------------------------------------------------------- where
def test_bands_partition_the_axis_and_follow_the_modes(base):
    fr = residuals.modal_frequencies(base[0])
    assert len(fr) >= 3 and np.all(np.diff(fr) > 0)
    bl = residuals.bands(fr, 100.0)
    assert bl[0][2] == 0.0 and bl[-1][3] == 100.0
    for (_, _, _, hi), (_, _, lo, _) in zip(bl[:-1], bl[1:]):
        assert hi == pytest.approx(lo)
    for k, f in enumerate(fr):
        key, _, lo, hi = bl[k + 1]
        assert key == f"mode {k + 1}" and lo < f < hi


def test_whiteness_and_input_cross_correlation():
    rng = np.random.default_rng(0)
    t = np.arange(2000) * 0.005
    w = rng.standard_normal(2000)
    assert residuals.whiteness(t, w)["white"]
    ar = np.zeros(2000)
    for k in range(1, 2000):
        ar[k] = 0.9 * ar[k - 1] + w[k]
    wt = residuals.whiteness(t, ar)
    assert not wt["white"] and wt["acf"][0] > 0.8
    u = rng.standard_normal(2000)
    r = np.concatenate([np.zeros(3), u[:-3]]) + 0.1 * w       # residual follows the input 3 samples late
    xc = residuals.cross_correlation(t, r, u)
    assert xc["correlated"] and int(np.argmax(np.abs(xc["ccf"]))) - xc["lags"] == 3
    assert not residuals.cross_correlation(t, w, u)["correlated"]


def test_noise_floor_estimate_ignores_a_large_slow_residual(base):
    e = copy.copy(base[0])
    rng = np.random.default_rng(1)
    t = np.asarray(e.t)
    slow = 0.5 * np.exp(-0.3 * t) * np.cos(1.3 * t) + 0.2
    r = {c: slow + 0.003 * rng.standard_normal(len(t)) for c in e.outputs}
    assert noise.floor_sigma(e, r, 11.0) == pytest.approx(0.003, rel=0.1)


def test_where_names_the_dominant_channel_band_and_window(base):
    d = run(base, {"sensor_gain": {"channel": "ST3", "scale": 1.3}})
    w = d.result()["where"]
    assert w["channel"] == "ST3"
    for k in ("channel", "band", "window"):
        assert sum(w["breakdown"][k].values()) == pytest.approx(1.0)
    d = run(base, {"input_offset": {"volts": 0.15}})
    w = d.result()["where"]
    assert w["band"].startswith("below mode 1")


# ---------------------------------------------------------------- which effect
def test_recording_noise_only_gives_an_empty_verdict(base):
    r = run(base, None).result()
    assert r["verdict"] == []
    assert r["gap"]["fit_after"] == r["gap"]["fit_before"]


def test_a_tiny_effect_gives_an_empty_verdict(base):
    r = run(base, {"hub_damping": {"c_lb_in_s": 0.725}}).result()
    assert r["verdict"] == []


@pytest.mark.parametrize("effects,check", [
    ({"hub_damping": {"c_lb_in_s": 1.9}}, ("hub_damping", "c_lb_in_s", 1.9, 0.03)),
    ({"modal_damping": {"scale": 10.0}}, ("modal_damping", "scale", 10.0, 0.1)),
    ({"input_offset": {"volts": -0.12}}, ("input_offset", "volts", -0.12, 0.05)),
    ({"sensor_noise": {"volts_rms": 0.02, "hum_60hz_volts": 0.03}}, ("sensor_noise", "volts_rms", 0.02, 0.2)),
])
def test_single_effect_is_named_and_fitted(base, effects, check):
    r = run(base, effects).result()
    eff, key, true, rel = check
    assert r["verdict"] == [eff]
    assert r["verdict_parameters"][eff][key] == pytest.approx(true, rel=rel)
    assert r["gap"]["holdout_after"] <= 0.5 * r["gap"]["holdout_before"]
    assert r["ranking"][0]["effect"] == eff


def test_sensor_gain_names_the_channel(base):
    r = run(base, {"sensor_gain": {"channel": "ST1", "scale": 1.25}}).result()
    assert r["verdict"] == ["sensor_gain"]
    p = r["verdict_parameters"]["sensor_gain"]
    assert p["channel"] == "ST1" and p["scale"] == pytest.approx(1.25, rel=0.02)


def test_a_pair_is_named_when_one_effect_does_not_explain_enough(base):
    r = run(base, {"hub_damping": {"c_lb_in_s": 2.0}, "input_offset": {"volts": 0.1}}).result()
    assert sorted(r["verdict"]) == ["hub_damping", "input_offset"]
    assert r["verdict"][0] == "hub_damping"          # strongest first
    assert r["pairs"] and r["gap"]["fit_after"] < 0.02


def test_uncertainty_is_reported_and_covers_the_truth(base):
    r = run(base, {"hub_damping": {"c_lb_in_s": 1.5}}).result()
    se = r["uncertainty"]["hub_damping.c_lb_in_s"]
    assert 0 < se < 0.1
    assert abs(r["verdict_parameters"]["hub_damping"]["c_lb_in_s"] - 1.5) < 5 * se + 1e-3


def test_diverging_simulations_do_not_stop_the_fit(base):
    calls = {"bad": 0}

    def fragile(exp, effects=None, *, seed=0, noise=True):
        eff = effects or {}
        c = eff.get("hub_damping", {}).get("c_lb_in_s")
        if c is not None and c < 0.5:
            calls["bad"] += 1
            raise FloatingPointError("diverged")
        if c is not None and c > 10:
            res = standin_simulate(exp, effects, seed=seed, noise=noise)
            res.channels = {k: v * np.nan for k, v in res.channels.items()}
            return res
        return standin_simulate(exp, effects, seed=seed, noise=noise)

    r = run(base, {"hub_damping": {"c_lb_in_s": 2.0}}, simulate=fragile).result()
    assert calls["bad"] > 0
    assert r["verdict"] == ["hub_damping"]
    assert r["verdict_parameters"]["hub_damping"]["c_lb_in_s"] == pytest.approx(2.0, rel=0.03)


def test_same_inputs_same_numbers(base):
    a = run(base, {"modal_damping": {"scale": 6.0}}).result()
    b = run(base, {"modal_damping": {"scale": 6.0}}).result()
    a.pop("wall_time_s"), b.pop("wall_time_s")
    assert json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)


def test_json_has_the_spec_keys(base):
    r = run(base, {"input_offset": {"volts": 0.1}}).result()
    assert r["format"] == "beamnlp-diagnosis/1"
    assert set(r) >= {"experiments", "gap", "where", "ranking", "verdict"}
    assert set(r["gap"]) >= {"fit_before", "fit_after", "holdout_before", "holdout_after"}
    assert set(r["where"]) >= {"channel", "band", "window", "breakdown"}
    for x in r["experiments"]:
        assert x["role"] in ("fit", "holdout")
        assert set(x["fit_percent_before"]) == {"Thm", "ST1", "ST2", "ST3"}
    for x in r["ranking"]:
        assert {"effect", "parameters", "fit_gap_after", "holdout_gap_after"} <= set(x)


def test_report_is_written_and_refuses_to_overwrite_inputs(base, tmp_path):
    from beamnlp.errors import InputError
    from beamnlp.reports.diagnosis import check_outputs, write_report

    d = run(base, {"hub_damping": {"c_lb_in_s": 2.0}})
    res = write_report(d, tmp_path / "out", tmp_path / "d.json")
    md = (tmp_path / "out" / "report.md").read_text()
    assert "hub_damping" in md and "| rank |" in md
    assert json.loads((tmp_path / "d.json").read_text())["verdict"] == res["verdict"]
    assert len(list((tmp_path / "out" / "figures").glob("*.png"))) == 5
    with pytest.raises(InputError):
        check_outputs([EXAMPLES / "nominal" / "p45.csv"], [EXAMPLES / "nominal" / "p45.csv"])


def test_excluded_samples_do_not_count_in_the_diagnosis(base):
    a, b = base
    fa, fb = synthetic(a, None, seed=5), synthetic(b, None, seed=6)
    fa.channels["Thm"] = fa.channels["Thm"].copy()
    fa.channels["Thm"][300:420] = 2.6              # clipped stretch, marked as excluded below
    opts = Options(include=LINEAR)
    spoiled = diagnose([fa], [fb], simulate=standin_simulate, options=opts).result()
    assert spoiled["gap"]["fit_before"] > 0.05
    m = np.ones(len(fa.t), bool)
    m[300:420] = False
    fa.mask = {"Thm": m}
    r = diagnose([fa], [fb], simulate=standin_simulate, options=opts).result()
    assert r["verdict"] == [] and r["gap"]["fit_before"] < 0.01


def test_same_inputs_same_report(base, tmp_path):
    from beamnlp.reports.diagnosis import write_report

    for k in range(2):
        write_report(run(base, {"input_offset": {"volts": 0.1}}), tmp_path / f"r{k}")
    assert (tmp_path / "r0" / "report.md").read_text() == (tmp_path / "r1" / "report.md").read_text()


# ---------------------------------------------------------------- explained or not
def _floor_gap(r):
    return r["explained_rule"]["noise_floor_gap"]


def test_explained_when_the_verdict_reaches_the_noise_floor(base):
    r = run(base, {"hub_damping": {"c_lb_in_s": 1.9}}).result()
    assert r["verdict"] == ["hub_damping"]
    assert r["explained"] is True
    assert r["gap"]["holdout_after"] <= 2.0 * _floor_gap(r)
    assert f"<= threshold {r['explained_rule']['threshold']:.4f}" in r["explained_rule"]["rule"]
    assert set(r["unexplained"]) >= {"channel", "band", "window"}


def test_recording_noise_only_is_explained_by_no_effect(base):
    r = run(base, None).result()
    assert r["verdict"] == [] and r["explained"] is True


def test_not_explained_when_the_true_effect_is_missing_from_the_candidates(base):
    # the truth needs both; only one of them may be named: the verdict halves the gap at best,
    # and what it leaves is far above the noise floor
    effects = {"hub_damping": {"c_lb_in_s": 2.0}, "input_offset": {"volts": 0.1}}
    r = run(base, effects, include=("hub_damping", "modal_damping", "sensor_gain")).result()
    assert r["explained"] is False
    assert r["gap"]["holdout_after"] > 2.0 * _floor_gap(r)
    u = r["unexplained"]
    assert u["channel"] in ("Thm", "ST1", "ST2", "ST3") and u["band"] and u["window"]


def test_without_a_noise_floor_the_rule_is_halving(base):
    # a zero recording-noise setting means no floor estimate: halving the gap decides
    r = run(base, {"hub_damping": {"c_lb_in_s": 1.9}}, recording_noise=0.0).result()
    rule = r["explained_rule"]
    assert rule["noise_floor_gap"] is None
    assert r["explained"] is (rule["gap_after"] <= 0.5 * rule["gap_before"])
    assert r["explained"] is True


def test_explained_rule_text_prints_the_threshold_itself():
    # "gap 0.0039 vs 2 x noise floor 0.0037" read as if 0.0039 were above the threshold, while the
    # threshold is 2 x 0.0037 = 0.0074 and the case is explained: the text states the threshold
    # and the comparison's outcome
    from beamnlp.diagnosis.core import explained_rule

    ok, thr, text = explained_rule(0.003921, 0.003921, 0.0037134)
    assert ok is True and thr == pytest.approx(0.0074268)
    assert "gap 0.0039 <= threshold 0.0074" in text and "2 x noise floor 0.0037" in text
    ok, thr, text = explained_rule(0.2092, 0.2988, 0.0041274)
    assert ok is False and "gap 0.2092 > threshold 0.0083" in text
    # no floor estimate: halving the nominal gap decides
    ok, thr, text = explained_rule(0.10, 0.30, None)
    assert ok is True and thr == pytest.approx(0.15)
    assert "gap 0.1000 <= threshold 0.1500" in text and "no noise-floor estimate" in text
    ok, _, text = explained_rule(0.20, 0.30, None)
    assert ok is False and "gap 0.2000 > threshold 0.1500" in text
    # a gap that is inf (a diverged or unnormalisable record) is never explained, even when the
    # nominal one is inf too (inf <= inf read "explained: true")
    assert explained_rule(float("inf"), float("inf"), None)[0] is False
    assert explained_rule(float("nan"), 0.3, 0.01)[0] is False
