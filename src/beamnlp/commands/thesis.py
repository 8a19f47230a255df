"""Reproduce the thesis's design study (Ch. 7 and 8) with the reference iterator into --out.

Writes OUT/report.md, OUT/results.json (every number in the report) and the figures. Progress
on stderr. Exit 0 when the study's goal holds (``studies.thesis.GOAL``: each solution called feasible
passes the independent recheck; both objectives designed on both presets from the default start
and from at least 4 of 5 small starts; stage two lowers the PI on both presets; the Ch. 8 runs
end with a status and a reason), 1 when the study ran but the goal failed (the report says which).
"""
from __future__ import annotations

import logging
from pathlib import Path

from ..jsonio import write_json


def add_arguments(p):
    p.add_argument("--out", default="results/thesis", help="output folder (default results/thesis)")
    p.add_argument("--quick", action="store_true", help="reduced sweep of b (3 values), no SLSQP cross-check")
    p.add_argument("--json", help="also write results.json here")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    from . import _executor
    _executor.add_arguments(p)


def _print_summary(R) -> None:
    for name, P in R.presets.items():
        ms = P.min_sens
        line = f"{name}: min gain norm {P.min_norm.status}, min sensitivity {ms.status}"
        if P.pi_reduction_percent is not None:
            line += (f"; PI {ms.stage_one.pi:.4g} -> {ms.pi:.4g} (-{P.pi_reduction_percent:.0f} %), "
                     f"gain norm {P.gain_norm_change_percent:+.0f} %")
        print(line)
    for key, d in R.chapter8.items():
        print(f"chapter 8 {key}: {d.status} ({d.reason})")
    for k, v in R.checks.to_json().items():
        print(f"check {k}: {v}")


def run(args) -> int:
    from ..outputs import check_output_file, staged_dir
    from ..reports import thesis as report
    from ..studies import ExecutorSettings
    from ..studies import thesis as study
    from . import _executor

    workers, scheduler = _executor.settings(args)   # --workers/--scheduler, then the environment
    out = Path(getattr(args, "out", None) or "results/thesis")
    if getattr(args, "json", None):
        check_output_file(args.json, "--json")
    quiet = bool(getattr(args, "quiet", False))
    logger = logging.getLogger("beamnlp.studies.thesis")
    level = logger.level
    if quiet:
        logger.setLevel(logging.WARNING)
    try:
        with staged_dir(out) as tmp:        # checked now; the report appears only when the study ends
            R = study.run(quick=bool(getattr(args, "quick", False)), executor=ExecutorSettings(workers, scheduler),
                          progress=not quiet)
            report.write(R, tmp)
    finally:
        logger.setLevel(level)
    _print_summary(R)
    print(f"report -> {out / 'report.md'}")
    if getattr(args, "json", None):
        write_json(args.json, R.to_json())
    ok, fig = R.goal()
    print(f"goal: {'met' if ok else 'NOT met'} ({fig})")
    return 0 if ok else 1
