"""The main job: model analysis, the thesis study, the solver comparison, the robust design and the real rig.

``beamnlp study --out results`` regenerates every report of the project on the default
configs: results/model/ (open-loop analysis and root locus), results/thesis/, results/responses/, results/compare/,
results/robust/ and results/ist/. Each part is also a command of its own. ``--only`` picks parts.
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

PARTS = ("model", "thesis", "responses", "compare", "robust", "ist")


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
              "14.70, 47.64, 99.40 rad/s (SEED-FACTS.md)."]
    (d / "report.md").write_text("\n".join(lines) + "\n")
    write_json(d / "model.json", rows)
    return 0


def _argv(part: str, out: Path, quick: bool) -> list:
    """The part's own command line, as the README documents it."""
    q = ["--quick"] if quick else []
    return {"thesis": ["--out", str(out / "thesis")] + q,
            "compare": ["configs/experimental.yaml", "--out", str(out / "compare")] + q,
            "responses": ["--out", str(out / "responses")],
            "robust": ["--out", str(out / "robust")] + q,
            "ist": ["--out", str(out / "ist")] + (["--no-diagnosis"] if quick else [])}[part]


def run(args) -> int:
    import argparse
    import importlib

    from . import _executor
    _executor.settings(args)         # bad --workers/--scheduler: exit 2 before any part runs
    out = Path(args.out)
    parts = args.only or PARTS
    worst = 0
    for part in parts:
        t0 = time.perf_counter()
        print(f"== {part} ==", file=sys.stderr)
        if part == "model":
            rc = _model(out, args.quick)
        else:
            try:
                mod = importlib.import_module(f"beamnlp.commands.{part}")
            except ModuleNotFoundError:
                print(f"   {part}: not available in this build, skipped", file=sys.stderr)
                continue
            p = argparse.ArgumentParser(prog=f"beamnlp {part}")
            mod.add_arguments(p)
            from . import _executor
            ex = _executor.argv(args) if part in ("compare", "robust") else []
            rc = int(mod.run(p.parse_args(_argv(part, out, args.quick) + ex)) or 0)
        print(f"   {part}: exit {rc} in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
        worst = max(worst, rc)
    return worst
