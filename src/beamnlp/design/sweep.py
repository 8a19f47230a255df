"""Sweeps of one constraint bound by continuation: each point starts from its neighbours too.

``sweep(problem, "max_real", [-1.0, -1.5, ..., -3.5])`` designs ``problem`` at every value of
the swept bound. Each point is solved

1. from its own starts (the problem's start -- through the reference iterator first where it
   applies, ``multistart.reference_chain``, as ``beamnlp design`` does -- and its ``multistart``
   random starts for the solvers that have them), all points as one batch of the executor;
2. then, in passes over the points in order of looseness (tightest first, then loosest first),
   from the solutions of its neighbours: a point whose neighbour's solution is better (in the
   objective) than its own is solved again from that solution, as one batch per pass;
3. finally, for a point still worse than the tighter neighbour whose solution is *feasible* for
   the looser point (a tighter point's feasible set lies inside a looser point's), that
   solution itself, rechecked on the looser problem by ``make_result`` (status ``feasible``:
   it is a constraint-satisfying point, not a certified optimum there).

So the reported min objective (min PI, min gain norm, max stiffness) never gets worse as the
constraint loosens. ``SweepPoint.started_from`` names where each point's answer started.

Looseness: ``max_real`` and ``max_noise_gain`` -- larger is looser; ``min_stiffness`` and
``min_imag_lowest`` -- smaller is looser.
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field, replace

import numpy as np

from ..errors import InputError
from ..executor import TaskError, run_batch
from .multistart import Start, _settings, capped_options, _start_task, chain_applies, objective_value, pick_best
from .problem import DesignProblem, DesignResult, make_result

log = logging.getLogger(__name__)

#: +1: a larger value is looser; -1: a smaller value is looser
LOOSER = {"max_real": +1, "max_noise_gain": +1, "max_pot_noise_gain": +1, "min_stiffness": -1,
          "min_imag_lowest": -1}


@dataclass
class SweepPoint:
    """One value of the swept bound: its design and where that design started."""

    value: float
    result: DesignResult
    #: labels of the start of the answer: "own start", "from value -2.25" (a neighbour's
    #: solution as start), "solution of value -2.75" (a tighter point's solution itself)
    started_from: str = "own start"
    #: every start this point was solved from (labels), in order
    tried: list = field(default_factory=list)

    def to_json(self) -> dict:
        return {"value": self.value, "started_from": self.started_from, "tried": list(self.tried),
                "result": self.result.to_json()}


@dataclass
class SweepResult:
    key: str
    solver: str
    objective: str
    points: list                  # list[SweepPoint], in the order of ``values``
    wall_time_s: float = 0.0

    @property
    def values(self) -> list:
        return [p.value for p in self.points]

    def to_json(self) -> dict:
        return {"key": self.key, "solver": self.solver, "objective": self.objective,
                "wall_time_s": self.wall_time_s, "points": [p.to_json() for p in self.points]}


def _with(problem: DesignProblem, key: str, value: float) -> DesignProblem:
    if key not in LOOSER:
        raise ValueError(f"cannot sweep {key!r} (one of {', '.join(LOOSER)})")
    return replace(problem, **{key: float(value)})


def _gains(problem, res: DesignResult):
    if res is None or any(v is None for v in res.gains.values()):
        return None
    return problem.loop.gains_vector(res.gains)


def sweep(problem: DesignProblem, key: str, values, *, solver: str = "ipopt", options=None,
          executor=None, progress: bool = False) -> SweepResult:
    """Design ``problem`` at every value of the bound ``key`` by continuation (module docstring).

    ``options`` go to the solver; ``executor`` is ``None`` (the machine's cores), a worker
    count, a ``(workers, scheduler)`` pair or a mapping with those keys (``multistart``)."""
    t0 = time.perf_counter()
    values = [float(v) for v in values]
    sign = LOOSER.get(key)
    if sign is None:
        raise ValueError(f"cannot sweep {key!r} (one of {', '.join(LOOSER)})")
    obj = problem.objective
    probs = [_with(problem, key, v) for v in values]
    options = capped_options(problem, solver, options)     # the multistart's cap per run
    # 1. own starts: the problem's start plus its random starts, each one task
    from .nlp import random_starts
    # IPOPT takes the small start as ``beamnlp design`` does: through the reference iterator
    # where it applies (scipy keeps its own run, so that a comparison's scipy rows are scipy's)
    # (the chain with the full iterator: each is its point's only own start, multistart.CHAIN_REFERENCE_MAX_ITER_PI)
    own = [[Start("reference-chain-full" if solver == "ipopt" and chain_applies(p, solver) else "default",
                  p.start_vector(), "own start")]
           + [Start("random", G, f"own random start {k + 1}")
              for k, G in enumerate(random_starts(p, p.multistart if solver != "reference" else 0, p.seed))]
           for p in probs]
    jobs = [(i, s) for i, ss in enumerate(own) for s in ss]
    best, tried = _solve_jobs(probs, jobs, solver, options, executor, progress, [None] * len(probs),
                              [[] for _ in probs], "own")
    # 2. continuation passes: tightest -> loosest, then loosest -> tightest
    order = sorted(range(len(values)), key=lambda i: sign * values[i])
    for direction in (order, order[::-1]):
        jobs = []
        for a, b in zip(direction[:-1], direction[1:]):
            Ga = _gains(probs[a], best[a][0]) if best[a] else None
            if Ga is None or not best[a][0].success:
                continue
            if best[b] is None or objective_value(best[a][0], obj) < objective_value(best[b][0], obj) - \
                    1e-9 * max(1.0, abs(objective_value(best[a][0], obj))):
                jobs.append((b, Start("neighbour", Ga, f"from value {values[a]:g}")))
        if jobs:
            best, tried = _solve_jobs(probs, jobs, solver, options, executor, progress, best, tried,
                                      "continuation")
    # 3. a tighter point's solution is feasible for a looser one: never worse as it loosens
    for a, b in zip(order[:-1], order[1:]):
        ra = best[a][0] if best[a] else None
        if ra is None or not ra.success:
            continue
        rb = best[b][0] if best[b] else None
        if rb is None or not rb.success or objective_value(ra, obj) < objective_value(rb, obj):
            Ga = _gains(probs[a], ra)
            r = make_result(probs[b], Ga, solver=solver, status_hint="feasible", wall=0.0,
                            iterations=0, message=f"the solution of {key} = {values[a]:g} (a tighter bound), "
                                                  "rechecked here")
            if r.success:
                best[b] = (r, f"solution of value {values[a]:g}")
                tried[b].append(f"solution of value {values[a]:g}")
    points = [SweepPoint(value=v, result=best[i][0], started_from=best[i][1], tried=tried[i])
              for i, v in enumerate(values)]
    return SweepResult(key=key, solver=solver, objective=obj, points=points,
                       wall_time_s=time.perf_counter() - t0)


def _solve_jobs(probs, jobs, solver, options, executor, progress, best, tried, desc):
    """Solve every (point index, Start) of ``jobs`` as one batch; keep each point's best."""
    best, tried = list(best), [list(t) for t in tried]
    if not jobs:
        return best, tried
    workers, scheduler = _settings(executor)
    # the start's kind goes with it: an own start of IPOPT is a reference chain (``_start_task``)
    tasks = [(probs[i], s.G, solver, options, s.kind) for i, s in jobs]
    out = run_batch(_start_task, tasks, workers=workers, scheduler=scheduler, desc=f"sweep ({desc})",
                    keys=[f"point {i}: {s.label}" for i, s in jobs], progress=progress)
    for (i, s), r in zip(jobs, out):
        if isinstance(r, TaskError):
            if isinstance(r.exception, InputError):
                raise r.exception
            r = make_result(probs[i], np.full(probs[i].loop.n_gains, np.nan), solver=solver,
                            status_hint="failed", wall=0.0, iterations=0, message=f"task failed: {r.error}")
        tried[i].append(s.label)
        cands = [best[i][0]] if best[i] else []
        k = pick_best(cands + [r], probs[i].objective)
        if k == len(cands):
            best[i] = (r, s.label)
    return best, tried
