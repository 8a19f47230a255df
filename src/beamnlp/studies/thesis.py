"""The thesis's design study (seed Ch. 7 and Ch. 8) with the reference iterator: the computations.

``run()`` returns a ``ThesisResult``; ``beamnlp.reports.thesis.write`` renders it into report.md,
results.json (every number of the report) and the figures. Units: eigenvalues in 1/s (real part)
and rad/s (imaginary part); the constraint b > 0 means Re(lambda) <= -b; PI is the normalised
sensitivity.

Contents: both presets at b = 2.5 with full output feedback, minimum-gain-norm and
minimum-sensitivity solutions next to the thesis's (Tables 7.1/7.2, 7.6/7.7), sensitivity
matrices (7.3/7.4, 7.8/7.9), the +-1 % G_sys perturbation tables (7.5, 7.10) by re-solving
the eigenproblem, the sweep of b (Figs. 7.1, 7.2, 7.12, 7.13), the thesis's published gain sets
evaluated on our model, and the Chapter 8 partial-output-feedback cases.
"""
from __future__ import annotations

import logging
import time

import numpy as np

from ..blas import single_thread_blas
from ..design.problem import DesignProblem, evaluate
from ..design.solvers import solve
from ..loop.closedloop import ClosedLoop, Structure
from ..plant.model import preset
from ..spectral.eigen import analyse
from . import ExecutorSettings
from .thesis_published import FULL_NAMES, PARTIAL_NAMES, TEXT_PI_REDUCTION_PERCENT, THESIS  # noqa: F401
from .thesis_types import (BridgeFit, BridgeFitStudy, BridgeSet, Checks, DesignRecord, IpoptRun,
                           LocalPiCheck, PresetChecks, PresetStudy, PublishedEval, ScaledBridges,
                           ScaledRun, StartRow, SweepRow, ThesisResult, stage_one)

log = logging.getLogger(__name__)

B_MAIN = 2.5
SWEEP_FULL = tuple(np.round(np.arange(0.25, 3.5001, 0.25), 2))
SWEEP_QUICK = (0.5, 1.5, 2.5)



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




def _ipopt_specs(min_norm_gains: dict | None, quick: bool = False) -> list:
    """(key, start, solver options) of the IPOPT runs of ``ipopt_runs``, in its order."""
    runs = [] if quick else [("gain_norm", None, {}), ("sensitivity", None, {})]
    if min_norm_gains:
        # IPOPT's own procedure (phase 1 first moves the point 0.2 1/s inside), and from the
        # point itself
        runs.append(("sensitivity_from_min_norm", dict(min_norm_gains), {}))
        if not quick:
            runs.append(("sensitivity_from_min_norm_no_phase1", dict(min_norm_gains), {"phase1": False}))
    return runs


def ipopt_run(name: str, key: str, start: dict | None, opts: dict) -> IpoptRun:
    """One IPOPT run of ``ipopt_runs``."""
    obj = "gain_norm" if key == "gain_norm" else "sensitivity"
    p = make_problem(name, B_MAIN, obj, start=start, solver="ipopt")
    r = solve(p, **opts)
    return IpoptRun(r.status, r.message, r.pi, r.gain_norm, r.max_real, r.wall_time_s, r.gains,
                    recheck(p, r.gains) if r.gains and None not in r.gains.values() else None)


def ipopt_runs(name: str, min_norm_gains: dict | None, quick: bool = False) -> dict:
    """IPOPT on the same problems: both objectives from the default start, and min sensitivity
    from the reference's min-gain-norm point (the same start as the reference's stage two).
    ``quick``: only the latter, with phase 1."""
    return {key: ipopt_run(name, key, start, opts) for key, start, opts in _ipopt_specs(min_norm_gains, quick)}


def _gvec(problem, gains: dict) -> np.ndarray:
    return np.array([gains[k] for k in problem.names], dtype=float)


def eig_list(ev) -> list:
    ev = np.asarray(ev)
    ev = ev[np.lexsort((ev.imag, ev.real))]
    return [[float(e.real), float(e.imag)] for e in ev]




def recheck(problem, gains: dict, tol: float = 1e-6) -> dict:
    """Independent recheck: eigenvalues and eigenvectors of loop.A(G) by numpy, nothing from the
    solver. ``meets_constraint``: max Re lambda <= max_real + tol; with an estimator window, at least one
    eigenvalue per estimator has more than half of its participation |left_k right_k| in the
    estimator states and its real part in the window (docs/formats.md section 2); with min_imag_lowest,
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




def evaluate_published(plant_name: str, gains: dict, structure: str, b: float = B_MAIN) -> "PublishedEval":
    """The thesis's gains on our model: eigenvalues, max Re, PI, gain norm."""
    p = make_problem(plant_name, b, "sensitivity", structure)
    G = p.loop.gains_vector(gains)
    ok, mr, ev, pi, det = evaluate(p, G)
    return PublishedEval(gains, mr, bool(mr <= -b), pi, float(np.sum(np.abs(G))), eig_list(ev))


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


def bridge_scale_fit(plant_name: str) -> "BridgeFit":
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
    out = BridgeFit(best.x.tolist(), float(np.sqrt(np.mean(best.fun ** 2))), {})
    for key in ("min_norm", "min_sens"):
        G = loop.gains_vector(scale_strain_gains(THESIS[plant_name][key], best.x))
        ev = np.linalg.eigvals(loop.A(G))
        d, tgt, got = _eig_mismatch(ev, THESIS["eig_tables"][plant_name][key])
        pi = analyse(loop, G, second=False)[2].pi
        out.sets[key] = BridgeSet(eig_list(ev), float(pi), float(np.max(np.abs(d))), float(np.max(ev.real)))
    return out




def scaled_run(name: str, beta) -> "ScaledRun":
    """The b = 2.5 design of preset ``name`` again, its strain bridges scaled by ``beta``."""
    from dataclasses import replace

    base = preset(name)
    inst = replace(base.instruments,
                   bridge_gain=tuple(float(g * b) for g, b in zip(base.instruments.bridge_gain, beta)))
    loop = ClosedLoop(preset(name, instruments=inst), Structure.named("full"))
    p = DesignProblem(loops=[loop], max_real=-B_MAIN, estimator_window=WINDOW,
                      min_imag_lowest=MIN_IMAG_LOWEST[name], objective="sensitivity", solver="reference",
                      source=f"{name}/scaled bridges")
    r = solve(p)
    rc = recheck(p, r.gains)
    s1 = stage_one(r)
    s1d = s1.to_json() if s1 is not None else {}
    log.info("scaled bridges, %s: %s, PI %s -> %s", name, r.status, s1d.get("pi"), r.pi)
    return ScaledRun(r.status, r.message, r.gains, r.pi, r.gain_norm, rc["max_real"], rc["meets_constraint"],
                     {"status": s1d.get("status"), "pi": s1d.get("pi"),
                      "gain_norm": s1d.get("gain_norm"), "gains": s1d.get("gains")},
                     r.eigenvalues, r.wall_time_s)


def scaled_plant_study(beta) -> dict:
    """The b = 2.5 designs again, on plants whose strain bridges are scaled by ``beta``."""
    return {name: scaled_run(name, beta) for name in ("example", "experimental")}


START_GTH = (0.05, 0.1, 0.2, 0.3, 0.5)
#: the other gains of the small starts (the default start after its spread)
START_OTHERS = 0.1
START_FIXED = {"G_sys": 1.0, "G_est_th": 4.0, "G_est_ST2": 4.5, "G_est_ST3": 5.0}


def start_row(name: str, gth: float) -> "StartRow":
    """Both stages at b = 2.5 from the small start with this G_th (``start_sensitivity``)."""
    start = {k: START_OTHERS for k in FULL_NAMES}
    start.update({"G_sys": START_FIXED["G_sys"], "G_th": float(gth),
                  **{k: v for k, v in START_FIXED.items() if k != "G_sys"}})
    p = make_problem(name, B_MAIN, "sensitivity", start=start)
    r = solve(p)
    s1 = stage_one(r)
    rc = recheck(p, r.gains)
    return StartRow(float(gth), r.status, r.message, s1 and s1.status, s1 and s1.pi,
                    s1 and s1.gain_norm, r.pi, r.gain_norm, rc["meets_constraint"])


def start_sensitivity(gth_values=START_GTH) -> dict:
    """Both stages at b = 2.5 from small starts differing in G_th only (others 0.1, G_sys 1,
    estimators 4, 4.5, 5 -- the default start after its spread)."""
    return {name: [start_row(name, gth) for gth in gth_values] for name in ("example", "experimental")}


def local_pi_check(problem, gains: dict, maxiter: int = 1000) -> "LocalPiCheck":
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

    # one BLAS thread, wherever this runs: the 1000 SLSQP iterations amplify the rounding of the
    # eigen-derivatives, which depends on OpenBLAS's thread count (PI 7788 with 2 threads, 1.7e7
    # with one, on the example preset), and the executor's workers run single-threaded
    with single_thread_blas():
        res = minimize(f, G0, jac=g, method="SLSQP", constraints=[{"type": "ineq", "fun": cons}],
                       options={"maxiter": maxiter})
    ev = np.linalg.eigvals(loop.A(res.x))
    return LocalPiCheck(float(res.fun), float(np.max(ev.real)), bool(res.success), str(res.message),
                        float(np.sum(np.abs(res.x))),
                        f"estimator window not imposed here ({n_est} estimators, solver window {lo}..{hi})")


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




# ---------------------------------------------------------------------- the study
def design_record(problem, res, *, tables: bool = False) -> DesignRecord:
    """A design with its recheck (and, with ``tables``, for a success, its sensitivity matrix
    and the +1 % G_sys perturbation)."""
    rc = recheck(problem, res.gains) if res.gains and None not in res.gains.values() else None
    rec = DesignRecord(res, rc)
    if tables and res.success:
        rec.sensitivity = sensitivity_table(problem, res.gains)
        rec.gsys_plus_1_percent = gsys_perturbation(problem, res.gains)
    return rec


def _thesis_numbers(name: str) -> dict:
    th = dict(THESIS[name])
    th["gain_norm_min_norm"] = float(sum(abs(v) for v in th["min_norm"].values()))
    th["gain_norm_min_sens"] = float(sum(abs(v) for v in th["min_sens"].values()))
    th["pi_reduction_percent"] = 100.0 * (1 - th["pi_min_sens"] / th["pi_min_norm"])
    return th


def preset_study(name: str, quick: bool, r_gn=None, ipopt: bool = True) -> PresetStudy:
    """Both objectives at B_MAIN, the stage-two figures, the SLSQP cross-check and IPOPT.
    ``r_gn``: the minimum-gain-norm solve if already made; ``ipopt=False`` leaves the IPOPT
    runs (``ipopt_run``) to the caller."""
    log.info("%s: minimum gain norm and minimum sensitivity at b = %s", name, B_MAIN)
    p_gn = make_problem(name, B_MAIN, "gain_norm")
    if r_gn is None:
        r_gn = solve(p_gn)
    p_s = make_problem(name, B_MAIN, "sensitivity")
    r_s = solve(p_s)
    P = PresetStudy(name, design_record(p_gn, r_gn, tables=True), design_record(p_s, r_s, tables=True),
                    {}, _thesis_numbers(name))
    if r_gn.success and r_s.success:
        s1 = stage_one(r_s)
        P.pi_reduction_percent = float(100.0 * (1.0 - r_s.pi / s1.pi))
        P.gain_norm_change_percent = float(100.0 * (r_s.gain_norm / s1.gain_norm - 1.0))
        P.stage_one_equals_min_norm_run = bool(np.allclose(_gvec(p_gn, r_gn.gains), _gvec(p_s, s1.gains)))
        if not quick:
            log.info("%s: SLSQP cross-check of the local PI minimum", name)
            try:
                P.local_pi_check = local_pi_check(p_gn, r_gn.gains)
            except (ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:   # diagnostic only
                P.local_pi_check_error = str(exc)
    if ipopt:
        log.info("%s: IPOPT on the same problems", name)
        P.ipopt = ipopt_runs(name, r_gn.gains if r_gn.success else None, quick=quick)
    return P


def sweep_b(name: str, values, executor=None) -> list:
    """The sweep of b (Figs. 7.1/7.2 and 7.12/7.13): minimum gain norm for each b, from small
    gains and by continuation from the neighbouring b's solutions (``design.sweep.sweep``), so
    the reported min gain norm never gets worse as b loosens; each point rechecked at its b."""
    from ..design.sweep import sweep

    ex = ExecutorSettings.of(executor)
    res = sweep(make_problem(name, values[0], "gain_norm"), "max_real", [-float(b) for b in values],
                solver="reference", executor=(ex.workers, ex.scheduler))
    rows = []
    for b, pt in zip(values, res.points):
        r = pt.result
        p = make_problem(name, b, "gain_norm")
        rc = recheck(p, r.gains) if None not in r.gains.values() else None
        rows.append(SweepRow(float(b), r.status, r.message, r.gain_norm, r.pi, r.max_real, r.iterations,
                             r.wall_time_s, rc["max_real"] if rc else None,
                             bool(r.success and rc and rc["meets_constraint"]), pt.started_from))
        log.info("%s: sweep b = %.2f: %s, gain norm %.4g, PI %.4g (%s)", name, b, r.status, r.gain_norm, r.pi,
                 pt.started_from)
    return rows


def published_evaluations(names=("example", "experimental")) -> dict:
    """The thesis's gain sets on our model (Tables 7.1, 7.6, 8.1, 8.2)."""
    out = {}
    for name in names:
        out[f"{name}_min_norm"] = evaluate_published(name, THESIS[name]["min_norm"], "full")
        out[f"{name}_min_sens"] = evaluate_published(name, THESIS[name]["min_sens"], "full")
    out["table_8_1_full"] = evaluate_published("experimental", THESIS["table_8_1"], "full")
    out["table_8_1_partial"] = evaluate_published(
        "experimental", {k: v for k, v in THESIS["table_8_1"].items() if k in PARTIAL_NAMES}, "partial")
    out["table_8_2_partial"] = evaluate_published("experimental", THESIS["table_8_2"], "partial")
    return out


def bridge_fit_study() -> BridgeFitStudy:
    """Where the published gains differ, and why: strain-channel scale factors."""
    log.info("fitting strain-channel scale factors to the published eigenvalue tables")
    fits = {name: bridge_scale_fit(name) for name in ("example", "experimental")}
    bex = fits["example"].beta
    return BridgeFitStudy(fits, table_rms("experimental", bex), table_rms("experimental", bex, damping="none"))


CH8_KEYS = ("robust_start", "small_start")


def chapter8_case(key: str) -> DesignRecord:
    """One case of ``chapter8``: from the robust gains (``robust_start``) or small gains."""
    start = {k: v for k, v in THESIS["table_8_1"].items() if k in PARTIAL_NAMES} if key == "robust_start" else None
    # the whole set, as configs/thesis/chapter8_*: the single estimator pole keeps its share
    # > 1/2 by the reference's share rows (without them stage one stalled at share 0.50)
    p = make_problem("experimental", B_MAIN, "sensitivity", "partial", start=start)
    rec = design_record(p, solve(p))
    rec.start, rec.has_start = start, True
    return rec


def chapter8() -> dict:
    """Partial output feedback from the robust gains (Table 8.1 restricted) and from small gains."""
    log.info("chapter 8: partial output feedback from the robust gains and from small gains")
    return {key: chapter8_case(key) for key in CH8_KEYS}


def _feasible_claims(presets, sweep, ch8, starts, scaled) -> list:
    """Every solution the study calls optimal/feasible, as whether its recheck holds."""
    claims = []
    for name, P in presets.items():
        claims += [d.recheck["meets_constraint"] for d in (P.min_norm, P.min_sens) if d.designed]
        claims += [bool(r.feasible) for r in sweep[name] if r.status in ("optimal", "feasible")]
    claims += [d.recheck["meets_constraint"] for d in ch8.values() if d.designed]
    for P in presets.values():
        claims += [bool(d.recheck and d.recheck["meets_constraint"]) for d in P.ipopt.values()
                   if d.status in ("optimal", "feasible")]
    for rows in (starts or {}).values():
        claims += [r.meets_constraint for r in rows if r.designed]
    claims += [d.meets_constraint for d in (scaled.results.values() if scaled else ()) if d.designed]
    return claims


def checks(presets, sweep, ch8, starts, scaled) -> Checks:
    claims = _feasible_claims(presets, sweep, ch8, starts, scaled)
    per = {}
    for name, P in presets.items():
        red = P.pi_reduction_percent
        rows = (starts or {}).get(name)
        per[name] = PresetChecks(bool(red is not None and red > 0.0), P.both_designed,
                                 sum(1 for r in rows if r.designed) if rows else None,
                                 len(rows) if rows else None)
    return Checks(bool(all(claims)), len(claims), per,
                  bool(all(d.status and d.reason for d in ch8.values())))


def _task(task):
    """One independent piece of the study, as an executor task: (kind, args) -> its result."""
    kind, args = task
    return {"preset": preset_study, "ipopt": ipopt_run, "sweep": sweep_b, "start": start_row,
            "scaled": scaled_run, "ch8": chapter8_case}[kind](*args)


def run(config_path=None, *, quick: bool = False, executor=None, progress=True) -> ThesisResult:
    """The whole study (``config_path``: none; the study's problems are the thesis's own).

    Its independent pieces (the preset studies, each IPOPT run, the sweeps, the small starts,
    the scaled-bridge designs, the Chapter 8 cases) run as one batch of the executor
    (``beamnlp.executor.run_batch``, longest first); each is the same call as in the serial
    study, so the results do not depend on where they ran. The minimum-gain-norm solves that
    start IPOPT and the bridge-scale fit that the scaled designs need come first, here.
    """
    from ..executor import TaskError, run_batch

    t_start = time.perf_counter()
    ex = ExecutorSettings.of(executor)
    names = ("example", "experimental")
    r_gn = {name: solve(make_problem(name, B_MAIN, "gain_norm")) for name in names}
    bf = bridge_fit_study()
    tasks, keys = [], []

    def add(key, kind, *args):
        keys.append(key)
        tasks.append((kind, args))

    for name in names:
        gn = r_gn[name].gains if r_gn[name].success else None
        for key, start, opts in _ipopt_specs(gn, quick):
            add(f"{name}/ipopt/{key}", "ipopt", name, key, start, opts)
    for name in names:
        add(f"{name}/sweep", "sweep", name, SWEEP_QUICK if quick else SWEEP_FULL, ExecutorSettings(1))
        add(f"{name}/preset", "preset", name, quick, r_gn[name], False)
    if not quick:
        for name in names:
            add(f"{name}/scaled", "scaled", name, bf.fits["example"].beta)
            for gth in START_GTH:
                add(f"{name}/start G_th={gth}", "start", name, gth)
    for key in CH8_KEYS:
        add(f"chapter8/{key}", "ch8", key)
    rows = run_batch(_task, tasks, workers=ex.workers, scheduler=ex.scheduler, desc="thesis", keys=keys,
                     progress=progress)
    for r in rows:
        if isinstance(r, TaskError):
            if r.exception is not None:
                raise r.exception
            raise RuntimeError(str(r))
    got = dict(zip(keys, rows))
    presets, sweep = {}, {}
    for name in names:
        P = got[f"{name}/preset"]
        P.ipopt = {k: got[f"{name}/ipopt/{k}"] for k, _, _ in
                   _ipopt_specs(r_gn[name].gains if r_gn[name].success else None, quick)}
        presets[name] = P
        sweep[name] = got[f"{name}/sweep"]
    published = published_evaluations()
    starts = scaled = None
    if not quick:
        starts = {name: [got[f"{name}/start G_th={gth}"] for gth in START_GTH] for name in names}
        scaled = ScaledBridges(bf.fits["example"].beta, {name: got[f"{name}/scaled"] for name in names})
    ch8 = {key: got[f"chapter8/{key}"] for key in CH8_KEYS}
    return ThesisResult(B_MAIN, bool(quick), presets, sweep, published, ch8,
                        checks(presets, sweep, ch8, starts, scaled), bf, starts, scaled,
                        time.perf_counter() - t_start)
