"""Sweeps of one constraint bound by continuation: each point starts from its neighbours too.

``sweep(problem, "max_real", [-1.0, -1.5, ..., -3.5])`` designs ``problem`` at every value of
the swept bound. Each point is solved

1. from its own starts (the problem's start -- for IPOPT through the reference iterator first,
   ``multistart.reference_chain`` with the iterator capped as in ``beamnlp design`` and the
   exact-Hessian run only, kind ``reference-chain-sweep`` -- and its ``multistart`` random starts
   for the solvers that have them), all points as one batch of the executor;
2. then by two marches, one from the tightest point to the loosest and one back, run side by
   side (two tasks of the executor). A march goes point by point and carries the best design so
   far: at each point it solves again from the previous point's carried design unless the point's
   own answer is certified ``optimal`` and better (in the objective) -- an IPOPT run from a
   neighbour starts with a small barrier parameter (``multistart.NEIGHBOUR_IPOPT``), and is tried
   once more with IPOPT's default when that run fails; a failed run of the other solvers (and of
   IPOPT when the caller or config sets ``mu_init``) is tried once more from the previous point's
   own answer -- and, marching towards looser points, it also takes the
   tighter point's design itself, rechecked on the looser problem by ``make_result`` (status
   ``feasible``: a constraint-satisfying point, not a certified optimum there; a tighter point's
   feasible set lies inside a looser point's). It carries the best of these on, so one good
   point's answer can improve every point after it in a single march;
3. finally, each point takes the best of its own answer and the two marches', and a point still
   worse than its tighter neighbour takes that neighbour's design, rechecked.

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
from .multistart import (Start, _settings, _start_task, _user_sets, capped_options, chain_applies,
                         objective_value, pick_best)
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
    #: solution as start; "from value -2.25, IPOPT's default barrier" or "from value -2.25, its
    #: own answer" for the retry of a failed run), "solution of value -2.75" (a tighter point's
    #: solution itself)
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
    # (capped, as there; scipy keeps its own run, so that a comparison's scipy rows are scipy's),
    # then its exact-Hessian run only: the marches below go on from every point's answer
    own = [[Start("reference-chain-sweep" if solver == "ipopt" and chain_applies(p, solver) else "default",
                  p.start_vector(), "own start")]
           + [Start("random", G, f"own random start {k + 1}")
              for k, G in enumerate(random_starts(p, p.multistart if solver != "reference" else 0, p.seed))]
           for p in probs]
    jobs = [(i, s) for i, ss in enumerate(own) for s in ss]
    best, tried = _solve_own(probs, jobs, solver, options, executor, progress)
    # 2. the marches: tightest -> loosest and loosest -> tightest, side by side
    order = sorted(range(len(values)), key=lambda i: sign * values[i])
    if len(values) > 1:
        workers, scheduler = _settings(executor)
        tasks = [(probs, direction, [b[0] if b else None for b in best], key, values, solver, options)
                 for direction in (order, order[::-1])]
        out = run_batch(_march, tasks, workers=workers, scheduler=scheduler, desc="sweep (continuation)",
                        keys=["march, tightest first", "march, loosest first"], progress=progress)
        for march in out:
            if isinstance(march, TaskError):
                if isinstance(march.exception, InputError):
                    raise march.exception
                log.warning("sweep: a continuation march failed (%s); its points keep their other answers",
                            march.error)
                continue
            for i, label, r in march:
                _keep(best, tried, i, label, r, obj)
    # 3. a tighter point's solution is feasible for a looser one: never worse as it loosens
    for a, b in zip(order[:-1], order[1:]):
        ra = best[a][0] if best[a] else None
        if ra is None or not ra.success:
            continue
        rb = best[b][0] if best[b] else None
        if rb is None or not rb.success or objective_value(ra, obj) < objective_value(rb, obj):
            r = _tighter_solution(probs, a, b, ra, values, key, solver)
            if r.success:
                best[b] = (r, f"solution of value {values[a]:g}")
                tried[b].append(f"solution of value {values[a]:g}")
    points = [SweepPoint(value=v, result=best[i][0], started_from=best[i][1], tried=tried[i])
              for i, v in enumerate(values)]
    return SweepResult(key=key, solver=solver, objective=obj, points=points,
                       wall_time_s=time.perf_counter() - t0)


def _tighter_solution(probs, a, b, ra, values, key, solver) -> DesignResult:
    """Point ``a``'s solution (a tighter bound) rechecked on point ``b``'s problem."""
    return make_result(probs[b], _gains(probs[a], ra), solver=solver, status_hint="feasible", wall=0.0,
                       iterations=0, message=f"the solution of {key} = {values[a]:g} (a tighter bound), "
                                             "rechecked here")


def _better(r, than, obj) -> bool:
    """Whether result ``r`` is a success that beats ``than`` (None or unsuccessful: any success)."""
    if not r.success:
        return False
    if than is None or not than.success:
        return True
    v = objective_value(r, obj)
    return v < objective_value(than, obj) - 1e-9 * max(1.0, abs(v))


def _run_from(prob, G, solver, options, kind) -> DesignResult:
    """One run of a march (a failure is a failed result, as in a batch; bad input still raises)."""
    try:
        return _start_task((prob, G, solver, options, kind))
    except InputError:
        raise
    except Exception as exc:            # noqa: BLE001 -- reported as the run's result
        return _failed(prob, solver, f"run failed: {exc}")


def _march(task) -> list:
    """One continuation march over the points in ``direction`` (indices): see the module
    docstring, step 2. Returns [(point index, label, result), ...] of every run and rechecked
    solution, in order (top level, so that a process pool or Dask can run it)."""
    probs, direction, own, key, values, solver, options = task
    obj, sign = probs[0].objective, LOOSER[key]
    out = []
    cur, ci = own[direction[0]], direction[0]
    for k in direction[1:]:
        mine = own[k]
        cands = [mine] if mine is not None else []
        if cur is not None and cur.success:
            G = _gains(probs[ci], cur)
            # from the carried design unless the point's own answer is certified and better
            if G is not None and (mine is None or mine.status != "optimal" or _better(cur, mine, obj)):
                label = f"from value {values[ci]:g}"
                r = _run_from(probs[k], G, solver, options, "neighbour")
                out.append((k, label, r))
                cands.append(r)
                if not r.success and solver == "ipopt" and not _user_sets(probs[k], options, "mu_init"):
                    r = _run_from(probs[k], G, solver, options, "neighbour-retry")
                    out.append((k, label + ", IPOPT's default barrier", r))
                    cands.append(r)
                elif not r.success and own[ci] is not None and own[ci] is not cur and own[ci].success:
                    # the other solvers: once more from the previous point's own answer
                    G_own = _gains(probs[ci], own[ci])
                    if G_own is not None:
                        r = _run_from(probs[k], G_own, solver, options, "neighbour")
                        out.append((k, label + ", its own answer", r))
                        cands.append(r)
            if G is not None and sign * (values[k] - values[ci]) > 0:        # k is looser than ci
                r = _tighter_solution(probs, ci, k, cur, values, key, solver)
                if r.success:
                    out.append((k, f"solution of value {values[ci]:g}", r))
                    cands.append(r)
        if cands:
            b = cands[pick_best(cands, obj)]
            if b.success:
                cur, ci = b, k
    return out


def _failed(prob, solver, message) -> DesignResult:
    """A failed result of ``prob`` (no gains) that says why."""
    return make_result(prob, np.full(prob.loop.n_gains, np.nan), solver=solver, status_hint="failed",
                       wall=0.0, iterations=0, message=message)


def _keep(best, tried, i, label, r, obj) -> None:
    """Record that point ``i`` was solved from ``label`` and keep ``r`` when it beats its best."""
    tried[i].append(label)
    cands = [best[i][0]] if best[i] else []
    if pick_best(cands + [r], obj) == len(cands):
        best[i] = (r, label)


def _solve_own(probs, jobs, solver, options, executor, progress):
    """Solve every (point index, Start) of ``jobs`` as one batch: (each point's (best result,
    label) or None, each point's tried labels)."""
    best, tried = [None] * len(probs), [[] for _ in probs]
    if not jobs:
        return best, tried
    workers, scheduler = _settings(executor)
    # the start's kind goes with it: an own start of IPOPT is a reference chain (``_start_task``)
    tasks = [(probs[i], s.G, solver, options, s.kind) for i, s in jobs]
    out = run_batch(_start_task, tasks, workers=workers, scheduler=scheduler, desc="sweep (own)",
                    keys=[f"point {i}: {s.label}" for i, s in jobs], progress=progress)
    for (i, s), r in zip(jobs, out):
        if isinstance(r, TaskError):
            if isinstance(r.exception, InputError):
                raise r.exception
            r = _failed(probs[i], solver, f"task failed: {r.error}")
        _keep(best, tried, i, s.label, r, probs[i].objective)
    return best, tried
