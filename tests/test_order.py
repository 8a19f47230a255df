"""Continuation in model order (design/nlp.py ``order_ladder``, ``_solve_by_order``) and the
plant truncation it rests on (``Plant.truncated``)."""
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from beamnlp.design import nlp
from beamnlp.design.problem import evaluate, make_result, problem_from_config
from beamnlp.errors import ConfigError
from beamnlp.loop.closedloop import ClosedLoop
from beamnlp.plant.model import preset

ROOT = Path(__file__).resolve().parents[1]
FIELDS = ("M", "C", "K", "B", "T", "phi2", "beta_l")


@pytest.mark.parametrize("name", ["experimental", "example"])
def test_truncation_is_the_plant_built_with_fewer_modes(name):
    whole = preset(name, integrals="exact", count=15)
    for c in (1, 3, 6, 10, 14):
        cut, built = whole.truncated(c), preset(name, integrals="exact", count=c)
        assert cut.n_modes == c
        for f in FIELDS:
            np.testing.assert_array_equal(getattr(cut, f), getattr(built, f), err_msg=f"{f}, {c} modes")
        np.testing.assert_allclose(cut.frequencies(), built.frequencies(), rtol=1e-12)
    assert whole.truncated(15) is whole
    for bad in (0, 16):
        with pytest.raises(ValueError, match="cannot truncate"):
            whole.truncated(bad)


def _modes_problem(n, cfg="experimental"):
    base = problem_from_config(ROOT / "configs" / f"{cfg}.yaml")
    return replace(base, loops=[ClosedLoop(preset(base.loop.plant.name, integrals="exact", count=n),
                                           base.loop.structure)])


def test_ladder_rule_and_settings():
    rule = {3: [], 6: [], 7: [3], 10: [3], 12: [3, 10], 20: [3, 10], 33: [3, 10], 34: [3, 10, 33]}
    for n, ladder in rule.items():
        assert nlp.order_ladder(_modes_problem(n)) == ladder, n
    p = _modes_problem(12)
    assert nlp.order_ladder(p, {"order_continuation": False}) == []
    assert nlp.order_ladder(p, {"order_continuation": [6, 3, 6]}) == [3, 6]
    assert nlp.order_ladder(replace(p, solver_options={"order_continuation": [4]})) == [4]
    # the caller's keyword wins over the config
    assert nlp.order_ladder(replace(p, solver_options={"order_continuation": [4]}), {"order_continuation": False}) == []
    with pytest.raises(ConfigError, match="order_continuation"):
        nlp.order_ladder(p, {"order_continuation": [12]})
    for bad in ("sometimes", 1, 0, [], [0]):              # a keyword caller's value, as in a config
        with pytest.raises(ConfigError, match="order_continuation"):
            nlp.order_ladder(p, {"order_continuation": bad})


def test_design_by_continuation_is_the_whole_plants_and_rechecked():
    """10 modes: the 3-mode design, then the whole plant from it. The answer is the whole
    problem's: its eigenvalues and PI recomputed here on the 10-mode loop, independently of the
    solver, agree with the result."""
    p = _modes_problem(10)
    r = nlp.solve(p)
    oc = r.extra["order_continuation"]
    assert oc["ladder"] == [3, 10]
    assert [s["modes"] for s in oc["stages"]] == [3, 10]
    assert oc["stages"][1]["from"] == "the 3-mode answer"
    assert r.status == oc["stages"][-1]["status"] and r.pi == oc["stages"][-1]["pi"]
    assert r.iterations == sum(s["iterations"] for s in oc["stages"])
    G = p.loop.gains_vector(r.gains)
    ev = np.linalg.eigvals(p.loop.A(G))
    assert len(ev) == p.loop.n_states == 25
    assert r.max_real == pytest.approx(ev.real.max(), abs=1e-8)
    ok, mr, _, pi, _ = evaluate(p, G)
    assert ok == r.success and pi == pytest.approx(r.pi, rel=1e-9)
    assert r.success
    # off: no stages (the direct run itself is the benchmark's, docs/nlp.md)
    off = nlp.solve(p, order_continuation=False, max_iter=3)
    assert "order_continuation" not in off.extra


def test_failed_continuation_runs_the_whole_problem_directly(monkeypatch):
    """When the whole problem's run from the coarse answer fails, the design runs again from
    the problem's own start, as without continuation, and says so."""
    p = _modes_problem(7)
    calls = []
    real = nlp._solve

    def fake(q, **opts):
        calls.append((q.loop.plant.n_modes, opts.get("multistart")))
        if q.loop.plant.n_modes == 7 and opts.get("multistart") == 0:        # the warm run fails
            return make_result(q, np.full(q.loop.n_gains, np.nan), solver="ipopt", status_hint="failed",
                               wall=0.0, iterations=0, message="stub")
        return real(q, **({**opts, "max_iter": 30} if q.loop.plant.n_modes == 7 else opts))

    monkeypatch.setattr(nlp, "_solve", fake)
    r = nlp.solve(p)
    stages = r.extra["order_continuation"]["stages"]
    assert [s["modes"] for s in stages] == [3, 7, 7]
    assert stages[1]["status"] == "failed"
    assert stages[2]["from"].startswith("the start (direct")
    assert calls[-1][0] == 7 and calls[-1][1] != 0


def test_multistart_runs_its_starts_on_the_coarse_model_and_refines_the_best():
    """The default design of a 7-mode plant: the chain and a random start on the 3-mode model,
    the best refined on the whole plant; the answer is rechecked on the whole plant."""
    from beamnlp.design.multistart import multistart
    p = _modes_problem(7)
    r = multistart(p, count=1, executor=1)
    ms = r.extra["multistart"]
    assert ms["model_modes"] == 3 and ms["n_starts"] == 2
    assert [s["kind"] for s in ms["starts"]] == ["reference-chain", "random"]
    assert 1 <= len(ms["refined"]) <= 2 and ms["refined"][ms["refined_best"]]["pi"] == r.pi
    best_coarse = min(s["pi"] for s in ms["starts"] if s["status"] in ("optimal", "feasible"))
    assert ms["refined"][0]["label"].startswith("the 3-mode answer of start")
    assert ms["starts"][ms["refined"][0]["from_start"]]["pi"] == best_coarse
    oc = r.extra["order_continuation"]
    assert [st["modes"] for st in oc["stages"]] == [7]
    assert oc["stages"][0]["from"] == "the start (a coarser model's answer)"
    G = p.loop.gains_vector(r.gains)
    ok, mr, _, pi, _ = evaluate(p, G)
    assert ok == r.success and pi == pytest.approx(r.pi, rel=1e-9)
    assert mr == pytest.approx(np.linalg.eigvals(p.loop.A(G)).real.max(), abs=1e-9)
    assert "refined from start" in r.message and "3 -> 7 modes" in r.message


def test_multistart_falls_back_to_the_whole_plant_when_no_refinement_succeeds(monkeypatch):
    import beamnlp.design.multistart as M
    p = _modes_problem(7)
    real = M.run_starts
    seen = []

    def fake(problem, starts, **kw):
        seen.append((problem.loop.plant.n_modes, [s.kind for s in starts], kw["options"].get("order_continuation")))
        if starts and starts[0].kind == "order-refine":
            return [make_result(problem, np.full(problem.loop.n_gains, np.nan), solver="ipopt",
                                status_hint="failed", wall=0.0, iterations=0, message="stub") for _ in starts]
        if problem.loop.plant.n_modes == 7:         # the fallback: its result does not matter here
            kw = {**kw, "options": {**kw["options"], "max_iter": 20}}
        return real(problem, starts, **kw)

    monkeypatch.setattr(M, "run_starts", fake)
    monkeypatch.setattr(M, "ORDER_PIPELINE", False)          # the two-batch path goes through run_starts
    r = M.multistart(p, count=0, executor=1)
    assert [s[:2] for s in seen] == [(3, ["reference-chain"]), (7, ["order-refine"]), (7, ["reference-chain"])]
    assert seen[-1][2] is False                      # the whole plant's own multistart, directly
    assert "model_modes" not in r.extra["multistart"]
    assert r.extra["multistart"]["order_continuation_failed"][0]["status"] == "failed"


def _strip(o):
    if isinstance(o, dict):
        return {k: _strip(v) for k, v in o.items() if not (k.endswith("_s") or "time" in k)}
    if isinstance(o, list):
        return [_strip(v) for v in o]
    return o


@pytest.mark.parametrize("workers", [1, 2])
def test_the_pipelined_refinement_gives_the_two_batch_answer(monkeypatch, workers):
    """The coarse starts and the refinements as one growing batch (the chain's answer refined
    early) give the JSON of the two batches, serially and on a pool."""
    import json

    import beamnlp.design.multistart as M
    p = _modes_problem(7)
    got = {}
    for flag in (True, False):
        monkeypatch.setattr(M, "ORDER_PIPELINE", flag)
        r = M.multistart(p, count=1, executor=workers)
        got[flag] = json.dumps(_strip(r.to_json()), sort_keys=True)
    assert got[True] == got[False]
    assert r.success and len(r.extra["multistart"]["refined"]) >= 1


def _recording(M, monkeypatch, fail_refine=None):
    """M._start_task recording (kind, modes) of each task it runs; ``fail_refine(n)``: raise
    on the n-th refinement when it returns an exception."""
    real, seen = M._start_task, []

    def rec(task):
        seen.append((task[4], task[0].loop.plant.n_modes))
        if task[4] == "order-refine" and fail_refine is not None:
            exc = fail_refine(sum(k == "order-refine" for k, _ in seen))
            if exc is not None:
                raise exc
        return real(task)

    monkeypatch.setattr(M, "_start_task", rec)
    return seen


def test_the_chain_is_refined_before_the_last_coarse_start_runs(monkeypatch):
    """Serially the growing batch runs the chain, then its refinement (ahead of the random
    starts still waiting), then the random starts: the refinement does start early."""
    import beamnlp.design.multistart as M
    seen = _recording(M, monkeypatch)
    r = M.multistart(_modes_problem(7), count=2, executor=1)
    assert seen[:2] == [("reference-chain", 3), ("order-refine", 7)]
    assert [k for k, _ in seen[2:4]] == ["random", "random"]
    assert r.extra["multistart"]["refined"][0]["from_start"] == 0


def test_the_pipelined_path_falls_back_to_the_whole_plant_when_no_refinement_succeeds(monkeypatch):
    import beamnlp.design.multistart as M
    from beamnlp.design.problem import failed_result
    p = _modes_problem(7)
    real = M._start_task

    def stub(task):
        if task[4] == "order-refine":
            return failed_result(task[0], "ipopt", "stub")
        if task[0].loop.plant.n_modes == 7:            # the fallback's own runs: short
            task = (task[0], task[1], task[2], {**(task[3] or {}), "max_iter": 20}, task[4])
        return real(task)

    monkeypatch.setattr(M, "_start_task", stub)
    r = M.multistart(p, count=0, executor=1)
    assert "model_modes" not in r.extra["multistart"]
    assert r.extra["multistart"]["order_continuation_failed"][0]["status"] == "failed"


def test_refinements_lost_with_a_broken_pool_run_again(monkeypatch):
    """A refinement that failed because the pool broke (a worker died) runs again, as the
    second of two batches would have: the answer is the one without the loss."""
    from concurrent.futures.process import BrokenProcessPool

    import beamnlp.design.multistart as M
    p = _modes_problem(7)
    clean = M.multistart(p, count=1, executor=1)
    seen = _recording(M, monkeypatch, fail_refine=lambda n: BrokenProcessPool("a worker died") if n == 1 else None)
    r = M.multistart(p, count=1, executor=1)
    assert [k for k, _ in seen].count("order-refine") == 2
    assert r.pi == clean.pi and r.gains == clean.gains and "model_modes" in r.extra["multistart"]


def test_an_early_refinement_that_is_not_picked_is_left_out(monkeypatch):
    """When a random start's coarse answer beats the chain's by more than ORDER_REFINE_WITHIN,
    the chain's early refinement is not used (and the JSON says so); the answer is the picked
    start's refinement, as with two batches."""
    import beamnlp.design.multistart as M
    p = _modes_problem(7)
    real = M._start_task

    def worse_chain(task):
        r = real(task)
        if task[4] == "reference-chain" and task[0].loop.plant.n_modes == 3:
            r = replace(r, pi=r.pi * 1e3)               # the chain's coarse answer, made far worse
        return r

    monkeypatch.setattr(M, "_start_task", worse_chain)
    out = {}
    for flag in (True, False):
        monkeypatch.setattr(M, "ORDER_PIPELINE", flag)
        out[flag] = M.multistart(p, count=2, executor=1)
    ms = out[True].extra["multistart"]
    assert ms["refined_early_unused"] == [0]
    assert 0 not in [rr["from_start"] for rr in ms["refined"]]
    assert "refined_early_unused" not in out[False].extra["multistart"]
    assert out[True].pi == out[False].pi and out[True].gains == out[False].gains


def test_beamnlp_design_on_a_7_mode_config_names_the_coarse_model(tmp_path, capsys):
    import json

    from beamnlp.cli import main
    cfg = tmp_path / "seven.yaml"
    cfg.write_text("format: beamnlp-design/1\nplant: {preset: experimental, modes: {integrals: exact, count: 7}}\n"
                   "controller: {structure: full}\nconstraints: {max_real: -2.5, estimator_window: [-55, -35], "
                   "min_imag_lowest: 0.8}\nobjective: sensitivity\nsolver: ipopt\nsolver_options: {phase1: false}\n"
                   "multistart: {count: 1}\n")
    out = tmp_path / "seven.json"
    code = main(["design", str(cfg), "--json", str(out), "--workers", "1"])
    text = capsys.readouterr().out
    d = json.loads(out.read_text())
    assert code == (0 if d["status"] in ("optimal", "feasible") else 1)
    assert "starts on the 3-mode model" in text and "refined to the whole plant from start" in text
    assert d["extra"]["multistart"]["model_modes"] == 3 and d["extra"]["multistart"]["refined"]
    assert len(d["eigenvalues"]) == 2 * 8 + 3       # the whole 7-mode loop's


def test_the_shipped_20_mode_config_goes_through_10_modes():
    p = problem_from_config(ROOT / "configs" / "experimental_20_modes.yaml")
    assert p.loop.plant.n_modes == 20 and p.loop.n_states == 45
    assert nlp.order_ladder(p) == [3, 10]
    base = problem_from_config(ROOT / "configs" / "experimental.yaml")
    assert (p.max_real, p.estimator_window, p.min_imag_lowest) == (base.max_real, base.estimator_window,
                                                                   base.min_imag_lowest)
