"""The thesis design study's report: renders a ``ThesisResult`` (``beamnlp.studies.thesis``).

``write(result, out)`` writes report.md, results.json (every number in the report) and the
figures. Every number in the prose is read from the result or from the thesis's published
numbers (``studies.thesis_published``).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..jsonio import write_json
from ..studies.thesis import (FULL_NAMES, GOAL, MIN_IMAG_LOWEST, PARTIAL_NAMES, START_FIXED, START_OTHERS,
                              SWEEP_FULL, TEXT_PI_REDUCTION_PERCENT, THESIS, WINDOW)
from ..studies.thesis_types import ThesisResult


def fmt_eigs(ev, digits=3) -> str:
    """Distinct eigenvalues, a pair once as a +- bj, sorted by real part (rightmost first)."""
    ev = np.asarray(ev)
    ev = ev[ev.imag >= -1e-12]
    ev = ev[np.argsort(-ev.real)]
    out = []
    for e in ev:
        if abs(e.imag) > 1e-9:
            out.append(f"{e.real:.{digits}g} ± {abs(e.imag):.{digits}g}j")
        else:
            out.append(f"{e.real:.{digits}g}")
    return ", ".join(out)


# ---------------------------------------------------------------------- figures
def figures(R: ThesisResult, out: Path) -> list:
    """The sweep, eigenvalue and stage-two figures; their file names."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files = []
    figno = {"example": ("7.1", "7.2"), "experimental": ("7.12", "7.13")}
    for name, rows in R.sweep.items():
        fig, ax = plt.subplots(1, 2, figsize=(10, 4))
        b = np.array([r.b for r in rows])
        gn = np.array([r.gain_norm for r in rows], dtype=float)
        pi = np.array([r.pi for r in rows], dtype=float)
        ok = np.array([r.feasible for r in rows])
        for a, y, lab in ((ax[0], gn, "gain norm  Σ|G_i|"), (ax[1], pi, "PI  Σ S_ij²")):
            a.plot(b[ok], y[ok], "o-", label="met (recheck)")
            if np.any(~ok):
                a.plot(b[~ok], y[~ok], "x", color="red", label="not met (last iterate)")
            a.set_xlabel("constraint b  (Re λ ≤ −b, 1/s)")
            a.set_ylabel(lab)
            a.grid(True, alpha=0.3)
            a.legend()
        ax[1].set_yscale("log")
        f1, f2 = figno[name]
        ax[0].set_title(f"{name}: gain norm vs b (thesis Fig. {f1})")
        ax[1].set_title(f"{name}: PI vs b (thesis Fig. {f2})")
        fig.tight_layout()
        fn = f"sweep_{name}.png"
        fig.savefig(out / fn, dpi=110)
        plt.close(fig)
        files.append(fn)
    for name, P in R.presets.items():
        fig, ax = plt.subplots(1, 2, figsize=(10, 4))
        for key, mk in (("min_norm", "o"), ("min_sens", "x")):
            ev = np.array(getattr(P, key).eigenvalues)
            if len(ev):
                for a in ax:
                    a.plot(ev[:, 0], ev[:, 1], mk, label=key.replace("_", " "))
        for a in ax:
            a.axvline(-R.b, color="k", lw=0.8, ls="--")
            a.set_xlabel("Re λ (1/s)")
            a.set_ylabel("Im λ (rad/s)")
            a.grid(True, alpha=0.3)
        far = [e for key in ("min_norm", "min_sens") for e in getattr(P, key).eigenvalues if e[0] < -70]
        ax[0].set_xlim(-70, 1)
        ax[0].set_title(f"{name}: closed-loop eigenvalues"
                        + (f"\n(off scale: {min(e[0] for e in far):.4g} 1/s)" if far else ""))
        ax[1].set_xlim(-12, 0.5)
        ax[1].set_title("zoom near the constraint line")
        ax[0].legend()
        fig.tight_layout()
        fn = f"eigenvalues_{name}.png"
        fig.savefig(out / fn, dpi=110)
        plt.close(fig)
        files.append(fn)
        h2 = [h for h in P.min_sens.history if h.get("stage") == 2 and h.get("accepted")]
        if h2:
            fig, a = plt.subplots(figsize=(5, 3.5))
            a.semilogy([h["iteration"] for h in h2], [h["pi"] for h in h2], ".-")
            a.set_xlabel("stage-two iteration")
            a.set_ylabel("PI")
            a.set_title(f"{name}: stage two (min sensitivity)")
            a.grid(True, alpha=0.3)
            fig.tight_layout()
            fn = f"stage_two_{name}.png"
            fig.savefig(out / fn, dpi=110)
            plt.close(fig)
            files.append(fn)
    return files


# ---------------------------------------------------------------------- report
def _g(x, d=4):
    if x is None:
        return "–"
    if isinstance(x, (float, int, np.floating)):
        if not np.isfinite(x):
            return "–"
        return f"{x:.{d}g}"
    return str(x)


def _eigs_str(lst) -> str:
    return fmt_eigs(np.array([complex(a, b) for a, b in lst])) if lst else "–"


def _pct(a, b) -> float:
    """100 (a / b - 1)."""
    return 100 * (a / b - 1)


def _preset_summary(R: ThesisResult, label: str, P) -> str:
    th = P.thesis
    if P.pi_reduction_percent is None:
        return (f"- **{label}**: min gain norm {P.min_norm.status}, min sensitivity "
                f"{P.min_sens.status} ({P.min_sens.reason}).")
    s1 = P.min_sens.stage_one
    return (f"- **{label}** (b = {R.b}): minimum gain norm {P.min_norm.status}, PI "
            f"{_g(s1.pi)} → minimum sensitivity {P.min_sens.status}, PI "
            f"{_g(P.min_sens.pi)} (−{P.pi_reduction_percent:.0f} %), gain norm "
            f"{_g(s1.gain_norm)} → {_g(P.min_sens.gain_norm)} "
            f"({P.gain_norm_change_percent:+.0f} %). Thesis: PI {th['pi_min_norm']:.0f} → "
            f"{th['pi_min_sens']:.0f} (−{th['pi_reduction_percent']:.0f} % by these numbers; the text "
            f"says {TEXT_PI_REDUCTION_PERCENT[P.name]:.0f} %), gain norm "
            f"+{th['gain_norm_change_percent']:.0f} % (the OCR'd tables give "
            f"{_g(th['gain_norm_min_norm'])} → {_g(th['gain_norm_min_sens'])}, "
            f"{_pct(th['gain_norm_min_sens'], th['gain_norm_min_norm']):+.0f} %).")


def _summary(R: ThesisResult) -> list:
    ck, c8 = R.checks, R.chapter8
    ok, fig = R.goal()
    L = ["## Summary", "", _preset_summary(R, "example system", R.presets["example"]),
         _preset_summary(R, "experimental system", R.presets["experimental"])]
    L += [f"- **Chapter 8, partial output feedback** ({len(PARTIAL_NAMES)} gains): from the robust gains of "
          f"Table 8.1 the iterator ends **{c8['robust_start'].status}** ({c8['robust_start'].reason}); "
          f"from small gains it ends **{c8['small_start'].status}** ({c8['small_start'].reason}).",
          f"- Checks: every solution called feasible rechecked by `np.linalg.eigvals(loop.A(G))` "
          f"(max Re λ ≤ −b): **{'yes' if ck.every_feasible_claim_rechecked else 'NO'}** "
          f"({ck.feasible_claims} claims). Stage two lowers the PI: example "
          f"**{'yes' if ck.presets['example'].stage_two_lowers_pi else 'no'}**, experimental "
          f"**{'yes' if ck.presets['experimental'].stage_two_lowers_pi else 'no'}**. Goal of the study "
          f"({GOAL}): **{'met' if ok else 'NOT met'}** ({fig}).", ""]
    return L


def _ipopt_cell(P, run) -> str:
    if not run:
        return "–"
    s1 = P.min_sens.stage_one
    if s1 and run.status in ("optimal", "feasible"):
        return f"{run.status}, PI {_g(run.pi)} ({_pct(run.pi, s1.pi):+.0f} %)"
    return run.status


def _stage_two_table(R: ThesisResult) -> list:
    L = ["### Stage two against the thesis and IPOPT, from the same min-gain-norm point", "",
         f"Constraint set: Re λ ≤ −{R.b}, estimator window {list(WINDOW)}, lowest pair |Im λ| ≥ "
         f"{MIN_IMAG_LOWEST['example']} (example) / {MIN_IMAG_LOWEST['experimental']} (experimental) rad/s.", "",
         "| plant | reference: PI min norm → min sens. | change | thesis | IPOPT min sens. from the same point (phase 1 first; without) | IPOPT from the default start: min norm / min sens. |",
         "|---|---|---|---|---|---|"]
    for name in ("example", "experimental"):
        P = R.presets[name]
        th, ip = P.thesis, P.ipopt
        ipc = (f"{_ipopt_cell(P, ip.get('sensitivity_from_min_norm'))}; without phase 1: "
               f"{_ipopt_cell(P, ip.get('sensitivity_from_min_norm_no_phase1'))}")
        ipd = " / ".join(f"{ip[k].status} (PI {_g(ip[k].pi)}, gain norm {_g(ip[k].gain_norm)})"
                         if k in ip else "–" for k in ("gain_norm", "sensitivity"))
        if P.pi_reduction_percent is not None:
            ref = f"{_g(P.min_sens.stage_one.pi)} → {_g(P.min_sens.pi)}"
            ch = f"−{P.pi_reduction_percent:.0f} %"
        else:
            ref, ch = "–", "–"
        L.append(f"| {name} | {ref} | {ch} | {th['pi_min_norm']:.0f} → {th['pi_min_sens']:.0f} "
                 f"(−{th['pi_reduction_percent']:.0f} %) | {ipc} | {ipd} |")
    L += ["", "The PI scales differ from the thesis's (bridge gains, see below); compare the reductions. "
          "IPOPT's status words are its own (optimal = Solve_Succeeded and the recheck holds).", ""]
    lc = R.presets["example"].local_pi_check
    if lc is not None:
        L += [f"A local SLSQP minimisation of the PI from the example's min-gain-norm point, with only the "
              f"Re λ ≤ −{R.b} constraints (no window, no floor), stops at PI {_g(lc.pi)} (max Re λ "
              f"{_g(lc.max_real, 6)}, gain norm {_g(lc.gain_norm)}, SLSQP: {lc.message}).", ""]
    return L


def _start_summary(R: ThesisResult) -> list:
    L = []
    for name, rows in (R.start_sensitivity or {}).items():
        okr = [d for d in rows if d.designed and d.pi_min_norm]
        if not okr:
            continue
        lowered = sum(1 for d in okr if d.pi_min_sens < d.pi_min_norm)
        L.append(f"- Start sensitivity, {name}: {len(okr)} of {len(rows)} small starts end optimal or "
                 f"feasible (recheck); the minimum-sensitivity PI is "
                 f"{_g(min(d.pi_min_sens for d in okr))}–{_g(max(d.pi_min_sens for d in okr))} while the "
                 f"minimum-gain-norm PI is {_g(min(d.pi_min_norm for d in okr))}–"
                 f"{_g(max(d.pi_min_norm for d in okr))}; stage two lowers the PI from {lowered} of "
                 f"{len(okr)} (section 'How much the answer depends on the start').")
    return L + [""] if R.start_sensitivity else L


def _why_they_differ(R: ThesisResult) -> list:
    e = R.bridge_fit.fits["example"]
    within = 100 * max(s.max_relative_error for s in e.sets.values())
    return ["The numbers differ from the thesis's where the thesis is silent: the strain-bridge gains are "
            "unknown (pinned at 0.01 V/µε, docs/presets.md), so every strain gain is on a different scale — and "
            "since the iterator minimises Σ|G_i|, a different scale is a different minimum-norm problem and a "
            "different solution, even though the PI of a given physical controller is scale-invariant; the "
            "starting gains of the thesis's runs are not given (the iterator's answer depends on the start); "
            "the gain tables' OCR is uncertain. The thesis's own gain sets do not give its eigenvalues on our "
            f"model; on the example system they do, to within {within:.1f} %, once the strain channels are "
            "rescaled by fitted factors (section 'Published gains on our model').", ""]


def _design_tables(R: ThesisResult, name: str, P) -> list:
    th = P.thesis
    mn, ms = P.min_norm, P.min_sens
    L = [f"## {name.capitalize()} system at b = {R.b} (Tables {th['table_gains']}/{th['table_eigs']} analogues)", "",
         f"Min gain norm: status **{mn.status}** ({mn.reason}); {mn.iterations} corrections, "
         f"{mn.wall_time_s:.2f} s. Min sensitivity: status **{ms.status}** ({ms.reason}); "
         f"{ms.iterations} corrections, {ms.wall_time_s:.2f} s."
         + (f" Start: {mn.start_spread}." if mn.start_spread else ""), "",
         "| gain | ours: min gain norm | ours: min sensitivity | thesis: min gain norm | thesis: min sens. |",
         "|---|---|---|---|---|"]
    for k in FULL_NAMES:
        L.append(f"| {k} | {_g(mn.gains.get(k))} | {_g(ms.gains.get(k))} | "
                 f"{_g(th['min_norm'][k])} | {_g(th['min_sens'][k])} |")
    L.append(f"| **gain norm** | {_g(mn.gain_norm)} | {_g(ms.gain_norm)} | "
             f"{_g(th['gain_norm_min_norm'])} | {_g(th['gain_norm_min_sens'])} |")
    L.append(f"| **PI** | {_g(mn.pi)} | {_g(ms.pi)} | {_g(th['pi_min_norm'])} | {_g(th['pi_min_sens'])} |")
    L.append(f"| **max Re λ (recheck)** | {_g(mn.recheck['max_real'], 6) if mn.recheck else '–'} | "
             f"{_g(ms.recheck['max_real'], 6) if ms.recheck else '–'} | | |")
    L += ["", "Eigenvalues (distinct; a pair as a ± bj):", "",
          "| solution | ours | thesis |", "|---|---|---|",
          f"| min gain norm | {_eigs_str(mn.eigenvalues)} | {th['eig_min_norm']} |",
          f"| min sensitivity | {_eigs_str(ms.eigenvalues)} | {th['eig_min_sens']} |", ""]
    lc = P.local_pi_check
    if lc is not None:
        L += [f"Cross-check of stage two: local SLSQP minimum of the PI from our min-gain-norm point "
              f"(Re λ ≤ −{R.b}, no estimator window): PI {_g(lc.pi)}, gain norm {_g(lc.gain_norm)}, "
              f"max Re λ {_g(lc.max_real, 6)} ({lc.message}).", ""]
    return L


def _sensitivity_tables(name: str, P) -> list:
    L = []
    for key, tno in (("min_norm", "7.3" if name == "example" else "7.8"),
                     ("min_sens", "7.4" if name == "example" else "7.9")):
        st = getattr(P, key).sensitivity
        if not st:
            continue
        L += [f"### Sensitivity matrix, {key.replace('_', ' ')} (Table {tno} analogue)", "",
              "Rows: gains; columns: distinct eigenvalues. Entry = % change of Re λ_j per % change of G_i.", ""]
        cols = [fmt_eigs(np.array([complex(a, b)])) for a, b in st["eigenvalues"]]
        L.append("| gain | " + " | ".join(cols) + " |")
        L.append("|---" * (len(cols) + 1) + "|")
        for i, k in enumerate(st["gains"]):
            L.append(f"| {k} | " + " | ".join(_g(v, 3) for v in st["S"][i]) + " |")
        L += ["", f"Σ S² = PI = {_g(st['pi'])}.", ""]
    tno = "7.5" if name == "example" else "7.10"
    L += [f"### +1 % G_sys (Table {tno} analogue), by re-solving the eigenproblem", "",
          "| solution | eigenvalue | after +1 % G_sys | % change Re λ | first-order prediction (%) |",
          "|---|---|---|---|---|"]
    for key in ("min_norm", "min_sens"):
        gp = getattr(P, key).gsys_plus_1_percent
        if not gp:
            continue
        for r in gp["rows"]:
            L.append(f"| {key.replace('_', ' ')} | {_eigs_str([r['before']])} | {_eigs_str([r['after']])} | "
                     f"{r['re_change_percent']:.3g} | {r['predicted_percent']:.3g} |")
    L += ["", f"Thesis (% change of Re λ, min gain norm -> min sensitivity): {P.thesis['gsys_plus1_re_change_percent']}.", ""]
    return L


def _start_section(R: ThesisResult) -> list:
    if not R.start_sensitivity:
        return []
    est = ", ".join(f"{v:g}" for k, v in START_FIXED.items() if k != "G_sys")
    L = ["## How much the answer depends on the start", "",
         f"Both stages at b = {R.b} from small starts that differ only in G_th (others {START_OTHERS:g}, G_sys "
         f"{START_FIXED['G_sys']:g}, estimator gains {est}). The thesis notes that the iterator returns the local "
         "solution of its start; these are all 'small' starts.", "",
         "| plant | G_th start | status | min gain norm: PI | gain norm | min sens.: PI | gain norm | PI change |",
         "|---|---|---|---|---|---|---|---|"]
    for name, rows in R.start_sensitivity.items():
        for d in rows:
            ch = (f"{_pct(d.pi_min_sens, d.pi_min_norm):+.0f} %" if d.pi_min_norm and d.designed else "–")
            L.append(f"| {name} | {d.G_th_start:g} | {d.status} | {_g(d.pi_min_norm)} | "
                     f"{_g(d.gain_norm_min_norm)} | {_g(d.pi_min_sens)} | {_g(d.gain_norm_min_sens)} | {ch} |")
    return L + [""]


def _sweep_section(R: ThesisResult) -> list:
    L = ["## Sweep of b (Figs. 7.1, 7.2, 7.12, 7.13 analogues)", "",
         "Minimum-gain-norm solutions for each b, from small gains and by continuation from the "
         "neighbouring b's solutions (`beamnlp.design.sweep`: two marches, tightest b first and loosest "
         "first, each solving every b again from the best design carried from the b before it, unless "
         "that b's own answer is certified and better; a tighter b's solution is kept for a looser b "
         "when it is better there), so the reported gain norm never gets worse as b loosens. 'met' = status "
         "optimal/feasible and the independent recheck max Re λ ≤ −b.", ""]
    for name, rows in R.sweep.items():
        L += [f"**{name}**", "", "| b | status | gain norm | PI | max Re λ (recheck) | corrections | s |",
              "|---|---|---|---|---|---|---|"]
        for r in rows:
            L.append(f"| {r.b:.2f} | {r.status}{'' if r.feasible or r.status not in ('optimal', 'feasible') else ' (recheck FAILED)'} | "
                     f"{_g(r.gain_norm)} | {_g(r.pi)} | {_g(r.recheck_max_real, 5)} | {r.iterations} | "
                     f"{r.wall_time_s:.2f} |")
        moved = [f"b = {r.b:.2f} {r.started_from.replace('value -', 'b = ')}" for r in rows
                 if r.started_from != "own start"]
        if moved:
            L.append("\nStarted from a neighbour: " + "; ".join(moved) + ".")
        for r in rows:
            if not r.feasible:
                L.append(f"\nb = {r.b:.2f}: {r.reason}")
        L += ["", f"![sweep {name}](sweep_{name}.png)", ""]
    L += ["The thesis reports gain norm growing convexly and PI exponentially with b; compare the shapes, "
          "not the scales (different bridge gains).", ""]
    for name in ("example", "experimental"):
        L += [f"![eigenvalues {name}](eigenvalues_{name}.png)", ""]
        if f"stage_two_{name}.png" in R.figures:
            L += [f"![stage two {name}](stage_two_{name}.png)", ""]
    return L


PUBLISHED_LABELS = {"example_min_norm": ("Table 7.1 min gain norm (example)", "full"),
                    "example_min_sens": ("Table 7.1 min sensitivity (example)", "full"),
                    "experimental_min_norm": ("Table 7.6 min gain norm (experimental)", "full"),
                    "experimental_min_sens": ("Table 7.6 min sensitivity (experimental)", "full"),
                    "table_8_1_full": ("Table 8.1 robust (experimental)", "full"),
                    "table_8_1_partial": (f"Table 8.1 restricted to {len(PARTIAL_NAMES)} gains", "partial"),
                    "table_8_2_partial": ("Table 8.2 min gain norm partial", "partial")}


def _published_section(R: ThesisResult) -> list:
    L = ["## Published gains on our model", "",
         "The thesis's gain sets evaluated with our closed loop (pinned instrumentation). They do **not** "
         "reproduce the published eigenvalues: the strain gains multiply bridge outputs whose gains the "
         "thesis does not give (we pin 0.01 V/µε), so a strain gain of the thesis acts on a differently "
         "scaled signal here; the OCR of the tables is also uncertain (e.g. the repeated row names of "
         "Table 7.6). Only the angle loop (G_sys·G_th, G_thdot, the estimators) is on the thesis's scale.", "",
         f"| gain set | structure | max Re λ | meets Re λ ≤ −{R.b} | PI | gain norm | eigenvalues |",
         "|---|---|---|---|---|---|---|"]
    for key, (lab, st) in PUBLISHED_LABELS.items():
        d = R.published[key]
        L.append(f"| {lab} | {st} | {_g(d.max_real, 4)} | {'yes' if d.meets_constraint else 'no'} | "
                 f"{_g(d.pi)} | {_g(d.gain_norm)} | {_eigs_str(d.eigenvalues)} |")
    L += ["", "Thesis eigenvalues for comparison: Table 7.2 (example, min gain norm) "
          f"{THESIS['example']['eig_min_norm']}; Table 7.7 (experimental, min gain norm) "
          f"{THESIS['experimental']['eig_min_norm']}.", ""]
    return L


def _bridge_table(R: ThesisResult) -> list:
    L = ["### Where they differ, and why: the strain-channel scale", "",
         "If the thesis's gauge k delivered β_k times our pinned signal, its strain gains equal ours / β_k "
         "(G_STk and G_STkdot; the estimator and angle gains are unaffected). Fitting β to the published "
         "eigenvalue tables (both gain sets of a table at once, least squares on the relative eigenvalue "
         "error):", "",
         "| plant | β_ST1 | β_ST2 | β_ST3 | rms rel. error | set | max rel. error | PI of the published gains (ours, rescaled) | thesis PI | eigenvalues |",
         "|---|---|---|---|---|---|---|---|---|---|"]
    for name in ("example", "experimental"):
        d = R.bridge_fit.fits[name]
        b = d.beta
        for key in ("min_norm", "min_sens"):
            st = d.sets[key]
            L.append(f"| {name} | {b[0]:.4g} | {b[1]:.4g} | {b[2]:.4g} | {d.rms_relative_error:.3g} | "
                     f"{key.replace('_', ' ')} | {st.max_relative_error:.3g} | {_g(st.pi)} | "
                     f"{_g(THESIS[name]['pi_' + key])} | {_eigs_str(st.eigenvalues)} |")
    return L


def _beta_words(beta, pinned: float = 0.01) -> str:
    """'about 1/a–1/b of ours with the opposite sign (a bridge gain near x … y V/µε' from beta."""
    mags = sorted(abs(x) for x in beta)
    sign = ("**with the opposite sign**" if all(x < 0 for x in beta) else
            "with the same sign" if all(x > 0 for x in beta) else "with mixed signs")
    g = sorted(pinned * x for x in beta)
    near = (f"{g[-1]:.1g} … {g[0]:.1g}" if all(x < 0 for x in beta) else f"{g[0]:.1g} … {g[-1]:.1g}").replace("-", "−")
    return (f"about 1/{1 / mags[-1]:.0f}–1/{1 / mags[0]:.0f} of ours {sign} (a bridge gain near {near} "
            "V/µε, or the opposite strain sign convention)")


def _bridge_prose(R: ThesisResult) -> list:
    bf = R.bridge_fit
    e = bf.fits["example"]
    th, tx = THESIS["example"], THESIS["experimental"]["min_norm"]
    return ["", f"On the **example system** the published gains reproduce Table 7.2 to within "
            f"{100 * max(s.max_relative_error for s in e.sets.values()):.1f} % (relative) once the strain "
            f"channels are scaled by β ≈ ({', '.join(f'{x:.3g}' for x in e.beta)}): the thesis's strain signals "
            f"were {_beta_words(e.beta)}. The PI of the published gains on the rescaled model "
            f"is then {_g(e.sets['min_norm'].pi)} against the stated {th['pi_min_norm']:g} and "
            f"{_g(e.sets['min_sens'].pi)} against {th['pi_min_sens']:g} (the PI itself is invariant to the "
            f"rescaling; what changes is which physical controller the printed gains are). On the "
            f"**experimental system** no β fits well "
            f"(rms {bf.fits['experimental'].rms_relative_error:.2g}), and the example's β does not fit either: "
            f"since the two systems share their instruments, Tables 7.6/7.7 are inconsistent with our "
            f"experimental preset beyond the bridge gains. Suspects: the table's OCR (two rows are both labelled "
            f"G_esth, and G_est_ST3 = {tx['G_est_ST3']:g} repeats G_sys = {tx['G_sys']:g} of the same column), and "
            f"the model the thesis used "
            f"for Ch. 7 (with the damping of App. B removed, the example's β fits Table 7.7 with rms "
            f"{bf.damping_none_rms:.2g} instead of "
            f"{bf.damping_thesis_rms:.2g} -- a hint, not a proof).", ""]


def _scaled_section(R: ThesisResult) -> list:
    sb = R.scaled_bridges
    if not sb:
        return []
    L = [f"### The b = {R.b} designs again, with the example's fitted strain scale", "",
         "Same iterator and defaults, plants with bridge gains 0.01 × β V/µε. Gain norms depend on the "
         "gains' scale, so this is the comparison with the thesis's gain norms:", "",
         "| plant | status | min gain norm: PI | min sens.: PI | PI change | gain norm | thesis |",
         "|---|---|---|---|---|---|---|"]
    for name, d in sb.results.items():
        s1 = d.stage_one
        th = R.presets[name].thesis
        if s1.get("pi") and d.designed:
            ch = f"{_pct(d.pi, s1['pi']):+.0f} %"
            gn = f"{_g(s1['gain_norm'])} → {_g(d.gain_norm)} ({_pct(d.gain_norm, s1['gain_norm']):+.0f} %)"
        else:
            ch, gn = "–", _g(d.gain_norm)
        L.append(f"| {name} | {d.status} ({d.reason}) | {_g(s1.get('pi'))} | {_g(d.pi)} | {ch} | {gn} | "
                 f"PI {th['pi_min_norm']:.0f} → {th['pi_min_sens']:.0f}, gain norm {_g(th['gain_norm_min_norm'])} → "
                 f"{_g(th['gain_norm_min_sens'])} |")
    return L + [""]


def _chapter8_section(R: ThesisResult) -> list:
    n = len(PARTIAL_NAMES)
    L = ["## Chapter 8: partial output feedback (no strain-rate estimators)", "",
         f"{n} gains ({', '.join(PARTIAL_NAMES)}), 9 states: 5 distinct "
         f"eigenvalues + the imaginary-part constraint = 6 constraints, one gain more than constraints. "
         "The thesis: from the robust gains the iteration 'went unstable'; from small gains a min-gain-norm "
         "solution exists (Table 8.2) but the PI row cannot be added.", ""]
    for key, lab in (("robust_start", f"from Table 8.1 restricted to {n} gains"), ("small_start", "from small gains")):
        d = R.chapter8[key]
        L += [f"**{lab}**: status **{d.status}**: {d.reason}. Last iterate: max Re λ "
              f"{_g(d.max_real, 5)}, PI {_g(d.pi)}, gain norm {_g(d.gain_norm)}, "
              f"{d.iterations} corrections.", ""]
        L += ["| gain | last iterate | Table 8.2 (min gain norm, partial) | start |", "|---|---|---|---|"]
        for k in PARTIAL_NAMES:
            st = (d.start or {}).get(k)
            L.append(f"| {k} | {_g(d.gains.get(k))} | {_g(THESIS['table_8_2'][k])} | {_g(st) if st is not None else 'small'} |")
        L += [""]
    return L


def report(R: ThesisResult) -> str:
    """report.md's text (``R.figures``: the figures written)."""
    L = ["# The thesis design study, reproduced with the reference iterator", "",
         "Generated by `beamnlp thesis --out results/thesis`" + (" --quick" if R.quick else "")
         + f" in {R.wall_time_s:.1f} s (the reference solver is `beamnlp.design.reference`, "
         "see docs/reference_solver.md). Units: Re λ in 1/s, Im λ in rad/s; gain norm Σ|G_i|; "
         "PI = Σ S_ij² with S_ij = (G_i / Re λ_j) ∂Re λ_j/∂G_i over the distinct eigenvalues.", ""]
    L += _summary(R) + _stage_two_table(R) + _start_summary(R) + _why_they_differ(R)
    for name in ("example", "experimental"):
        P = R.presets[name]
        L += _design_tables(R, name, P) + _sensitivity_tables(name, P)
    L += _start_section(R) + _sweep_section(R) + _published_section(R) + _bridge_table(R) + _bridge_prose(R)
    L += _scaled_section(R) + _chapter8_section(R)
    L += ["## Reproduce", "", "```",
          f"beamnlp thesis --out results/thesis      # full study (sweep of {len(SWEEP_FULL)} b values)",
          "beamnlp thesis --out /tmp/t --quick     # reduced sweep",
          "beamnlp design configs/thesis/experimental_sensitivity.yaml --solver reference", "```", ""]
    return "\n".join(L)


def write(R: ThesisResult, out: Path) -> list:
    """The figures, results.json and report.md into ``out``; the files written."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    R.figures = figures(R, out)
    write_json(out / "results.json", R.to_json())
    (out / "report.md").write_text(report(R))
    return [out / f for f in R.figures] + [out / "results.json", out / "report.md"]
