"""The robust design: the multi-model NLP design and its verification on the rig."""
from dataclasses import replace

import numpy as np
import pytest

from beamnlp.design.nlp_noise import noise_gain
from beamnlp.design.problem import problem_from_config
from beamnlp.design.solvers import solve
from beamnlp.loop.closedloop import ClosedLoop
from beamnlp.plant.model import preset
from beamnlp.studies.robust import (VARIANTS, Candidate, _hf_rms, _settle, passes, round3,
                                    simulate_candidate)


def test_metric_helpers():
    assert round3(16.4805) == 16.5 and round3(-0.0053921) == -0.00539 and round3(0.0) == 0.0
    t = np.arange(0, 8, 0.001)
    x = 0.1 * np.sin(2 * np.pi * 60 * t) + np.sin(2 * np.pi * 1 * t)
    assert _hf_rms(x, 0.001) == pytest.approx(0.1 / np.sqrt(2), rel=1e-3)
    y = np.exp(-t)
    assert _settle(t, y, 0.0, 0.02) == pytest.approx(-np.log(0.02), abs=2e-3)
    assert _settle(t, np.ones_like(t), 0.0, 0.5) == float("inf")
    ok = passes({"diverged": False, "final_error_deg": 0.4, "limit_cycle_deg": 0.1, "settle_theta_s": 4.0,
                 "settle_st1_s": 5.5, "va_hf_rms_v": 0.01, "va_peak_v": 3.0})
    assert ok == {"final": True, "limit_cycle": True, "settle": False, "noise": True, "amplifier": True}


@pytest.fixture(scope="module")
def robust_design():
    problem = problem_from_config("configs/robust.yaml")
    problem = replace(problem, multistart=0)          # one start keeps the test short
    res = solve(problem, "ipopt")
    return problem, res


def test_robust_design_meets_its_constraints_on_every_plant(robust_design):
    """Eigenvalue, stiffness and noise constraints hold on every variant, recomputed with numpy."""
    problem, res = robust_design
    assert res.success, res.message
    assert len(problem.loops) == 6
    for label, kw in VARIANTS:
        loop = ClosedLoop(preset("experimental", **kw), problem.loop.structure)
        G = loop.gains_vector(res.gains)
        assert np.max(np.linalg.eigvals(loop.A(G)).real) <= -2.5 + 1e-6, label
        assert noise_gain(loop, G) <= problem.max_noise_gain * (1 + 1e-6) + 1e-6, label
    G = problem.loop.gains_vector(res.gains)
    # 0.28125 lb in of Coulomb torque leaves at most f / stiffness <= 0.5 deg
    assert np.degrees(0.28125 / problem.loop.position_stiffness(G)) <= 0.5


def test_robust_design_on_the_rig(robust_design):
    """45 deg slew on the exact 6-mode plant with stiction, saturation, noise and 3-digit gains."""
    problem, res = robust_design
    c = Candidate("robust", problem.loop.structure, res.gains,
                  shaper=problem.prefilter["omega_rad_s"])
    _, m = simulate_candidate(c, 0.0, 45.0, seed=1)
    assert passes(m) == {k: True for k in ("final", "limit_cycle", "settle", "noise", "amplifier")}, m


def test_position_only_min_norm_law_sticks_in_the_deadband():
    """Ch. 8's deadband: V_a = -0.4271 theta (G_sys G_th of Table 7.6) leaves the hub stuck far away."""
    from beamnlp.loop.closedloop import Structure

    c = Candidate("p", Structure(("Thm",), ()), {"G_sys": 4.075, "G_th": 0.1048})
    _, m = simulate_candidate(c, 20.0, 0.0, seed=1, duration=20.0)
    # stiffness 0.7625 * 4.075 * 0.1048 * 10/pi = 1.04 lb in/rad: f/k = 15.5 deg of deadband
    assert not m["diverged"] and m["final_error_deg"] > 5.0 and m["limit_cycle_deg"] == 0.0


def test_summary_says_what_the_seed_table_says():
    """The summary's claim over the table's seeds is qualified by the many-seed statistics:
    a criterion that misses on some seeds is named with its count (it used to say 'meets
    every criterion' beside a table showing init20 settling in 19 of 20)."""
    from types import SimpleNamespace

    from beamnlp.reports.robust import _seed_caveat
    from beamnlp.studies.robust import SeedStatistics

    full = {"final": 20, "limit_cycle": 20, "settle": 20, "noise": 20, "amplifier": 20}
    R = SimpleNamespace(seed_statistics={"slew45": SeedStatistics(20, dict(full), 20),
                                         "init20": SeedStatistics(20, dict(full, settle=19), 19)})
    text = _seed_caveat(R)
    assert "init20 settle on 19 of 20" in text and "slew45" not in text
    R.seed_statistics["init20"] = SeedStatistics(20, dict(full), 20)
    assert "every criterion holds on every seed" in _seed_caveat(R)
    assert _seed_caveat(SimpleNamespace(seed_statistics=None)) == ""


def test_frontier_reuses_the_robust_design_and_continues_from_looser_neighbours():
    """The frontier's rows at the configured bounds are the robust design (no re-solve); the
    second pass starts a row from its looser neighbour only when that one did better, never
    from the robust design again (it is every row's first start)."""
    from types import SimpleNamespace

    from beamnlp.studies.robust import FRONTIER, _Frontier

    problem = problem_from_config("configs/robust.yaml")
    F = _Frontier(problem)
    assert F.rows == [(k, v) for k, vals in FRONTIER for v in vals]
    assert [F.rows[i] for i, s in enumerate(F.same) if s] == [("min_stiffness", 40.0), ("max_noise_gain", 40.0)]
    own = F.own_tasks()
    assert {F.rows[i][1] for i, _, _ in own} == {None} and len(own) == 2 * (1 + problem.multistart)
    robust = SimpleNamespace(success=True, pi=146.0, gains=dict(NEAR), objective="sensitivity")
    cont = F.continuation_tasks(robust)
    assert sorted(i for i, _, _ in cont) == [i for i, s in enumerate(F.same) if not s]
    assert all(t[3]["phase1"] is False for _, _, t in cont)
    capped = {F.rows[i] for i, _, t in cont if "max_iter" in t[3]}
    assert capped == {("min_stiffness", 60.0), ("max_noise_gain", 30.0)}      # the tighter rows only

    def res(pi, ok=True):
        return SimpleNamespace(success=ok, pi=pi, gains=dict(NEAR), objective="sensitivity")

    pis = {("min_stiffness", None): 66.0, ("min_stiffness", 16.0): 71.0, ("min_stiffness", 32.2): 70.0,
           ("min_stiffness", 60.0): None, ("max_noise_gain", None): 57.0, ("max_noise_gain", 60.0): 50.0,
           ("max_noise_gain", 30.0): None}
    F.best = [(res(pis[r]) if pis.get(r) else res(float("nan"), ok=False), "x", 1, 0.0) if not s else None
              for r, s in zip(F.rows, F.same)]
    F.reuse(robust)
    assert F.best[3][0] is robust and F.best[3][2] == 0
    nb = {(F.rows[i], lb) for i, lb, _ in F.neighbour_tasks()}
    # 16 from None (66 < 71); 32.2 not from 16 (71 > 70); 60 and 30 not from the robust design;
    # noise 60 not from None (57 > 50)
    assert nb == {(("min_stiffness", 16.0), "from min_stiffness = None")}


NEAR = {"G_sys": 1.0, "G_th": 16.48, "G_ST1": 13.80, "G_ST2": -13.25, "G_ST3": 3.449, "G_thdot": 100.0,
        "G_est_th": 0.5254, "G_lp_ST1": 5.0, "G_lp_ST2": 20.0, "G_lp_ST3": 5.0}
