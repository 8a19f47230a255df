"""Solver comparison report: IPOPT, the reference iterator and scipy on the same problems.

``beamnlp compare CONFIG --out DIR`` writes DIR/report.md, DIR/results.json and the figures
(PI and time against b, eigenvalue maps, random-start spreads). ``--quick`` runs a small
version (experimental preset only, two b values, 2 random starts) for tests. Progress on
stderr. Exit code 0 when the comparison ran (whatever the solvers' statuses), 2 for bad input.
"""
from __future__ import annotations


from ..design.problem import problem_from_config
from ..errors import InputError
from ..outputs import check_file_vs_dir, check_output_file, count_arg, seed_arg, staged_dir
from ..reports.compare import SOLVERS, run_comparison, write_report
from . import _executor

#: the most random starts per case (``--starts``)
MAX_STARTS = 1000


def add_arguments(p):
    p.add_argument("config", help="design config (beamnlp-design/1): objective, structure, bounds")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--quick", action="store_true", help="small run (for tests)")
    p.add_argument("--starts", type=count_arg(MAX_STARTS), default=None,
                   help=f"random starts per case (default 20; quick 2; at most {MAX_STARTS})")
    p.add_argument("--seed", type=seed_arg, default=0, help="seed of the random starts")
    p.add_argument("--solvers", default=",".join(SOLVERS), help="comma-separated subset of ipopt,reference,scipy")
    p.add_argument("--json", help="also write the results JSON here")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    _executor.add_arguments(p)


def run(args) -> int:
    problem = problem_from_config(args.config)
    solvers = [s.strip() for s in args.solvers.split(",") if s.strip()]
    bad = [s for s in solvers if s not in SOLVERS]
    if bad or not solvers:
        raise InputError(f"--solvers: unknown solver(s) {', '.join(bad) or '(none)'}; use {', '.join(SOLVERS)}",
                         key="--solvers")
    n = args.starts if args.starts is not None else (2 if args.quick else 20)
    if n < 0:
        raise InputError("--starts must be >= 0", key="--starts")
    workers, scheduler = _executor.settings(args, args.config)
    if args.json:
        check_output_file(args.json, "--json")
        check_file_vs_dir(args.json, args.out)
    with staged_dir(args.out) as tmp:          # checked now, filled at the end
        res = run_comparison(problem, quick=args.quick, n_starts=n, seed=args.seed, solvers=solvers,
                             progress=not args.quiet, workers=workers, scheduler=scheduler)
        path = write_report(res, tmp)
    if args.json:
        from ..jsonio import write_json
        write_json(args.json, res)
    from pathlib import Path
    print(f"wrote {Path(args.out) / path.relative_to(tmp)}")
    return 0
