"""The thesis study (``beamnlp thesis --quick``): files, numbers, honest checks."""
from __future__ import annotations

import json

import numpy as np
import pytest

from beamnlp.cli import main
from beamnlp.loop.closedloop import ClosedLoop, Structure
from beamnlp.plant.model import preset
from beamnlp.studies import thesis as T


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    out = tmp_path_factory.mktemp("thesis")
    rc = main(["thesis", "--out", str(out), "--quick", "--quiet"])
    S = json.loads((out / "results.json").read_text())
    return out, rc, S


def test_files_are_written(study):
    out, rc, S = study
    assert (out / "report.md").exists()
    for fn in S["figures"]:
        assert (out / fn).stat().st_size > 1000
    assert {"sweep_example.png", "sweep_experimental.png"} <= set(S["figures"])
    text = (out / "report.md").read_text()
    for needle in ("Table 7.1", "Table 7.6", "Table 7.3", "Table 7.10", "Chapter 8", "280", "4210"):
        assert needle in text


def test_exit_code_follows_the_checks(study):
    _, rc, S = study
    ck = S["checks"]
    ok = ck["every_feasible_claim_rechecked"] and ck["chapter8_clear_status"] and all(
        ck[f"{n}_stage_two_lowers_pi"] and ck[f"{n}_default_start_designs"] for n in ("example", "experimental"))
    assert rc == (0 if ok else 1)
    assert T.goal(S)[0] == ok                 # quick: no small starts, so the rest of the goal is these
    assert not any("halved" in k for k in ck)


def test_feasible_claims_hold_by_independent_eigenvalues(study):
    """Recompute every solution the study calls feasible from its gains alone."""
    _, _, S = study
    n = 0
    for name, P in S["presets"].items():
        for key in ("min_norm", "min_sens"):
            d = P[key]
            if d["status"] in ("optimal", "feasible"):
                loop = ClosedLoop(preset(name), Structure.named("full"))
                ev = np.linalg.eigvals(loop.A(loop.gains_vector(d["gains"])))
                assert ev.real.max() <= -S["b"]
                n += 1
    for key, d in S["chapter8"].items():
        if d["status"] in ("optimal", "feasible"):
            loop = ClosedLoop(preset("experimental"), Structure.named("partial"))
            ev = np.linalg.eigvals(loop.A(loop.gains_vector(d["gains"])))
            assert ev.real.max() <= -S["b"]
            n += 1
    assert n >= 4


def test_stage_two_lowers_pi_and_reports_gain_norm_change(study):
    _, _, S = study
    for name, P in S["presets"].items():
        assert P["min_sens"]["pi"] < P["min_sens"]["stage_one"]["pi"]
        assert "gain_norm_change_percent" in P
        assert P["stage_one_equals_min_norm_run"]
        assert S["checks"][f"{name}_stage_two_lowers_pi"] == (P["pi_reduction_percent"] > 0.0)
        # IPOPT from the same min-norm point is reported beside it
        assert "sensitivity_from_min_norm" in P["ipopt"]


def test_chapter8_runs_end_with_status_and_reason(study):
    _, _, S = study
    for d in S["chapter8"].values():
        assert d["status"] in ("optimal", "feasible", "infeasible", "not_converged", "failed")
        assert d["reason"]
    small = S["chapter8"]["small_start"]
    if small["status"] in ("optimal", "feasible"):
        assert "cannot add the PI row" in small["reason"]


def test_sweep_rows_are_consistent(study):
    _, _, S = study
    for rows in S["sweep"].values():
        assert [r["b"] for r in rows] == list(T.SWEEP_QUICK)
        for r in rows:
            if r["feasible"]:
                assert r["recheck_max_real"] <= -r["b"]


def test_published_gains_are_evaluated_not_assumed(study):
    _, _, S = study
    d = S["published"]["table_8_2_partial"]
    loop = ClosedLoop(preset("experimental"), Structure.named("partial"))
    ev = np.linalg.eigvals(loop.A(loop.gains_vector(T.THESIS["table_8_2"])))
    assert d["max_real"] == pytest.approx(ev.real.max())
    assert len(d["eigenvalues"]) == 9


def test_gsys_perturbation_matches_first_order_for_small_change():
    p = T.make_problem("example", 2.5, "gain_norm")
    loop = p.loop
    G = p.start_vector()
    G[loop.i_est] = (4.0, 4.5, 5.0)
    gp = T.gsys_perturbation(p, loop.gains_dict(G), rel=1e-5)
    for r in gp["rows"]:
        assert r["re_change_percent"] == pytest.approx(r["predicted_percent"], rel=1e-2, abs=1e-6)


def test_example_tables_reproduce_with_fitted_strain_scale(study):
    """Tables 7.1 -> 7.2 (seed Ch. 7): with one scale factor per strain gauge the published gains
    give the published eigenvalues within 10 % and a PI near the stated 280 (min gain norm)."""
    _, _, S = study
    fit = S["bridge_fit"]["example"]
    assert all(s["max_relative_error"] < 0.10 for s in fit["sets"].values())
    assert 200 < fit["sets"]["min_norm"]["pi"] < 360
    assert all(b < 0 for b in fit["beta"])                     # opposite sign to our pinned gauges
    unscaled = T.table_rms("example", [1.0, 1.0, 1.0])
    assert unscaled > 10 * fit["rms_relative_error"]


def test_the_study_recheck_covers_the_window_and_the_floor(study):
    """The study's own recheck (``T.recheck``) checks the whole thesis set, not only max Re: a
    design that meets Re but not a stricter floor or a window it is outside of fails it."""
    _, _, S = study
    g = S["presets"]["experimental"]["min_norm"]["gains"]
    p = T.make_problem("experimental", S["b"], "gain_norm")
    rc = T.recheck(p, g)
    assert rc["meets_constraint"] and rc["lowest_pair_imag"] >= p.min_imag_lowest - 1e-6
    assert rc["estimator_eigs_in_window"] >= 3
    p.min_imag_lowest = rc["lowest_pair_imag"] + 1.0
    assert not T.recheck(p, g)["meets_constraint"]
    p = T.make_problem("experimental", S["b"], "gain_norm")
    p.estimator_window = (-34.0, -20.0)
    assert T.recheck(p, g)["max_real"] <= -S["b"] and not T.recheck(p, g)["meets_constraint"]
    # IPOPT's runs are among the claims the study rechecks
    for d in S["presets"]["experimental"]["ipopt"].values():
        if d["status"] in ("optimal", "feasible"):
            assert d["recheck"]["meets_constraint"]
