"""design/multistart.py and ``beamnlp design``'s default multistart (a reduced version of
benchmarks/bench_best_known.py)."""
import json
from pathlib import Path

import numpy as np
import pytest

from beamnlp.cli import main
from beamnlp.design.multistart import Start, multistart, run_starts
from beamnlp.design.nlp import random_starts
from beamnlp.design.problem import STATUSES, problem_from_config

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
CFG = CONFIGS / "thesis" / "experimental_sensitivity.yaml"      # the reference iterator: fast


def test_default_multistart_is_within_2_percent_of_the_best_of_other_starts():
    p = problem_from_config(CFG)
    d = multistart(p, count=2, restarts=1, executor=1)
    assert d.success
    rec = d.extra["multistart"]
    assert rec["n_starts"] == len(rec["starts"]) == 4          # default, 2 random, 1 restart
    # the winner is the best successful start of its own record
    ok = [s["pi"] for s in rec["starts"] if s["status"] in ("optimal", "feasible")]
    assert d.pi == min(ok)
    # other starts (another seed), of two solvers: the default is within 2 % of the best
    others = [Start("random", G, f"other {k}") for k, G in enumerate(random_starts(p, 2, 12345))]
    best = d.pi
    for solver in ("reference", "scipy"):
        for r in run_starts(p, others, solver=solver, executor=1):
            if r.success and np.isfinite(r.pi):
                best = min(best, r.pi)
    assert d.pi <= 1.02 * best, (d.pi, best)
    # recheck the winner independently
    G = p.loop.gains_vector(d.gains)
    assert np.max(np.linalg.eigvals(p.loop.A(G)).real) <= p.max_real + 1e-6


def test_design_json_records_starts_certified_and_spread(tmp_path):
    out = tmp_path / "d.json"
    rc = main(["design", str(CFG), "--starts", "1", "--workers", "1", "--json", str(out), "--quiet"])
    d = json.loads(out.read_text())
    assert rc == (0 if d["status"] in ("optimal", "feasible") else 1)
    assert d["status"] in STATUSES
    ms = d["extra"]["multistart"]
    assert ms["n_starts"] == len(ms["starts"]) >= 2
    assert ms["optimal"] == sum(s["status"] == "optimal" for s in ms["starts"])
    sp = ms["spread"]
    pis = [s["pi"] for s in ms["starts"] if s["status"] in ("optimal", "feasible")]
    assert sp["successes"] == len(pis)
    assert sp["pi_min"] == min(pis) and sp["pi_max"] == max(pis) and sp["pi_min"] <= sp["pi_median"] <= sp["pi_max"]
    assert d["pi"] == sp["pi_min"]
    assert {"kind", "status", "pi", "wall_time_s", "message"} <= set(ms["starts"][0])
    assert all(isinstance(s["message"], str) and s["message"] for s in ms["starts"])   # how each run ended


def test_reference_chain_falls_back_to_the_solver_when_the_iterator_finds_nothing(monkeypatch):
    import beamnlp.design.multistart as ms
    p = problem_from_config(CONFIGS / "experimental.yaml")
    calls = []
    real = ms.solve_from

    def fake(problem, G, solver=None, options=None):
        calls.append(solver)
        if solver == "reference":            # the iterator fails from this start
            r = real(problem, G, "reference", {"max_iter": 1})
            return r if not r.success else ms.replace(r, status="not_converged", success=False)
        return real(problem, G, solver, {**(options or {}), "max_iter": 5})
    monkeypatch.setattr(ms, "solve_from", fake)
    r = ms.reference_chain(p, p.start_vector(), "ipopt")
    assert calls == ["reference", "ipopt"]               # the solver ran from the start itself
    assert r.solver == "ipopt" and "ran from the start itself" in r.extra["chain"]["note"]


def test_infeasibility_evidence_stops_once_the_bound_is_reached():
    from beamnlp.design import nlp
    p = problem_from_config(CONFIGS / "experimental.yaml")
    starts = random_starts(p, 4, 5)
    evd = nlp.infeasibility_evidence(p, starts)
    # the bound is reachable on this problem: the evidence says so instead of claiming infeasible
    assert evd["stopped_at_bound"] and evd["best_max_real"] <= p.max_real
    G = p.loop.gains_vector(evd["gains"])
    assert np.max(np.linalg.eigvals(p.loop.A(G)).real) == pytest.approx(evd["best_max_real"], abs=1e-9)


def test_reference_chain_leaves_a_peak_command_to_the_solver(monkeypatch):
    """The iterator does not handle ``peak_command``: the chain runs it without the command,
    rechecks its answer with the command, and IPOPT starts from that answer with the rows."""
    from dataclasses import replace

    import beamnlp.design.multistart as ms
    from beamnlp.config import Ctx
    from beamnlp.design.nlp_peak import parse_peak_command, peak_command_v
    base = problem_from_config(CFG)
    ref = ms.solve_from(base, base.start_vector(), "reference")
    assert ref.success
    G_ref = base.loop.gains_vector(ref.gains)
    pc0 = parse_peak_command({"manoeuvre": "slew", "v_max": 1e6, "horizon_s": 0.3, "step_s": 0.01}, Ctx("t"))
    peak_ref = peak_command_v(base.loop, G_ref, pc0)
    # a command the iterator's answer breaks by 20 %
    p = replace(base, peak_command={**pc0, "v_max": 0.8 * peak_ref})
    assert ms.chain_applies(p, "ipopt")
    seen = []
    real = ms.solve_from

    def spy(problem, G, solver=None, options=None):
        seen.append((solver, problem.peak_command is not None, np.array(G, dtype=float)))
        return real(problem, G, solver, options if solver == "reference" else {**(options or {}), "max_iter": 60})
    monkeypatch.setattr(ms, "solve_from", spy)
    r = ms.reference_chain(p, p.start_vector(), "ipopt")
    assert seen[0][:2] == ("reference", False)            # the iterator ran without the command
    assert all(s == "ipopt" and has for s, has, _ in seen[1:])
    assert np.allclose(seen[1][2], G_ref)                  # IPOPT started from its answer
    cr = r.extra["chain"]["reference"]
    assert cr["meets_peak_command"] is False and cr["peak_command_v"] == pytest.approx(peak_ref, rel=1e-9)
    # whatever won is rechecked with the command: never the iterator's over-limit answer
    if r.success:
        G = p.loop.gains_vector(r.gains)
        assert r.solver == "ipopt"
        assert peak_command_v(p.loop, G, p.peak_command) <= p.peak_command["v_max"] * (1 + 1e-6)
    else:
        assert r.status in STATUSES


def test_the_design_chain_caps_the_iterator_the_sweep_chain_does_not(monkeypatch):
    """The chain of a design's small start runs the reference iterator with its stage two capped
    (CHAIN_REFERENCE_MAX_ITER_PI), a sweep's own start with the full iterator, and a config's own
    ``reference: {max_iter_pi: ...}`` wins over the cap."""
    from dataclasses import replace

    import beamnlp.design.multistart as ms
    p = problem_from_config(CFG)
    seen = []
    real = ms.solve_from

    def spy(problem, G, solver=None, options=None):
        if solver == "reference":
            seen.append(dict(options or {}))
            return real(problem, G, solver, options)
        return real(problem, G, solver, {**(options or {}), "max_iter": 5})
    monkeypatch.setattr(ms, "solve_from", spy)
    capped = ms._start_task((p, p.start_vector(), "ipopt", None, "reference-chain"))
    assert capped.extra["chain"]["reference"]["max_iter_pi"] == ms.CHAIN_REFERENCE_MAX_ITER_PI
    full = ms._start_task((p, p.start_vector(), "ipopt", None, "reference-chain-full"))
    assert "max_iter_pi" not in full.extra["chain"]["reference"]
    own = replace(p, solver_options={"reference": {"max_iter_pi": 7}})
    ms._start_task((own, own.start_vector(), "ipopt", None, "reference-chain"))
    assert seen == [{"max_iter_pi": ms.CHAIN_REFERENCE_MAX_ITER_PI}, {}, {}]


def test_multistart_runs_get_the_cap_and_the_stall_stop_unless_set():
    import beamnlp.design.multistart as ms
    p = problem_from_config(CFG)
    assert ms.capped_options(p, "ipopt") == {"max_iter": ms.MULTISTART_MAX_ITER,
                                             "stall_iterations": ms.MULTISTART_STALL_ITER}
    assert ms.capped_options(p, "ipopt", {"stall_iterations": None, "max_iter": 9}) == \
        {"stall_iterations": None, "max_iter": 9}
    assert ms.capped_options(p, "scipy", {"maxiter": 3}) == {"maxiter": 3}


def test_random_and_neighbour_starts_get_the_valid_stall_rule_unless_set(monkeypatch):
    """multistart._start_task: IPOPT runs from a random start or a sweep neighbour get
    ``stall_valid_iterations`` = RANDOM_START_STALL_VALID (with the exact-first strategy); the
    caller's or the config's own value wins, None included; other kinds and solvers do not get it."""
    from dataclasses import replace

    import beamnlp.design.multistart as ms
    p = problem_from_config(CFG)
    seen = []
    monkeypatch.setattr(ms, "solve_from", lambda problem, G, solver, options=None: seen.append(dict(options or {})))
    G = p.start_vector()
    for kind in ("random", "neighbour"):
        ms._start_task((p, G, "ipopt", {"max_iter": 5}, kind))
        assert seen[-1]["stall_valid_iterations"] == ms.RANDOM_START_STALL_VALID
        assert seen[-1]["strategy"] == "exact-first" and seen[-1]["max_iter"] == 5
    ms._start_task((p, G, "ipopt", {"stall_valid_iterations": None}, "random"))
    assert seen[-1]["stall_valid_iterations"] is None
    own = replace(p, solver_options={**p.solver_options, "stall_valid_iterations": 7})
    ms._start_task((own, G, "ipopt", None, "random"))
    assert "stall_valid_iterations" not in seen[-1]          # the config's 7 applies in the solve
    ms._start_task((p, G, "ipopt", None, "default"))
    ms._start_task((p, G, "scipy", None, "random"))
    assert all("stall_valid_iterations" not in o for o in seen[-2:])


def test_run_starts_submits_chains_last_and_returns_start_order(monkeypatch):
    """A pool hands out tasks in submission order: the chains (usually the shortest tasks) go
    last, and the results still come back in the order of the starts."""
    import beamnlp.executor as ex
    from beamnlp.design.problem import make_result
    p = problem_from_config(CFG)
    Gs = random_starts(p, 3, 3)          # (not the small start: its PI is not finite, a warning)
    starts = [Start("reference-chain", Gs[2], "chain")] + [Start("random", G, f"random {k}") for k, G in enumerate(Gs[:2])]
    submitted = []

    def fake_batch(fn, tasks, **kw):
        submitted.extend(t[4] for t in tasks)
        return [make_result(p, t[1], solver="ipopt", status_hint="feasible", wall=0.0, iterations=0,
                            message=t[4]) for t in tasks]
    monkeypatch.setattr(ex, "run_batch", fake_batch)
    res = run_starts(p, starts, executor=1)
    assert submitted == ["random", "random", "reference-chain"]
    for s, r in zip(starts, res):
        assert r.message.startswith(s.kind)
        assert np.allclose(p.loop.gains_vector(r.gains), s.G)


@pytest.mark.parametrize("workers", ["1", "2"])
def test_an_option_ipopt_does_not_know_is_one_message_not_one_per_start(tmp_path, capsys, workers):
    """An IPOPT option IPOPT rejects fails every start the same way: the design says it once,
    naming the file and key (exit 2), before any start runs; the sweep does the same."""
    from beamnlp.cli import main
    from beamnlp.design.problem import problem_from_config
    from beamnlp.design.sweep import sweep
    from beamnlp.errors import ConfigError

    cfg = tmp_path / "bad.yaml"
    cfg.write_text("format: beamnlp-design/1\nplant: experimental\ncontroller: {structure: full}\n"
                   "constraints: {max_real: -2.5}\nobjective: sensitivity\nsolver: ipopt\n"
                   "solver_options: {ipopt.no_such_option: 3}\n")
    before = cfg.read_bytes()
    assert main(["design", str(cfg), "--quiet", "--workers", workers]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith(f"beamnlp design: {cfg}, key 'solver_options.ipopt.no_such_option': IPOPT rejected")
    assert cfg.read_bytes() == before
    with pytest.raises(ConfigError, match="no_such_option"):
        sweep(problem_from_config(cfg), "max_real", [-1.0, -2.0], executor=int(workers))
