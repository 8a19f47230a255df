"""Solver comparison report: renders a ``CompareResult`` (``beamnlp.studies.compare``).

``write(result, out)`` writes report.md (the thesis cases, best known, the b sweep, the random
starts, the gains), results.json (``result.to_json()``) and the figures (PI and wall time
against b, eigenvalue maps, random-start spreads). Every number in the prose is read from the
result; the computations are ``beamnlp.studies.compare``.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..jsonio import write_json
from ..studies.compare import CompareResult

__all__ = ["write", "markdown", "figures"]

#: the zoomed eigenvalue map shows Re lambda > ZOOM_RE (1/s)
ZOOM_RE = -60


def _fmt(v, f="{:.4g}"):
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "-"
    return f.format(v)


def _table(case_list, solvers) -> list:
    lines = ["| case | solver | status | max Re λ (1/s, recomputed) | PI | gain norm | wall time (s) | iterations | function evals |",
             "|---|---|---|---|---|---|---|---|---|"]
    for c in case_list:
        for s in solvers:
            r = c.results[s]
            bound = f" (gain on a bound: {', '.join(r.bound_active)})" if r.bound_active else ""
            lines.append(f"| {c.case} | {s} | {r.status}{bound} | {_fmt(r.max_real_recomputed, '{:.5g}')} | "
                         f"{_fmt(r.pi)} | {_fmt(r.gain_norm)} | {_fmt(r.wall_time_s, '{:.3f}')} | "
                         f"{r.iterations} | {r.function_evaluations} |")
    return lines


def _pyplot():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _sweep_figure(res: CompareResult, out: Path) -> str:
    plt = _pyplot()
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    bs = [c.b for c in res.sweep]
    for s in res.solvers:
        pi = [c.results[s].pi if c.results[s].success else np.nan for c in res.sweep]
        tt = [c.results[s].wall_time_s for c in res.sweep]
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
    return "pi_time_vs_b.png"


def _eigenvalue_figure(c, solvers, out: Path) -> str:
    plt = _pyplot()
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    for s, mk in zip(solvers, "o^s"):
        ev = np.array(c.results[s].eigenvalues)
        if len(ev):
            for a in ax:
                a.plot(ev[:, 0], ev[:, 1], mk, mfc="none", label=s)
    for a in ax:
        a.axvline(-c.b, color="k", ls="--", lw=0.8)
        a.set_xlabel("Re λ, 1/s")
        a.set_ylabel("Im λ, rad/s")
        a.grid(True, alpha=0.3)
    ax[1].set_xlim(ZOOM_RE, 1)
    ax[1].set_title(f"zoom: Re λ > {ZOOM_RE}".replace("-", "−"))
    ax[0].set_title(f"closed-loop eigenvalues: {c.case}")
    ax[0].legend()
    fig.tight_layout()
    name = f"eigenvalues_{c.plant}.png"
    fig.savefig(out / name, dpi=110)
    plt.close(fig)
    return name


def _starts_figure(st, solvers, out: Path) -> str:
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 4))
    for i, s in enumerate(solvers):
        pis = [p for p in st.per_solver[s].pis if p is not None and np.isfinite(p)]
        ax.plot(np.full(len(pis), i) + np.linspace(-0.15, 0.15, len(pis)), pis, "o", mfc="none")
    ax.set_xticks(range(len(solvers)), solvers)
    ax.set_yscale("log")
    ax.set_ylabel("PI at the returned gains (every start)")
    ax.set_title(f"{st.n_starts} random starts: {st.case}")
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    name = f"starts_{st.plant}.png"
    fig.savefig(out / name, dpi=110)
    plt.close(fig)
    return name


def figures(res: CompareResult, out: Path) -> list:
    """The figures' file names (in ``out``): PI/time vs b, eigenvalue maps, start spreads."""
    figs = [_sweep_figure(res, out)] if res.sweep else []
    figs += [_eigenvalue_figure(c, res.solvers, out) for c in res.thesis]
    return figs + [_starts_figure(st, res.solvers, out) for st in res.starts]


def _summary(res: CompareResult) -> str:
    parts = []
    for c in res.thesis:
        rr = c.results
        bits = [f"{s} {rr[s].status} (PI {_fmt(rr[s].pi)}, {_fmt(rr[s].wall_time_s, '{:.2f}')} s)"
                for s in res.solvers]
        parts.append(f"On the {c.case} problem: " + "; ".join(bits) + ".")
        if c.best_known_pi is not None:
            parts.append(f"Best known PI there: {_fmt(c.best_known_pi)}; each solver's default run is "
                         + ", ".join(f"{s} {_fmt(c.gap_percent[s], '{:.1f} %')}" for s in res.solvers)
                         + " above it.")
        if c.default_design is not None:
            dd = c.default_design
            parts.append(f"The default design (`beamnlp design`: IPOPT's multistart of "
                         f"{c.default_design_starts} starts) is {dd.status} at PI {_fmt(dd.pi)}, "
                         f"{_fmt(c.default_design_gap_percent, '{:.1f} %')} above the best known, "
                         f"in {_fmt(dd.wall_time_s, '{:.2f}')} s.")
    for st in res.starts:
        bits = [f"{s} {st.per_solver[s].successes}/{st.per_solver[s].n}" for s in res.solvers]
        parts.append(f"From {st.n_starts} random starts ({st.case}), successful solves: " + ", ".join(bits) + ".")
    return " ".join(parts)


def _head(res: CompareResult) -> list:
    return [f"# Solver comparison: {', '.join(res.solvers)}", "",
            f"Config: `{res.source}`; objective `{res.objective}`; structure `{res.structure}`"
            + ("; **quick run** (fewer cases and starts)" if res.quick else "") + ".", "",
            "## Summary", "", _summary(res), "",
            "Every max Re λ below is recomputed from the returned gains with `numpy.linalg.eigvals`, "
            "independently of every solver; a status of optimal/feasible has passed the design "
            "layer's independent recheck. PI is the normalised sensitivity of docs/presets.md (the "
            "nominal plant); gain norm is Σ|G_i|. Wall times are each solver's own, measured in the "
            "process that ran the solve; the solves run as one batch (docs/batches.md), so with "
            "more than one worker they may share the machine.", "",
            f"## Thesis cases (b = {res.thesis_b})", ""] + _table(res.thesis, res.solvers) + [""]


def _best_known(res: CompareResult) -> list:
    solvers = res.solvers
    dd = any(c.default_design is not None for c in res.thesis)
    L = [f"### Best known (b = {res.thesis_b})", "",
         "The lowest PI any solver reached on the case (its single default run, any random start, "
         "or the default design of `beamnlp design`, IPOPT's multistart), and how far each "
         "solver's single default run" + (" and the default design are" if dd else " is") + " from it.", "",
         "| case | best known PI | " + " | ".join(f"{s} gap" for s in solvers)
         + (" | default design (PI, starts, gap, wall s)" if dd else "") + " |",
         "|---|---|" + "---|" * (len(solvers) + dd)]
    for c in res.thesis:
        row = f"| {c.case} | {_fmt(c.best_known_pi)} | " + " | ".join(
            _fmt(c.gap_percent.get(s), "{:.1f} %") for s in solvers)
        if dd:
            d = c.default_design
            row += (f" | {d.status} {_fmt(d.pi)}, {c.default_design_starts}, "
                    f"{_fmt(c.default_design_gap_percent, '{:.1f} %')}, {_fmt(d.wall_time_s, '{:.2f}')}"
                    if d is not None else " | -")
        L.append(row + " |")
    return L


def _starts(res: CompareResult) -> list:
    L = ["## Random starts", "",
         "| case | solver | starts | successes | success rate | optimal | feasible | infeasible | not converged | failed | PI min | PI median | PI max | median time (s) |",
         "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for st in res.starts:
        for s in res.solvers:
            d = st.per_solver[s]
            L.append(f"| {st.case} | {s} | {d.n} | {d.successes} | {d.success_rate:.0%} | "
                     f"{d.statuses['optimal']} | {d.statuses['feasible']} | {d.statuses['infeasible']} | "
                     f"{d.statuses['not_converged']} | "
                     f"{d.statuses['failed']} | {_fmt(d.pi_min)} | {_fmt(d.pi_median)} | "
                     f"{_fmt(d.pi_max)} | {_fmt(d.median_time_s, '{:.3f}')} |")
    return L


def _gains(res: CompareResult) -> list:
    L = ["## Gains of the thesis-case solutions", ""]
    for c in res.thesis:
        names = list(next(iter(c.results.values())).gains.keys())
        L += [f"**{c.case}**", "", "| solver | " + " | ".join(names) + " |", "|---" * (len(names) + 1) + "|"]
        for s in res.solvers:
            g = c.results[s].gains
            L.append(f"| {s} | " + " | ".join(_fmt(g.get(k)) for k in names) + " |")
        L.append("")
    return L


def markdown(res: CompareResult, figs: list) -> str:
    """report.md's text (``figs``: the figures' file names)."""
    L = _head(res) + _best_known(res)
    L += ["", "## b sweep (the config's plant, by continuation)", "",
          "Each b is solved from its own start and from its neighbours' solutions (design/sweep.py); "
          "the column 'from' in results.json names where each answer started.", ""] + \
        _table(res.sweep, res.solvers) + [""]
    L += _starts(res) + [""] + _gains(res)
    L += ["## Figures", ""] + [f"![{f}]({f})" for f in figs] + [""]
    return "\n".join(L)


def write(result: CompareResult, out_dir: Path) -> list:
    """Write report.md, results.json and the figures into ``out_dir``; their paths (report.md first)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    figs = figures(result, out)
    (out / "report.md").write_text(markdown(result, figs))
    write_json(out / "results.json", result.to_json())
    return [out / "report.md", out / "results.json"] + [out / f for f in figs]
