"""Best known, by default: a design is the best of several starts, run in parallel.

``multistart(problem)`` solves ``problem`` from a set of starts -- the thesis-style small start
(``DesignProblem.start_vector``), seeded random starts (``nlp.random_starts``) and warm restarts
near the best points found -- each start one independent task of one batch of the project's
executor (``beamnlp.executor.run_batch``: a local process pool of the machine's cores, serial
with ``workers=1``, or Dask). The best successful result wins (lowest objective; a certified
``optimal`` one when it is within 1e-6 relative of the lowest). Its ``extra["multistart"]``
records every start (kind, status, PI, objective), how many were certified (``optimal``) and
the spread of the PI over the successful starts (min / median / max).

Same problem + seed -> same starts -> same answer, wherever the tasks run (every start is
drawn here, before the batch; results come back in task order).

Used by ``beamnlp design`` (commands/design.py), the continuation sweeps (design/sweep.py) and
the solver comparison (studies/compare.py).
"""
from __future__ import annotations

import logging
import time
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from .options_check import WARM_START_IPOPT, set_keys
from .problem import DesignProblem, DesignResult, failed_result

log = logging.getLogger(__name__)

#: random starts of the default multistart (``multistart: {count: N}`` in the config overrides).
#: The IPOPT run from the small start is a knife edge: perturbing that start by 1e-13 (relative)
#: moved its answer from PI 27.41 to 127.9 on experimental and from 40.57 to 1099 on example
#: (docs/nlp.md, "Best known"). On experimental the reference chain of the small start wins
#: (25.85; 12 random IPOPT starts: best 316.7); on partial_min_pi random starts do (38.611 from 4
#: of 24, the chain of the small start 1630.4); on example both reach 40.57. Two plain random
#: IPOPT starts are the diversity the default pays for
DEFAULT_RANDOM_STARTS = 2
#: warm restarts: the best successful points so far, perturbed, solved again (a second batch);
#: off by default: they never won (restarts near PI 25.85 ended at 841 and 464 on experimental)
DEFAULT_RESTARTS = 0
#: IPOPT's iteration limit per run inside a multistart (a run's own ``max_iter`` option wins):
#: a start that has not converged by then is one of several, and the longest runs were the ones
#: that ended worst (experimental, small start: 989 iterations in three stages to PI 228.6); the
#: winning runs on the shipped configs took at most 161 per stage (example, random starts)
MULTISTART_MAX_ITER = 200
#: ... and its stall stop (``nlp.IpoptOptions.stall_iterations``, a run's own setting wins): a
#: run whose best feasible log PI has not improved by 1e-4 (relative) for this many iterations
#: stops there, where it would have ended at the cap. 50: on the default start and six seed-0
#: random starts of each shipped config every run ended at the same PI and status as without
#: the stop (30 cut two runs that improved later: partial_min_pi 38.61 -> 8532, experimental
#: 45.94 -> 15688), and it cut the capped crawls (experimental: 200 -> 111 and 162 iterations)
MULTISTART_STALL_ITER = 50
#: IPOPT's strategy from a random start and from a sweep neighbour's solution (when neither the
#: options nor the config set one): the exact-Hessian run alone, no Gauss-Newton stage or fallback
#: (a neighbour's solution is near a minimum: the 11-point b sweep's neighbour runs took 14-200
#: iterations with it, 537-1100 with the default strategy, for the same points). Six seed-0 starts per config
#: (max_iter 200): partial_min_pi 3 of 6 at the best known 38.611 in 4.6 s against 3 of 6 in
#: 7.4 s with the default strategy; experimental best 40.56 in 8.1 s against 28.11 in 16.5 s,
#: where the chain (25.85) wins either way
RANDOM_START_IPOPT = {"strategy": "exact-first", "fallback": False}
#: ... and, from a sweep neighbour's solution (kind ``neighbour``), IPOPT's barrier parameter
#: starts small: the start is a neighbour's minimum, so the default mu_init = 0.1 first pushes
#: the iterate back into the interior and IPOPT then walks the barrier down again. Marching the
#: 11-point b sweep of configs/experimental.yaml up from b = 2.5's 25.85: 40.39, 65.89, 109.1,
#: 173.5, all ``optimal``, in 19-56 iterations per point, against 40.39, 65.89, 156.0, 293.1 (the
#: last two ``feasible``) in 45-70 with the default (docs/nlp.md, "Sweeps by continuation"). A run
#: from it that fails is tried once more without it (kind ``neighbour-retry``, ``design.sweep``).
#: IPOPT's bound push is small too (1e-8 instead of 0.01, absolute and relative): by default IPOPT
#: moves the start 1 % inside any bound, which loses a warm start whose gains sit on a bound;
#: with the compiled kernels the 11-point sweep of configs/experimental.yaml gave 5.546 7.311
#: 8.826 at b = 1.25 ... 1.75 with it against 9.521 (three times) without, and the example's
#: b = 3.5 183.1 against 1.035e4 (its b = 2.75 ... 3.25 within 3 %; docs/nlp.md). Each key that
#: the caller or the config sets wins over its value here.
NEIGHBOUR_IPOPT = WARM_START_IPOPT
#: ... and the second rule of their stall stop (``nlp.IpoptOptions.stall_valid_iterations``, a
#: run's own setting wins): such a run ends once this many iterates in a row, feasible or not,
#: have not lowered the best log PI of the iterates the recheck would accept. 100: simulated on
#: 12 seed-1000 random starts per shipped config (docs/nlp.md "Speed"), it cut 20-29 % of the
#: iterations on the two presets and 2 % on partial_min_pi, and changed the answer of no run
#: that ended below PI 600 (80 cut two: example 50.59, experimental 316.5)
RANDOM_START_STALL_VALID = 100
#: ... which a sweep point's own chain (kind ``reference-chain-sweep``) takes too, for its IPOPT
#: run from the iterator's answer (eleventh session): on the 11 b values of configs/experimental.yaml
#: those runs took 2.41 s against 2.85 s (one serial pass), each ending at the same PI, and both
#: presets' 11-point sweeps gave the same values and the same winning starts
SWEEP_CHAIN_STALL_VALID = True
#: relative size of a warm restart's perturbation (gains x 10^U(-r, r))
RESTART_SPREAD = 0.15
#: seed of the default random starts (``multistart: {seed: S}`` overrides)
DEFAULT_SEED = 0


@dataclass
class Start:
    """One starting point of a multistart: where it comes from and the gains."""

    kind: str                      # default | reference-chain (-full, -sweep) | random | restart |
    #                                neighbour (-retry) | given
    G: np.ndarray
    label: str = ""


@dataclass
class StartRun:
    """What one start gave (a row of ``extra["multistart"]["starts"]``)."""

    index: int
    kind: str
    label: str
    status: str
    pi: float
    gain_norm: float
    objective_value: float
    max_real: float
    iterations: int
    wall_time_s: float
    #: the solver's own word on how the run ended (e.g. IPOPT's return status, with the stall
    #: stop's rule when that ended it)
    message: str = ""


@dataclass
class Spread:
    """PI over the successful starts."""

    successes: int
    optimal: int
    pi_min: float | None
    pi_median: float | None
    pi_max: float | None


@dataclass
class MultistartRecord:
    """The multistart of a design: every start, the certified count and the spread."""

    solver: str
    seed: int
    n_starts: int
    optimal: int
    best_index: int
    spread: Spread
    starts: list = field(default_factory=list)      # list[StartRun]
    wall_time_s: float = 0.0

    def to_json(self) -> dict:
        return asdict(self)


def objective_value(res: DesignResult, objective: str | None = None) -> float:
    """The value the design minimises, from a result: PI, gain norm or -stiffness (inf if not finite)."""
    objective = objective or res.objective
    if objective == "sensitivity":
        v = res.pi
    elif objective == "gain_norm":
        v = res.gain_norm
    elif objective == "stiffness":
        k = res.extra.get("stiffness_lb_in_per_rad")
        v = -k if k is not None else np.inf
    else:
        raise ValueError(f"unknown objective {objective!r}")
    return float(v) if v is not None and np.isfinite(v) else np.inf


def pick_best(results: list, objective: str):
    """Index of the best successful result (lowest objective; optimal preferred within 1e-6
    relative), else of the first result with the best status order, else 0."""
    ok = [i for i, r in enumerate(results) if isinstance(r, DesignResult) and r.success
          and np.isfinite(objective_value(r, objective))]
    if not ok:
        order = {"infeasible": 0, "not_converged": 1, "feasible": 2, "failed": 3}
        cand = [i for i, r in enumerate(results) if isinstance(r, DesignResult)]
        return min(cand, key=lambda i: order.get(results[i].status, 9)) if cand else 0
    f_best = min(objective_value(results[i], objective) for i in ok)
    near = [i for i in ok if objective_value(results[i], objective) <= f_best + 1e-6 * max(1.0, abs(f_best))]
    return min(near, key=lambda i: (results[i].status != "optimal", objective_value(results[i], objective)))


# ---------------------------------------------------------------------- one start
def single_start_problem(problem: DesignProblem, G) -> DesignProblem:
    """``problem`` started at gains G, with its own multistart off."""
    return replace(problem, start=problem.loop.gains_dict(np.asarray(G, dtype=float)), multistart=0)


def solve_from(problem: DesignProblem, G, solver: str | None = None, options: dict | None = None) -> DesignResult:
    """One solve of ``problem`` from gains G (no internal multistart)."""
    from .solvers import solve

    solver = solver or problem.solver
    opts = dict(options or {})
    if solver in ("ipopt", "scipy"):
        opts["multistart"] = 0
    # one start is no evidence of infeasibility: ``multistart`` gathers it once for all starts
    opts.setdefault("infeasibility_evidence", False)
    return solve(single_start_problem(problem, G), solver, **opts)


#: the kinds of start that run ``reference_chain``: the design's small start (iterator capped at
#: CHAIN_REFERENCE_MAX_ITER_PI), the full iterator, and a sweep point's own start (capped
#: iterator, then IPOPT's exact-Hessian run only: the sweep's marches go on from it, see
#: ``design.sweep``)
CHAIN_KINDS = ("reference-chain", "reference-chain-full", "reference-chain-sweep")
#: start kinds submitted after the others (``run_starts``)
SUBMIT_LAST = CHAIN_KINDS


def _start_task(task) -> DesignResult:
    """One start of a batch (top level, so that a process pool or Dask can run it)."""
    problem, G, solver, options = task[:4]
    kind = task[4] if len(task) > 4 else "given"
    if kind in CHAIN_KINDS:
        cap = None if kind == "reference-chain-full" else CHAIN_REFERENCE_MAX_ITER_PI
        if kind == "reference-chain-sweep" and solver == "ipopt" and SWEEP_CHAIN_STALL_VALID and \
                not _user_sets(problem, options, "stall_valid_iterations"):
            options = {**(options or {}), "stall_valid_iterations": RANDOM_START_STALL_VALID}
        return reference_chain(problem, G, solver, options, reference_max_iter_pi=cap,
                               fallback=kind != "reference-chain-sweep")
    if kind in ("random", "neighbour", "neighbour-retry") and solver == "ipopt":
        if not _user_sets(problem, options, "strategy"):
            options = {**RANDOM_START_IPOPT, **(options or {})}
        if not _user_sets(problem, options, "stall_valid_iterations"):
            options = {**(options or {}), "stall_valid_iterations": RANDOM_START_STALL_VALID}
        if kind == "neighbour":
            options = {**(options or {}), **{k: v for k, v in NEIGHBOUR_IPOPT.items()
                                              if not _user_sets(problem, options, k)}}
    if kind in ("neighbour", "neighbour-retry") and solver == "ipopt":
        options = whole_plant_start(problem, options)
    return solve_from(problem, G, solver, options)


def whole_plant_start(problem: DesignProblem, options):
    """``options`` for a run that starts from an answer on the whole plant (a sweep neighbour's,
    the reference iterator's): no continuation in model order (``nlp.order_ladder``), which
    would start the coarsest model from it instead, unless the caller or config sets it."""
    if _user_sets(problem, options, "order_continuation"):
        return options
    return {**(options or {}), "order_continuation": False}


def _user_sets(problem: DesignProblem, options, key: str) -> bool:
    """Whether the caller's ``options`` or the config's ``solver_options`` set ``key`` (an IPOPT
    option also as ``ipopt.<key>``)."""
    return key in set_keys(options, problem.solver_options)


def capped_options(problem: DesignProblem, solver: str, options=None):
    """``options`` with IPOPT's ``max_iter`` at MULTISTART_MAX_ITER and its stall stop at
    MULTISTART_STALL_ITER, each unless the caller or the config sets it (every run of a
    multistart or a sweep is one of several)."""
    if solver != "ipopt":
        return options
    out = dict(options or {})
    if not _user_sets(problem, options, "max_iter"):
        out["max_iter"] = MULTISTART_MAX_ITER
    if not _user_sets(problem, options, "stall_iterations"):
        out["stall_iterations"] = MULTISTART_STALL_ITER
    return out


#: the reference iterator's stage-two cap in the chain of a design's small start
#: (``reference.Options.max_iter_pi``; the config's own setting wins): there the chain needs a
#: feasible start in the right basin, the solver goes on from it, and random starts run beside
#: it. Capped at 20 PI steps the example preset's chain reached the same certified 42.68411 in
#: 1.1 s against 3.2 s with the iterator's full 400 (iterator 52.51 instead of 48.18);
#: experimental (25.8514) and partial_min_pi (1630.4) are unchanged, their iterator stops before
#: 20. A sweep's own starts (kind ``reference-chain-sweep``) are capped too since the sweep's
#: marches (``design.sweep``); before them, with one batched pass per direction, the capped chain
#: ended worse at four of the 11 b values (b = 3.5: 595.3 against 375.8), so they had kept the full
#: iterator (kind ``reference-chain-full``, still available)
CHAIN_REFERENCE_MAX_ITER_PI = 20

#: constraints the reference iterator does not handle and the chain leaves to the solver
SOLVER_ONLY = ("peak_command", "max_pot_noise_gain")


def _solver_only(problem: DesignProblem) -> dict:
    """The SOLVER_ONLY constraints ``problem`` sets (name -> value)."""
    return {k: getattr(problem, k) for k in SOLVER_ONLY if getattr(problem, k) is not None}


def _reference_run(problem: DesignProblem, G, max_iter_pi=None):
    """(the iterator's run from G, the candidate it gives ``problem``): the run is on ``problem``
    without the constraints the iterator does not handle (``SOLVER_ONLY``: the peak command, the
    pot-noise gain), and its answer is rechecked on the whole problem (``make_result``): a
    candidate only when it meets those too."""
    own = _solver_only(problem)
    ref_opts = {} if max_iter_pi is None or _user_sets(problem, problem.solver_options.get("reference") or {},
                                                        "max_iter_pi") else {"max_iter_pi": int(max_iter_pi)}
    if not own:
        ref = solve_from(problem, G, "reference", ref_opts)
        return ref, ref
    from .problem import make_result
    ref = solve_from(replace(problem, **{k: None for k in own}), G, "reference", ref_opts)
    if not ref.success:
        return ref, ref
    cand = make_result(problem, problem.loop.gains_vector(ref.gains), solver="reference",
                       status_hint=ref.status, wall=ref.wall_time_s, iterations=ref.iterations,
                       message=ref.message + "; rechecked with " + ", ".join(own),
                       nfev=ref.function_evaluations, extra=ref.extra)
    return ref, cand


def reference_chain(problem: DesignProblem, G, solver: str, options=None,
                    reference_max_iter_pi: int | None = None, fallback: bool = True) -> DesignResult:
    """The thesis's iterator from G, then ``solver`` from its answer (phase 1 off: the answer
    is feasible already, and phase 1's push 0.2 1/s inside moved it into a worse basin: on the
    experimental preset with the thesis set, PI 32.45 -> 127.9 with it, 25.85 without).

    Returns the better of the two (``pick_best``); the result names the solver that made it.
    When the iterator finds nothing from G, ``solver`` runs from G itself instead. A peak
    command and a pot-noise bound are left out of the iterator's run and kept for the solver's
    (``_reference_run``): the solver starts from the iterator's answer whether or not it meets them.
    ``reference_max_iter_pi`` caps the iterator's stage two (CHAIN_REFERENCE_MAX_ITER_PI).
    ``fallback=False`` leaves out IPOPT's second run (its default strategy, when the exact-Hessian
    run from the iterator's answer is not certified): a sweep point's own start, which the
    sweep's marches go on from."""
    if solver == "reference":
        return solve_from(problem, G, "reference")
    ref, cand = _reference_run(problem, G, reference_max_iter_pi)
    chain = {"reference": {"status": ref.status, "pi": ref.pi, "wall_time_s": ref.wall_time_s}}
    if reference_max_iter_pi is not None:
        chain["reference"]["max_iter_pi"] = ref.extra.get("options", {}).get("max_iter_pi")
    if _solver_only(problem) and ref.success:
        rc = cand.extra.get("recheck", {})
        if problem.peak_command is not None:
            chain["reference"]["peak_command_v"] = rc.get("peak_command_v")
            chain["reference"]["meets_peak_command"] = cand.success
        if problem.max_pot_noise_gain is not None:
            chain["reference"]["pot_noise_gain"] = rc.get("pot_noise_gain")
        chain["reference"]["meets_solver_only_constraints"] = cand.success
    if not ref.success:
        chain["note"] = f"the reference iterator ended {ref.status}; {solver} ran from the start itself"
        runs, cands = [solve_from(problem, G, solver, options)], []
    else:
        opts = dict(options or {})
        G_ref = problem.loop.gains_vector(ref.gains)
        runs, cands = [], ([cand] if cand.success else [])
        if solver == "ipopt":
            opts.setdefault("phase1", False)
            opts = whole_plant_start(problem, opts)
            if not _user_sets(problem, opts, "strategy"):
                # from a feasible point near a minimum, the exact-Hessian run alone first; the
                # solver's default strategy only when that is not certified (``optimal``: IPOPT's
                # test, the recheck and the independent KKT test). Experimental preset: 75 iterations,
                # PI 32.45 -> 25.85 certified, against 250 for the default strategy to the same point;
                # partial_min_pi: the exact run stays at 1342.6, the default strategy reaches 39.78
                runs.append(solve_from(problem, G_ref, solver, {**opts, "strategy": "exact-first", "fallback": False}))
        if not runs or (fallback and runs[0].status != "optimal"):
            runs.append(solve_from(problem, G_ref, solver, opts))
    both = runs + cands
    best = both[pick_best(both, problem.objective)]
    chain[solver] = [{"status": r.status, "pi": r.pi, "wall_time_s": r.wall_time_s} for r in runs]
    extra = {**best.extra, "chain": chain}
    return replace(best, extra=extra, wall_time_s=ref.wall_time_s + sum(r.wall_time_s for r in runs))


def _settings(executor):
    """(workers, scheduler) from ``executor``: None, an int (workers), a (workers, scheduler)
    pair, a mapping with those keys, or an object with those attributes."""
    if executor is None:
        return None, None
    if isinstance(executor, int) and not isinstance(executor, bool):
        return executor, None
    if isinstance(executor, tuple):
        return executor
    if isinstance(executor, dict):
        return executor.get("workers"), executor.get("scheduler")
    return getattr(executor, "workers", None), getattr(executor, "scheduler", None)


def run_starts(problem: DesignProblem, starts: list, *, solver: str | None = None, options=None,
               executor=None, progress=False, desc="multistart") -> list:
    """Every start of ``starts`` solved as one batch; DesignResults in start order. A start
    whose task raised becomes a ``failed`` result naming the error (a bad option -- an
    ``InputError`` -- is re-raised: that is bad input, not a failed solve; ``task_result``)."""
    from ..executor import run_batch

    solver = solver or problem.solver
    workers, scheduler = _settings(executor)
    # chains last: a pool hands out tasks in submission order, and a chain (from the iterator's
    # feasible answer) is usually the shortest task, so it fills in behind the random starts;
    # the results come back in start order all the same
    order = sorted(range(len(starts)), key=lambda i: (starts[i].kind in SUBMIT_LAST, i))
    tasks = [(problem, starts[i].G, solver, options, starts[i].kind) for i in order]
    keys = [f"{desc} {i} ({starts[i].kind})" for i in order]
    got = run_batch(_start_task, tasks, workers=workers, scheduler=scheduler, desc=desc, keys=keys,
                    progress=progress)
    out = [None] * len(starts)
    for i, r in zip(order, got):
        out[i] = r
    return [task_result(r, problem, solver) for r in out]


def task_result(r, problem: DesignProblem, solver: str) -> DesignResult:
    """A design task's slot of a batch as a DesignResult: a task that raised is a ``failed``
    result naming the error, except a bad option (an ``InputError``), which is re-raised:
    that is bad input, not a failed solve."""
    from ..errors import InputError
    from ..executor import TaskError

    if isinstance(r, TaskError):
        if isinstance(r.exception, InputError):
            raise r.exception
        return failed_result(problem, solver, f"task failed: {r.error}")
    return r


# ---------------------------------------------------------------------- the start set
def chain_applies(problem: DesignProblem, solver: str) -> bool:
    """Whether ``reference_chain`` can start ``solver`` on ``problem``: the reference iterator
    handles its objective and constraints (no noise bound; a peak command it leaves to the solver,
    ``reference_chain``) and is not the solver."""
    return solver != "reference" and problem.objective in ("sensitivity", "gain_norm") \
        and problem.max_noise_gain is None


def default_starts(problem: DesignProblem, count: int, seed: int, solver: str = "ipopt") -> list:
    """The thesis-style small start -- for IPOPT and scipy as the reference iterator's answer
    from it polished by the solver (``reference_chain``, when the problem is one the reference
    iterator solves), else the solver run from it directly -- then ``count`` seeded random starts.

    Why not the direct run from the small start as well, where the chain applies: it never won
    on the shipped sensitivity configs and was each time the longest task (IPOPT from the small
    start: experimental PI 228.6 in 700 iterations, example 1.4e5, partial_min_pi 1742; the
    chain: 25.85, 48.18, 39.78; docs/nlp.md, "Best known"). Its outcome is a knife edge: a
    1e-13 relative change of the start moves it by a factor of five and more."""
    from .nlp import random_starts

    G0 = problem.start_vector()
    label = "configured start" if problem.start else "small gains"
    if chain_applies(problem, solver):
        out = [Start("reference-chain", G0, f"reference iterator's answer from the {label}, then {solver}")]
    else:
        out = [Start("default", G0, label)]
    # a random start is one run of the solver from it (the chain from a random start as well,
    # tried before, doubled the cost for next to nothing: on experimental its 12 starts' best
    # was PI 238.8, on example 40.5706 against 40.5716 from plain IPOPT starts, 0.003 % lower)
    out += [Start("random", G, f"random {k + 1} (seed {seed})")
            for k, G in enumerate(random_starts(problem, count, seed))]
    return out


def restart_starts(problem: DesignProblem, results: list, count: int, seed: int) -> list:
    """Warm restarts: the ``count`` best distinct successful points, their free gains
    multiplied by 10^U(-RESTART_SPREAD, RESTART_SPREAD) (seeded), within the bounds."""
    obj = problem.objective
    ok = sorted((r for r in results if r.success and np.isfinite(objective_value(r, obj))),
                key=lambda r: objective_value(r, obj))
    picked = []
    for r in ok:
        if all(abs(objective_value(r, obj) - objective_value(q, obj)) > 1e-4 * abs(objective_value(q, obj))
               for q in picked):
            picked.append(r)
        if len(picked) >= count:
            break
    rng = np.random.default_rng([int(seed), 7919])
    lo, hi = problem.bounds_arrays()
    fixed = {problem.names.index(k) for k in problem.fixed} | {0}
    out = []
    for k, r in enumerate(picked):
        G = problem.loop.gains_vector(r.gains)
        f = 10 ** rng.uniform(-RESTART_SPREAD, RESTART_SPREAD, size=len(G))
        for i in fixed:
            f[i] = 1.0
        out.append(Start("restart", np.clip(G * f, lo, hi),
                         f"restart near {r.status} PI {r.pi:.4g}"))
    return out


# ---------------------------------------------------------------------- the multistart
def multistart(problem: DesignProblem, *, solver: str | None = None, count: int | None = None,
               seed: int | None = None, restarts: int = DEFAULT_RESTARTS, options: dict | None = None,
               executor=None, progress: bool = False, extra_starts: list | None = None) -> DesignResult:
    """The best of the default start, ``count`` random starts (default: the config's
    ``multistart.count`` when given, else ``DEFAULT_RANDOM_STARTS``), ``extra_starts`` and
    ``restarts`` warm restarts of the best of those, each start one task of ``executor``'s
    batches. Returns the winning DesignResult with ``extra["multistart"]`` (MultistartRecord
    as JSON) and ``wall_time_s`` the multistart's own wall time."""
    t0 = time.perf_counter()
    solver = solver or problem.solver
    if count is None:
        count = problem.multistart if problem.multistart_set else DEFAULT_RANDOM_STARTS
    count = int(count)
    seed = problem.seed if seed is None else int(seed)
    ladder = []
    if solver == "ipopt":
        from .nlp import check_ipopt_options, order_ladder
        check_ipopt_options(problem, options)        # a bad option: one message, not one per start
        ladder = order_ladder(problem, options)
    if ladder:
        return _multistart_by_order(problem, ladder, solver, count, seed, restarts, options, executor,
                                    progress, extra_starts, t0)
    options = capped_options(problem, solver, options)
    starts, results = _starts_and_results(problem, solver, count, seed, restarts, options, executor,
                                          progress, extra_starts)
    return _assemble(problem, solver, seed, starts, results, time.perf_counter() - t0)


def _starts_and_results(problem, solver, count, seed, restarts, options, executor, progress, extra_starts):
    starts = default_starts(problem, count, seed, solver) + list(extra_starts or [])
    results = run_starts(problem, starts, solver=solver, options=options, executor=executor,
                         progress=progress, desc=f"design starts ({solver})")
    if restarts > 0:
        more = restart_starts(problem, results, restarts, seed)
        if more:
            results += run_starts(problem, more, solver=solver, options=options, executor=executor,
                                  progress=progress, desc=f"design restarts ({solver})")
            starts += more
    return starts, results


#: a multistart of a plant with more modes than ``nlp.ORDER_DIRECT_MAX_MODES`` runs its starts on
#: the coarsest model of its ladder (``nlp.order_ladder``) and refines up to this many of their
#: best distinct successful answers up the ladder to the whole plant, one task each ...
ORDER_REFINE = 2
#: ... those whose objective is within this factor of the best's (when positive). On the
#: experimental preset with 20 modes the second-best coarse answer, PI 4140 against 219.1,
#: took 7.5 s to refine (400 iterations, `feasible` 2.1e4) where the best took 2.0 s
ORDER_REFINE_WITHIN = 1.5


#: the multistart by continuation in model order runs its coarse starts and their refinements as
#: one growing batch (``_coarse_and_refined``); False: two batches, the coarse starts, then the
#: refinements (the same results, ``tests/test_order.py``)
ORDER_PIPELINE = True


def _to_refine(results, obj) -> list:
    """The coarse starts to refine: the ORDER_REFINE best distinct successful answers, those
    within ORDER_REFINE_WITHIN of the best (indices into ``results``, best first)."""
    ok = sorted((i for i, r in enumerate(results) if r.success and np.isfinite(objective_value(r, obj))),
                key=lambda i: (objective_value(results[i], obj), i))
    picked = []
    for i in ok:
        v = objective_value(results[i], obj)
        if picked and v > 0 and v > ORDER_REFINE_WITHIN * objective_value(results[picked[0]], obj):
            break
        if all(abs(v - objective_value(results[j], obj)) > 1e-6 * max(1.0, abs(v)) for j in picked):
            picked.append(i)
        if len(picked) == ORDER_REFINE:
            break
    return picked


def _refine_start(coarse, starts, results, i, modes) -> Start:
    return Start("order-refine", coarse.loop.gains_vector(results[i].gains),
                 f"the {modes}-mode answer of start {i} ({starts[i].label}), refined")


def _coarse_and_refined(problem, coarse, starts, solver, copts, fine, modes, executor, progress):
    """The coarse starts and the refinements as one growing batch (``executor.run_dynamic``):
    the chain's coarse answer -- the best of the coarse starts on the shipped presets -- is
    refined as soon as it is in, beside the random starts still running; once every coarse
    answer is in, the picked ones (``_to_refine``, the same rule as two batches) that are not
    refined yet join the batch. A refinement started early whose start is not picked is left
    out of the result (it cost a worker's time, nothing else), so the result is that of two
    batches. Returns (coarse results, picked, their Starts, their refined results, the starts
    refined early but not picked)."""
    from ..executor import TaskError, run_dynamic

    n = len(starts)
    obj = problem.objective
    order = sorted(range(n), key=lambda i: (starts[i].kind not in CHAIN_KINDS, i))   # chains first
    tasks = [(coarse, starts[i].G, solver, copts, starts[i].kind) for i in order]
    keys = [f"design start {i} ({starts[i].kind}, {modes} modes)" for i in order]
    results = [None] * n
    # start index -> (task index, Start) of its refinement: every task added is a refinement,
    # so the k-th one added is task n + k
    where = {}
    state = {"left": n, "picked": None}

    def refine_task(i):
        st = _refine_start(coarse, starts, results, i, modes)
        where[i] = (n + len(where), st)
        return ((problem, st.G, solver, fine, st.kind), f"design refinement of start {i}", -1)

    def more(ti, r):
        if ti >= n:
            return []
        i = order[ti]
        results[i] = task_result(r, coarse, solver)
        state["left"] -= 1
        new = []
        if starts[i].kind in CHAIN_KINDS and results[i].success and np.isfinite(objective_value(results[i], obj)):
            new.append(refine_task(i))
        if state["left"] == 0:
            state["picked"] = _to_refine(results, obj)
            new += [refine_task(j) for j in state["picked"] if j not in where]
        return new

    workers, scheduler = _settings(executor)
    out = run_dynamic(_start_task, tasks, more=more, keys=keys, workers=workers, scheduler=scheduler,
                      progress=progress, desc=f"design starts and refinement ({solver})")
    picked = state["picked"] or []
    refine = [where[i][1] for i in picked]
    slots = [out[where[i][0]] for i in picked]
    # a worker that died broke the pool, and every refinement sent to it after that failed with
    # it: those run again on a new pool, as the second of two batches would have
    lost = [k for k, r in enumerate(slots) if isinstance(r, TaskError) and "BrokenProcessPool" in r.error]
    again = run_starts(problem, [refine[k] for k in lost], solver=solver, options=fine, executor=executor,
                       progress=progress, desc=f"design refinement ({solver})") if lost else []
    redo = dict(zip(lost, again))
    refined = [redo[k] if k in redo else task_result(r, problem, solver) for k, r in enumerate(slots)]
    unused = sorted(i for i in where if i not in picked)
    if unused:
        log.info("multistart: the early refinement of start(s) %s was not needed (not among the best "
                 "coarse answers)", unused)
    return results, picked, refine, refined, unused


def _multistart_by_order(problem, ladder, solver, count, seed, restarts, options, executor, progress,
                         extra_starts, t0) -> DesignResult:
    """The multistart by continuation in model order: every start (the chain, the random
    starts) on the coarsest model ``ladder[0]``, then the ORDER_REFINE best distinct successful
    answers refined on the finer models and the whole plant (``nlp.solve`` with
    ``order_warm_start``); the best refined design wins. The coarse starts and the refinements
    are one growing batch (``_coarse_and_refined``: the chain's coarse answer is refined while
    the random starts still run; ``ORDER_PIPELINE``), or with warm restarts two batches. Measured on the
    experimental preset with 20 modes (docs/nlp.md, "Continuation in model order"): the random
    starts run on the whole plant took 7.7 and 8.0 s each and ended at PI 7.8e4 and 5.0e4.
    ``extra["multistart"]`` is the coarse multistart's record (``model_modes``) with the
    refined runs (``refined``). When no refined design succeeds, the ordinary multistart of
    the whole plant runs instead (it gathers the evidence an ``infeasible`` status needs)."""
    from .nlp import _plant_modes, coarse_problem
    coarse = coarse_problem(problem, ladder[0])
    opts = {**(options or {}), "order_continuation": False}
    copts = capped_options(coarse, solver, opts)
    obj = problem.objective
    fine = {**(options or {}), "order_continuation": list(ladder[1:]) or False, "order_warm_start": True}
    fine = capped_options(problem, solver, fine)
    if ORDER_PIPELINE and restarts <= 0:
        starts = default_starts(coarse, count, seed, solver) + list(extra_starts or [])
        results, picked, refine, refined, unused = _coarse_and_refined(problem, coarse, starts, solver, copts,
                                                                       fine, ladder[0], executor, progress)
    else:
        unused = []
        starts, results = _starts_and_results(coarse, solver, count, seed, restarts, copts, executor, progress,
                                              extra_starts)
        picked = _to_refine(results, obj)
        refine = [_refine_start(coarse, starts, results, i, ladder[0]) for i in picked]
        refined = run_starts(problem, refine, solver=solver, options=fine, executor=executor, progress=progress,
                             desc=f"design refinement ({solver})") if refine else []
    if not any(r.success for r in refined):
        log.warning("multistart: no design on the %d-mode model refined to the whole plant; the whole "
                    "plant's own multistart runs instead", ladder[0])
        out = multistart(problem, solver=solver, count=count, seed=seed, restarts=restarts, options=opts,
                         executor=executor, progress=progress, extra_starts=extra_starts)
        out.extra["multistart"]["order_continuation_failed"] = [
            {"from_start": i, "status": r.status, "pi": r.pi} for i, r in zip(picked, refined)]
        return replace(out, wall_time_s=time.perf_counter() - t0)
    bi = pick_best(refined, obj)
    best = refined[bi]
    rec = _assemble(coarse, solver, seed, starts, results, 0.0)        # a coarse start succeeded: no evidence runs
    ms = dict(rec.extra["multistart"])
    ms["model_modes"] = ladder[0]
    ms["refined"] = [{"from_start": i, "label": s.label, "status": r.status, "pi": float(r.pi),
                      "objective_value": objective_value(r, obj), "iterations": int(r.iterations),
                      "wall_time_s": float(r.wall_time_s)} for i, s, r in zip(picked, refine, refined)]
    ms["refined_best"] = bi
    if unused:
        ms["refined_early_unused"] = unused
    ms["wall_time_s"] = time.perf_counter() - t0
    ms["total_iterations"] += sum(r.iterations for r in refined)
    ms["total_function_evaluations"] += sum(r.function_evaluations for r in refined)
    msg = (best.message + f"; the best of {len(starts)} starts on the {ladder[0]}-mode model "
           f"({ms['spread']['optimal']} certified there), refined from start {picked[bi]} by continuation "
           f"in model order, {' -> '.join(str(c) for c in ladder + [_plant_modes(problem)])} modes")
    log.info("multistart: %d starts on the %d-mode model, %d refined to the whole plant, best %s (%s)",
             len(starts), ladder[0], len(refine), best.pi, best.status)
    return replace(best, extra={**best.extra, "multistart": ms}, message=msg, wall_time_s=time.perf_counter() - t0)


def _with_evidence(problem, solver, starts, results, bi):
    """No start succeeded: the best max Re(lambda) from the starts and their end points (at
    least 10, ``nlp.infeasibility_evidence``) decides between infeasible and not_converged."""
    from .nlp import infeasibility_evidence
    from .problem import make_result

    ends = [problem.loop.gains_vector(r.gains) for r in results if all(v is not None for v in r.gains.values())]
    best = results[bi]
    try:
        evd = infeasibility_evidence(problem, [s.G for s in starts] + ends, seed=problem.seed)
    except RuntimeError as exc:
        log.warning("multistart: no infeasibility evidence: %s", exc)
        return best
    G = problem.loop.gains_vector(best.gains) if best.gains and all(
        v is not None for v in best.gains.values()) else np.full(problem.loop.n_gains, np.nan)
    extra = dict(best.extra)
    extra["infeasibility_evidence"] = evd
    extra["best_max_real"] = evd["best_max_real"]
    extra["best_max_real_gains"] = evd["gains"]
    return make_result(problem, G, solver=best.solver, status_hint="infeasible", wall=best.wall_time_s,
                       iterations=best.iterations, message=best.message, nfev=best.function_evaluations,
                       extra=extra)


def _assemble(problem, solver, seed, starts, results, wall) -> DesignResult:
    obj = problem.objective
    bi = pick_best(results, obj)
    if not any(r.success for r in results) and any(r.status in ("infeasible", "not_converged") for r in results):
        results = list(results)
        results[bi] = _with_evidence(problem, solver, starts, results, bi)
    runs = [StartRun(index=i, kind=s.kind, label=s.label, status=r.status, pi=float(r.pi),
                     gain_norm=float(r.gain_norm), objective_value=objective_value(r, obj),
                     max_real=float(r.max_real), iterations=int(r.iterations),
                     wall_time_s=float(r.wall_time_s), message=str(r.message))
            for i, (s, r) in enumerate(zip(starts, results))]
    ok = [r for r in results if r.success and np.isfinite(r.pi)]
    pis = np.array([r.pi for r in ok])
    spread = Spread(successes=len(ok), optimal=sum(r.status == "optimal" for r in results),
                    pi_min=float(pis.min()) if len(pis) else None,
                    pi_median=float(np.median(pis)) if len(pis) else None,
                    pi_max=float(pis.max()) if len(pis) else None)
    rec = MultistartRecord(solver=solver, seed=seed, n_starts=len(starts), optimal=spread.optimal,
                           best_index=bi, spread=spread, starts=runs, wall_time_s=wall)
    best = results[bi]
    extra = dict(best.extra)
    extra["multistart"] = rec.to_json()
    msg = best.message + (f"; best of {len(starts)} starts (start {bi}: {starts[bi].label}), "
                          f"{spread.optimal} certified optimal")
    log.info("multistart: %d starts, %d successful, %d optimal, PI %s ... %s, best %s", len(starts),
             spread.successes, spread.optimal, spread.pi_min, spread.pi_max, best.pi)
    extra["multistart"]["total_iterations"] = sum(r.iterations for r in results)
    extra["multistart"]["total_function_evaluations"] = sum(r.function_evaluations for r in results)
    return replace(best, extra=extra, message=msg, wall_time_s=wall)
