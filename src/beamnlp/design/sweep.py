"""Sweeps of one constraint bound by continuation: each point starts from its neighbours too.

``sweep(problem, "max_real", [-1.0, -1.5, ..., -3.5])`` designs ``problem`` at every value of
the swept bound. Each point is solved

1. from its own starts (the problem's start -- for IPOPT through the reference iterator first,
   ``multistart.reference_chain`` with the iterator capped as in ``beamnlp design`` and the
   exact-Hessian run only, kind ``reference-chain-sweep`` -- and its ``multistart`` random starts
   for the solvers that have them);
2. then by two marches, one from the tightest point to the loosest and one back, run side by
   side: every own start and every march step is a task of one growing batch of the executor
   (``executor.run_dynamic``, ``_pipeline``), a step submitted as soon as its point's own answer
   and the march's previous step are in. A march goes point by point and carries the best design so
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

from ..errors import InputError
from ..executor import TaskError
from .multistart import (Start, _settings, _start_task, _user_sets, capped_options, chain_applies,
                         objective_value, pick_best, task_result)
from .problem import DesignProblem, DesignResult, failed_result, make_result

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
    if solver == "ipopt":
        from .nlp import check_ipopt_options
        check_ipopt_options(problem, options)    # a bad option: one message, not one per run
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
    # 2. the marches: tightest -> loosest and loosest -> tightest, each step as soon as its
    # inputs are in (``_pipeline``)
    order = sorted(range(len(values)), key=lambda i: sign * values[i])
    best, tried, marches = _pipeline(probs, jobs, order, key, values, solver, options, executor, progress)
    for m in marches:
        for i, label, r in m:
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
        return failed_result(prob, solver, f"run failed: {exc}")


def _march(task) -> list:
    """One continuation march over the points in ``direction`` (indices), run here from end to
    end (``_March``; a sweep runs its steps through ``_pipeline``). Returns [(point index,
    label, result), ...] of every run and rechecked solution, in order."""
    probs, direction, own, key, values, solver, options = task
    m = _March(probs, direction, key, values, solver, options)
    for i, r in enumerate(own):
        m.know(i, r)
    while (run := m.step()) is not None:
        m.took(_march_runs(run))
    return m.out


class _March:
    """A continuation march (module docstring, step 2) as a state machine, so that its steps can
    run as tasks of one growing batch as soon as their inputs are in: ``know(i, r)`` gives point
    i's own answer, ``step()`` goes on through the points that need no run and returns the next
    run's task (``_march_runs``) or None (it waits for an own answer or a run, or is done),
    ``took(runs)`` takes that task's result. A step needs the point's own answer (to skip a
    point whose own answer is certified and better) and the previous step's."""

    def __init__(self, probs, direction, key, values, solver, options):
        self.probs, self.direction, self.key, self.values = probs, list(direction), key, values
        self.solver, self.options = solver, options
        self.obj, self.sign = probs[0].objective, LOOSER[key]
        self.own, self.out = {}, []
        self.j, self.cur, self.ci, self.started, self.waiting = 1, None, self.direction[0], False, None

    @property
    def done(self) -> bool:
        return self.j >= len(self.direction) and self.waiting is None

    def know(self, i, r) -> None:
        self.own[i] = r

    def stop(self) -> None:
        """End the march here (what it has given so far stays)."""
        self.j, self.waiting = len(self.direction), None

    def step(self):
        if self.waiting is not None:
            return None
        if not self.started:
            if self.ci not in self.own:
                return None
            self.cur, self.started = self.own[self.ci], True
        probs, values = self.probs, self.values
        while self.j < len(self.direction):
            k = self.direction[self.j]
            if k not in self.own:
                return None
            mine, cur, ci = self.own[k], self.cur, self.ci
            cands = [mine] if mine is not None else []
            G = _gains(probs[ci], cur) if cur is not None and cur.success else None
            # from the carried design unless the point's own answer is certified and better
            if G is not None and (mine is None or mine.status != "optimal" or _better(cur, mine, self.obj)):
                prev = self.own[ci]
                G_own = (_gains(probs[ci], prev) if prev is not None and prev is not cur and prev.success
                         else None)
                self.waiting = (k, cands, G)
                return (probs[k], G, G_own, f"from value {values[ci]:g}", self.solver, self.options)
            self._finish(k, cands, G)
        return None

    def took(self, runs) -> None:
        k, cands, G = self.waiting
        self.waiting = None
        for label, r in runs:
            self.out.append((k, label, r))
            cands.append(r)
        self._finish(k, cands, G)

    def _finish(self, k, cands, G) -> None:
        ci = self.ci
        if G is not None and self.sign * (self.values[k] - self.values[ci]) > 0:     # k is looser than ci
            r = _tighter_solution(self.probs, ci, k, self.cur, self.values, self.key, self.solver)
            if r.success:
                self.out.append((k, f"solution of value {self.values[ci]:g}", r))
                cands.append(r)
        if cands:
            b = cands[pick_best(cands, self.obj)]
            if b.success:
                self.cur, self.ci = b, k
        self.j += 1


def _march_runs(task) -> list:
    """The runs of one march step (top level, so that a process pool or Dask can run it): from
    the carried design G; when that fails, once more -- IPOPT with its default barrier (unless
    the caller or config sets ``mu_init``), the other solvers from the previous point's own
    answer ``G_own`` (when it differs from G). Returns [(label, result), ...]."""
    prob, G, G_own, label, solver, options = task
    r = _run_from(prob, G, solver, options, "neighbour")
    runs = [(label, r)]
    if not r.success and solver == "ipopt" and not _user_sets(prob, options, "mu_init"):
        runs.append((label + ", IPOPT's default barrier", _run_from(prob, G, solver, options, "neighbour-retry")))
    elif not r.success and G_own is not None:
        runs.append((label + ", its own answer", _run_from(prob, G_own, solver, options, "neighbour")))
    return runs


def _sweep_task(task):
    """A task of the sweep's batch (top level): ("own", the start's task) or ("march", a step)."""
    kind, payload = task
    return _start_task(payload) if kind == "own" else _march_runs(payload)


def _pipeline(probs, jobs, order, key, values, solver, options, executor, progress):
    """Every own start (``jobs``: (point index, Start)) and the two marches' steps, as one
    growing batch of the executor (``executor.run_dynamic``): a march's step is submitted as
    soon as the point's own answer and the march's previous step are in, and goes before the
    own starts still waiting. The own starts go in the order of the marches' needs: from both
    ends of ``order`` inwards. Returns (each point's (best own result, label) or None, tried
    labels, each march's [(point, label, result), ...]). The results are those of running the
    own batch first and then each march from end to end: each own answer is taken in the order
    of ``jobs``, and each march step depends only on its inputs."""
    from ..executor import run_dynamic
    n = len(probs)
    best, tried = [None] * n, [[] for _ in probs]
    rank = {}
    for a, b in zip(order, order[::-1]):            # both ends inwards
        for i in (a, b):
            rank.setdefault(i, len(rank))
    marches = [_March(probs, d, key, values, solver, options) for d in (order, order[::-1])] if n > 1 else []
    left = [0] * n
    for i, _ in jobs:
        left[i] += 1
    got_own = [[] for _ in probs]                 # (job position, result) per point
    tasks = [("own", (probs[i], s.G, solver, options, s.kind)) for i, s in jobs]
    keys = [f"point {i}: {s.label}" for i, s in jobs]
    prio = [rank[i] for i, _ in jobs]
    # the batch's tasks: the own starts (task index = job position), then the march steps in
    # the order they were added, each march's index here
    step_march = []

    def step_all():
        new = []
        for mi, m in enumerate(marches):
            try:
                run = m.step()
            except Exception as exc:  # noqa: BLE001 -- as in ``more``: this march ends
                log.warning("sweep: continuation march %d stopped: %s: %s", mi + 1, type(exc).__name__, exc)
                m.stop()
                continue
            if run is not None:
                step_march.append(mi)
                new.append((("march", run), f"march {mi + 1}: {key} = {values[m.waiting[0]]:g}, {run[3]}", -1))
        return new

    def point_known(i):
        for jp, r in sorted(got_own[i], key=lambda c: c[0]):
            _keep(best, tried, i, jobs[jp][1].label, task_result(r, probs[i], solver), probs[i].objective)
        for m in marches:
            m.know(i, best[i][0] if best[i] else None)

    def more(t, r):
        if t < len(jobs):
            i = jobs[t][0]
            got_own[i].append((t, r))
            left[i] -= 1
            if left[i] == 0:
                point_known(i)
        else:
            ref = step_march[t - len(jobs)]
            m = marches[ref]
            if isinstance(r, TaskError):
                if isinstance(r.exception, InputError):
                    raise r.exception
                log.warning("sweep: a continuation step failed (%s); the march gives its point nothing", r.error)
                r = []
            try:
                m.took(r)
            # the step's bookkeeping here (the recheck of a tighter design, the pick): a failure
            # ends this march, as a failed march task did, and the sweep goes on
            except Exception as exc:  # noqa: BLE001
                log.warning("sweep: continuation march %d stopped: %s: %s", ref + 1, type(exc).__name__, exc)
                m.stop()
        return step_all()

    for i in range(n):                            # points without own starts (none today)
        if left[i] == 0:
            point_known(i)
    workers, scheduler = _settings(executor)
    initial_more = step_all()
    tasks += [t for t, _, _ in initial_more]
    keys += [k for _, k, _ in initial_more]
    prio += [p for _, _, p in initial_more]
    if tasks:
        run_dynamic(_sweep_task, tasks, more=more, priorities=prio, workers=workers, scheduler=scheduler,
                    desc="sweep", keys=keys, progress=progress)
    for m in marches:
        if not m.done:                           # a step that cannot run (no own answer came)
            log.warning("sweep: a continuation march stopped before its end")
    return best, tried, [m.out for m in marches]


def _keep(best, tried, i, label, r, obj) -> None:
    """Record that point ``i`` was solved from ``label`` and keep ``r`` when it beats its best."""
    tried[i].append(label)
    cands = [best[i][0]] if best[i] else []
    if pick_best(cands + [r], obj) == len(cands):
        best[i] = (r, label)
