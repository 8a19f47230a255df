"""The reference iterator (seed Ch. 4): min-norm correction, marching steps, stage two, statuses."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from beamnlp.design import reference as R
from beamnlp.design.problem import STATUSES, DesignProblem, problem_from_config
from beamnlp.design.solvers import solve
from beamnlp.loop.closedloop import ClosedLoop, Structure
from beamnlp.plant.model import preset

CONFIGS = Path(__file__).resolve().parents[1] / "configs" / "thesis"


@dataclass(frozen=True)
class _FakeStructure:
    position: tuple = ()
    rate: tuple = ()
    label: str = "custom"
    g2: float = 10.0
    lowpass: tuple = ()
    integral: bool = False


class LinearPairLoop:
    """A loop whose constraint is linear in the gains, so the min-norm answer is analytic.

    States: an oscillatory pair sigma +- i omega with sigma = a - sum_{k < npair} G_k, and one
    real eigenvalue -10 - G_last. Gains start at 0; Re(lambda) <= b needs sum G_k >= a - b.
    """

    def __init__(self, npair=3, a=1.0, omega=3.0):
        self.npair, self.a, self.omega = npair, a, omega
        self.n_gains = npair + 1
        self.names = tuple(f"G{k}" for k in range(self.n_gains))
        self.n_states = 3
        self.i_est = np.array([], dtype=int)
        self.i_pos = np.array([], dtype=int)
        self.i_lp = np.array([], dtype=int)
        self.structure = _FakeStructure()

    def A(self, G):
        G = np.asarray(G, float)
        s = self.a - np.sum(G[:self.npair])
        return np.array([[s, self.omega, 0.0], [-self.omega, s, 0.0], [0.0, 0.0, -10.0 - G[-1]]])

    def dA(self, G):
        out = np.zeros((self.n_gains, 3, 3))
        out[:self.npair, 0, 0] = out[:self.npair, 1, 1] = -1.0
        out[-1, 2, 2] = -1.0
        return out

    def d2A_pairs(self):
        return []

    def estimator_state_slice(self):
        return slice(3, 3)

    def gains_vector(self, gains):
        G = np.zeros(self.n_gains)
        for k, v in gains.items():
            G[self.names.index(k)] = v
        return G

    def gains_dict(self, G):
        return {k: float(v) for k, v in zip(self.names, G)}

    def position_stiffness(self, G):
        return 0.0


def _fake_problem(npair=3, objective="gain_norm", b=-2.5, **kw):
    loop = LinearPairLoop(npair)
    start = {k: 0.0 for k in loop.names}
    return DesignProblem(loops=[loop], max_real=b, objective=objective, solver="reference",
                         start=start, **kw)


def test_min_norm_correction_is_eq_4_14_and_minimal():
    rng = np.random.default_rng(0)
    Q = rng.normal(size=(2, 5))
    dY = rng.normal(size=2)
    w = rng.uniform(0.5, 3.0, size=5)
    dG = R.min_norm_correction(Q, dY, w)
    Wi = np.diag(1.0 / w)
    expect = Wi @ Q.T @ np.linalg.solve(Q @ Wi @ Q.T, dY)       # eq. 4.14
    assert np.allclose(dG, expect)
    assert np.allclose(Q @ dG, dY)
    # any other solution (dG + null-space vector) has a larger weighted norm
    null = np.linalg.svd(Q)[2][2:]
    for v in null:
        other = dG + 0.3 * v
        assert np.allclose(Q @ other, dY)
        assert other @ (w * other) > dG @ (w * dG)


def test_iterator_reaches_analytic_min_norm_solution():
    p = _fake_problem(3)
    res = solve(p, "reference")
    c = 1.0 - (-2.5)                        # sum of the pair's gains must reach a - b = 3.5
    assert res.status == "optimal"
    G = np.array([res.gains[k] for k in p.names])
    assert np.allclose(G[:3], c / 3, atol=1e-3)          # equal split: the minimum-norm answer
    assert abs(G[3]) < 1e-9                              # the satisfied real eigenvalue: untouched
    assert res.max_real <= -2.5


def test_weighted_norm_changes_the_split_as_predicted():
    p = _fake_problem(3, solver_options={"weights": {"G0": 1.0, "G1": 2.0, "G2": 4.0}})
    res = solve(p, "reference")
    G = np.array([res.gains[k] for k in p.names])
    inv = np.array([1.0, 0.5, 0.25])
    assert np.allclose(G[:3], 3.5 * inv / inv.sum(), atol=1e-3)


def test_step_rule_doubles_keeps_and_halves():
    o = R.Options()
    assert R.next_step(0.1, True, 0.9, o) == pytest.approx(0.2)
    assert R.next_step(0.1, True, 0.5, o) == pytest.approx(0.1)
    assert R.next_step(0.1, False, 0.0, o) == pytest.approx(0.05)


def test_epsilon_marches_with_growing_steps_on_an_easy_problem():
    p = _fake_problem(3)
    res = solve(p, "reference")
    eps = [h["eps"] for h in res.history if h["stage"] == 1 and h["accepted"]]
    # linear constraints: every level is met in one correction, so h doubles: 0.1, 0.2, 0.4, ...
    assert eps[:3] == pytest.approx([0.1, 0.3, 0.7])
    assert eps[-1] == 1.0
    assert all(h["accepted"] for h in res.history)


def test_epsilon_step_halves_after_a_failed_level():
    # corrections longer than 0.05 (1 + ||G||) are refused: the epsilon step must halve until
    # the level is short enough, then double again after each easy level
    p = _fake_problem(3, solver_options={"max_rel_step": 0.05})
    res = solve(p, "reference")
    h = res.history
    assert [x["accepted"] for x in h[:5]] == [False, False, False, True, True]
    assert [x["f"] for x in h[:4]] == pytest.approx([0.1, 0.05, 0.025, 0.0125])
    assert h[3]["eps"] == pytest.approx(0.0125)
    assert h[4]["eps"] == pytest.approx(0.0125 + 0.025)        # doubled after an easy level
    assert all(x["reason"] == "linearised correction too long" for x in h if not x["accepted"])
    assert res.status == "optimal"


def test_stalled_when_no_step_is_short_enough():
    p = _fake_problem(3, solver_options={"max_rel_step": 1e-7})
    res = solve(p, "reference")
    # a stall is no evidence: the NLP of nlp.best_max_real reaches max_real from 10 starts
    assert res.status == "not_converged"
    assert "stalled" in res.message and "too long" in res.message
    evd = res.extra["infeasibility_evidence"]
    assert evd["starts"] >= 10 and evd["best_max_real"] <= p.max_real + 1e-6


def test_stage_two_stops_when_the_pi_row_cannot_improve():
    # PI = sum G_i^2 / b^2 on the pair: the min-norm point also minimises the PI, so the PI row
    # is parallel to the constraint row and no step lowers it: stage two stops at once.
    p = _fake_problem(5, objective="sensitivity")
    res = solve(p, "reference")
    # the stop is "PI stopped decreasing" 3.6e-3 1/s inside the bound (G_i = 0.7007, not 0.7):
    # not a KKT point (the PI still falls towards the bound), so not optimal (kkt.kkt_check)
    assert res.status == "feasible" and "no KKT certificate" in res.message
    assert res.extra["kkt"]["residual"] > 1e-2
    assert "can no longer iterate" in res.message or "PI stopped decreasing" in res.message
    G = np.array([res.gains[k] for k in p.names])
    assert np.allclose(G[:5], 3.5 / 5, atol=1e-3)
    assert res.pi <= res.extra["stage_one"]["pi"] + 1e-9


def test_stage_two_cannot_add_pi_row_with_too_few_gains():
    p = _fake_problem(3, objective="sensitivity")     # 4 gains, 3 constraints (2 eigs + imag)
    res = solve(p, "reference")
    assert res.status == "feasible"
    assert "cannot add the PI row" in res.message


def test_stage_two_lowers_pi_on_the_example_system():
    p = problem_from_config(CONFIGS / "example_sensitivity.yaml")
    res = solve(p)
    assert res.success
    assert res.pi < res.extra["stage_one"]["pi"]
    assert max(np.linalg.eigvals(p.loop.A([res.gains[k] for k in p.names])).real) <= -2.5


def test_repeated_start_eigenvalues_fail_clearly_without_spreading():
    loop = ClosedLoop(preset("experimental"), Structure.named("full"))
    p = DesignProblem(loops=[loop], objective="gain_norm", solver="reference",
                      solver_options={"spread_start": False})
    res = solve(p)
    assert res.status == "not_converged"
    assert "repeated eigenvalues" in res.message


def test_non_finite_start_fails_without_crashing():
    loop = ClosedLoop(preset("experimental"), Structure.named("full"))
    p = DesignProblem(loops=[loop], objective="gain_norm", solver="reference",
                      start={"G_th": float("nan")})
    res = solve(p)
    assert res.status == "not_converged"
    assert "non-finite" in res.message


def test_diverged_gains_fail():
    p = _fake_problem(3, solver_options={"diverge_norm": 1.0})
    res = solve(p, "reference")
    assert res.status == "not_converged"
    assert "diverged" in res.message


def test_unsupported_objective_is_a_failed_result():
    p = _fake_problem(3, objective="stiffness")
    res = solve(p, "reference")
    assert res.status == "failed" and "not supported" in res.message


def test_chapter8_partial_cases_end_with_clear_statuses():
    small = solve(problem_from_config(CONFIGS / "chapter8_partial_small.yaml"))
    assert small.status == "feasible" and "cannot add the PI row" in small.message
    robust = solve(problem_from_config(CONFIGS / "chapter8_partial_robust.yaml"))
    assert robust.status in STATUSES
    assert robust.message
    if robust.status in ("infeasible", "failed", "not_converged"):
        assert not robust.success
    evd = robust.extra.get("infeasibility_evidence")
    if robust.status == "not_converged" and evd:
        # infeasible is not claimed because the evidence reached the bound: say so, and by how much
        assert evd["best_max_real"] <= -2.5 and "infeasible not claimed" in robust.message
    if robust.status == "infeasible":
        assert evd["best_max_real"] > -2.5


def test_claimed_feasible_solutions_recheck_independently():
    for name in ("example_gain_norm.yaml", "experimental_gain_norm.yaml"):
        p = problem_from_config(CONFIGS / name)
        res = solve(p)
        ev = np.linalg.eigvals(p.loop.A([res.gains[k] for k in p.names]))
        if res.success:
            assert ev.real.max() <= -2.5 + 1e-6
        else:
            assert res.status in ("infeasible", "failed")


def test_unknown_keyword_option_is_a_failed_result():
    p = _fake_problem(3)
    res = solve(p, "reference", no_such_option=1)
    assert res.status == "failed" and "no_such_option" in res.message


def test_solver_options_of_other_solvers_are_ignored_and_reported():
    p = _fake_problem(3, solver_options={"tol": 1e-8, "max_iter": 50})
    res = solve(p, "reference")
    assert res.success
    assert res.extra["ignored_solver_options"] == ["tol"]
    assert res.extra["options"]["max_iter"] == 50
    q = _fake_problem(3, solver_options={"reference": {"eps_step": 0.5}, "max_iter": 3})
    res = solve(q, "reference")
    assert res.extra["options"]["eps_step"] == 0.5
    assert res.extra["options"]["max_iter"] == R.Options().max_iter
    bad = _fake_problem(3, solver_options={"reference": {"imag_mode": "sideways"}})
    assert solve(bad, "reference").status == "failed"


def test_min_stiffness_row_is_met():
    loop = ClosedLoop(preset("experimental"), Structure.named("full"))
    p = DesignProblem(loops=[loop], objective="gain_norm", solver="reference", min_stiffness=2.0)
    res = solve(p)
    assert res.success
    assert res.extra["stiffness_lb_in_per_rad"] >= 2.0
    assert res.extra["options"]["rcond"] == 1e-6


# ---------------------------------------------------------------- the thesis's whole constraint set
THESIS_CONFIGS = ("example_gain_norm", "example_sensitivity", "experimental_gain_norm", "experimental_sensitivity")


def _full_recheck(problem, res):
    """np.linalg.eigvals from the returned gains: Re bound, the lowest pair's floor; window via evaluate."""
    G = problem.loop.gains_vector(res.gains)
    ev = np.linalg.eigvals(problem.loop.A(G))
    assert ev.real.max() <= problem.max_real + 1e-6
    osc = ev[ev.imag > 1e-9]
    est = ev[(np.abs(ev.imag) < 1e-9) & (ev.real < -30) & (ev.real > -60)]
    assert osc.size and np.abs(osc.imag).min() >= problem.min_imag_lowest - 1e-6
    assert len(est) >= 3 and all(problem.estimator_window[0] - 1e-6 <= e.real <= problem.estimator_window[1] + 1e-6
                                 for e in sorted(est, key=lambda e: -e.real)[:3])
    from beamnlp.design.problem import evaluate
    assert evaluate(problem, G)[0]


@pytest.mark.parametrize("name", THESIS_CONFIGS)
def test_thesis_configs_use_the_full_set_and_are_designed(name):
    from beamnlp.design.problem import problem_from_config
    p = problem_from_config(f"configs/thesis/{name}.yaml")
    assert p.max_real == -2.5 and p.estimator_window == (-55.0, -35.0) and p.min_imag_lowest > 0
    res = solve(p)
    assert res.status in ("optimal", "feasible"), res.message
    _full_recheck(p, res)
    if p.objective == "sensitivity":
        assert res.pi < res.extra["stage_one"]["pi"]          # stage two lowers the PI


@pytest.mark.parametrize("name", ("example_sensitivity", "experimental_sensitivity"))
def test_thesis_set_from_small_starts(name):
    """Reduced version of the study's start check: 3 of the 5 small starts (both stages)."""
    from beamnlp.design.problem import problem_from_config
    from beamnlp.studies.thesis import FULL_NAMES
    ok = 0
    for gth in (0.05, 0.2, 0.5):
        p = problem_from_config(f"configs/thesis/{name}.yaml")
        p.start = {k: 0.1 for k in FULL_NAMES}
        p.start.update({"G_sys": 1.0, "G_th": gth, "G_est_th": 4.0, "G_est_ST2": 4.5, "G_est_ST3": 5.0})
        res = solve(p)
        if res.status in ("optimal", "feasible"):
            _full_recheck(p, res)
            ok += 1
    assert ok >= 2


def test_stopping_on_unrestored_constraints_is_not_optimal():
    from beamnlp.design.problem import problem_from_config
    p = problem_from_config("configs/thesis/example_sensitivity.yaml")
    res = solve(p)
    if "constraints not restored" in res.message.split("stage two:")[-1]:
        assert res.status == "feasible"
    if res.status == "optimal":
        assert "PI did not decrease" in res.message or "PI stopped decreasing" in res.message


def test_floor_row_is_a_constraint_of_the_reference():
    """Without the floor the experimental min-norm design leaves its lowest pair near 0.28 rad/s;
    with min_imag_lowest it is lifted to the floor."""
    from beamnlp.design.problem import problem_from_config
    p = problem_from_config("configs/thesis/experimental_gain_norm.yaml")
    res = solve(p)
    assert res.extra["recheck"]["lowest_pair_imag"] >= p.min_imag_lowest - 1e-6
    p.min_imag_lowest = None
    res0 = solve(p)
    assert res0.extra["recheck"].get("lowest_pair_imag") is None
    ev = np.array([complex(a, b) for a, b in res0.eigenvalues])
    assert ev[ev.imag > 1e-9].imag.min() < 0.8


def test_chapter8_partial_config_carries_the_window_and_is_designed():
    """The Ch. 8 partial structure with the whole set: its single estimator pole keeps more than
    half of its participation in the estimator state by the share rows; without them stage one
    stalls riding share 1/2 (measured: eps 0.91, estimator eigenvalue -35.0, share 0.500)."""
    from beamnlp.design.problem import problem_from_config
    p = problem_from_config("configs/thesis/chapter8_partial_small.yaml")
    assert p.estimator_window == (-55.0, -35.0) and p.min_imag_lowest == 0.8
    res = solve(p)
    assert res.status in ("optimal", "feasible"), res.message
    G = p.loop.gains_vector(res.gains)
    lam, V = np.linalg.eig(p.loop.A(G))
    part = np.abs(np.linalg.inv(V).T * V)
    sl = p.loop.estimator_state_slice()
    share = part[sl].sum(axis=0) / part.sum(axis=0)
    est = (share > 0.5) & (lam.real >= -55 - 1e-6) & (lam.real <= -35 + 1e-6)
    assert est.sum() >= 1 and lam.real.max() <= -2.5 + 1e-6
    off = solve(p, share_rows=False)
    # stalled on the share rule: not infeasible, the NLP reaches max_real from 10 starts
    assert off.status == "not_converged" and "share <= 1/2" in off.message
