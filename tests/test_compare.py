"""beamnlp compare: the report, the JSON and the independent recheck of every row."""
import json
from pathlib import Path

import numpy as np
import pytest

from beamnlp.cli import main
from beamnlp.design.problem import problem_from_config

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def test_quick_compare_writes_report_json_figures_and_rechecks(tmp_path, capsys):
    out = tmp_path / "cmp"
    cfg = str(CONFIGS / "experimental.yaml")
    rc = main(["compare", cfg, "--out", str(out), "--quick", "--starts", "1", "--quiet"])
    assert rc == 0
    res = json.loads((out / "results.json").read_text())
    report = (out / "report.md").read_text()
    assert "## Thesis cases" in report and "## Random starts" in report
    for f in ("pi_time_vs_b.png", "eigenvalues_experimental.png", "starts_experimental.png"):
        assert (out / f).stat().st_size > 1000
    assert "ipopt" in res["solvers"] and "scipy" in res["solvers"]
    p = problem_from_config(cfg)
    for case in res["thesis"] + res["sweep"]:
        for solver, row in case["results"].items():
            for k in ("status", "pi", "gain_norm", "wall_time_s", "iterations", "function_evaluations"):
                assert k in row
            if row["success"]:
                G = p.loop.gains_vector(row["gains"])
                mr = np.max(np.linalg.eigvals(p.loop.A(G)).real)
                assert abs(mr - row["max_real_recomputed"]) < 1e-9
                assert mr <= -case["b"] + 1e-6
    assert res["starts"][0]["per_solver"]["ipopt"]["n"] == 1
    # best known per case: the lowest successful PI of the case's rows; gaps are >= 0
    for case in res["thesis"]:
        ok = [r["pi"] for r in case["results"].values() if r["success"]]
        if ok:
            assert case["best_known_pi"] <= min(ok) + 1e-12
            for s, g in case["gap_percent"].items():
                if case["results"][s]["success"]:
                    assert g >= -1e-9
    assert "Best known" in report
    # the default design (``beamnlp design``'s multistart) is a row of the best known, rechecked
    for case in res["thesis"]:
        dd = case["default_design"]
        assert dd["starts"] >= 1 and dd["status"] in ("optimal", "feasible", "infeasible", "not_converged", "failed")
        if dd["success"]:
            assert case["best_known_pi"] <= dd["pi"] + 1e-12
            assert dd["gap_percent"] == pytest.approx(100 * (dd["pi"] - case["best_known_pi"]) / case["best_known_pi"])
            G = p.loop.gains_vector(dd["gains"])
            assert abs(np.max(np.linalg.eigvals(p.loop.A(G)).real) - dd["max_real_recomputed"]) < 1e-9
    assert "default design" in report
    for case in res["sweep"]:
        for row in case["results"].values():
            assert "started_from" in row


def test_compare_rejects_unknown_solver(tmp_path, capsys):
    rc = main(["compare", str(CONFIGS / "experimental.yaml"), "--out", str(tmp_path), "--solvers", "bogus"])
    assert rc == 2
    assert "bogus" in capsys.readouterr().err


def _row(status, pi, t=1.0):
    from beamnlp.studies.compare import SolveRow
    return SolveRow(status, status in ("optimal", "feasible"), -3.0, pi, 10.0, t, 5, 7,
                    {"g1": 1.0, "g2": None}, [[-3.0, 1.0], [-3.0, -1.0]], "", [])


def test_spread_and_best_known_from_typed_rows():
    from beamnlp.studies.compare import Spread, best_known
    rows = [_row("optimal", 4.0, 1.0), _row("feasible", 2.0, 3.0), _row("failed", float("nan"), 2.0)]
    d = Spread.of(rows)
    assert (d.n, d.successes, d.pi_min, d.pi_median, d.pi_max, d.median_time_s) == (3, 2, 2.0, 3.0, 4.0, 2.0)
    assert d.statuses["failed"] == 1 and d.statuses["optimal"] == 1
    j = Spread.of([_row("failed", float("nan"))]).to_json()
    assert "pi_min" not in j and j["successes"] == 0          # no successful PI: no min/median/max keys
    best, gap = best_known({"a": rows[0], "b": rows[2]}, rows)
    assert best == 2.0 and gap == {"a": 100.0, "b": None}


def test_report_reads_its_numbers_from_the_result(tmp_path):
    """The renderer only renders: a synthetic result's b, PIs and counts appear in the prose."""
    from beamnlp.reports.compare import write
    from beamnlp.studies.compare import CompareResult, Spread, StartsCase, SweepCase, ThesisCase
    r = _row("optimal", 12.5)
    res = CompareResult("cfg.yaml", ["ipopt"], "sensitivity", "full", True, 3,
                        [ThesisCase("p, b = 4.25", "p", 4.25, {"ipopt": r}, 12.5, {"ipopt": 0.0})],
                        [SweepCase("config plant, b = 1.75", 1.75, {"ipopt": r})],
                        [StartsCase("p, b = 4.25", "p", 1, {"ipopt": Spread.of([r])})], thesis_b=4.25)
    paths = write(res, tmp_path / "o")
    text = paths[0].read_text()
    assert "## Thesis cases (b = 4.25)" in text and "### Best known (b = 4.25)" in text
    assert "b = 2.5" not in text and "Best known PI there: 12.5" in text and "ipopt 1/1" in text
    assert json.loads(paths[1].read_text()) == json.loads(json.dumps(res.to_json()))
    assert all(p.is_file() for p in paths)
