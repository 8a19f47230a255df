"""The thesis's design study (seed Ch. 7 and Ch. 8) reproduced with the reference iterator.

``run_study(out, quick)`` writes ``out/report.md``, ``out/results.json`` (every number in the
report) and the figures. Units: eigenvalues in 1/s (real part) and rad/s (imaginary part); the
constraint b > 0 means Re(lambda) <= -b; PI is the normalised sensitivity of SEED-FACTS.md.

Contents: both presets at b = 2.5 with full output feedback, minimum-gain-norm and
minimum-sensitivity solutions next to the thesis's (Tables 7.1/7.2, 7.6/7.7), sensitivity
matrices (7.3/7.4, 7.8/7.9), the +-1 % G_sys perturbation tables (7.5, 7.10) by re-solving
the eigenproblem, the sweep of b (Figs. 7.1, 7.2, 7.12, 7.13), the thesis's published gain sets
evaluated on our model, and the Chapter 8 partial-output-feedback cases.
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from ..design.problem import DesignProblem, evaluate
from ..design.solvers import solve
from ..jsonio import write_json
from ..loop.closedloop import ClosedLoop, Structure
from ..plant.model import preset
from ..spectral.eigen import analyse

B_MAIN = 2.5
SWEEP_FULL = tuple(np.round(np.arange(0.25, 3.5001, 0.25), 2))
SWEEP_QUICK = (0.5, 1.5, 2.5)

FULL_NAMES = ("G_sys", "G_th", "G_ST1", "G_ST2", "G_ST3", "G_thdot", "G_ST2dot", "G_ST3dot",
              "G_est_th", "G_est_ST2", "G_est_ST3")
PARTIAL_NAMES = ("G_sys", "G_th", "G_ST1", "G_ST2", "G_ST3", "G_thdot", "G_est_th")

#: the thesis's published numbers (seed OCR; the rate-gain rows are G_thdot, G_ST2dot, G_ST3dot)
THESIS = {
    "example": {
        "table_gains": "7.1", "table_eigs": "7.2",
        "min_norm": dict(zip(FULL_NAMES, (28.31, 1.749, -1.634, -7.726, 7.387, -2.092, 14.82, 24.34,
                                          4.366, 6.417, 4.380))),
        "min_sens": dict(zip(FULL_NAMES, (30.23, 1.805, 3.423, -15.30, 13.67, -0.8265, 18.63, 17.93,
                                          4.977, 5.309, 4.885))),
        "eig_min_norm": "-2.50 +- 55.4j, -2.50 +- 14.3j, -2.50 +- 3.34j, -2.50, -3723, -40.1, -45.1, -49.7",
        "eig_min_sens": "-2.50 +- 55.1j, -2.51 +- 15.5j, -2.50 +- 3.37j, -2.49, -3722, -38.5, -46.3, -50.1",
        "pi_min_norm": 280.0, "pi_min_sens": 110.0, "gain_norm_change_percent": 13.0,
        "gsys_plus1_re_change_percent": "0.8, 2.8 (OCR), 2.8, 5.6, 0.0, -0.25, 0.0, 0.4 -> "
                                        "0.8, 0.0, 2.4, 5.2, 0.0, -0.78, 0.0, 0.0",
    },
    "experimental": {
        "table_gains": "7.6", "table_eigs": "7.7",
        "min_norm": dict(zip(FULL_NAMES, (4.075, 0.1048, 4.834, 2.636, 0.8302, 0.4095, 1.145, 0.7031,
                                          4.659, 4.602, 4.075))),
        "min_sens": dict(zip(FULL_NAMES, (5.064, 0.1036, 5.846, 1.379, -1.735, 0.3819, 1.598, 1.136,
                                          4.517, 4.521, 5.325))),
        "eig_min_norm": "-4.16 +- 65.3j, -6.10 +- 28.5j, -2.50 +- 5.14j, -2.50 +- 0.94j, -37.3, -45.2, -49.8",
        "eig_min_sens": "-4.16 +- 63.3j, -6.28 +- 18.8j, -2.50 +- 9.03j, -2.49 +- 1.12j, -37.5, -45.5, -49.6",
        "pi_min_norm": 4210.0, "pi_min_sens": 1800.0, "gain_norm_change_percent": 9.0,
        "gsys_plus1_re_change_percent": "0.2, -0.33, -5.2, 6.4, -0.26, 0.0, 0.0 -> "
                                        "0.0, -0.8, -0.8, 3.2, -0.27, 0.0, 0.0",
    },
    "eig_tables": {
        "example": {"min_norm": [-2.5 + 55.4j, -2.5 + 14.3j, -2.5 + 3.34j, -2.5, -3723, -40.1, -45.1, -49.7],
                    "min_sens": [-2.5 + 55.1j, -2.51 + 15.5j, -2.5 + 3.37j, -2.49, -3722, -38.5, -46.3, -50.1]},
        "experimental": {"min_norm": [-4.16 + 65.3j, -6.10 + 28.5j, -2.5 + 5.14j, -2.5 + 0.94j, -37.3, -45.23, -49.8],
                         "min_sens": [-4.16 + 63.3j, -6.28 + 18.8j, -2.5 + 9.03j, -2.49 + 1.12j, -37.45, -45.47, -49.58]},
    },
    "table_8_1": dict(zip(FULL_NAMES, (2.496, 0.7308, 2.556, 3.529, 1.740, 5.684, 12.46, 3.809,
                                       2.232, 2.123, 2.508))),
    "table_8_2": dict(zip(PARTIAL_NAMES, (0.651, 0.4813, 7.979, 30.12, 21.20, 1.798, 3.389))),
}


def _log(msg: str, quiet: bool):
    if not quiet:
        print(f"thesis: {msg}", file=sys.stderr, flush=True)


#: the thesis's estimator window (Ch. 5: estimator poles "forced to a vicinity"; they sit at
#: -37 ... -50 in Tables 7.2 and 7.7), as in configs/thesis/*
WINDOW = (-55.0, -35.0)
#: the floor on the lowest pair's |Im| (rad/s), below the lowest published pair: 3.34 / 3.37 in
#: Table 7.2 (example), 0.94 / 1.12 in Table 7.7 (experimental); see docs/reference_solver.md
MIN_IMAG_LOWEST = {"example": 3.0, "experimental": 0.8}


def make_problem(plant_name: str, b: float, objective: str, structure: str = "full",
                 start: dict | None = None, solver: str = "reference", window: bool = True) -> DesignProblem:
    """The thesis's design problem, with its whole constraint set: Re(lambda) <= -b, the
    estimator window ``WINDOW`` (unless ``window`` is False) and the floor ``MIN_IMAG_LOWEST``
    on the lowest pair."""
    loop = ClosedLoop(preset(plant_name), Structure.named(structure))
    return DesignProblem(loops=[loop], max_real=-float(b), estimator_window=WINDOW if window else None,
                         min_imag_lowest=MIN_IMAG_LOWEST[plant_name], objective=objective, solver=solver,
                         start=start, source=f"{plant_name}/{structure}/b={b}")


def ipopt_runs(name: str, min_norm_gains: dict | None, quick: bool = False) -> dict:
    """IPOPT on the same problems: both objectives from the default start, and min sensitivity
    from the reference's min-gain-norm point (the same start as the reference's stage two).
    ``quick``: only the latter, with phase 1."""
    out = {}
    runs = [] if quick else [("gain_norm", None, {}), ("sensitivity", None, {})]
    if min_norm_gains:
        # IPOPT's own procedure (phase 1 first moves the point 0.2 1/s inside), and from the
        # point itself
        runs.append(("sensitivity_from_min_norm", dict(min_norm_gains), {}))
        if not quick:
            runs.append(("sensitivity_from_min_norm_no_phase1", dict(min_norm_gains), {"phase1": False}))
    for key, start, opts in runs:
        obj = "gain_norm" if key == "gain_norm" else "sensitivity"
        p = make_problem(name, B_MAIN, obj, start=start, solver="ipopt")
        r = solve(p, **opts)
        out[key] = {"status": r.status, "reason": r.message, "pi": r.pi, "gain_norm": r.gain_norm,
                    "max_real": r.max_real, "wall_time_s": r.wall_time_s, "gains": r.gains,
                    "recheck": recheck(p, r.gains) if r.gains and None not in r.gains.values() else None}
    return out


def _gvec(problem, gains: dict) -> np.ndarray:
    return np.array([gains[k] for k in problem.names], dtype=float)


def eig_list(ev) -> list:
    ev = np.asarray(ev)
    ev = ev[np.lexsort((ev.imag, ev.real))]
    return [[float(e.real), float(e.imag)] for e in ev]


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


def recheck(problem, gains: dict, tol: float = 1e-6) -> dict:
    """Independent recheck: eigenvalues and eigenvectors of loop.A(G) by numpy, nothing from the
    solver. ``meets_constraint``: max Re lambda <= max_real + tol; with an estimator window, at least one
    eigenvalue per estimator has more than half of its participation |left_k right_k| in the
    estimator states and its real part in the window (SPEC.md section 2); with min_imag_lowest,
    the lowest oscillatory pair that is not estimator-dominated (share <= 1/2) has |Im| >= it."""
    G = _gvec(problem, gains)
    loop = problem.loop
    ev, V = np.linalg.eig(loop.A(G))
    mr = float(np.max(ev.real))
    ok = bool(mr <= problem.max_real + tol)       # tol: the feasibility tolerance of every solver (1e-6)
    out = {"max_real": mr, "eigenvalues": eig_list(ev)}
    if problem.estimator_window is not None or problem.min_imag_lowest is not None:
        part = np.abs(np.linalg.inv(V).T * V)            # (state k, eigenvalue j): |left_jk right_kj|
        sl = loop.estimator_state_slice()
        share = part[sl].sum(axis=0) / part.sum(axis=0)
        upper = ev.imag >= -1e-9 * np.maximum(1.0, np.abs(ev))     # one of each conjugate pair
        est = upper & (share > 0.5)
        if problem.estimator_window is not None:
            lo, hi = problem.estimator_window
            inwin = est & (ev.real >= lo - tol) & (ev.real <= hi + tol)
            out["estimator_eigs_in_window"] = int(np.sum(inwin))
            ok = ok and int(np.sum(inwin)) >= sl.stop - sl.start
        if problem.min_imag_lowest is not None:
            osc = upper & ~est & (ev.imag > 1e-9 * np.maximum(1.0, np.abs(ev)))
            low = float(np.min(ev.imag[osc])) if np.any(osc) else 0.0
            out["lowest_pair_imag"] = low
            ok = ok and low >= problem.min_imag_lowest - tol
    out["meets_constraint"] = ok
    return out


def sensitivity_table(problem, gains: dict) -> dict:
    """S[i, j] = (G_i / Re lambda_j) d Re lambda_j / dG_i over the distinct eigenvalues."""
    G = _gvec(problem, gains)
    spec, der, sens = analyse(problem.loop, G, second=False)
    lam = spec.values[sens.eig_index]
    order = np.argsort(-lam.real)
    return {"eigenvalues": [[float(lam[j].real), float(lam[j].imag)] for j in order],
            "gains": list(problem.names), "S": sens.S[:, order].tolist(), "pi": sens.pi}


def gsys_perturbation(problem, gains: dict, rel: float = 0.01) -> dict:
    """Eigenvalues before and after G_sys -> (1 + rel) G_sys, by re-solving the eigenproblem.

    Eigenvalues are paired by the assignment minimising the total distance; the % change of the
    real part is compared with the first-order prediction 100 rel S[G_sys, j].
    """
    from scipy.optimize import linear_sum_assignment

    G = _gvec(problem, gains)
    loop = problem.loop
    spec, der, sens = analyse(loop, G, second=False)
    G2 = G.copy()
    G2[0] *= 1.0 + rel
    ev2 = np.linalg.eigvals(loop.A(G2))
    lam = spec.values[sens.eig_index]
    cand = ev2[ev2.imag >= -1e-12]
    r, c = linear_sum_assignment(np.abs(lam[:, None] - cand[None, :]))
    rows = []
    for i, j in zip(r, c):
        a, b2 = lam[i], cand[j]
        rows.append({"before": [float(a.real), float(a.imag)], "after": [float(b2.real), float(b2.imag)],
                     "re_change_percent": float(100.0 * (b2.real - a.real) / a.real),
                     "predicted_percent": float(100.0 * rel * sens.S[0, i])})
    rows.sort(key=lambda d: -d["before"][0])
    return {"relative_change": rel, "rows": rows}


def _result_dict(problem, res) -> dict:
    d = res.to_json()
    d.pop("extra", None)
    d["recheck"] = recheck(problem, res.gains) if res.gains and None not in res.gains.values() else None
    d["stage_one"] = res.extra.get("stage_one")
    d["start_spread"] = res.extra.get("start_spread")
    d["estimator_window_used"] = res.extra.get("estimator_window_used")
    d["history"] = [{k: v for k, v in h.items() if k != "reason"} for h in res.history]
    return d


def evaluate_published(plant_name: str, gains: dict, structure: str, b: float = B_MAIN) -> dict:
    """The thesis's gains on our model: eigenvalues, max Re, PI, gain norm."""
    p = make_problem(plant_name, b, "sensitivity", structure)
    G = p.loop.gains_vector(gains)
    ok, mr, ev, pi, det = evaluate(p, G)
    return {"gains": gains, "max_real": mr, "meets_constraint": bool(mr <= -b), "pi": pi,
            "gain_norm": float(np.sum(np.abs(G))), "eigenvalues": eig_list(ev)}


def scale_strain_gains(gains: dict, beta) -> dict:
    """Gains acting on strain channels k = 1..3 multiplied by beta_k (G_STk and G_STkdot)."""
    g = dict(gains)
    for k, b in zip((1, 2, 3), beta):
        for name in (f"G_ST{k}", f"G_ST{k}dot"):
            if name in g:
                g[name] = g[name] * float(b)
    return g


def _eig_mismatch(ev, table):
    """Assignment of computed to published eigenvalues (conjugates included, |lambda| < 1000):
    relative differences (d / max(1, |lambda_published|))."""
    from scipy.optimize import linear_sum_assignment

    tgt = np.array(table, dtype=complex)
    tgt = np.concatenate([tgt, np.conj(tgt[np.abs(tgt.imag) > 0])])
    tgt = tgt[np.abs(tgt) < 1000]
    ev = np.asarray(ev)[np.abs(ev) < 1000]
    C = np.abs(tgt[:, None] - ev[None, :]) / np.maximum(1.0, np.abs(tgt[:, None]))
    a, b = linear_sum_assignment(C)
    return (ev[b] - tgt[a]) / np.maximum(1.0, np.abs(tgt[a])), tgt[a], ev[b]


def _table_residual(loop, plant_name: str, beta) -> np.ndarray:
    """Relative eigenvalue differences (re, im) of both published gain sets of a table."""
    out = []
    for key in ("min_norm", "min_sens"):
        G = loop.gains_vector(scale_strain_gains(THESIS[plant_name][key], beta))
        d, _, _ = _eig_mismatch(np.linalg.eigvals(loop.A(G)), THESIS["eig_tables"][plant_name][key])
        out += list(d.real) + list(d.imag)
    return np.array(out)


def table_rms(plant_name: str, beta, **plant_kw) -> float:
    """rms relative eigenvalue error of the published table with fixed strain scale beta."""
    loop = ClosedLoop(preset(plant_name, **plant_kw), Structure.named("full"))
    return float(np.sqrt(np.mean(_table_residual(loop, plant_name, beta) ** 2)))


def bridge_scale_fit(plant_name: str) -> dict:
    """Which strain-channel scale factors beta_k make the published gains give the published
    eigenvalues? Least squares over beta (one factor per gauge, acting on G_STk and G_STkdot,
    the same for both gain sets of the table), from the 8 sign patterns of |beta| = 0.1 and 1.

    A factor beta_k means the thesis's gauge k delivers beta_k times our pinned signal
    (0.01 V/microstrain), so its gains are ours / beta_k. The PI is invariant to such rescaling.
    """
    import itertools

    from scipy.optimize import least_squares

    loop = ClosedLoop(preset(plant_name), Structure.named("full"))

    def resid(beta):
        return _table_residual(loop, plant_name, beta)

    best = None
    for mag in (0.1, 1.0):
        for s in itertools.product((1.0, -1.0), repeat=3):
            try:
                r = least_squares(resid, mag * np.array(s), max_nfev=200)
            except ValueError:
                continue
            if best is None or r.cost < best.cost:
                best = r
    out = {"beta": best.x.tolist(), "rms_relative_error": float(np.sqrt(np.mean(best.fun ** 2))),
           "sets": {}}
    for key in ("min_norm", "min_sens"):
        G = loop.gains_vector(scale_strain_gains(THESIS[plant_name][key], best.x))
        ev = np.linalg.eigvals(loop.A(G))
        d, tgt, got = _eig_mismatch(ev, THESIS["eig_tables"][plant_name][key])
        pi = analyse(loop, G, second=False)[2].pi
        out["sets"][key] = {"eigenvalues": eig_list(ev), "pi": float(pi),
                            "max_relative_error": float(np.max(np.abs(d))),
                            "max_real": float(np.max(ev.real))}
    return out


def scaled_plant_study(beta, quiet=True) -> dict:
    """The b = 2.5 designs again, on plants whose strain bridges are scaled by ``beta``."""
    from dataclasses import replace

    out = {}
    for name in ("example", "experimental"):
        base = preset(name)
        inst = replace(base.instruments,
                       bridge_gain=tuple(float(g * b) for g, b in zip(base.instruments.bridge_gain, beta)))
        loop = ClosedLoop(preset(name, instruments=inst), Structure.named("full"))
        p = DesignProblem(loops=[loop], max_real=-B_MAIN, estimator_window=WINDOW,
                          min_imag_lowest=MIN_IMAG_LOWEST[name], objective="sensitivity", solver="reference",
                          source=f"{name}/scaled bridges")
        r = solve(p)
        rc = recheck(p, r.gains)
        s1 = r.extra.get("stage_one") or {}
        out[name] = {"status": r.status, "reason": r.message, "gains": r.gains, "pi": r.pi,
                     "gain_norm": r.gain_norm, "max_real_recheck": rc["max_real"],
                     "meets_constraint": rc["meets_constraint"],
                     "stage_one": {"status": s1.get("status"), "pi": s1.get("pi"),
                                   "gain_norm": s1.get("gain_norm"), "gains": s1.get("gains")},
                     "eigenvalues": r.eigenvalues, "wall_time_s": r.wall_time_s}
        _log(f"scaled bridges, {name}: {r.status}, PI {s1.get('pi')} -> {r.pi}", quiet)
    return out


START_GTH = (0.05, 0.1, 0.2, 0.3, 0.5)


def start_sensitivity(gth_values=START_GTH) -> dict:
    """Both stages at b = 2.5 from small starts differing in G_th only (others 0.1, G_sys 1,
    estimators 4, 4.5, 5 -- the default start after its spread)."""
    out = {}
    for name in ("example", "experimental"):
        rows = []
        for gth in gth_values:
            start = {k: 0.1 for k in FULL_NAMES}
            start.update({"G_sys": 1.0, "G_th": float(gth), "G_est_th": 4.0, "G_est_ST2": 4.5, "G_est_ST3": 5.0})
            p = make_problem(name, B_MAIN, "sensitivity", start=start)
            r = solve(p)
            s1 = r.extra.get("stage_one") or {}
            rc = recheck(p, r.gains)
            rows.append({"G_th_start": float(gth), "status": r.status, "reason": r.message,
                         "status_min_norm": s1.get("status"),
                         "pi_min_norm": s1.get("pi"), "gain_norm_min_norm": s1.get("gain_norm"),
                         "pi_min_sens": r.pi, "gain_norm_min_sens": r.gain_norm,
                         "meets_constraint": rc["meets_constraint"]})
        out[name] = rows
    return out


def local_pi_check(problem, gains: dict, maxiter: int = 1000) -> dict:
    """Cross-check of stage two: a local SLSQP minimum of the PI from the same min-norm point,
    subject to every Re(lambda) <= -b (estimators kept in the solver's window). Diagnostic only:
    it says whether the PI can be lowered much further near this point, whatever the method."""
    from scipy.optimize import minimize

    loop = problem.loop
    G0 = _gvec(problem, gains)
    lo, hi = -60.0, -30.0
    n_est = len(loop.i_est)

    def f(G):
        return analyse(loop, G, second=True)[2].pi

    def g(G):
        return analyse(loop, G, second=True)[2].grad

    def cons(G):
        ev = np.sort(np.linalg.eigvals(loop.A(G)).real)
        return problem.max_real - ev

    res = minimize(f, G0, jac=g, method="SLSQP", constraints=[{"type": "ineq", "fun": cons}],
                   options={"maxiter": maxiter})
    ev = np.linalg.eigvals(loop.A(res.x))
    return {"pi": float(res.fun), "max_real": float(np.max(ev.real)), "success": bool(res.success),
            "message": str(res.message), "gain_norm": float(np.sum(np.abs(res.x))),
            "note": f"estimator window not imposed here ({n_est} estimators, solver window {lo}..{hi})"}


GOAL = ("every design called feasible passes the recheck; on both presets both objectives are designed "
        "(optimal or feasible) from the default start and from at least 4 of 5 small starts; stage two "
        "lowers the PI on both presets; the Ch. 8 runs end with a status and a reason")


def goal(S) -> tuple:
    """(passed, figure) of the study's goal ``GOAL``, from its checks."""
    ck = S["checks"]
    ok = bool(ck["every_feasible_claim_rechecked"] and ck["chapter8_clear_status"])
    fig = []
    for name in ("example", "experimental"):
        ok = ok and ck[f"{name}_stage_two_lowers_pi"] and ck[f"{name}_default_start_designs"]
        P = S["presets"][name]
        if "pi_reduction_percent" in P:
            fig.append(f"{name} PI {P['min_sens']['stage_one']['pi']:.4g} -> {P['min_sens']['pi']:.4g}")
        else:
            fig.append(f"{name}: {P['min_norm']['status']} / {P['min_sens']['status']}")
        if f"{name}_small_starts" in ck:
            ok = ok and ck[f"{name}_small_starts_designed"] >= 4
            fig[-1] += f", {ck[f'{name}_small_starts_designed']}/{ck[f'{name}_small_starts']} small starts"
    return bool(ok), "; ".join(fig)


def run_study(out: Path, quick: bool = False, quiet: bool = False) -> dict:
    """Run everything and write report.md, results.json and figures into ``out``."""
    t_start = time.perf_counter()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    S: dict = {"format": "beamnlp-thesis/1", "b": B_MAIN, "quick": bool(quick), "presets": {},
               "sweep": {}, "published": {}, "chapter8": {}, "checks": {}}
    for name in ("example", "experimental"):
        _log(f"{name}: minimum gain norm and minimum sensitivity at b = {B_MAIN}", quiet)
        p_gn = make_problem(name, B_MAIN, "gain_norm")
        r_gn = solve(p_gn)
        p_s = make_problem(name, B_MAIN, "sensitivity")
        r_s = solve(p_s)
        P = {"min_norm": _result_dict(p_gn, r_gn), "min_sens": _result_dict(p_s, r_s)}
        for key, prob, res in (("min_norm", p_gn, r_gn), ("min_sens", p_s, r_s)):
            if res.success:
                P[key]["sensitivity"] = sensitivity_table(prob, res.gains)
                P[key]["gsys_plus_1_percent"] = gsys_perturbation(prob, res.gains)
        if r_gn.success and r_s.success:
            pi0 = r_s.extra["stage_one"]["pi"]
            gn0 = r_s.extra["stage_one"]["gain_norm"]
            P["pi_reduction_percent"] = float(100.0 * (1.0 - r_s.pi / pi0))
            P["gain_norm_change_percent"] = float(100.0 * (r_s.gain_norm / gn0 - 1.0))
            P["stage_one_equals_min_norm_run"] = bool(
                np.allclose(_gvec(p_gn, r_gn.gains), _gvec(p_s, r_s.extra["stage_one"]["gains"])))
            if not quick:
                _log(f"{name}: SLSQP cross-check of the local PI minimum", quiet)
                try:
                    P["local_pi_check"] = local_pi_check(p_gn, r_gn.gains)
                except Exception as exc:  # diagnostic only; never stops the study
                    P["local_pi_check"] = {"error": str(exc)}
        _log(f"{name}: IPOPT on the same problems", quiet)
        P["ipopt"] = ipopt_runs(name, r_gn.gains if r_gn.success else None, quick=quick)
        th = THESIS[name]
        P["thesis"] = {k: v for k, v in th.items()}
        P["thesis"]["gain_norm_min_norm"] = float(sum(abs(v) for v in th["min_norm"].values()))
        P["thesis"]["gain_norm_min_sens"] = float(sum(abs(v) for v in th["min_sens"].values()))
        P["thesis"]["pi_reduction_percent"] = 100.0 * (1 - th["pi_min_sens"] / th["pi_min_norm"])
        S["published"][f"{name}_min_norm"] = evaluate_published(name, th["min_norm"], "full")
        S["published"][f"{name}_min_sens"] = evaluate_published(name, th["min_sens"], "full")
        S["presets"][name] = P
        # the sweep of b (Figs. 7.1/7.2 and 7.12/7.13): minimum gain norm from small gains
        bs = SWEEP_QUICK if quick else SWEEP_FULL
        rows = []
        for b in bs:
            p = make_problem(name, b, "gain_norm")
            r = solve(p)
            rc = recheck(p, r.gains) if None not in r.gains.values() else None
            rows.append({"b": float(b), "status": r.status, "reason": r.message,
                         "gain_norm": r.gain_norm, "pi": r.pi, "max_real": r.max_real,
                         "iterations": r.iterations, "wall_time_s": r.wall_time_s,
                         "recheck_max_real": rc["max_real"] if rc else None,
                         "feasible": bool(r.success and rc and rc["meets_constraint"])})
            _log(f"{name}: sweep b = {b:.2f}: {r.status}, gain norm {r.gain_norm:.4g}, PI {r.pi:.4g}", quiet)
        S["sweep"][name] = rows
    S["published"]["table_8_1_full"] = evaluate_published("experimental", THESIS["table_8_1"], "full")
    S["published"]["table_8_1_partial"] = evaluate_published(
        "experimental", {k: v for k, v in THESIS["table_8_1"].items() if k in PARTIAL_NAMES}, "partial")
    S["published"]["table_8_2_partial"] = evaluate_published("experimental", THESIS["table_8_2"], "partial")
    # how much the answer depends on the (small) start: vary G_th of the default start
    if not quick:
        _log("start sensitivity: the b = 2.5 designs from other small starts", quiet)
        S["start_sensitivity"] = start_sensitivity()
    # where the published gains differ, and why: strain-channel scale factors
    _log("fitting strain-channel scale factors to the published eigenvalue tables", quiet)
    S["bridge_fit"] = {name: bridge_scale_fit(name) for name in ("example", "experimental")}
    bex = S["bridge_fit"]["example"]["beta"]
    S["bridge_fit"]["experimental_with_example_beta"] = {
        "damping_thesis_rms": table_rms("experimental", bex),
        "damping_none_rms": table_rms("experimental", bex, damping="none")}
    if not quick:
        _log("the b = 2.5 designs with the example's fitted scale factors", quiet)
        S["scaled_bridges"] = {"beta": S["bridge_fit"]["example"]["beta"],
                               "results": scaled_plant_study(S["bridge_fit"]["example"]["beta"], quiet)}
    # Chapter 8: partial output feedback
    _log("chapter 8: partial output feedback from the robust gains and from small gains", quiet)
    robust_start = {k: v for k, v in THESIS["table_8_1"].items() if k in PARTIAL_NAMES}
    for key, start in (("robust_start", robust_start), ("small_start", None)):
        # the whole set, as configs/thesis/chapter8_*: the single estimator pole keeps its share
        # > 1/2 by the reference's share rows (without them stage one stalled at share 0.50)
        p = make_problem("experimental", B_MAIN, "sensitivity", "partial", start=start)
        r = solve(p)
        S["chapter8"][key] = _result_dict(p, r)
        S["chapter8"][key]["start"] = start
    # the must-show checks
    feas_claims = []
    for name, P in S["presets"].items():
        for key in ("min_norm", "min_sens"):
            d = P[key]
            if d["status"] in ("optimal", "feasible"):
                feas_claims.append(d["recheck"]["meets_constraint"])
        for row in S["sweep"][name]:
            if row["status"] in ("optimal", "feasible"):
                feas_claims.append(bool(row["feasible"]))
    for key, d in S["chapter8"].items():
        if d["status"] in ("optimal", "feasible"):
            feas_claims.append(d["recheck"]["meets_constraint"])
    for P in S["presets"].values():
        for d in (P.get("ipopt") or {}).values():
            if d["status"] in ("optimal", "feasible"):
                feas_claims.append(bool(d["recheck"] and d["recheck"]["meets_constraint"]))
    for rows in (S.get("start_sensitivity") or {}).values():
        for d in rows:
            if d["status"] in ("optimal", "feasible"):
                feas_claims.append(d["meets_constraint"])
    for d in (S.get("scaled_bridges") or {}).get("results", {}).values():
        if d["status"] in ("optimal", "feasible"):
            feas_claims.append(d["meets_constraint"])
    S["checks"]["every_feasible_claim_rechecked"] = bool(all(feas_claims))
    S["checks"]["feasible_claims"] = len(feas_claims)
    for name, P in S["presets"].items():
        red = P.get("pi_reduction_percent")
        S["checks"][f"{name}_stage_two_lowers_pi"] = bool(red is not None and red > 0.0)
        S["checks"][f"{name}_default_start_designs"] = bool(
            P["min_norm"]["status"] in ("optimal", "feasible") and P["min_sens"]["status"] in ("optimal", "feasible"))
        rows = (S.get("start_sensitivity") or {}).get(name)
        if rows:
            good = sum(1 for d in rows if d["status"] in ("optimal", "feasible"))
            S["checks"][f"{name}_small_starts_designed"] = good
            S["checks"][f"{name}_small_starts"] = len(rows)
    S["checks"]["chapter8_clear_status"] = bool(all(d["status"] and d["reason"] for d in S["chapter8"].values()))
    S["wall_time_s"] = time.perf_counter() - t_start
    _log("figures and report", quiet)
    S["figures"] = _figures(S, out)
    write_json(out / "results.json", S)
    (out / "report.md").write_text(_report(S))
    return S


# ---------------------------------------------------------------------- figures
def _figures(S, out: Path) -> list:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files = []
    figno = {"example": ("7.1", "7.2"), "experimental": ("7.12", "7.13")}
    for name, rows in S["sweep"].items():
        fig, ax = plt.subplots(1, 2, figsize=(10, 4))
        b = np.array([r["b"] for r in rows])
        gn = np.array([r["gain_norm"] for r in rows], dtype=float)
        pi = np.array([r["pi"] for r in rows], dtype=float)
        ok = np.array([r["feasible"] for r in rows])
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
    for name, P in S["presets"].items():
        fig, ax = plt.subplots(1, 2, figsize=(10, 4))
        for key, mk in (("min_norm", "o"), ("min_sens", "x")):
            ev = np.array(P[key]["eigenvalues"])
            if len(ev):
                for a in ax:
                    a.plot(ev[:, 0], ev[:, 1], mk, label=key.replace("_", " "))
        for a in ax:
            a.axvline(-S["b"], color="k", lw=0.8, ls="--")
            a.set_xlabel("Re λ (1/s)")
            a.set_ylabel("Im λ (rad/s)")
            a.grid(True, alpha=0.3)
        far = [e for key in ("min_norm", "min_sens") for e in P[key]["eigenvalues"] if e[0] < -70]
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
        h2 = [h for h in P["min_sens"].get("history", []) if h.get("stage") == 2 and h.get("accepted")]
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


def _report(S) -> str:
    L = []
    ck = S["checks"]
    ex, xp = S["presets"]["example"], S["presets"]["experimental"]
    L += ["# The thesis design study, reproduced with the reference iterator", "",
          "Generated by `beamnlp thesis --out results/thesis`" + (" --quick" if S["quick"] else "")
          + f" in {S['wall_time_s']:.1f} s (the reference solver is `beamnlp.design.reference`, "
          "see docs/reference_solver.md). Units: Re λ in 1/s, Im λ in rad/s; gain norm Σ|G_i|; "
          "PI = Σ S_ij² with S_ij = (G_i / Re λ_j) ∂Re λ_j/∂G_i over the distinct eigenvalues.", ""]
    L += ["## Summary", ""]

    def summ(name, P):
        th = P["thesis"]
        if "pi_reduction_percent" not in P:
            return (f"- **{name}**: min gain norm {P['min_norm']['status']}, min sensitivity "
                    f"{P['min_sens']['status']} ({P['min_sens']['reason']}).")
        return (f"- **{name}** (b = {S['b']}): minimum gain norm {P['min_norm']['status']}, PI "
                f"{_g(P['min_sens']['stage_one']['pi'])} → minimum sensitivity {P['min_sens']['status']}, PI "
                f"{_g(P['min_sens']['pi'])} (−{P['pi_reduction_percent']:.0f} %), gain norm "
                f"{_g(P['min_sens']['stage_one']['gain_norm'])} → {_g(P['min_sens']['gain_norm'])} "
                f"({P['gain_norm_change_percent']:+.0f} %). Thesis: PI {th['pi_min_norm']:.0f} → "
                f"{th['pi_min_sens']:.0f} (−{th['pi_reduction_percent']:.0f} % by these numbers; the text "
                f"says 72 %), gain norm "
                f"+{th['gain_norm_change_percent']:.0f} % (the OCR'd tables give "
                f"{_g(th['gain_norm_min_norm'])} → {_g(th['gain_norm_min_sens'])}, "
                f"{100 * (th['gain_norm_min_sens'] / th['gain_norm_min_norm'] - 1):+.0f} %).")
    L += [summ("example system", ex), summ("experimental system", xp)]
    c8 = S["chapter8"]
    L += [f"- **Chapter 8, partial output feedback** (7 gains): from the robust gains of Table 8.1 "
          f"the iterator ends **{c8['robust_start']['status']}** ({c8['robust_start']['reason']}); "
          f"from small gains it ends **{c8['small_start']['status']}** ({c8['small_start']['reason']}).",
          f"- Checks: every solution called feasible rechecked by `np.linalg.eigvals(loop.A(G))` "
          f"(max Re λ ≤ −b): **{'yes' if ck['every_feasible_claim_rechecked'] else 'NO'}** "
          f"({ck['feasible_claims']} claims). Stage two lowers the PI: example "
          f"**{'yes' if ck['example_stage_two_lowers_pi'] else 'no'}**, experimental "
          f"**{'yes' if ck['experimental_stage_two_lowers_pi'] else 'no'}**. Goal of the study "
          f"({GOAL}): **{'met' if goal(S)[0] else 'NOT met'}** ({goal(S)[1]}).", ""]
    L += ["### Stage two against the thesis and IPOPT, from the same min-gain-norm point", "",
          f"Constraint set: Re λ ≤ −{S['b']}, estimator window {list(WINDOW)}, lowest pair |Im λ| ≥ "
          f"{MIN_IMAG_LOWEST['example']} (example) / {MIN_IMAG_LOWEST['experimental']} (experimental) rad/s.", "",
          "| plant | reference: PI min norm → min sens. | change | thesis | IPOPT min sens. from the same point (phase 1 first; without) | IPOPT from the default start: min norm / min sens. |",
          "|---|---|---|---|---|---|"]
    for name, P in (("example", ex), ("experimental", xp)):
        th, ip = P["thesis"], P.get("ipopt", {})
        def _fm(fm):
            if not fm:
                return "–"
            if P.get("min_sens", {}).get("stage_one") and fm["status"] in ("optimal", "feasible"):
                return (f"{fm['status']}, PI {_g(fm['pi'])} "
                        f"({100 * (fm['pi'] / P['min_sens']['stage_one']['pi'] - 1):+.0f} %)")
            return fm["status"]
        ipc = (f"{_fm(ip.get('sensitivity_from_min_norm'))}; without phase 1: "
               f"{_fm(ip.get('sensitivity_from_min_norm_no_phase1'))}")
        ipd = " / ".join(f"{ip[k]['status']} (PI {_g(ip[k]['pi'])}, gain norm {_g(ip[k]['gain_norm'])})"
                         if k in ip else "–" for k in ("gain_norm", "sensitivity"))
        if "pi_reduction_percent" in P:
            ref = f"{_g(P['min_sens']['stage_one']['pi'])} → {_g(P['min_sens']['pi'])}"
            ch = f"−{P['pi_reduction_percent']:.0f} %"
        else:
            ref, ch = "–", "–"
        L.append(f"| {name} | {ref} | {ch} | {th['pi_min_norm']:.0f} → {th['pi_min_sens']:.0f} "
                 f"(−{th['pi_reduction_percent']:.0f} %) | {ipc} | {ipd} |")
    L += ["", "The PI scales differ from the thesis's (bridge gains, see below); compare the reductions. "
          "IPOPT's status words are its own (optimal = Solve_Succeeded and the recheck holds).", ""]
    if "local_pi_check" in ex and "pi" in ex["local_pi_check"]:
        lc = ex["local_pi_check"]
        L += [f"A local SLSQP minimisation of the PI from the example's min-gain-norm point, with only the "
              f"Re λ ≤ −{S['b']} constraints (no window, no floor), stops at PI {_g(lc['pi'])} (max Re λ "
              f"{_g(lc['max_real'], 6)}, gain norm {_g(lc['gain_norm'])}, SLSQP: {lc['message']}).", ""]
    ss = S.get("start_sensitivity")
    if ss:
        for name, rows in ss.items():
            okr = [d for d in rows if d["status"] in ("optimal", "feasible") and d["pi_min_norm"]]
            if not okr:
                continue
            lowered = sum(1 for d in okr if d["pi_min_sens"] < d["pi_min_norm"])
            L.append(f"- Start sensitivity, {name}: {len(okr)} of {len(rows)} small starts end optimal or "
                     f"feasible (recheck); the minimum-sensitivity PI is "
                     f"{_g(min(d['pi_min_sens'] for d in okr))}–{_g(max(d['pi_min_sens'] for d in okr))} while the "
                     f"minimum-gain-norm PI is {_g(min(d['pi_min_norm'] for d in okr))}–"
                     f"{_g(max(d['pi_min_norm'] for d in okr))}; stage two lowers the PI from {lowered} of "
                     f"{len(okr)} (section 'How much the answer depends on the start').")
        L.append("")
    L += ["The numbers differ from the thesis's where the thesis is silent: the strain-bridge gains are "
          "unknown (pinned at 0.01 V/µε, SEED-FACTS.md), so every strain gain is on a different scale — and "
          "since the iterator minimises Σ|G_i|, a different scale is a different minimum-norm problem and a "
          "different solution, even though the PI of a given physical controller is scale-invariant; the "
          "starting gains of the thesis's runs are not given (the iterator's answer depends on the start); "
          "the gain tables' OCR is uncertain. The thesis's own gain sets do not give its eigenvalues on our "
          "model; on the example system they do, to within 5 %, once the strain channels are rescaled by "
          "fitted factors (section 'Published gains on our model').", ""]
    for name, P in (("example", ex), ("experimental", xp)):
        th = P["thesis"]
        L += [f"## {name.capitalize()} system at b = {S['b']} (Tables {th['table_gains']}/{th['table_eigs']} analogues)", ""]
        mn, ms = P["min_norm"], P["min_sens"]
        L += [f"Min gain norm: status **{mn['status']}** ({mn['reason']}); {mn['iterations']} corrections, "
              f"{mn['wall_time_s']:.2f} s. Min sensitivity: status **{ms['status']}** ({ms['reason']}); "
              f"{ms['iterations']} corrections, {ms['wall_time_s']:.2f} s."
              + (f" Start: {mn['start_spread']}." if mn.get("start_spread") else ""), ""]
        L += ["| gain | ours: min gain norm | ours: min sensitivity | thesis: min gain norm | thesis: min sens. |",
              "|---|---|---|---|---|"]
        for k in FULL_NAMES:
            L.append(f"| {k} | {_g(mn['gains'].get(k))} | {_g(ms['gains'].get(k))} | "
                     f"{_g(th['min_norm'][k])} | {_g(th['min_sens'][k])} |")
        L.append(f"| **gain norm** | {_g(mn['gain_norm'])} | {_g(ms['gain_norm'])} | "
                 f"{_g(th['gain_norm_min_norm'])} | {_g(th['gain_norm_min_sens'])} |")
        L.append(f"| **PI** | {_g(mn['pi'])} | {_g(ms['pi'])} | {_g(th['pi_min_norm'])} | {_g(th['pi_min_sens'])} |")
        L.append(f"| **max Re λ (recheck)** | {_g(mn['recheck']['max_real'], 6) if mn['recheck'] else '–'} | "
                 f"{_g(ms['recheck']['max_real'], 6) if ms['recheck'] else '–'} | | |")
        L += ["", "Eigenvalues (distinct; a pair as a ± bj):", "",
              "| solution | ours | thesis |", "|---|---|---|",
              f"| min gain norm | {_eigs_str(mn['eigenvalues'])} | {th['eig_min_norm']} |",
              f"| min sensitivity | {_eigs_str(ms['eigenvalues'])} | {th['eig_min_sens']} |", ""]
        if "local_pi_check" in P and "pi" in P["local_pi_check"]:
            lc = P["local_pi_check"]
            L += [f"Cross-check of stage two: local SLSQP minimum of the PI from our min-gain-norm point "
                  f"(Re λ ≤ −{S['b']}, no estimator window): PI {_g(lc['pi'])}, gain norm {_g(lc['gain_norm'])}, "
                  f"max Re λ {_g(lc['max_real'], 6)} ({lc['message']}).", ""]
        for key, tno in (("min_norm", "7.3" if name == "example" else "7.8"),
                         ("min_sens", "7.4" if name == "example" else "7.9")):
            st = P[key].get("sensitivity")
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
            gp = P[key].get("gsys_plus_1_percent")
            if not gp:
                continue
            for r in gp["rows"]:
                L.append(f"| {key.replace('_', ' ')} | {_eigs_str([r['before']])} | {_eigs_str([r['after']])} | "
                         f"{r['re_change_percent']:.3g} | {r['predicted_percent']:.3g} |")
        L += ["", f"Thesis (% change of Re λ, min gain norm -> min sensitivity): {th['gsys_plus1_re_change_percent']}.", ""]
    ss = S.get("start_sensitivity")
    if ss:
        L += ["## How much the answer depends on the start", "",
              "Both stages at b = 2.5 from small starts that differ only in G_th (others 0.1, G_sys 1, "
              "estimator gains 4, 4.5, 5). The thesis notes that the iterator returns the local solution of its "
              "start; these are all 'small' starts.", "",
              "| plant | G_th start | status | min gain norm: PI | gain norm | min sens.: PI | gain norm | PI change |",
              "|---|---|---|---|---|---|---|---|"]
        for name, rows in ss.items():
            for d in rows:
                ch = (f"{100 * (d['pi_min_sens'] / d['pi_min_norm'] - 1):+.0f} %"
                      if d["pi_min_norm"] and d["status"] in ("optimal", "feasible") else "–")
                L.append(f"| {name} | {d['G_th_start']:g} | {d['status']} | {_g(d['pi_min_norm'])} | "
                         f"{_g(d['gain_norm_min_norm'])} | {_g(d['pi_min_sens'])} | {_g(d['gain_norm_min_sens'])} | {ch} |")
        L += [""]
    L += ["## Sweep of b (Figs. 7.1, 7.2, 7.12, 7.13 analogues)", "",
          "Minimum-gain-norm solutions from small gains for each b. 'met' = status optimal/feasible "
          "and the independent recheck max Re λ ≤ −b.", ""]
    for name, rows in S["sweep"].items():
        L += [f"**{name}**", "", "| b | status | gain norm | PI | max Re λ (recheck) | corrections | s |",
              "|---|---|---|---|---|---|---|"]
        for r in rows:
            L.append(f"| {r['b']:.2f} | {r['status']}{'' if r['feasible'] or r['status'] not in ('optimal', 'feasible') else ' (recheck FAILED)'} | "
                     f"{_g(r['gain_norm'])} | {_g(r['pi'])} | {_g(r['recheck_max_real'], 5)} | {r['iterations']} | "
                     f"{r['wall_time_s']:.2f} |")
        bad = [r for r in rows if not r["feasible"]]
        for r in bad:
            L.append(f"\nb = {r['b']:.2f}: {r['reason']}")
        L += ["", f"![sweep {name}](sweep_{name}.png)", ""]
    L += ["The thesis reports gain norm growing convexly and PI exponentially with b; compare the shapes, "
          "not the scales (different bridge gains).", ""]
    for name in ("example", "experimental"):
        L += [f"![eigenvalues {name}](eigenvalues_{name}.png)", ""]
        if f"stage_two_{name}.png" in S.get("figures", []):
            L += [f"![stage two {name}](stage_two_{name}.png)", ""]
    L += ["## Published gains on our model", "",
          "The thesis's gain sets evaluated with our closed loop (pinned instrumentation). They do **not** "
          "reproduce the published eigenvalues: the strain gains multiply bridge outputs whose gains the "
          "thesis does not give (we pin 0.01 V/µε), so a strain gain of the thesis acts on a differently "
          "scaled signal here; the OCR of the tables is also uncertain (e.g. the repeated row names of "
          "Table 7.6). Only the angle loop (G_sys·G_th, G_thdot, the estimators) is on the thesis's scale.", "",
          "| gain set | structure | max Re λ | meets Re λ ≤ −2.5 | PI | gain norm | eigenvalues |",
          "|---|---|---|---|---|---|---|"]
    labels = {"example_min_norm": ("Table 7.1 min gain norm (example)", "full"),
              "example_min_sens": ("Table 7.1 min sensitivity (example)", "full"),
              "experimental_min_norm": ("Table 7.6 min gain norm (experimental)", "full"),
              "experimental_min_sens": ("Table 7.6 min sensitivity (experimental)", "full"),
              "table_8_1_full": ("Table 8.1 robust (experimental)", "full"),
              "table_8_1_partial": ("Table 8.1 restricted to 7 gains", "partial"),
              "table_8_2_partial": ("Table 8.2 min gain norm partial", "partial")}
    for key, (lab, st) in labels.items():
        d = S["published"][key]
        L.append(f"| {lab} | {st} | {_g(d['max_real'], 4)} | {'yes' if d['meets_constraint'] else 'no'} | "
                 f"{_g(d['pi'])} | {_g(d['gain_norm'])} | {_eigs_str(d['eigenvalues'])} |")
    L += ["", "Thesis eigenvalues for comparison: Table 7.2 (example, min gain norm) "
          f"{THESIS['example']['eig_min_norm']}; Table 7.7 (experimental, min gain norm) "
          f"{THESIS['experimental']['eig_min_norm']}.", ""]
    bf = S["bridge_fit"]
    L += ["### Where they differ, and why: the strain-channel scale", "",
          "If the thesis's gauge k delivered β_k times our pinned signal, its strain gains equal ours / β_k "
          "(G_STk and G_STkdot; the estimator and angle gains are unaffected). Fitting β to the published "
          "eigenvalue tables (both gain sets of a table at once, least squares on the relative eigenvalue "
          "error):", "",
          "| plant | β_ST1 | β_ST2 | β_ST3 | rms rel. error | set | max rel. error | PI of the published gains (ours, rescaled) | thesis PI | eigenvalues |",
          "|---|---|---|---|---|---|---|---|---|---|"]
    for name in ("example", "experimental"):
        d = bf[name]
        b = d["beta"]
        for key in ("min_norm", "min_sens"):
            st = d["sets"][key]
            L.append(f"| {name} | {b[0]:.4g} | {b[1]:.4g} | {b[2]:.4g} | {d['rms_relative_error']:.3g} | "
                     f"{key.replace('_', ' ')} | {st['max_relative_error']:.3g} | {_g(st['pi'])} | "
                     f"{_g(THESIS[name]['pi_' + key])} | {_eigs_str(st['eigenvalues'])} |")
    e = bf["example"]
    L += ["", f"On the **example system** the published gains reproduce Table 7.2 to within "
          f"{100 * max(s['max_relative_error'] for s in e['sets'].values()):.1f} % (relative) once the strain "
          f"channels are scaled by β ≈ ({', '.join(f'{x:.3g}' for x in e['beta'])}): the thesis's strain signals "
          f"were about 1/11–1/16 of ours **with the opposite sign** (a bridge gain near −0.0006 … −0.0009 "
          f"V/µε, or the opposite strain sign convention). The PI of the published gains on the rescaled model "
          f"is then {_g(e['sets']['min_norm']['pi'])} against the stated 280 and "
          f"{_g(e['sets']['min_sens']['pi'])} against 110 (the PI itself is invariant to the rescaling; what "
          f"changes is which physical controller the printed gains are). On the **experimental system** no β fits well "
          f"(rms {bf['experimental']['rms_relative_error']:.2g}), and the example's β does not fit either: "
          f"since the two systems share their instruments, Tables 7.6/7.7 are inconsistent with our "
          f"experimental preset beyond the bridge gains. Suspects: the table's OCR (two rows are both labelled "
          f"G_esth, and G_est_ST3 = 4.075 repeats G_sys = 4.075 of the same column), and the model the thesis used "
          f"for Ch. 7 (with the damping of App. B removed, the example's β fits Table 7.7 with rms "
          f"{bf['experimental_with_example_beta']['damping_none_rms']:.2g} instead of "
          f"{bf['experimental_with_example_beta']['damping_thesis_rms']:.2g} -- a hint, not a proof).", ""]
    sb = S.get("scaled_bridges")
    if sb:
        L += ["### The b = 2.5 designs again, with the example's fitted strain scale", "",
              "Same iterator and defaults, plants with bridge gains 0.01 × β V/µε. Gain norms depend on the "
              "gains' scale, so this is the comparison with the thesis's gain norms:", "",
              "| plant | status | min gain norm: PI | min sens.: PI | PI change | gain norm | thesis |",
              "|---|---|---|---|---|---|---|"]
        for name, d in sb["results"].items():
            s1 = d["stage_one"]
            th = S["presets"][name]["thesis"]
            if s1.get("pi") and d["status"] in ("optimal", "feasible"):
                ch = f"{100 * (d['pi'] / s1['pi'] - 1):+.0f} %"
                gn = f"{_g(s1['gain_norm'])} → {_g(d['gain_norm'])} ({100 * (d['gain_norm'] / s1['gain_norm'] - 1):+.0f} %)"
            else:
                ch, gn = "–", _g(d["gain_norm"])
            L.append(f"| {name} | {d['status']} ({d['reason']}) | {_g(s1.get('pi'))} | {_g(d['pi'])} | {ch} | {gn} | "
                     f"PI {th['pi_min_norm']:.0f} → {th['pi_min_sens']:.0f}, gain norm {_g(th['gain_norm_min_norm'])} → "
                     f"{_g(th['gain_norm_min_sens'])} |")
        L += [""]
    L += ["## Chapter 8: partial output feedback (no strain-rate estimators)", "",
          "7 gains (G_sys, G_th, G_ST1, G_ST2, G_ST3, G_thdot, G_est_th), 9 states: 5 distinct "
          "eigenvalues + the imaginary-part constraint = 6 constraints, one gain more than constraints. "
          "The thesis: from the robust gains the iteration 'went unstable'; from small gains a min-gain-norm "
          "solution exists (Table 8.2) but the PI row cannot be added.", ""]
    for key, lab in (("robust_start", "from Table 8.1 restricted to 7 gains"), ("small_start", "from small gains")):
        d = c8[key]
        L += [f"**{lab}**: status **{d['status']}**: {d['reason']}. Last iterate: max Re λ "
              f"{_g(d['max_real'], 5)}, PI {_g(d['pi'])}, gain norm {_g(d['gain_norm'])}, "
              f"{d['iterations']} corrections.", ""]
        L += ["| gain | last iterate | Table 8.2 (min gain norm, partial) | start |", "|---|---|---|---|"]
        for k in PARTIAL_NAMES:
            st = (d.get("start") or {}).get(k)
            L.append(f"| {k} | {_g(d['gains'].get(k))} | {_g(THESIS['table_8_2'][k])} | {_g(st) if st is not None else 'small'} |")
        L += [""]
    L += ["## Reproduce", "", "```", "beamnlp thesis --out results/thesis      # full study (sweep of 14 b values)",
          "beamnlp thesis --out /tmp/t --quick     # reduced sweep", "beamnlp design configs/thesis/experimental_sensitivity.yaml --solver reference",
          "```", ""]
    return "\n".join(L)
