"""beamnlp compare: the report, the JSON and the independent recheck of every row."""
import json
from pathlib import Path

import numpy as np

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
    for case in res["sweep"]:
        for row in case["results"].values():
            assert "started_from" in row


def test_compare_rejects_unknown_solver(tmp_path, capsys):
    rc = main(["compare", str(CONFIGS / "experimental.yaml"), "--out", str(tmp_path), "--solvers", "bogus"])
    assert rc == 2
    assert "bogus" in capsys.readouterr().err
