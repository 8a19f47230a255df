"""The main job: model analysis, the thesis study, the solver comparison, the robust design and the real rig.

``beamnlp study --out results`` regenerates every report of the project on the default
configs: results/model/ (open-loop analysis and root locus), results/thesis/, results/responses/, results/compare/,
results/robust/ and results/ist/. Each part is also a command of its own. ``--only`` picks parts.

Each part has its own goal (``GOALS``); the job ends with a summary table (part, goal, figure,
pass/fail, time) on stdout and in OUT/summary.md (progress goes to the log, stderr). Exit 0 when every part run met its goal, 1
when one did not (the table says which). A part that raises is a failed part (its row names
the exception) and the job goes on; each figure is read from what the part wrote in this run.
"""
from __future__ import annotations

import logging
import time
from pathlib import Path

from .. import default_config

log = logging.getLogger(__name__)

PARTS = ("model", "thesis", "responses", "compare", "robust", "ist")

#: each part's goal, as its own command checks it (its exit code), in words
GOALS = {
    "model": "Table 5.1 open-loop frequencies reproduced within 1 % (thesis integrals, undamped)",
    "thesis": "every design called feasible passes the recheck; both presets and objectives designed from "
              "the default start and >= 4 of 5 small starts (not run with --quick); stage two lowers the PI on both presets",
    "responses": "the thesis designs are found and their manoeuvres simulated (report written)",
    "compare": "the comparison of IPOPT, the reference and scipy ran on every case (report written)",
    "robust": "the robust design meets every criterion of its report",
    "ist": "the IST rig calibration converged (and the diagnosis ran)",
}
#: Table 5.1 of the thesis (rad/s, undamped, thesis integrals)
TABLE_5_1 = {"experimental": (13.8, 37.7, 68.9), "example": (3.35, 21.0, 58.8)}


def add_arguments(p):
    p.add_argument("--out", default="results", help="results folder (default: results)")
    p.add_argument("--only", nargs="+", choices=PARTS, help="run only these parts")
    p.add_argument("--quick", action="store_true", help="reduced sweeps (for a fast check)")
    from . import _executor
    _executor.add_arguments(p)       # passed down to the parts that run batches


def _model(out: Path, quick: bool) -> int:
    from ..jsonio import write_json
    from ..plant.model import preset
    from ..plant.rootlocus import plot_root_locus

    d = out / "model"
    d.mkdir(parents=True, exist_ok=True)
    rows = {}
    lines = ["# Open-loop model analysis", "",
             "Frequencies (rad/s) of the open-loop oscillatory modes. Command: `beamnlp study --only model`.", "",
             "| plant | integrals | modes | damping | frequencies (rad/s) |", "|---|---|---|---|---|"]
    for name in ("experimental", "example"):
        for integ, count in (("thesis", 3), ("exact", 3), ("exact", 6)):
            for damping in ("none", "thesis"):
                p = preset(name, integrals=integ, count=count, damping=damping)
                f = p.frequencies()
                key = f"{name}/{integ}{count}/{damping}"
                rows[key] = {"frequencies_rad_s": f.tolist(),
                             "eigenvalues": [[e.real, e.imag] for e in p.open_loop_eigenvalues()]}
                lines.append(f"| {name} | {integ} | {count} | {damping} | {', '.join(f'{x:.4g}' for x in f)} |")
    for name in ("experimental", "example"):
        plot_root_locus(preset(name), d / f"rootlocus_{name}.png")
        lines += ["", f"![root locus {name}](rootlocus_{name}.png)"]
    lines += ["", "Table 5.1 of the thesis: experimental 13.8, 37.7, 68.9; example 3.35, 21.0, 58.8 rad/s "
              "(undamped, thesis integrals). The exact-integral model converges to the pinned-free beam "
              "14.70, 47.64, 99.40 rad/s (docs/presets.md)."]
    worst = _table_5_1_deviation(rows)
    lines += ["", f"Largest relative deviation from Table 5.1: {100 * worst:.2f} % (goal: within 1 %)."]
    (d / "report.md").write_text("\n".join(lines) + "\n")
    write_json(d / "model.json", rows)
    return 0 if worst <= 0.01 else 1


def _table_5_1_deviation(rows) -> float:
    """Largest relative deviation of the undamped thesis-integral frequencies from Table 5.1."""
    errs = []
    for name, ref in TABLE_5_1.items():
        f = rows[f"{name}/thesis3/none"]["frequencies_rad_s"][:3]
        errs += [abs(a - b) / b for a, b in zip(f, ref)]
    return max(errs)


def _figure(part: str, out: Path, rc: int, since: float | None = None) -> str:
    """The headline figure of a part, read from what it wrote (files older than ``since``, a
    ``time.time()`` stamp, were not written by this run and are not read)."""
    import json
    d = out / part

    def load(name):
        p = d / name
        if since is not None and p.is_file() and p.stat().st_mtime < since:
            raise OSError(f"{p} not written by this run")
        return json.loads(p.read_text())

    if part == "thesis":
        try:
            from ..studies.thesis import goal
            return goal(load("results.json"))[1]
        except (OSError, ValueError, KeyError):
            return "no results.json from this run"
    try:
        if part == "model":
            return f"largest deviation from Table 5.1 {100 * _table_5_1_deviation(load('model.json')):.2f} %"
        if part == "robust":
            r = load("results.json")["design"]
            return f"robust design {r['status']}, PI {r['pi']:.4g}"
        if part == "compare":
            r = load("results.json")
            return f"{len(r['sweep'])} cases x {', '.join(r['solvers'])}"
        if part == "ist":
            r = load("calibration.json")["calibration"]
            return f"calibration {r.get('status')}"
        if part == "responses":
            r = load("results.json")
            return f"slew peak torque ratio example/experimental {r['slew_peak_torque_ratio_example_over_experimental']:.3g}"
    except (OSError, ValueError, KeyError, TypeError):
        pass
    rep = d / "report.md"
    fresh = rep.is_file() and (since is None or rep.stat().st_mtime >= since)
    return f"exit {rc}, report {'written' if fresh else 'not written by this run'}"


def summary_table(rows) -> str:
    """Markdown table of the parts' records: part, goal, figure, pass/fail, time."""
    L = ["| part | goal | figure | result | time (s) |", "|---|---|---|---|---|"]
    for r in rows:
        L.append(f"| {r['part']} | {r['goal']} | {r['figure']} | {'pass' if r['passed'] else '**FAIL**'} | "
                 f"{r['time_s']:.1f} |")
    return "\n".join(L) + "\n"


#: random starts per case and solver in the main job's comparison (``beamnlp compare``'s own
#: default is 20): the main job shows the comparison; the evidence that the default design is
#: the best known is the 100-start run of benchmarks/bench_best_known.py (docs/nlp.md)
MAIN_JOB_COMPARE_STARTS = 5


def _argv(part: str, out: Path, quick: bool) -> list:
    """The part's own command line, as the README documents it."""
    q = ["--quick"] if quick else []
    return {"thesis": ["--out", str(out / "thesis")] + q,
            "compare": [default_config("experimental.yaml"), "--out", str(out / "compare")]
                       + (q or ["--starts", str(MAIN_JOB_COMPARE_STARTS)]),
            "responses": ["--out", str(out / "responses")],
            "robust": ["--out", str(out / "robust")] + q,
            "ist": ["--out", str(out / "ist")] + (["--no-diagnosis"] if quick else [])}[part]


def run(args) -> int:
    import argparse
    import importlib

    from ..diagnosis.core import DiagnosisError
    from ..errors import InputError
    from . import _executor
    _executor.settings(args)         # bad --workers/--scheduler: exit 2 before any part runs
    out = Path(args.out)
    parts = args.only or PARTS
    records = []
    for part in parts:
        t0 = time.perf_counter()
        since = time.time() - 1.0          # file mtimes: a second of slack for coarse clocks
        log.info("== %s ==", part)
        error = None
        try:
            if part == "model":
                rc = _model(out, args.quick)
            else:
                mod = importlib.import_module(f"beamnlp.commands.{part}")
                p = argparse.ArgumentParser(prog=f"beamnlp {part}")
                mod.add_arguments(p)
                ex = _executor.argv(args) if part in ("thesis", "compare", "robust", "ist") else []
                rc = int(mod.run(p.parse_args(_argv(part, out, args.quick) + ex)) or 0)
        except (InputError, DiagnosisError, RuntimeError, ValueError, ArithmeticError, OSError) as exc:
            # a part that fails this way has failed (its row names it); the others still run. A
            # programming error (TypeError, AttributeError, KeyError, ...) surfaces as the bug it is
            log.exception("part %s raised", part)
            rc, error = 1, f"{type(exc).__name__}: {exc}"
        dt = time.perf_counter() - t0
        log.info("   %s: exit %d in %.1f s", part, rc, dt)
        fig = f"raised {error}" if error else _figure(part, out, rc, since)
        records.append({"part": part, "goal": GOALS[part], "figure": fig.replace("|", "/"),
                        "passed": rc == 0, "exit": rc, "time_s": dt})
    table = summary_table(records)
    failed = [r["part"] for r in records if not r["passed"]]
    verdict = ("every part met its goal" if not failed else f"failed: {', '.join(failed)}")
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.md").write_text("# Main job summary\n\n" + table + f"\n{verdict}\n")
    print("\n" + table + verdict)      # the job's result (stdout); progress went to the log
    return 1 if failed else 0
