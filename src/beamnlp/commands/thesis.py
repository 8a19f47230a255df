"""Reproduce the thesis's design study (Ch. 7 and 8) with the reference iterator into --out.

Writes OUT/report.md, OUT/results.json (every number in the report) and the figures. Progress
on stderr. Exit 0 when the study's goal holds (``reports.thesis.GOAL``: each solution called feasible
passes the independent recheck; both objectives designed on both presets from the default start
and from at least 4 of 5 small starts; stage two lowers the PI on both presets; the Ch. 8 runs
end with a status and a reason), 1 when the study ran but the goal failed (the report says which).
"""
from __future__ import annotations

from pathlib import Path

from ..jsonio import write_json


def add_arguments(p):
    p.add_argument("--out", default="results/thesis", help="output folder (default results/thesis)")
    p.add_argument("--quick", action="store_true", help="reduced sweep of b (3 values), no SLSQP cross-check")
    p.add_argument("--json", help="also write results.json here")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")


def run(args) -> int:
    from ..reports.thesis import run_study

    from ..outputs import check_output_file, staged_dir

    out = Path(getattr(args, "out", None) or "results/thesis")
    if getattr(args, "json", None):
        check_output_file(args.json, "--json")
    with staged_dir(out) as tmp:        # checked now; the report appears only when the study ends
        S = run_study(tmp, quick=bool(getattr(args, "quick", False)), quiet=bool(getattr(args, "quiet", False)))
    for name, P in S["presets"].items():
        ms = P["min_sens"]
        line = f"{name}: min gain norm {P['min_norm']['status']}, min sensitivity {ms['status']}"
        if "pi_reduction_percent" in P:
            line += (f"; PI {ms['stage_one']['pi']:.4g} -> {ms['pi']:.4g} (-{P['pi_reduction_percent']:.0f} %), "
                     f"gain norm {P['gain_norm_change_percent']:+.0f} %")
        print(line)
    for key, d in S["chapter8"].items():
        print(f"chapter 8 {key}: {d['status']} ({d['reason']})")
    for k, v in S["checks"].items():
        print(f"check {k}: {v}")
    print(f"report -> {out / 'report.md'}")
    if getattr(args, "json", None):
        write_json(args.json, S)
    from ..reports.thesis import goal
    ok, fig = goal(S)
    print(f"goal: {'met' if ok else 'NOT met'} ({fig})")
    return 0 if ok else 1
