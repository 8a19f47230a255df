"""Gain design from a design config (SPEC.md sections 1 and 2).

Prints a summary; ``--json`` writes the SPEC.md section 1 result. Exit code 0 when the
result is optimal or feasible (by the independent recheck), 1 when infeasible or failed.
"""
from __future__ import annotations

import sys

from ..design.problem import SOLVERS, problem_from_config
from ..design.solvers import solve
from ..jsonio import write_json
from ..outputs import check_output_file


def add_arguments(p):
    p.add_argument("config", help="design config (beamnlp-design/1)")
    p.add_argument("--solver", choices=SOLVERS, help="override the config's solver")
    p.add_argument("--json", help="write the result JSON here")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")


def run(args) -> int:
    problem = problem_from_config(args.config, args.solver)
    if args.json:
        check_output_file(args.json, "--json")
    if not args.quiet:
        print(f"designing {problem.loop.structure.label} structure on {len(problem.loops)} plant(s) "
              f"with {problem.solver}, objective {problem.objective}, max_real {problem.max_real}",
              file=sys.stderr)
    res = solve(problem)
    print(f"status: {res.status} ({res.message})" if res.message else f"status: {res.status}")
    print(f"max Re(lambda) = {res.max_real:.6g}, PI = {res.pi:.6g}, gain norm = {res.gain_norm:.6g}, "
          f"{res.iterations} iterations, {res.wall_time_s:.3f} s")
    for k, v in res.gains.items():
        print(f"  {k:10s} {v:.6g}" if v is not None else f"  {k:10s} -")
    if res.bound_active:
        print(f"on a gain bound: {', '.join(res.bound_active)} (the bound, not the constraints, sets it)")
    if args.json:
        d = res.to_json()
        write_json(args.json, d)
    return 0 if res.success else 1
