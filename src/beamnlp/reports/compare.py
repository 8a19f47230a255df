"""Solver comparison: the same design problems solved by IPOPT, the reference iterator and scipy.

Three groups of problems, all derived from one design config:

* ``thesis``: the config's problem on both presets (experimental, example), max_real -2.5;
* ``sweep``: the config's plant with max_real = -b for each b of the sweep;
* ``starts``: the thesis problems again from N seeded random starts (``nlp.random_starts``),
  one solve per start and solver (multistart off), for the success rate and the spread.

Every row is rechecked independently of the solver: max Re(lambda) is recomputed here with
``numpy.linalg.eigvals`` on every plant, and "success" means the ``make_result`` recheck
passed. Wall time is the solver's own (``DesignResult.wall_time_s``), iterations and function
evaluations (distinct points at which eigenvalues were computed) as each solver reports them.
Every solver runs with single-threaded BLAS (``design.nlp_threads``), the same for all.
"""
from __future__ import annotations

import logging
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..design.nlp import random_starts
from ..design.problem import STATUSES, DesignProblem
from ..design.solvers import solve
from ..jsonio import write_json
from ..loop.closedloop import ClosedLoop
from ..plant.model import preset

log = logging.getLogger(__name__)

SOLVERS = ("ipopt", "reference", "scipy")
SWEEP = (1.0, 1.5, 2.0, 2.5, 3.0, 3.5)
QUICK_SWEEP = (2.0,)


def available_solvers(requested=SOLVERS) -> list:
    out = []
    for s in requested:
        try:
            __import__({"ipopt": "beamnlp.design.nlp", "reference": "beamnlp.design.reference",
                        "scipy": "beamnlp.design.scipy_solver"}[s])
            out.append(s)
        except ImportError:
            log.warning("compare: solver %s not available, skipped", s)
    return out


def _row(problem: DesignProblem, res) -> dict:
    """One table row, with max Re(lambda) recomputed here on every plant."""
    G = problem.loop.gains_vector({k: v for k, v in res.gains.items() if v is not None}) \
        if all(v is not None for v in res.gains.values()) else None
    if G is not None:
        ev = [np.linalg.eigvals(lp.A(G)) for lp in problem.loops]
        mr = float(max(np.max(e.real) for e in ev))
        eig0 = [[float(z.real), float(z.imag)] for z in ev[0]]
    else:
        mr, eig0 = float("nan"), []
    return {"status": res.status, "success": res.success, "max_real_recomputed": mr,
            "pi": res.pi, "gain_norm": res.gain_norm, "wall_time_s": res.wall_time_s,
            "iterations": res.iterations, "function_evaluations": res.function_evaluations,
            "gains": res.gains, "eigenvalues": eig0, "message": res.message,
            "bound_active": list(getattr(res, "bound_active", []) or [])}


def _solve_task(task) -> dict:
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
        res = _crashed(problem, solver, f"crashed: {exc!r}")
    return _row(problem, res)


def _crashed(problem, solver, message):
    from ..design.problem import make_result
    return make_result(problem, np.full(problem.loop.n_gains, np.nan), solver=solver,
                       status_hint="failed", wall=0.0, iterations=0, message=message)


def _solve_all(jobs, progress, workers, scheduler) -> list:
    """Every (problem, solver, label) of ``jobs`` solved as one batch; rows in job order."""
    from ..errors import InputError
    from ..executor import TaskError, run_batch
    rows = run_batch(_solve_task, [(p, s) for p, s, _ in jobs], workers=workers, scheduler=scheduler,
                     desc="compare", keys=[f"{label}: {s}" for _, s, label in jobs], progress=progress)
    out = []
    for (p, s, label), row in zip(jobs, rows):
        if isinstance(row, TaskError):
            if isinstance(row.exception, InputError):
                raise row.exception
            row = _row(p, _crashed(p, s, f"task failed: {row.error}"))
        if progress:
            log.info("compare: %s: %s: %s, PI %.4g, max Re %.4g, %.2f s", label, s, row["status"], row["pi"],
                     row["max_real_recomputed"], row["wall_time_s"])
        out.append(row)
    return out


def _on_preset(base: DesignProblem, name: str) -> DesignProblem:
    st = base.loop.structure
    return replace(base, loops=[ClosedLoop(preset(name), st)], max_real=-2.5, multistart=0)


def run_comparison(base: DesignProblem, *, quick=False, n_starts=20, seed=0, solvers=None,
                   progress=True, workers=None, scheduler=None) -> dict:
    """Every solve of the comparison is one independent task of one batch (``beamnlp.executor``):
    the random starts are drawn here from ``seed`` before the batch, so a task's inputs do not
    depend on where or when it runs, and the rows come back in task order."""
    solvers = available_solvers(solvers or SOLVERS)
    out = {"format": "beamnlp-compare/1", "source": base.source, "solvers": solvers,
           "objective": base.objective, "structure": base.loop.structure.label,
           "quick": bool(quick), "seed": seed, "thesis": [], "sweep": [], "starts": []}
    presets = ("experimental",) if quick else ("experimental", "example")
    jobs = []                            # (problem, solver, label)
    thesis = []
    for name in presets:
        p = _on_preset(base, name)
        case = {"case": f"{name}, b = 2.5", "plant": name, "b": 2.5, "results": {}}
        thesis.append((case, [len(jobs) + i for i in range(len(solvers))]))
        jobs += [(p, s, case["case"]) for s in solvers]
    base0 = replace(base, multistart=0)
    starts = []
    for name in presets:
        p = _on_preset(base, name)
        summary = {"case": f"{name}, b = 2.5", "plant": name, "n_starts": n_starts, "per_solver": {}}
        idx = {}
        gs = random_starts(p, n_starts, seed)
        for s in solvers:
            idx[s] = []
            for k, G in enumerate(gs):
                idx[s].append(len(jobs))
                jobs.append((replace(p, start=p.loop.gains_dict(G)), s, f"{name} start {k + 1}/{n_starts}"))
        starts.append((summary, idx))
    rows = _solve_all(jobs, progress, workers, scheduler)
    for case, ix in thesis:
        case["results"] = {s: rows[i] for s, i in zip(solvers, ix)}
        out["thesis"].append(case)
    for summary, idx in starts:
        summary["per_solver"] = {s: _spread([rows[i] for i in idx[s]]) for s in solvers}
        out["starts"].append(summary)
    for case, (summary, idx) in zip(out["thesis"], starts):
        _best_known(case, [case["results"][s] for s in solvers] + [rows[i] for s in solvers for i in idx[s]])
    out["sweep"] = _sweeps(base0, QUICK_SWEEP if quick else SWEEP, solvers, progress, workers, scheduler)
    return out


def _best_known(case, rows):
    """The lowest PI any successful row of this case reached ("best known"), and how far each
    solver's single default run is from it (percent)."""
    pis = [r["pi"] for r in rows if r["success"] and np.isfinite(r["pi"])]
    best = min(pis) if pis else None
    case["best_known_pi"] = best
    case["gap_percent"] = {s: (100.0 * (r["pi"] - best) / best if best and r["success"] else None)
                           for s, r in case["results"].items()}


def _sweeps(base0, bs, solvers, progress, workers, scheduler) -> list:
    """The b sweep of every solver by continuation (design/sweep.py): each b also starts from
    its neighbours' solutions, so the min PI never gets worse as b decreases (loosens)."""
    from ..design.sweep import sweep
    cases = [{"case": f"config plant, b = {b}", "b": b, "results": {}} for b in bs]
    for s in solvers:
        res = sweep(base0, "max_real", [-b for b in bs], solver=s, executor=(workers, scheduler),
                    progress=progress)
        for case, pt in zip(cases, res.points):
            row = _row(replace(base0, max_real=pt.value), pt.result)
            row["started_from"] = pt.started_from
            case["results"][s] = row
    return cases


def _spread(rows) -> dict:
    ok = [r for r in rows if r["success"]]
    pis = np.array([r["pi"] for r in ok if np.isfinite(r["pi"])])
    times = np.array([r["wall_time_s"] for r in rows])
    d = {"n": len(rows), "successes": len(ok), "success_rate": len(ok) / max(1, len(rows)),
         "statuses": {s: sum(r["status"] == s for r in rows) for s in STATUSES},
         "median_time_s": float(np.median(times)) if len(times) else float("nan"),
         "pis": [r["pi"] for r in rows]}
    if len(pis):
        d.update({"pi_min": float(pis.min()), "pi_median": float(np.median(pis)), "pi_max": float(pis.max())})
    return d


# ------------------------------------------------------------------------ report
def _fmt(v, f="{:.4g}"):
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "-"
    return f.format(v)


def _table(case_list, solvers) -> list:
    lines = ["| case | solver | status | max Re λ (1/s, recomputed) | PI | gain norm | wall time (s) | iterations | function evals |",
             "|---|---|---|---|---|---|---|---|---|"]
    for c in case_list:
        for s in solvers:
            r = c["results"][s]
            bound = f" (gain on a bound: {', '.join(r['bound_active'])})" if r.get("bound_active") else ""
            lines.append(f"| {c['case']} | {s} | {r['status']}{bound} | {_fmt(r['max_real_recomputed'], '{:.5g}')} | "
                         f"{_fmt(r['pi'])} | {_fmt(r['gain_norm'])} | {_fmt(r['wall_time_s'], '{:.3f}')} | "
                         f"{r['iterations']} | {r['function_evaluations']} |")
    return lines


def _figures(res, out: Path) -> list:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    figs = []
    solvers = res["solvers"]
    if res["sweep"]:
        fig, ax = plt.subplots(1, 2, figsize=(10, 4))
        for s in solvers:
            bs = [c["b"] for c in res["sweep"]]
            pi = [c["results"][s]["pi"] if c["results"][s]["success"] else np.nan for c in res["sweep"]]
            tt = [c["results"][s]["wall_time_s"] for c in res["sweep"]]
            ax[0].plot(bs, pi, "o-", label=s)
            ax[1].plot(bs, tt, "o-", label=s)
        ax[0].set_yscale("log")
        ax[0].set_xlabel("b (all Re λ ≤ −b), 1/s")
        ax[0].set_ylabel("PI of the solution (successful solves only)")
        ax[1].set_xlabel("b, 1/s")
        ax[1].set_ylabel("wall time, s")
        ax[1].set_yscale("log")
        for a in ax:
            a.grid(True, which="both", alpha=0.3)
            a.legend()
        fig.tight_layout()
        fig.savefig(out / "pi_time_vs_b.png", dpi=110)
        plt.close(fig)
        figs.append("pi_time_vs_b.png")
    for c in res["thesis"]:
        fig, ax = plt.subplots(1, 2, figsize=(10, 4))
        for s, mk in zip(solvers, "o^s"):
            ev = np.array(c["results"][s]["eigenvalues"])
            if len(ev):
                for a in ax:
                    a.plot(ev[:, 0], ev[:, 1], mk, mfc="none", label=s)
        for a in ax:
            a.axvline(-c["b"], color="k", ls="--", lw=0.8)
            a.set_xlabel("Re λ, 1/s")
            a.set_ylabel("Im λ, rad/s")
            a.grid(True, alpha=0.3)
        ax[1].set_xlim(-60, 1)
        ax[1].set_title("zoom: Re λ > −60")
        ax[0].set_title(f"closed-loop eigenvalues: {c['case']}")
        ax[0].legend()
        fig.tight_layout()
        name = f"eigenvalues_{c['plant']}.png"
        fig.savefig(out / name, dpi=110)
        plt.close(fig)
        figs.append(name)
    for st in res["starts"]:
        fig, ax = plt.subplots(figsize=(6, 4))
        for i, s in enumerate(solvers):
            pis = [p for p in st["per_solver"][s]["pis"] if p is not None and np.isfinite(p)]
            ax.plot(np.full(len(pis), i) + np.linspace(-0.15, 0.15, len(pis)), pis, "o", mfc="none")
        ax.set_xticks(range(len(solvers)), solvers)
        ax.set_yscale("log")
        ax.set_ylabel("PI at the returned gains (every start)")
        ax.set_title(f"{st['n_starts']} random starts: {st['case']}")
        ax.grid(True, alpha=0.3)
        fig.tight_layout()
        name = f"starts_{st['plant']}.png"
        fig.savefig(out / name, dpi=110)
        plt.close(fig)
        figs.append(name)
    return figs


def _summary(res) -> str:
    parts = []
    for c in res["thesis"]:
        rr = c["results"]
        bits = [f"{s} {rr[s]['status']} (PI {_fmt(rr[s]['pi'])}, {_fmt(rr[s]['wall_time_s'], '{:.2f}')} s)"
                for s in res["solvers"]]
        parts.append(f"On the {c['case']} problem: " + "; ".join(bits) + ".")
        if c.get("best_known_pi") is not None:
            parts.append(f"Best known PI there: {_fmt(c['best_known_pi'])}; each solver's default run is "
                         + ", ".join(f"{s} {_fmt(c['gap_percent'][s], '{:.1f} %')}" for s in res["solvers"])
                         + " above it.")
    for st in res["starts"]:
        bits = [f"{s} {st['per_solver'][s]['successes']}/{st['per_solver'][s]['n']}" for s in res["solvers"]]
        parts.append(f"From {st['n_starts']} random starts ({st['case']}), successful solves: " + ", ".join(bits) + ".")
    return " ".join(parts)


def write_report(res: dict, out: str | Path) -> Path:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    figs = _figures(res, out)
    solvers = res["solvers"]
    L = [f"# Solver comparison: {', '.join(solvers)}", "",
         f"Config: `{res['source']}`; objective `{res['objective']}`; structure `{res['structure']}`"
         + ("; **quick run** (fewer cases and starts)" if res["quick"] else "") + ".", "",
         "## Summary", "", _summary(res), "",
         "Every max Re λ below is recomputed from the returned gains with `numpy.linalg.eigvals`, "
         "independently of every solver; a status of optimal/feasible has passed the design "
         "layer's independent recheck. PI is the normalised sensitivity of docs/presets.md (the "
         "nominal plant); gain norm is Σ|G_i|. Wall times are each solver's own, measured in the "
         "process that ran the solve; the solves run as one batch (docs/batches.md), so with "
         "more than one worker they may share the machine.", "",
         "## Thesis cases (b = 2.5)", ""] + _table(res["thesis"], solvers) + [""]
    L += ["### Best known (b = 2.5)", "",
          "The lowest PI any solver reached on the case (its default run or any random start), and "
          "how far each solver's single default run is from it.", "",
          "| case | best known PI | " + " | ".join(f"{s} gap" for s in solvers) + " |",
          "|---|---|" + "---|" * len(solvers)]
    for c in res["thesis"]:
        L.append(f"| {c['case']} | {_fmt(c.get('best_known_pi'))} | " + " | ".join(
            _fmt(c.get("gap_percent", {}).get(s), "{:.1f} %") for s in solvers) + " |")
    L += ["", "## b sweep (the config's plant, by continuation)", "",
          "Each b is solved from its own start and from its neighbours' solutions (design/sweep.py); "
          "the column 'from' in results.json names where each answer started.", ""] + \
        _table(res["sweep"], solvers) + [""]
    L += ["## Random starts", "",
          "| case | solver | starts | successes | success rate | optimal | feasible | infeasible | not converged | failed | PI min | PI median | PI max | median time (s) |",
          "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for st in res["starts"]:
        for s in solvers:
            d = st["per_solver"][s]
            L.append(f"| {st['case']} | {s} | {d['n']} | {d['successes']} | {d['success_rate']:.0%} | "
                     f"{d['statuses']['optimal']} | {d['statuses']['feasible']} | {d['statuses']['infeasible']} | "
                     f"{d['statuses']['not_converged']} | "
                     f"{d['statuses']['failed']} | {_fmt(d.get('pi_min'))} | {_fmt(d.get('pi_median'))} | "
                     f"{_fmt(d.get('pi_max'))} | {_fmt(d['median_time_s'], '{:.3f}')} |")
    L += ["", "## Gains of the thesis-case solutions", ""]
    for c in res["thesis"]:
        names = list(next(iter(c["results"].values()))["gains"].keys())
        L += [f"**{c['case']}**", "", "| solver | " + " | ".join(names) + " |", "|---" * (len(names) + 1) + "|"]
        for s in solvers:
            g = c["results"][s]["gains"]
            L.append(f"| {s} | " + " | ".join(_fmt(g.get(k)) for k in names) + " |")
        L.append("")
    L += ["## Figures", ""] + [f"![{f}]({f})" for f in figs] + [""]
    (out / "report.md").write_text("\n".join(L))
    write_json(out / "results.json", res)
    return out / "report.md"
