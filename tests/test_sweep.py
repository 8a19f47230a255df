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

    def fake_chain(problem, G, solver, options=None, reference_max_iter_pi=None):
        chained.append(problem.max_real)
        assert reference_max_iter_pi is None         # a sweep's own start: the full iterator
        return ms.solve_from(problem, G, solver, {**(options or {}), "max_iter": 3})
    monkeypatch.setattr(ms, "reference_chain", fake_chain)
    sweep(p, "max_real", [-2.0, -2.5], solver="ipopt", executor=1)
    assert sorted(chained) == [-2.5, -2.0]
