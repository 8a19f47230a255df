"""Solver comparison report: IPOPT, the reference iterator and scipy on the same problems.

``beamnlp compare CONFIG --out DIR`` writes DIR/report.md, DIR/results.json and the figures
(PI and time against b, eigenvalue maps, random-start spreads). ``--quick`` runs a small
version (experimental preset only, one b of the sweep, 2 random starts) for tests. Progress on
stderr. Exit code 0 when the comparison ran (whatever the solvers' statuses), 2 for bad input.
The study is ``beamnlp.studies.compare``, the report ``beamnlp.reports.compare``.
"""
from __future__ import annotations

from pathlib import Path

from ..design.problem import problem_from_config
from ..errors import InputError
from ..outputs import check_file_vs_dir, check_output_file, count_arg, seed_arg, staged_dir
from ..studies.compare import QUICK_STARTS, SOLVERS, STARTS
from . import _executor

#: the most random starts per case (``--starts``)
MAX_STARTS = 1000


def add_arguments(p):
    p.add_argument("config", help="design config (beamnlp-design/1): objective, structure, bounds")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--quick", action="store_true", help="small run (for tests)")
    p.add_argument("--starts", type=count_arg(MAX_STARTS), default=None,
                   help=f"random starts per case (default {STARTS}; quick {QUICK_STARTS}; at most {MAX_STARTS})")
    p.add_argument("--seed", type=seed_arg, default=0, help="seed of the random starts")
    p.add_argument("--solvers", default=",".join(SOLVERS), help="comma-separated subset of ipopt,reference,scipy")
    p.add_argument("--json", help="also write the results JSON here")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    _executor.add_arguments(p)


def _solvers(text: str) -> list:
    solvers = [s.strip() for s in text.split(",") if s.strip()]
    bad = [s for s in solvers if s not in SOLVERS]
    if bad or not solvers:
        raise InputError(f"--solvers: unknown solver(s) {', '.join(bad) or '(none)'}; use {', '.join(SOLVERS)}",
                         key="--solvers")
    return solvers


def run(args) -> int:
    from ..jsonio import write_json
    from ..reports import compare as report
    from ..studies import ExecutorSettings
    from ..studies import compare as study

    problem_from_config(args.config)           # a bad config: exit 2 before anything is written
    solvers = _solvers(args.solvers)
    if args.starts is not None and args.starts < 0:
        raise InputError("--starts must be >= 0", key="--starts")
    workers, scheduler = _executor.settings(args, args.config)
    if args.json:
        check_output_file(args.json, "--json")
        check_file_vs_dir(args.json, args.out)
    with staged_dir(args.out) as tmp:          # checked now, filled at the end
        result = study.run(args.config, quick=args.quick, n_starts=args.starts, seed=args.seed,
                           solvers=solvers, executor=ExecutorSettings(workers, scheduler),
                           progress=not args.quiet)
        path = report.write(result, tmp)[0]
    if args.json:
        write_json(args.json, result.to_json())
    print(f"wrote {Path(args.out) / path.relative_to(tmp)}")
    return 0 if result.passed else 1
