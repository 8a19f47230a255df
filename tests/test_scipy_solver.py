"""The scipy (SLSQP) baseline: same problem and gradients as IPOPT, honest statuses."""
from pathlib import Path

import numpy as np
import pytest

from beamnlp.design.problem import evaluate, problem_from_config
from beamnlp.design.solvers import solve

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def test_scipy_matches_ipopt_on_a_unique_solution(tmp_path):
    cfg = tmp_path / "pos.yaml"
    cfg.write_text("plant: example\ncontroller: {structure: position}\n"
                   "constraints: {max_real: -0.08}\nobjective: gain_norm\n")
    p = problem_from_config(cfg)
    a, b = solve(p, "scipy"), solve(p, "ipopt")
    assert a.status == "optimal" and b.status == "optimal"
    assert a.gain_norm == pytest.approx(b.gain_norm, rel=1e-4)
    assert a.gains["G_sys"] == pytest.approx(a.gains["G_th"], rel=1e-3)


def test_scipy_experimental_min_pi_is_feasible_by_the_recheck():
    p = problem_from_config(CONFIGS / "experimental.yaml")
    r = solve(p, "scipy")
    ok, mr, _, pi, _ = evaluate(p, p.loop.gains_vector(r.gains))
    assert r.success == ok
    if r.success:
        assert mr <= -2.5 + 1e-6 and pi == pytest.approx(r.pi)


def test_scipy_never_claims_success_on_the_infeasible_problem():
    p = problem_from_config(CONFIGS / "infeasible.yaml")
    r = solve(p, "scipy", maxiter=60)
    assert r.status in ("infeasible", "failed")
    assert not r.success and np.isfinite(r.max_real) and r.max_real > -200


def test_stiffness_objective_without_a_thm_position_gain_is_a_failed_solve(tmp_path):
    # was a NameError traceback; IPOPT's builder already refuses it the same way
    cfg = tmp_path / "nothm.yaml"
    cfg.write_text("plant: experimental\ncontroller: {structure: custom, position: [ST1, ST2], rate: [Thm]}\n"
                   "objective: stiffness\n")
    r = solve(problem_from_config(cfg), "scipy", multistart=0)
    assert r.status == "failed"
    assert "needs a position gain on Thm" in r.message
