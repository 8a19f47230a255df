"""The IPOPT design NLP: derivatives against finite differences, statuses, the thesis cases."""
from dataclasses import replace
import json
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from beamnlp.cli import main
from beamnlp.design import nlp
from beamnlp.design.nlp_callbacks import NumpyCallback
from beamnlp.design.nlp_model import NLPModel
from beamnlp.design.nlp_noise import noise_gain, noise_system
from beamnlp.design.problem import evaluate, problem_from_config
from beamnlp.design.solvers import solve

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"

#: Table 7.6 minimum-sensitivity gains (experimental system): a point with distinct eigenvalues
TABLE_7_6 = np.array([5.064, 0.1036, 5.846, 1.379, -1.735, 0.3819, 1.598, 1.136, 4.517, 4.521, 5.325])


def _cfg(tmp_path, text, name="c.yaml"):
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.fixture(scope="module")
def exp_problem():
    # the Ch. 7 problem without the thesis's window and floor (the shipped config has them):
    # these tests are about the eigenvalue rows, the PI and the Hessian strategies
    return replace(problem_from_config(str(CONFIGS / "experimental.yaml")), estimator_window=None,
                   min_imag_lowest=None, solver_options={})


def _model(problem, window=False):
    if window:
        problem = replace(problem, estimator_window=(-60.0, -30.0))
    free, G0, _ = nlp.free_gains(problem)
    m = NLPModel(problem, free, G0)
    x = TABLE_7_6[free]
    m.commit(x)              # tracking reference = x, so FD points keep the same rows
    return m, x


def _fd(f, x, h=1e-6):
    cols = []
    for k in range(len(x)):
        e = np.zeros_like(x)
        e[k] = h
        cols.append((np.asarray(f(x + e)) - np.asarray(f(x - e))) / (2 * h))
    return np.stack(cols, axis=-1)


def _close(a, b, rel=1e-5, abs_=1e-6):
    a, b = np.asarray(a), np.asarray(b)
    return np.max(np.abs(a - b)) <= abs_ + rel * np.max(np.abs(b))


# --------------------------------------------------------------------------- derivatives
def test_eigenvalue_rows_jacobian_and_hessian_match_fd(exp_problem):
    m, x = _model(exp_problem)
    v, J = m.eig_rows(x)
    assert _close(J, _fd(lambda y: m.eig_rows(y)[0], x))
    assert _close(m.eig_hess(x), _fd(lambda y: m.eig_rows(y)[1], x, 1e-5), rel=1e-4)


def test_pi_gradient_and_penalty_gradient_match_fd(exp_problem):
    m, x = _model(exp_problem)
    assert _close(m.pi(x)[1], _fd(lambda y: m.pi(y)[0], x), rel=1e-5)
    beta = -2.5
    assert m.penalty(x, beta)[0] > 0
    assert _close(m.penalty(x, beta)[1], _fd(lambda y: m.penalty(y, beta)[0], x), rel=1e-5)
    # the exact PI Hessian (third eigenvalue derivatives) against FD of the exact gradient
    H = m.pi_hess(x)[0]
    assert np.allclose(H, H.T)
    assert _close(H, _fd(lambda y: m.pi(y)[1], x, 1e-5), rel=1e-5)
    Hl = m.log_pi_hess(x)[0]
    assert _close(Hl, _fd(lambda y: m.pi(y)[1] / m.pi(y)[0], x, 1e-5), rel=1e-5)
    # the Gauss-Newton variant is symmetric positive semidefinite and differs from it
    m.pi_hessian = "gauss-newton"
    m._cache = {}
    Hg = m.pi_hess(x)[0]
    assert np.allclose(Hg, Hg.T) and np.min(np.linalg.eigvalsh(Hg)) > -1e-8 * np.max(np.abs(Hg))
    assert not _close(Hg, H, rel=1e-2)


def test_window_rows_match_fd(exp_problem):
    m, x = _model(exp_problem, window=True)
    v, J = m.window_rows(x)
    assert len(v) == 3
    assert _close(J, _fd(lambda y: m.window_rows(y)[0], x))
    assert _close(m.window_hess(x), _fd(lambda y: m.window_rows(y)[1], x, 1e-5), rel=1e-4)


def test_noise_gain_gradient_matches_fd_and_frequency_integral(exp_problem):
    lp = exp_problem.loop
    v, g = noise_gain(lp, TABLE_7_6, gradient=True)
    assert _close(g, _fd(lambda G: noise_gain(lp, G), TABLE_7_6), rel=1e-5)
    # independent check of the H2 norm: (1/pi) int_0^inf |H(jw)|^2 dw on a fine log grid
    A, B, C = noise_system(lp, TABLE_7_6)
    w = np.logspace(-3, 5, 40001)
    I = np.eye(len(A))
    H2 = np.array([np.sum(np.abs(C @ np.linalg.solve(1j * wk * I - A, B)) ** 2) for wk in w[::20]])
    val = np.sqrt(np.trapezoid(H2, w[::20]) / np.pi)
    assert val == pytest.approx(v, rel=2e-2)


def test_casadi_callbacks_match_fd_in_every_mode(exp_problem):
    m, x = _model(exp_problem)
    n = m.n_eig
    cb = NumpyCallback("rows", len(x), n, lambda y: m.eig_rows(y)[0], lambda y: m.eig_rows(y)[1], m.eig_hess)
    X = ca.MX.sym("x", len(x))
    lam = ca.MX.sym("l", n)
    U = ca.MX.sym("u", len(x))
    y = cb(X)
    jac = ca.Function("j", [X], [ca.jacobian(y, X)])
    fwd = ca.Function("f", [X, U], [ca.jtimes(y, X, U)])
    rev = ca.Function("r", [X, lam], [ca.jtimes(y, X, lam, True)])
    hess = ca.Function("h", [X, lam], [ca.hessian(ca.dot(lam, y), X)[0]])
    Jfd = _fd(lambda z: m.eig_rows(z)[0], x)
    rng = np.random.default_rng(0)
    u, l = rng.normal(size=len(x)), rng.normal(size=n)
    assert _close(np.array(jac(x)), Jfd)
    assert _close(np.array(fwd(x, u)).ravel(), Jfd @ u)
    assert _close(np.array(rev(x, l)).ravel(), l @ Jfd)
    Hfd = np.einsum("i,ikl->kl", l, _fd(lambda z: m.eig_rows(z)[1], x, 1e-5))
    assert _close(np.array(hess(x, l)), Hfd, rel=1e-4)


def test_tracked_rows_follow_eigenvalues_across_a_crossing():
    """Two real parts that cross: sorted rows would kink, tracked rows stay smooth."""
    p = problem_from_config(str(CONFIGS / "experimental.yaml"))
    free, G0, _ = nlp.free_gains(p)
    m = NLPModel(p, free, G0)
    x = TABLE_7_6[free]
    m.commit(x)
    v0, J0 = m.eig_rows(x)
    d = J0[0] / np.linalg.norm(J0[0])
    # a small step: rows move by J d h to first order, whatever their real-part order
    h = 1e-4
    v1 = m.eig_rows(x + h * d)[0]
    assert np.max(np.abs(v1 - (v0 + h * J0 @ d))) < 1e-5


# --------------------------------------------------------------------------- statuses
def test_status_mapping_is_honest():
    assert nlp._hint("Solve_Succeeded", True) == "optimal"
    assert nlp._hint("Solve_Succeeded", False) == "not_converged"
    # IPOPT's acceptable-level test is its KKT test at acceptable_tol: a hint; make_result
    # certifies it (or not) with the independent KKT test
    assert nlp._hint("Solved_To_Acceptable_Level", True) == "optimal"
    assert nlp._hint("Infeasible_Problem_Detected", False) == "infeasible"
    assert nlp._hint("Restoration_Failed", False) == "infeasible"
    assert nlp._hint("Maximum_Iterations_Exceeded", False) == "not_converged"
    assert nlp._hint("Maximum_Iterations_Exceeded", True) == "feasible"
    assert nlp._hint("error: callback raised", False) == "failed"


def test_infeasible_problem_is_infeasible_with_exit_code_1(tmp_path):
    out = tmp_path / "r.json"
    rc = main(["design", str(CONFIGS / "infeasible.yaml"), "--starts", "0", "--json", str(out), "--quiet"])
    d = json.loads(out.read_text())
    assert rc == 1
    assert d["status"] == "infeasible"
    assert d["max_real"] > -200.0
    assert d["extra"]["best_max_real"] > -200.0
    evd = d["extra"]["infeasibility_evidence"]
    assert evd["starts"] >= 10 and evd["best_max_real"] == d["extra"]["best_max_real"]
    # the single solve gathers its own evidence too
    rc = main(["design", str(CONFIGS / "infeasible.yaml"), "--single", "--json", str(out), "--quiet"])
    d = json.loads(out.read_text())
    assert rc == 1 and d["status"] == "infeasible"
    assert d["extra"]["infeasibility_evidence"]["starts"] >= 10


# --------------------------------------------------------------------------- solutions
def test_ipopt_agrees_with_reference_on_a_unique_solution(tmp_path):
    """Position feedback only, min |G_sys| + |G_th| s.t. Re lambda <= -0.08: only the product
    G_sys G_th moves the slow pole, so the unique optimum has G_sys = G_th = sqrt(product)."""
    cfg = _cfg(tmp_path, "plant: example\ncontroller: {structure: position}\n"
                         "constraints: {max_real: -0.08}\nobjective: gain_norm\n")
    p = problem_from_config(cfg)
    r = solve(p, "ipopt")
    assert r.status == "optimal"
    assert r.gains["G_sys"] == pytest.approx(r.gains["G_th"], rel=1e-5)
    ref = pytest.importorskip("beamnlp.design.reference")
    rr = ref.solve(p)
    assert rr.success
    assert r.gain_norm <= rr.gain_norm + 1e-6
    assert r.gain_norm == pytest.approx(rr.gain_norm, rel=0.03)
    assert r.gains["G_sys"] * r.gains["G_th"] == pytest.approx(rr.gains["G_sys"] * rr.gains["G_th"], rel=0.03)


@pytest.mark.parametrize("cfg", [str(CONFIGS / "experimental.yaml"), str(CONFIGS / "example.yaml")])
def test_thesis_cases_feasible_and_no_worse_than_reference(cfg):
    # the default design (``beamnlp design``: the multistart) against the reference iterator
    # alone. The single IPOPT run from the small start is no fixture: a 1e-13 relative change
    # of that start moved its PI from 27.41 to 127.9 (experimental) and 40.57 to 1099 (example)
    from beamnlp.design.multistart import multistart
    p = problem_from_config(cfg)
    r = multistart(p)
    G = p.loop.gains_vector(r.gains)
    ok, mr, _, pi, _ = evaluate(p, G)
    assert r.success and ok and mr <= -2.5 + 1e-6
    assert pi == pytest.approx(r.pi)
    ref = pytest.importorskip("beamnlp.design.reference")
    # the iterator does not take the pot-noise budget (configs/example.yaml): its run is the
    # chain's, without it (the iterator's answer meets the budget, which is set just above it)
    from dataclasses import replace
    rr = ref.solve(replace(p, max_pot_noise_gain=None, peak_command=None))
    print(f"{cfg}: default design PI {r.pi:.4g} ({r.status}, {r.solver}), reference PI {rr.pi:.4g} ({rr.status})")
    # IPOPT made the answer (not the reference's own answer passed through) and it is lower
    assert r.solver == "ipopt" and r.pi < rr.pi


def test_fixed_bounds_stiffness_and_multimodel_are_respected(tmp_path):
    cfg = _cfg(tmp_path, """
plant: experimental
plants: [{preset: experimental, hub_damping: 1.5}]
controller: {structure: full}
constraints: {max_real: -1.0, min_stiffness: 3.0}
objective: gain_norm
gains:
  fixed: {G_ST1: 0.0}
  bounds: {G_th: [0.5, 3.0]}
""")
    p = problem_from_config(cfg)
    r = solve(p, "ipopt")
    assert r.success
    assert r.gains["G_ST1"] == 0.0
    assert 0.5 - 1e-8 <= r.gains["G_th"] <= 3.0 + 1e-8
    G = p.loop.gains_vector(r.gains)
    assert p.loop.position_stiffness(G) >= 3.0 - 1e-6
    for lp in p.loops:                       # every plant meets the eigenvalue bound
        assert np.max(np.linalg.eigvals(lp.A(G)).real) <= -1.0 + 1e-6


def test_multistart_is_deterministic():
    p = problem_from_config(str(CONFIGS / "experimental.yaml"))
    a = nlp.random_starts(p, 3, seed=7)
    b = nlp.random_starts(p, 3, seed=7)
    c = nlp.random_starts(p, 3, seed=8)
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    assert not np.array_equal(a[0], c[0])


def test_every_callback_of_the_nlp_matches_fd_through_casadi():
    """The NLP's numpy rows (eigenvalue rows, window, shares, lowest pair, noise, log PI,
    penalty; one Callback per NLP): CasADi's Jacobian against central differences of the
    callback's own values, and its exact Hessian (the compiled kernels' second and third
    eigenvalue derivatives and share Hessians) against central differences of that Jacobian."""
    p = problem_from_config(str(CONFIGS / "experimental.yaml"))
    p.estimator_window = (-60.0, -30.0)
    noisy = replace(p, max_noise_gain=1e6)
    builders = [nlp._Builder(noisy, "sensitivity", "eig", {}, nlp.NOISE_BANDWIDTH_RAD_S, 1e-3),
                nlp._Builder(p, "sensitivity", "eig", {}, nlp.NOISE_BANDWIDTH_RAD_S, 1e-3),
                nlp._Builder(p, "penalty", "eig", {}, nlp.NOISE_BANDWIDTH_RAD_S, 1e-3, hessian="exact")]
    names, hessians = set(), 0
    for b in builders:
        x = TABLE_7_6[b.free]
        b.model.commit(x)
        cbs = [cb for cb in b.keep if isinstance(cb, NumpyCallback)]
        assert len(cbs) == 1                       # every family in one callback
        names.update(b.row_families)
        for cb in cbs:
            X = ca.MX.sym("x", cb.nx)
            y = cb(X)
            J = np.array(ca.Function("j", [X], [ca.jacobian(y, X)])(x))
            val = lambda z: np.array(cb(z)).ravel()
            assert _close(J, _fd(val, x), rel=1e-5, abs_=1e-6), cb.name()
            if cb.hessfun is not None:
                hessians += 1
                lam = ca.MX.sym("l", cb.ny)
                w = np.linspace(0.5, 1.5, cb.ny)
                H = np.array(ca.Function("h", [X, lam], [ca.hessian(ca.dot(lam, y), X)[0]])(x, w))
                jac = lambda z: w @ np.array(ca.Function("j", [X], [ca.jacobian(y, X)])(z))
                Hfd = _fd(jac, x, 1e-5)
                assert _close(H, Hfd, rel=1e-4, abs_=1e-5), cb.name()
    assert {"eig_rows", "window", "share", "imag_low", "noise", "log_pi", "penalty"} <= names
    assert hessians == 2 and builders[0].hessian == "limited-memory"


def test_noise_gain_bound_is_met(tmp_path):
    """Unbounded, the min-PI design has a strain-noise H2 gain near 870; bounded at 200 it
    stays feasible and meets the bound on the independent noise computation."""
    cfg = _cfg(tmp_path, "plant: experimental\ncontroller: {structure: full}\n"
                         "constraints: {max_real: -2.5, max_noise_gain: 200.0}\n"
                         "objective: sensitivity\nsolver_options: {max_iter: 120}\n")
    p = problem_from_config(cfg)
    r = solve(p, "ipopt")
    assert r.success
    assert noise_gain(p.loop, p.loop.gains_vector(r.gains)) <= 200.0 * (1 + 1e-6)


def test_same_config_and_seed_give_the_same_design():
    p = problem_from_config(str(CONFIGS / "experimental.yaml"))
    p.multistart, p.seed = 1, 3
    p.solver_options = {"max_iter": 60}
    a, b = nlp.solve(p), nlp.solve(p)
    assert a.gains == b.gains and a.pi == b.pi and a.status == b.status


def test_unknown_ipopt_option_is_bad_input(tmp_path, capsys):
    cfg = _cfg(tmp_path, "plant: experimental\nsolver_options: {max_itr: 5}\n")
    assert main(["design", str(cfg), "--quiet"]) == 2
    assert "solver_options" in capsys.readouterr().err


def test_default_strategy_gauss_newton_then_exact_polish_certifies(exp_problem):
    r = nlp.solve(exp_problem)
    assert r.status == "optimal"
    names = [name for name, _ in r.extra["phases"]]
    assert names[1].startswith("Gauss-Newton PI Hessian")
    assert any(n.startswith("exact-Hessian polish: Solve_Succeeded") for n in names)
    assert r.pi <= 127.4            # the reference iterator's PI on this problem


def test_fallback_runs_only_when_the_exact_hessian_run_is_not_certified(exp_problem):
    # the rule, whichever way the exact-Hessian run from the default start goes (phase 1 runs
    # first here, so the exact run is the second phase): a fallback phase exactly when the
    # exact run did not end Solve_Succeeded
    r = nlp.solve(exp_problem, strategy="exact-first")
    assert r.status in ("optimal", "feasible")
    names = [name for name, _ in r.extra["phases"]]
    assert any("fallback" in n for n in names) == (names[1] != "Solve_Succeeded"), names
    # an iteration cap the exact run cannot certify within: the Gauss-Newton fallback and the
    # polish run, and the result is never worse than the exact run alone
    capped = nlp.solve(exp_problem, max_iter=20, strategy="exact-first")
    alone = nlp.solve(exp_problem, max_iter=20, fallback=False, strategy="exact-first")
    names = [name for name, _ in capped.extra["phases"]]
    assert any(n.startswith("fallback, Gauss-Newton") for n in names)
    assert not any("fallback" in n for n in [name for name, _ in alone.extra["phases"]])
    assert capped.status in ("optimal", "feasible") and alone.status in ("optimal", "feasible")
    assert capped.pi <= alone.pi * (1 + 1e-9)
    assert capped.iterations > alone.iterations


@pytest.mark.parametrize("opt,key", [("strategy: newton-first", "strategy"),
                                     ("pi_hessian: newton", "pi_hessian"),
                                     ("gauss_newton_max_iter: abc", "gauss_newton_max_iter"),
                                     ("gauss_newton_max_iter: 0", "gauss_newton_max_iter"),
                                     ("stall_iterations: 0", "stall_iterations"),
                                     ("stall_iterations: 2.5", "stall_iterations"),
                                     ("stall_tol: -1", "stall_tol"),
                                     ("stall_valid_iterations: 0", "stall_valid_iterations"),
                                     ("bound_push: -1", "bound_push"),
                                     ("bound_frac: 0.7", "bound_frac"),
                                     ("order_continuation: sometimes", "order_continuation"),
                                     ("order_continuation: [0]", "order_continuation"),
                                     ("order_continuation: []", "order_continuation"),
                                     # the thesis plant has 3 modes: no coarser model of 3
                                     ("order_continuation: [3]", "order_continuation"),
                                     # set by the design for its own runs, never by a config
                                     ("order_warm_start: true", "order_warm_start")])
def test_bad_strategy_options_are_bad_input(tmp_path, capsys, opt, key):
    cfg = _cfg(tmp_path, f"plant: experimental\nsolver_options: {{{opt}}}\n")
    before = cfg.read_bytes()
    assert main(["design", str(cfg), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert f"solver_options.{key}" in err and "Traceback" not in err
    assert cfg.read_bytes() == before


def test_pick_lowest_objective_certified_breaks_ties_nan_ignored():
    nan = float("nan")
    ok = "Solve_Succeeded"
    runs = [{"f": nan, "hint": "feasible", "ret": "x"}, {"f": 2.0, "hint": "optimal", "ret": ok},
            {"f": 1.0, "hint": "feasible", "ret": "x"}]
    assert nlp._pick(runs)["f"] == 1.0
    tie = [{"f": 1.0, "hint": "feasible", "ret": "x"}, {"f": 1.0 + 1e-9, "hint": "optimal", "ret": ok}]
    assert nlp._pick(tie)["hint"] == "optimal"
    assert nlp._pick([{"f": nan, "hint": "feasible", "ret": "x"}])["hint"] == "feasible"


class _StubBuilder:
    """A builder whose runs return given (f, ret) results, for the strategy logic alone."""

    def __init__(self, objective, results):
        self.objective, self.results, self.calls = objective, list(results), []
        self.hessian = "exact"
        self.model = type("M", (), {"pi_hessian": "exact"})()

    def run(self, G):
        self.calls.append(np.asarray(G, dtype=float).copy())
        f, ret = self.results.pop(0)
        return {"x": np.zeros(2), "G": np.full(2, f), "f": f, "ret": ret, "iterations": 1, "time": 0.0,
                "violation": 0.0, "nfev": 1, "best_iterate": None}


def test_strategy_runs_the_exact_run_when_the_certified_polish_is_worse(monkeypatch):
    # Gauss-Newton: uncertified f = 2; polish: certified but worse, f = 3; the exact run from
    # the start must then run too and wins with a certified f = 1
    def fake_assess(problem, builder, r):
        r["feasible"] = True
        r["hint"] = "optimal" if r["ret"] == "Solve_Succeeded" else "feasible"
        return r
    monkeypatch.setattr(nlp, "_assess", fake_assess)
    monkeypatch.setattr(nlp, "_max_real", lambda problem, G: -10.0)     # no phase-1 push
    problem = type("P", (), {"max_real": -2.5})()
    main_b = _StubBuilder("sensitivity", [(3.0, "Solve_Succeeded"), (1.0, "Solve_Succeeded")])
    alt_b = _StubBuilder("sensitivity", [(2.0, "Solved_To_Acceptable_Level")])
    best, tries = nlp._strategy_runs(problem, main_b, None, np.zeros(2), "gauss-newton-first", True,
                                     lambda: alt_b)
    assert [t["f"] for t in tries] == [2.0, 3.0, 1.0]
    assert best["f"] == 1.0 and best["hint"] == "optimal"
    # when the polish is certified and best, the exact run is skipped
    main_b = _StubBuilder("sensitivity", [(1.5, "Solve_Succeeded")])
    alt_b = _StubBuilder("sensitivity", [(2.0, "Solved_To_Acceptable_Level")])
    best, tries = nlp._strategy_runs(problem, main_b, None, np.zeros(2), "gauss-newton-first", True,
                                     lambda: alt_b)
    assert [t["f"] for t in tries] == [2.0, 1.5] and best["f"] == 1.5


def test_lyapunov_symbolic_matrix_matches_the_closed_loop_with_lowpass_and_integral():
    from beamnlp.loop.closedloop import ClosedLoop, Structure
    from beamnlp.plant.model import preset
    lp = ClosedLoop(preset("experimental"), Structure(("Thm", "ST1"), ("Thm",), 10.0, True, ("ST1",)))
    G = np.random.default_rng(4).uniform(0.5, 2.0, lp.n_gains)
    A = np.array(nlp._Builder._A_symbolic(lp, [ca.DM(g) for g in G]))
    assert np.allclose(A, lp.A(G), rtol=1e-12, atol=1e-12)


def test_lowest_pair_imag_row_derivatives_match_finite_differences():
    """The min_imag_lowest row of the NLP: exact first and second derivatives against central
    differences, and the row is in the NLP with the configured bound."""
    from beamnlp.design.nlp import _Builder, free_gains
    from beamnlp.design.nlp_model import NLPModel
    from beamnlp.design.problem import problem_from_config
    p = problem_from_config("configs/thesis/experimental_sensitivity.yaml")
    free, G0, _ = free_gains(p)
    m = NLPModel(p, free, G0)
    m.reset_tracking()
    x = G0[free] * (1 + 0.3 * np.random.default_rng(1).standard_normal(len(free)))
    v, J = m.imag_rows(x)
    H = m.imag_hess(x)[0]
    Jfd, Hfd = [], []
    for k in range(len(x)):
        e = np.zeros_like(x)
        e[k] = 1e-6 * max(1.0, abs(x[k]))
        Jfd.append((m.imag_rows(x + e)[0] - m.imag_rows(x - e)[0])[0] / (2 * e[k]))
        Hfd.append((m.imag_rows(x + e)[1] - m.imag_rows(x - e)[1])[0] / (2 * e[k]))
    assert v[0] > 0
    assert np.max(np.abs(J[0] - Jfd)) <= 1e-5 * np.max(np.abs(J))
    assert np.max(np.abs(H - np.array(Hfd))) <= 1e-4 * np.max(np.abs(H))
    b = _Builder(p, "sensitivity", "eig", {}, 40.0, 1e-3)
    assert p.min_imag_lowest in list(b.lbg)


def test_estimator_share_row_gradient_matches_finite_differences():
    """The share rows (docs/formats.md § 2 window rule: > 1/2 of the participation in the estimator states):
    gradients from eigenvector derivatives against central differences."""
    from beamnlp.design.nlp import free_gains
    from beamnlp.design.nlp_model import NLPModel
    from beamnlp.design.problem import problem_from_config
    p = problem_from_config("configs/thesis/example_sensitivity.yaml")
    free, G0, _ = free_gains(p)
    m = NLPModel(p, free, G0)
    m.reset_tracking()
    x = G0[free] * (1 + 0.3 * np.random.default_rng(1).standard_normal(len(free)))
    v, J = m.share_rows(x)
    Jfd = []
    for k in range(len(x)):
        e = np.zeros_like(x)
        e[k] = 1e-6 * max(1.0, abs(x[k]))
        Jfd.append((m.share_rows(x + e)[0] - m.share_rows(x - e)[0]) / (2 * e[k]))
    assert np.all((v > 0) & (v <= 1))
    assert np.max(np.abs(J - np.array(Jfd).T)) <= 1e-5 * np.max(np.abs(J))


def test_ipopt_on_the_thesis_set_rechecks_and_is_not_called_optimal_on_a_subwindow_edge():
    """IPOPT with the whole set (window, share rule, floor) on the example min-gain-norm problem.

    IPOPT says Solve_Succeeded, but two estimator poles sit on the edges of the sub-windows its
    formulation splits the window into (-41.67, -48.33): a KKT point of the formulation, not of
    the problem, so the status is ``feasible`` and the JSON says why."""
    from beamnlp.design.kkt import kkt_check
    from beamnlp.design.problem import evaluate, problem_from_config
    from beamnlp.design.solvers import solve
    p = problem_from_config("configs/thesis/example_gain_norm.yaml", "ipopt")
    r = solve(p)
    assert r.extra["ipopt_status"] == "Solve_Succeeded"
    assert r.status == "feasible" and "no KKT certificate" in r.message, r.message
    assert r.extra["kkt"]["certified"] is False and r.extra["kkt"]["certified_split_window"] is True
    G0 = p.loop.gains_vector(r.gains)
    assert kkt_check(p, G0, 100.0, split_window=True).residual < 1e-6
    G = p.loop.gains_vector(r.gains)
    ok, mr, ev, pi, det = evaluate(p, G)
    assert ok and mr <= -2.5 + 1e-6
    assert det["lowest_pair_imag"] >= p.min_imag_lowest - 1e-6
    assert min(det["estimator_shares"]) > 0.5
    assert all(-55 - 1e-6 <= e <= -35 + 1e-6 for e in det["estimator_eigs"])


def test_value_only_rows_equal_the_rows_values_bit_for_bit():
    """Trial points of IPOPT's line search get the window, share and floor values and the PI
    without any eigenvector derivative (``window_values``, ``share_values``, ``imag_value``,
    ``pi_value``): the same numbers as the rows' values and the PI of ``pi`` (the compiled
    gradient path), whichever is asked first at a point."""
    from beamnlp.design.nlp import free_gains
    from beamnlp.design.nlp_model import NLPModel
    from beamnlp.design.problem import problem_from_config
    p = problem_from_config("configs/thesis/experimental_sensitivity.yaml")
    free, G0, _ = free_gains(p)
    rng = np.random.default_rng(3)
    for first in ("values", "rows"):
        m = NLPModel(p, free, G0)
        m.reset_tracking()
        for _ in range(3):
            x = G0[free] * (1 + 0.3 * rng.standard_normal(len(free)))
            if first == "values":
                vals = (m.window_values(x), m.share_values(x), m.imag_value(x), m.pi_value(x))
                assert "share" not in m._cache and ("At_free", 0) not in m._cache   # no derivatives made
                rows = (m.window_rows(x)[0], m.share_rows(x)[0], m.imag_rows(x)[0], m.pi(x)[0])
            else:
                rows = (m.window_rows(x)[0], m.share_rows(x)[0], m.imag_rows(x)[0], m.pi(x)[0])
                vals = (m.window_values(x), m.share_values(x), m.imag_value(x), m.pi_value(x))
            for a, b in zip(vals, rows):
                assert np.array_equal(a, b)
            m.commit(x)


def test_resplit_window_moves_inner_edges_to_the_midpoints_between_estimator_poles():
    """A pole on an inner sub-window edge (a restriction of the formulation, not of the problem)
    gets new sub-windows with the inner edges midway between neighbouring poles; a point with
    every pole strictly inside its sub-window (or only on the outer window) gets none."""
    from beamnlp.design.nlp import resplit_window
    from beamnlp.design.nlp_model import NLPModel
    from beamnlp.design.problem import estimator_window_eigs
    from beamnlp.spectral.eigen import eigen
    p = problem_from_config("configs/example.yaml")
    # the example's design before the re-split: poles -35 (outer edge), -48.333 (inner edge), -54.59
    G = p.loop.gains_vector({"G_sys": 1.0, "G_th": 64.2115, "G_ST1": 15.0451, "G_ST2": 5.46706,
                             "G_ST3": -16.112, "G_thdot": 26.4774, "G_ST2dot": -47.8843,
                             "G_ST3dot": -65.5358, "G_est_th": 4.91165, "G_est_ST2": 4.29573,
                             "G_est_ST3": 4.71175})
    r = sorted(estimator_window_eigs(p.loop, eigen(p.loop.A(G))), reverse=True)
    equal = NLPModel.window_bounds(p.estimator_window, 3)
    # move the inner edge onto the middle pole, as IPOPT leaves it
    cur = ([equal[0][0], r[1], equal[0][2]], [equal[1][0], equal[1][1], r[1]])
    new = resplit_window(p, G, cur)
    assert new is not None
    lows, highs = new
    assert highs[0] == cur[1][0] and lows[-1] == cur[0][-1]            # the outer window is kept
    assert lows[0] == highs[1] == pytest.approx(0.5 * (r[0] + r[1]))
    assert lows[1] == highs[2] == pytest.approx(0.5 * (r[1] + r[2]))
    for k in range(3):
        assert lows[k] <= r[k] <= highs[k]
    # every pole inside its sub-window: nothing to re-split
    assert resplit_window(p, G, new) is None


def test_stall_stop_counts_feasible_iterates_only():
    """nlp_callbacks.StallStop: ``window`` feasible iterates in a row without a relative
    improvement of the best feasible objective stop the run; infeasible ones neither count nor
    reset the count."""
    from beamnlp.design.nlp_callbacks import StallStop
    cb = StallStop("t", 1, 1, 3, 1e-4, lambda g: bool(g[0] <= 1e-6))      # feasible: g <= 0
    cb.reset()

    def step(f, g):
        return int(np.asarray(cb.eval([np.zeros(1), np.array([f]), np.array([g]), np.zeros(1),
                                       np.zeros(1), np.zeros(0)])[0]))
    assert step(5.0, 1.0) == 0                 # infeasible: no best yet, nothing counts
    assert [step(4.0, -1.0), step(4.0, -1.0), step(3.99999, -1.0)] == [0, 0, 0]   # 1e-5 relative: flat
    assert step(9.0, 2.0) == 0                 # infeasible in between: not counted
    assert step(4.0, -1.0) == 1                # the third flat feasible iterate stops it
    assert cb.stopped_at == 6
    cb.reset()                                 # a new run starts afresh
    assert [step(4.0, -1.0), step(3.0, -1.0), step(2.0, -1.0), step(2.0, -1.0), step(2.0, -1.0)] == [0] * 5
    assert step(2.0, -1.0) == 1


def test_stall_stop_valid_rule_counts_every_iterate_against_the_best_valid_one():
    """The second rule of nlp_callbacks.StallStop: ``valid_window`` iterates in a row, feasible
    or not, without lowering the best objective of the valid iterates (feasible and ``is_valid``)
    stop the run; a feasible iterate that the recheck's rule rejects does not reset the count."""
    from beamnlp.design.nlp_callbacks import StallStop
    # feasible: g <= 0; valid: also x >= 0 (x stands in for the recheck's estimator rule)
    cb = StallStop("t", 1, 1, None, 1e-4, lambda g: bool(g[0] <= 1e-6), 3, lambda x: bool(x[0] >= 0))
    cb.reset()

    def step(f, g, x=1.0):
        return int(np.asarray(cb.eval([np.array([x]), np.array([f]), np.array([g]), np.zeros(1),
                                       np.zeros(1), np.zeros(0)])[0]))
    assert step(5.0, -1.0) == 0                # valid: the first best
    assert step(1.0, -1.0, x=-1.0) == 0        # feasible, lower, but not valid: counts 1
    assert step(0.5, 2.0) == 0                 # infeasible: counts 2
    assert step(4.0, -1.0) == 0                # valid and lower: the count starts again
    assert [step(9.0, 2.0), step(3.0, -1.0, x=-1.0)] == [0, 0]
    assert step(4.0, -1.0) == 1                # the third iterate without a valid improvement
    assert cb.stopped_at == 7 and "3 iterates" in cb.describe()
    cb.reset()
    assert [step(9.0, 2.0), step(9.0, 2.0)] == [0, 0]
    assert step(9.0, 2.0) == 1                 # never valid: given up after the window too
    # both rules off (both windows None): never stops a run
    cb = StallStop("t", 1, 1, None, 1e-4, lambda g: True)
    cb.reset()
    assert all(step(1.0, -1.0) == 0 for _ in range(20))


def test_spectrum_at_leaves_the_current_point_alone():
    """NLPModel.spectrum_at (the stall stop's estimator rule): the spectrum at another point,
    without evicting or changing the current point's cache or counting an evaluation; at the
    current point the cached spectrum itself."""
    p = problem_from_config(str(CONFIGS / "experimental.yaml"))
    free, G0, _ = nlp.free_gains(p)
    m = NLPModel(p, free, G0)
    x = TABLE_7_6[free]
    m.eig_rows(x)
    key, cache, evals = m._key, m._cache, m.evals
    entries = {k: id(v) for k, v in cache.items()}
    y = x * 1.01
    other = m.spectrum_at(y)
    assert m._key == key and m._cache is cache and m.evals == evals
    assert {k: id(v) for k, v in m._cache.items()} == entries
    assert np.allclose(np.sort_complex(other.values), np.sort_complex(np.linalg.eigvals(p.loop.A(m.embed(y)))))
    assert not np.allclose(np.sort_complex(other.values), np.sort_complex(cache["spec"][0].values))
    assert m.spectrum_at(x) is m._cache["spec"][0]


def test_random_start_that_never_meets_the_recheck_is_given_up_sooner():
    """The example preset's first seed-0 random start (the longest task of its default design):
    184 iterations after phase 1 and only 7 NLP-feasible iterates, none meeting the recheck's
    estimator rule until the very end. With the second stall rule (a multistart's random
    starts) it ends sooner, and what it gives up is a poor point: the full run ends uncertified,
    no better than the chain's certified 42.684 (docs/nlp.md)."""
    from beamnlp.design import multistart as ms
    p = problem_from_config(str(CONFIGS / "example.yaml"))
    G = ms.default_starts(p, 1, 0)[1].G
    opts = {**ms.RANDOM_START_IPOPT, **ms.capped_options(p, "ipopt")}
    full = ms.solve_from(p, G, "ipopt", {**opts, "stall_valid_iterations": None})
    cut = ms.solve_from(p, G, "ipopt", {**opts, "stall_valid_iterations": ms.RANDOM_START_STALL_VALID})
    assert "valid iterates" in cut.extra["ipopt_status"]
    assert cut.iterations < full.iterations
    # what the cut gives up: the full run ends uncertified too (at its iteration cap, PI 183.5
    # since the compiled kernels, 2050.9 before: the path of such a run is chaotic), and no
    # better than the chain's certified 42.684
    assert full.status != "optimal" and not (full.success and full.pi < 42.684)
    assert cut.status != "optimal"


def test_stall_stop_ends_a_run_at_its_best_feasible_point():
    """The stall stop through IPOPT (its rule alone: the StallStop tests above): a run of the
    experimental preset that makes ``window`` feasible iterates in a row without improving is
    stopped there (User_Requested_Stop), uncertified, at the best feasible point of the iterates
    it made. Which seeded start has such a stretch depends on the path, which rounding changes
    (a crawl into MULTISTART_STALL_ITER = 50 moved from the default start to a random one and
    then away with the compiled kernels), so the window is short and the test takes the first
    start, in a fixed order, that the rule stops. Both runs take the same path up to the stop,
    so the full run's answer is at least as good."""
    from beamnlp.design import multistart as ms
    p = problem_from_config(str(CONFIGS / "experimental.yaml"))
    opts = {**ms.RANDOM_START_IPOPT, "max_iter": 500}
    for G in [ms.default_starts(p, 1, 0)[1].G] + nlp.random_starts(p, 6, 11):
        cut = ms.solve_from(p, G, "ipopt", {**opts, "stall_iterations": 20})
        if "User_Requested_Stop" in cut.extra["ipopt_status"]:
            break
    else:
        pytest.fail("no start of the list was stopped by the stall rule")
    assert "20 feasible iterates" in cut.extra["ipopt_status"]
    full = ms.solve_from(p, G, "ipopt", opts)
    assert cut.status == "feasible" and full.success
    assert cut.iterations < full.iterations
    assert full.pi <= cut.pi * (1 + 1e-9)


def test_a_run_that_starts_where_the_last_ended_sets_its_tracking_anew():
    """``reset_tracking`` (the start of every run) also clears the current point's cache: a
    run starting at the previous run's final x (the re-split window runs do) must commit its
    tracking reference and report its first iterate, which a cached Jacobian would skip."""
    p = problem_from_config(str(CONFIGS / "experimental.yaml"))
    b, _ = nlp._builders(p, nlp.IpoptOptions())
    m = b.model
    cb = [c for c in b.keep if isinstance(c, NumpyCallback)][0]
    x = TABLE_7_6[b.free]
    seen = []
    m.on_iterate = seen.append
    for _ in range(2):
        m.reset_tracking()
        assert m._ref == {}
        cb.fun(x)
        cb.jacfun(x)
        assert m._ref                                   # committed at this run's first point
    assert len(seen) == 2
