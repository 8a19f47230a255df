"""Solver comparison: the same design problems solved by IPOPT, the reference iterator and scipy (the study).

Three groups of problems, all derived from one design config:

* ``thesis``: the config's problem on both presets (experimental, example), max_real -THESIS_B;
* ``sweep``: the config's plant with max_real = -b for each b of the sweep (``design.sweep``,
  by continuation);
* ``starts``: the thesis problems again from N seeded random starts (``nlp.random_starts``),
  one solve per start and solver (multistart off), for the success rate and the spread.

Every row is rechecked independently of the solver: max Re(lambda) is recomputed here with
``numpy.linalg.eigvals`` on every plant, and "success" means the ``make_result`` recheck
passed. Wall time is the solver's own (``DesignResult.wall_time_s``), iterations and function
evaluations (distinct points at which eigenvalues were computed) as each solver reports them.
Every solver runs with single-threaded BLAS (``design.nlp_threads``), the same for all.

``run(config_path, ...)`` returns a ``CompareResult``; ``beamnlp.reports.compare.write``
renders it, and ``CompareResult.to_json()`` is the results.json content.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..design.nlp import random_starts
from ..design.problem import STATUSES, DesignProblem, failed_result, problem_from_config
from ..design.solvers import solve
from ..loop.closedloop import ClosedLoop
from ..plant.model import preset
from . import ExecutorSettings

__all__ = ["run", "run_comparison", "available_solvers", "best_known", "CompareResult", "ThesisCase",
           "SweepCase", "StartsCase", "Spread", "SolveRow", "SOLVERS", "SWEEP", "QUICK_SWEEP", "THESIS_B"]

log = logging.getLogger(__name__)

FORMAT = "beamnlp-compare/1"
SOLVERS = ("ipopt", "reference", "scipy")
SWEEP = (1.0, 1.5, 2.0, 2.5, 3.0, 3.5)
QUICK_SWEEP = (2.0,)
#: the thesis cases' decay rate b (all Re lambda <= -b), 1/s
THESIS_B = 2.5
PRESETS = ("experimental", "example")
QUICK_PRESETS = ("experimental",)
#: random starts per case when not given (full run, quick run)
STARTS, QUICK_STARTS = 20, 2
_MODULES = {"ipopt": "beamnlp.design.nlp", "reference": "beamnlp.design.reference",
            "scipy": "beamnlp.design.scipy_solver"}


# ------------------------------------------------------------------------ the result
@dataclass(frozen=True)
class SolveRow:
    """One solve of the comparison, with max Re(lambda) recomputed here on every plant
    (``eigenvalues``: [re, im] pairs on the first plant; empty when a gain is missing).
    ``started_from``: where a sweep point's answer started (None outside the sweep)."""

    status: str
    success: bool
    max_real_recomputed: float
    pi: float
    gain_norm: float
    wall_time_s: float
    iterations: int
    function_evaluations: int
    gains: dict
    eigenvalues: list
    message: str
    bound_active: list
    started_from: str | None = None

    @classmethod
    def of(cls, problem: DesignProblem, res, started_from=None) -> "SolveRow":
        """The row of ``res`` (a ``DesignResult``), rechecked on ``problem``'s plants."""
        mr, eig0 = float("nan"), []
        if all(v is not None for v in res.gains.values()):
            G = problem.loop.gains_vector(dict(res.gains))
            ev = [np.linalg.eigvals(lp.A(G)) for lp in problem.loops]
            mr = float(max(np.max(e.real) for e in ev))
            eig0 = [[float(z.real), float(z.imag)] for z in ev[0]]
        return cls(res.status, res.success, mr, res.pi, res.gain_norm, res.wall_time_s, res.iterations,
                   res.function_evaluations, res.gains, eig0, res.message,
                   list(getattr(res, "bound_active", []) or []), started_from)

    def to_json(self) -> dict:
        d = {"status": self.status, "success": self.success, "max_real_recomputed": self.max_real_recomputed,
             "pi": self.pi, "gain_norm": self.gain_norm, "wall_time_s": self.wall_time_s,
             "iterations": self.iterations, "function_evaluations": self.function_evaluations,
             "gains": self.gains, "eigenvalues": self.eigenvalues, "message": self.message,
             "bound_active": self.bound_active}
        if self.started_from is not None:
            d["started_from"] = self.started_from
        return d


@dataclass(frozen=True)
class ThesisCase:
    """A thesis case (a preset at b = THESIS_B): each solver's default run, the lowest PI any
    successful row of the case reached (``best_known_pi``, None when none did) and how far each
    solver's default run is from it (``gap_percent``, percent; None for a failed run)."""

    case: str
    plant: str
    b: float
    results: dict
    best_known_pi: float | None = None
    gap_percent: dict = field(default_factory=dict)
    #: ``beamnlp design``'s answer on the case (IPOPT's default multistart, design/multistart.py),
    #: its number of starts and its gap to the best known (None when IPOPT is not compared)
    default_design: SolveRow | None = None
    default_design_starts: int = 0
    default_design_gap_percent: float | None = None

    def to_json(self) -> dict:
        d = {"case": self.case, "plant": self.plant, "b": self.b,
             "results": {s: r.to_json() for s, r in self.results.items()},
             "best_known_pi": self.best_known_pi, "gap_percent": self.gap_percent}
        if self.default_design is not None:
            d["default_design"] = {**self.default_design.to_json(), "starts": self.default_design_starts,
                                   "gap_percent": self.default_design_gap_percent}
        return d


@dataclass(frozen=True)
class SweepCase:
    """One b of the sweep: each solver's row (``started_from`` set)."""

    case: str
    b: float
    results: dict

    def to_json(self) -> dict:
        return {"case": self.case, "b": self.b, "results": {s: r.to_json() for s, r in self.results.items()}}


@dataclass(frozen=True)
class Spread:
    """One solver's solves from the random starts of a case: counts per status, median wall
    time and every start's PI (``pis``); min/median/max over the successful finite PIs (None
    when there is none)."""

    n: int
    successes: int
    success_rate: float
    statuses: dict
    median_time_s: float
    pis: list
    pi_min: float | None = None
    pi_median: float | None = None
    pi_max: float | None = None

    @classmethod
    def of(cls, rows) -> "Spread":
        ok = [r for r in rows if r.success]
        pis = np.array([r.pi for r in ok if np.isfinite(r.pi)])
        times = np.array([r.wall_time_s for r in rows])
        rng = (float(pis.min()), float(np.median(pis)), float(pis.max())) if len(pis) else (None, None, None)
        return cls(len(rows), len(ok), len(ok) / max(1, len(rows)),
                   {s: sum(r.status == s for r in rows) for s in STATUSES},
                   float(np.median(times)) if len(times) else float("nan"), [r.pi for r in rows], *rng)

    def to_json(self) -> dict:
        d = {"n": self.n, "successes": self.successes, "success_rate": self.success_rate,
             "statuses": self.statuses, "median_time_s": self.median_time_s, "pis": self.pis}
        if self.pi_min is not None:
            d.update({"pi_min": self.pi_min, "pi_median": self.pi_median, "pi_max": self.pi_max})
        return d


@dataclass(frozen=True)
class StartsCase:
    """The random starts of a thesis case: ``per_solver`` solver -> ``Spread``."""

    case: str
    plant: str
    n_starts: int
    per_solver: dict

    def to_json(self) -> dict:
        return {"case": self.case, "plant": self.plant, "n_starts": self.n_starts,
                "per_solver": {s: d.to_json() for s, d in self.per_solver.items()}}


@dataclass(frozen=True)
class CompareResult:
    """Everything ``beamnlp compare`` reports (``to_json()``: results.json)."""

    source: str
    solvers: list
    objective: str
    structure: str
    quick: bool
    seed: int
    thesis: list
    sweep: list
    starts: list
    thesis_b: float = THESIS_B

    @property
    def passed(self) -> bool:
        """The comparison ran (at least one solver available). The solvers' statuses are its
        results, not failures of it."""
        return bool(self.solvers)

    def to_json(self) -> dict:
        return {"format": FORMAT, "source": self.source, "solvers": self.solvers, "objective": self.objective,
                "structure": self.structure, "quick": self.quick, "seed": self.seed,
                "thesis": [c.to_json() for c in self.thesis], "sweep": [c.to_json() for c in self.sweep],
                "starts": [c.to_json() for c in self.starts]}


# ------------------------------------------------------------------------ the solves
def available_solvers(requested=SOLVERS) -> list:
    """The solvers of ``requested`` whose module imports (a missing one is logged and skipped)."""
    out = []
    for s in requested:
        try:
            __import__(_MODULES[s])
            out.append(s)
        except ImportError:
            log.warning("compare: solver %s not available, skipped", s)
    return out


def _solve_task(task) -> SolveRow:
    """One solve of the batch (top level, so that a process pool or Dask can run it)."""
    problem, solver = task
    from ..design.nlp_threads import single_thread_blas
    from ..errors import InputError
    try:
        with single_thread_blas():      # the same BLAS threading for every solver
            res = solve(problem, solver)
    except InputError:
        raise
    except (RuntimeError, ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
        # a numerical crash of a solver is a result of the comparison, not a crash of it
        res = failed_result(problem, solver, f"crashed: {exc!r}")
    return SolveRow.of(problem, res)


def _solve_all(jobs, progress, ex: ExecutorSettings) -> list:
    """Every (problem, solver, label) of ``jobs`` solved as one batch; rows in job order."""
    from ..errors import InputError
    from ..executor import TaskError, run_batch
    rows = run_batch(_solve_task, [(p, s) for p, s, _ in jobs], workers=ex.workers, scheduler=ex.scheduler,
                     desc="compare", keys=[f"{label}: {s}" for _, s, label in jobs], progress=progress)
    out = []
    for (p, s, label), row in zip(jobs, rows):
        if isinstance(row, TaskError):
            if isinstance(row.exception, InputError):
                raise row.exception
            row = SolveRow.of(p, failed_result(p, s, f"task failed: {row.error}"))
        if progress:
            log.info("compare: %s: %s: %s, PI %.4g, max Re %.4g, %.2f s", label, s, row.status, row.pi,
                     row.max_real_recomputed, row.wall_time_s)
        out.append(row)
    return out


def _on_preset(base: DesignProblem, name: str) -> DesignProblem:
    return replace(base, loops=[ClosedLoop(preset(name), base.loop.structure)], max_real=-THESIS_B, multistart=0)


def _case_name(plant: str) -> str:
    return f"{plant}, b = {THESIS_B}"


def _jobs(base, presets, solvers, n_starts, seed) -> tuple:
    """The batch: (problem, solver, label) of every thesis run, then of every random start;
    and where each case's rows are (``thesis_ix``: preset -> solver -> index; ``start_ix``:
    preset -> solver -> indices). The starts are drawn here from ``seed``, before the batch,
    so that a task's inputs do not depend on where or when it runs."""
    jobs, thesis_ix, start_ix = [], {}, {}
    for name in presets:
        p = _on_preset(base, name)
        thesis_ix[name] = {s: len(jobs) + i for i, s in enumerate(solvers)}
        jobs += [(p, s, _case_name(name)) for s in solvers]
    for name in presets:
        p = _on_preset(base, name)
        gs = random_starts(p, n_starts, seed)
        start_ix[name] = {}
        for s in solvers:
            start_ix[name][s] = list(range(len(jobs), len(jobs) + len(gs)))
            jobs += [(replace(p, start=p.loop.gains_dict(G)), s, f"{name} start {k + 1}/{n_starts}")
                     for k, G in enumerate(gs)]
    return jobs, thesis_ix, start_ix


def best_known(results: dict, rows) -> tuple:
    """The lowest PI any successful row of ``rows`` reached ("best known", None when none did),
    and how far each solver's single default run (``results``) is from it (percent)."""
    pis = [r.pi for r in rows if r.success and np.isfinite(r.pi)]
    best = min(pis) if pis else None
    return best, {s: _gap_percent(r, best) for s, r in results.items()}


def _gap_percent(row, best) -> float | None:
    """How far a successful row's PI is above ``best`` (percent; None for a failed row or no best)."""
    return 100.0 * (row.pi - best) / best if best and row.success else None


def _default_design(base: DesignProblem, name: str, ex: ExecutorSettings, quick: bool = False) -> tuple:
    """(row, number of starts) of ``beamnlp design``'s answer on the preset ``name``: IPOPT's
    default multistart (design/multistart.py), its starts one batch of the executor (a quick
    run: the small start's chain only, no random starts)."""
    from ..design.multistart import multistart
    p = _on_preset(base, name)
    count = 0 if quick else (base.multistart if base.multistart_set else None)
    res = multistart(p, solver="ipopt", count=count, executor=(ex.workers, ex.scheduler))
    return SolveRow.of(p, res), int(res.extra.get("multistart", {}).get("n_starts", 1))


def _sweeps(base0, bs, solvers, progress, ex: ExecutorSettings) -> list:
    """The b sweep of every solver by continuation (design/sweep.py): each b also starts from
    its neighbours' solutions, so the min PI never gets worse as b decreases (loosens)."""
    from ..design.sweep import sweep
    results = [{} for _ in bs]
    for s in solvers:
        res = sweep(base0, "max_real", [-b for b in bs], solver=s, executor=(ex.workers, ex.scheduler),
                    progress=progress)
        for row, pt in zip(results, res.points):
            row[s] = SolveRow.of(replace(base0, max_real=pt.value), pt.result, started_from=pt.started_from)
    return [SweepCase(f"config plant, b = {b}", b, r) for b, r in zip(bs, results)]


def run_comparison(base: DesignProblem, *, quick=False, n_starts=STARTS, seed=0, solvers=None,
                   progress=True, workers=None, scheduler=None) -> CompareResult:
    """The comparison on the design problem ``base``. Every solve of the thesis cases and the
    random starts is one independent task of one batch (``beamnlp.executor``); the rows come
    back in task order. The sweep runs after it (``design.sweep``)."""
    ex = ExecutorSettings(workers, scheduler)
    solvers = available_solvers(solvers or SOLVERS)
    presets = QUICK_PRESETS if quick else PRESETS
    jobs, thesis_ix, start_ix = _jobs(base, presets, solvers, n_starts, seed)
    rows = _solve_all(jobs, progress, ex)
    thesis, starts = [], []
    for name in presets:
        results = {s: rows[thesis_ix[name][s]] for s in solvers}
        mine = {s: [rows[i] for i in start_ix[name][s]] for s in solvers}
        dd, n_dd = _default_design(base, name, ex, quick) if "ipopt" in solvers else (None, 0)
        best, gap = best_known(results, list(results.values()) + [r for s in solvers for r in mine[s]]
                               + ([dd] if dd is not None else []))
        dgap = _gap_percent(dd, best) if dd is not None else None
        thesis.append(ThesisCase(_case_name(name), name, THESIS_B, results, best, gap, dd, n_dd, dgap))
        starts.append(StartsCase(_case_name(name), name, n_starts, {s: Spread.of(mine[s]) for s in solvers}))
    sweep = _sweeps(replace(base, multistart=0), QUICK_SWEEP if quick else SWEEP, solvers, progress, ex)
    return CompareResult(base.source, solvers, base.objective, base.loop.structure.label, bool(quick), seed,
                         thesis, sweep, starts)


def run(config_path: Path, *, quick=False, n_starts=None, seed=0, solvers=None, executor=None,
        progress=True) -> CompareResult:
    """The comparison on the design config ``config_path`` (``n_starts`` None: STARTS, or
    QUICK_STARTS for a quick run; ``solvers`` None: every one of SOLVERS that imports)."""
    ex = ExecutorSettings.of(executor)
    n = n_starts if n_starts is not None else (QUICK_STARTS if quick else STARTS)
    return run_comparison(problem_from_config(config_path), quick=quick, n_starts=n, seed=seed,
                          solvers=solvers, progress=progress, workers=ex.workers, scheduler=ex.scheduler)
