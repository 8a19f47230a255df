"""Gain design from a design config (docs/formats.md sections 1 and 2).

The answer is the best of a multistart (design/multistart.py): the thesis-style small start
through the reference iterator (its answer polished by the solver, where the iterator applies),
``multistart.count`` seeded random starts (default ``multistart.DEFAULT_RANDOM_STARTS``), each
start one task of the project's executor (``--workers`` / ``--scheduler`` / the config's
``executor:`` block, docs/batches.md). ``--single`` runs the one solve from the configured
start instead. Prints a summary; ``--json`` writes the docs/formats.md section 1 result with the
multistart's record in ``extra.multistart``. Exit code 0 when the result is optimal or feasible
(by the independent recheck), 1 when infeasible, not converged or failed.
"""
from __future__ import annotations

import logging

from ..design.multistart import multistart
from ..design.problem import SOLVERS, problem_from_config
from ..design.solvers import solve
from ..jsonio import write_json
from ..outputs import check_output_file, count_arg
from . import _executor

log = logging.getLogger(__name__)

#: the most random starts ``--starts`` accepts
MAX_STARTS = 1000


def add_arguments(p):
    p.add_argument("config", help="design config (beamnlp-design/1)")
    p.add_argument("--solver", choices=SOLVERS, help="override the config's solver")
    p.add_argument("--json", help="write the result JSON here")
    p.add_argument("--starts", type=count_arg(MAX_STARTS), default=None,
                   help="random starts of the multistart (default: the config's multistart.count, "
                        "else a few)")
    p.add_argument("--single", action="store_true",
                   help="one solve from the configured start (no multistart)")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    _executor.add_arguments(p)


def run(args) -> int:
    problem = problem_from_config(args.config, args.solver)
    workers, scheduler = _executor.settings(args, args.config)
    if args.json:
        check_output_file(args.json, "--json")
    if not args.quiet:
        log.info("designing %s structure on %d plant(s) with %s, objective %s, max_real %s%s",
                    problem.loop.structure.label, len(problem.loops), problem.solver, problem.objective,
                    problem.max_real, "" if args.single else " (multistart)")
    if args.single:
        res = solve(problem)
    else:
        res = multistart(problem, count=args.starts, executor=(workers, scheduler), progress=not args.quiet)
    print(f"status: {res.status} ({res.message})" if res.message else f"status: {res.status}")
    print(f"max Re(lambda) = {res.max_real:.6g}, PI = {res.pi:.6g}, gain norm = {res.gain_norm:.6g}, "
          f"{res.iterations} iterations, {res.wall_time_s:.3f} s")
    ms = res.extra.get("multistart")
    if ms:
        sp = ms["spread"]
        on = f" on the {ms['model_modes']}-mode model" if ms.get("model_modes") else ""
        print(f"multistart: {ms['n_starts']} starts{on}, {sp['successes']} successful, {ms['optimal']} optimal; "
              f"PI min {_f(sp['pi_min'])}, median {_f(sp['pi_median'])}, max {_f(sp['pi_max'])}")
        for rr in ms.get("refined", []):
            print(f"  refined to the whole plant from start {rr['from_start']}: {rr['status']}, "
                  f"PI {_f(rr['pi'])}, {rr['iterations']} iterations, {rr['wall_time_s']:.3f} s")
        oc = res.extra.get("order_continuation")
        if oc:
            print("continuation in model order: " + " -> ".join(
                f"{st['modes']} modes {st['status']} PI {_f(st['pi'])}" for st in oc["stages"]))
    for k, v in res.gains.items():
        print(f"  {k:10s} {v:.6g}" if v is not None else f"  {k:10s} -")
    if res.bound_active:
        print(f"on a gain bound: {', '.join(res.bound_active)} (the bound, not the constraints, sets it)")
    for line in _limits(problem, res):
        print(line)
    if args.json:
        write_json(args.json, res.to_json())
    return 0 if res.success else 1


def _limits(problem, res) -> list:
    """One line per configured physical limit of the design (the noise gains, the peak command):
    its value at the returned gains (the recheck's) against the limit, and whether it binds."""
    rc = res.extra.get("recheck", {}) if res.extra else {}
    rows = []
    for key, what, limit in (("noise_gain", "strain-noise gain", problem.max_noise_gain),
                             ("pot_noise_gain", "pot-noise gain", problem.max_pot_noise_gain),
                             ("peak_command_v", "peak command (V)", (problem.peak_command or {}).get("v_max"))):
        v = rc.get(key)
        if limit is None or v is None:
            continue
        v = max(v) if isinstance(v, list) else v
        binds = v >= limit * (1 - 1e-4)
        rows.append(f"{what}: {v:.6g} of {limit:g}" + (" (on its limit: it sets the design)" if binds else ""))
    return rows


def _f(v):
    return "-" if v is None else f"{v:.6g}"
