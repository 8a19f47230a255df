"""design/sweep.py: continuation sweeps never get worse as the constraint loosens."""
from pathlib import Path

import numpy as np

from beamnlp.design.problem import evaluate, problem_from_config
from beamnlp.design.sweep import sweep

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def test_six_point_b_sweep_is_monotone_and_rechecked():
    # the reference iterator's min gain norm with the thesis constraint set: without the
    # continuation, b = 2.5 gives 17.630 while b = 3.0 (tighter) gives 17.624
    p = problem_from_config(CONFIGS / "thesis" / "experimental_gain_norm.yaml")
    values = [-1.0, -1.5, -2.0, -2.5, -3.0, -3.5]
    res = sweep(p, "max_real", values, solver="reference", executor=1)
    assert res.values == values
    assert all(pt.result.success for pt in res.points)
    norms = [pt.result.gain_norm for pt in res.points]
    # values run from loosest to tightest: the objective never decreases along the list
    assert all(a <= b * (1 + 1e-9) for a, b in zip(norms, norms[1:])), norms
    for pt in res.points:
        # independent recheck on the point's own bound
        G = p.loop.gains_vector(pt.result.gains)
        mr = max(np.max(np.linalg.eigvals(lp.A(G)).real) for lp in p.loops)
        assert mr <= pt.value + 1e-6
        q = p.__class__(**{**p.__dict__, "max_real": pt.value})
        assert evaluate(q, G)[0]
        assert pt.started_from in pt.tried
    d = res.to_json()
    assert d["key"] == "max_real" and len(d["points"]) == 6


def test_ipopt_own_start_of_every_point_goes_through_the_reference_chain(monkeypatch):
    # the sweep's tasks used to drop the start's kind, so IPOPT's own start never went through
    # the reference iterator (b = 2.5 on configs/experimental.yaml: 127.87 instead of 25.85)
    import beamnlp.design.multistart as ms
    p = problem_from_config(CONFIGS / "experimental.yaml")
    chained = []

    def fake_chain(problem, G, solver, options=None, reference_max_iter_pi=None, fallback=True):
        chained.append((problem.max_real, reference_max_iter_pi, fallback))
        return ms.solve_from(problem, G, solver, {**(options or {}), "max_iter": 3})
    monkeypatch.setattr(ms, "reference_chain", fake_chain)
    sweep(p, "max_real", [-2.0, -2.5], solver="ipopt", executor=1)
    # a sweep's own start: the iterator capped as in ``beamnlp design``, then IPOPT's
    # exact-Hessian run only (no fallback run: the marches go on from it)
    cap = ms.CHAIN_REFERENCE_MAX_ITER_PI
    assert sorted(chained) == [(-2.5, cap, False), (-2.0, cap, False)]


def test_a_march_carries_a_good_point_s_design_on_past_poor_neighbours(monkeypatch):
    # The tightest point finds a good design and its looser neighbours find nothing on their own;
    # the tightest-first march must run every looser point from that design, carried on point by
    # point. (One batched pass per direction, as before the marches, ran a point only from its
    # neighbour's answer before the pass: the loosest point was never run from it.)
    import beamnlp.design.sweep as sw
    from beamnlp.design.multistart import solve_from
    from beamnlp.design.problem import make_result
    p = problem_from_config(CONFIGS / "experimental.yaml")
    values = [-1.5, -2.0, -2.5]            # -2.5 is the tightest
    good = {}
    neighbour_runs = []

    def fake_task(task):
        prob, G, solver, options, kind = task
        if kind == "neighbour":
            neighbour_runs.append((prob.max_real, np.array(G, dtype=float)))
            # a solver that stays at its start: the point's answer is the start, rechecked
            return make_result(prob, G, solver=solver, status_hint="feasible", wall=0.0, iterations=0,
                               message="stayed at its start")
        if prob.max_real == -2.5:
            r = solve_from(prob, G, "reference")
            good["G"] = prob.loop.gains_vector(r.gains)
            return r
        return make_result(prob, np.full(prob.loop.n_gains, np.nan), solver=solver, status_hint="failed",
                           wall=0.0, iterations=0, message="found nothing")
    monkeypatch.setattr(sw, "_start_task", fake_task)
    res = sw.sweep(p, "max_real", values, solver="ipopt", executor=1)
    assert res.points[2].result.success and res.points[2].started_from == "own start"
    runs = {b: G for b, G in neighbour_runs}
    assert set(runs) == {-2.0, -1.5}
    for b in (-2.0, -1.5):
        np.testing.assert_array_equal(runs[b], good["G"])
    assert all(pt.result.success for pt in res.points)
    assert "from value -2" in res.points[0].tried
    assert res.points[0].started_from in ("from value -2", "solution of value -2")


def test_neighbour_runs_start_ipopt_with_a_small_barrier_and_retry_with_the_default(monkeypatch):
    import beamnlp.design.multistart as ms
    p = problem_from_config(CONFIGS / "experimental.yaml")
    seen = []
    monkeypatch.setattr(ms, "solve_from", lambda problem, G, solver=None, options=None: seen.append(dict(options or {})))
    G = p.start_vector()
    ms._start_task((p, G, "ipopt", {"max_iter": 200}, "neighbour"))
    ms._start_task((p, G, "ipopt", {"max_iter": 200}, "neighbour-retry"))
    ms._start_task((p, G, "ipopt", {"mu_init": 0.5}, "neighbour"))
    ms._start_task((p, G, "ipopt", None, "random"))
    ms._start_task((p, G, "ipopt", {"ipopt.mu_init": 0.5}, "neighbour"))
    assert seen[0]["mu_init"] == ms.NEIGHBOUR_IPOPT["mu_init"] and seen[0]["max_iter"] == 200
    assert seen[0]["bound_push"] == seen[0]["bound_frac"] == 1e-8        # the warm start kept
    assert "mu_init" not in seen[1] and "bound_push" not in seen[1] and seen[1]["strategy"] == "exact-first"
    assert seen[2]["mu_init"] == 0.5 and seen[2]["bound_push"] == 1e-8   # the caller's setting wins
    assert "mu_init" not in seen[3] and "bound_push" not in seen[3]      # random starts: IPOPT's default
    assert "mu_init" not in seen[4] and seen[4]["ipopt.mu_init"] == 0.5   # spelled as IPOPT's, it wins too
    # a neighbour's answer is on the whole plant: no continuation in model order from it
    assert seen[0]["order_continuation"] is False and seen[1]["order_continuation"] is False
    assert "order_continuation" not in seen[3]


def test_the_growing_batch_gives_what_own_starts_then_whole_marches_give():
    """``_pipeline`` (each march step a task as soon as its inputs are in) against the two-phase
    sweep it replaced: every own start first, then each march from end to end (``_march``), the
    same bookkeeping after. The same designs at every point, serially and on a pool of 2."""
    import beamnlp.design.sweep as sw
    from beamnlp.design.multistart import _start_task
    p = problem_from_config(CONFIGS / "thesis" / "experimental_gain_norm.yaml")
    values = [-1.0, -2.0, -3.0, -2.5]
    res = sweep(p, "max_real", values, solver="reference", executor=1)
    probs = [sw._with(p, "max_real", v) for v in values]
    best, tried = [None] * 4, [[] for _ in values]
    for i, q in enumerate(probs):
        sw._keep(best, tried, i, "own start", _start_task((q, q.start_vector(), "reference", None, "default")),
                 p.objective)
    order = sorted(range(4), key=lambda i: sw.LOOSER["max_real"] * values[i])
    own = [b[0] for b in best]
    ran = []
    for d in (order, order[::-1]):
        for i, label, r in sw._march((probs, d, own, "max_real", values, "reference", None)):
            sw._keep(best, tried, i, label, r, p.objective)
            if label.startswith("from value"):
                ran.append(r.success)
    assert sum(ran) >= 2                     # the marches' runs do succeed (not a vacuous match)
    for i, pt in enumerate(res.points):
        assert pt.tried[:len(tried[i])] == tried[i]
        if pt.started_from == best[i][1]:                 # step 3 may still take a tighter design
            np.testing.assert_array_equal(p.loop.gains_vector(pt.result.gains),
                                          p.loop.gains_vector(best[i][0].gains))
    pool = sweep(p, "max_real", values, solver="reference", executor=2)
    assert [pt.to_json()["result"]["gains"] for pt in pool.points] == \
        [pt.to_json()["result"]["gains"] for pt in res.points]
    assert [pt.tried for pt in pool.points] == [pt.tried for pt in res.points]
    import pytest
    pytest.importorskip("dask.distributed")
    dask = sweep(p, "max_real", values, solver="reference", executor=(None, "local:2"))
    assert [pt.to_json()["result"]["gains"] for pt in dask.points] == \
        [pt.to_json()["result"]["gains"] for pt in res.points]


def test_a_failed_warm_neighbour_run_is_tried_again_with_ipopt_s_default(monkeypatch):
    import beamnlp.design.sweep as sw
    from beamnlp.design.problem import make_result
    p = problem_from_config(CONFIGS / "experimental.yaml")
    kinds = []

    def fake_task(task):
        prob, G, solver, options, kind = task
        kinds.append((prob.max_real, kind))
        if kind == "neighbour":
            return make_result(prob, np.full(prob.loop.n_gains, np.nan), solver=solver, status_hint="failed",
                               wall=0.0, iterations=0, message="failed")
        from beamnlp.design.multistart import solve_from
        return solve_from(prob, G, "reference")
    monkeypatch.setattr(sw, "_start_task", fake_task)
    res = sw.sweep(p, "max_real", [-2.0, -2.5], solver="ipopt", executor=1)
    retried = [b for b, k in kinds if k == "neighbour-retry"]
    warm = [b for b, k in kinds if k == "neighbour"]
    assert retried and sorted(retried) == sorted(warm)
    assert any(lab.endswith("IPOPT's default barrier") for pt in res.points for lab in pt.tried)


def test_a_march_towards_looser_points_takes_the_tighter_design_for_a_smaller_is_looser_key(monkeypatch):
    # min_imag_lowest: a smaller floor is looser. Every neighbour run fails here, so what a
    # tightest-first march gives each looser point is the tighter point's design itself, rechecked
    # there (and carried on); the loosest-first march never takes a looser point's design.
    import beamnlp.design.sweep as sw
    from beamnlp.design.multistart import solve_from
    from beamnlp.design.problem import make_result
    p = problem_from_config(CONFIGS / "experimental.yaml")
    values = [0.5, 0.7, 0.8]                            # 0.8 is the tightest
    probs = [sw._with(p, "min_imag_lowest", v) for v in values]
    good = solve_from(probs[2], probs[2].start_vector(), "reference")
    assert good.success
    failed = [make_result(q, np.full(q.loop.n_gains, np.nan), solver="reference", status_hint="failed",
                          wall=0.0, iterations=0, message="found nothing") for q in probs[:2]]
    own = failed + [good]
    monkeypatch.setattr(sw, "_start_task", lambda task: make_result(
        task[0], np.full(task[0].loop.n_gains, np.nan), solver="reference", status_hint="failed", wall=0.0,
        iterations=0, message="failed"))
    order = sorted(range(3), key=lambda i: sw.LOOSER["min_imag_lowest"] * values[i])
    assert order == [2, 1, 0]
    out = sw._march((probs, order, own, "min_imag_lowest", values, "reference", {}))
    taken = [(i, lab) for i, lab, r in out if lab.startswith("solution of") and r.success]
    assert taken == [(1, "solution of value 0.8"), (0, "solution of value 0.7")]
    G = p.loop.gains_vector(good.gains)
    for i, lab, r in out:
        if lab.startswith("solution of"):
            np.testing.assert_allclose(p.loop.gains_vector(r.gains), G)
    back = sw._march((probs, order[::-1], own, "min_imag_lowest", values, "reference", {}))
    assert not [lab for _, lab, _ in back if lab.startswith("solution of")]
