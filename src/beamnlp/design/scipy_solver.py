"""Gain design with scipy.optimize (SLSQP), on the same functions and exact gradients as IPOPT.

The baseline of the solver comparison: the problem, the decision variables (free gains,
G_sys fixed as in ``nlp``), the gain bounds, the tracked eigenvalue rows, the log-PI objective,
the estimator window, the stiffness and noise constraints are those of ``nlp`` (built from
``nlp_model.NLPModel``); only the optimiser differs. Phase 1 minimises the same eigenvalue
penalty with L-BFGS-B, phase 2 runs SLSQP (a quasi-Newton SQP: it uses first derivatives only).

Status (one meaning for every solver, docs/nlp.md): SLSQP's success test is a small change of
the objective, not a KKT test, so ``optimal`` needs SLSQP's success, the recheck and the
independent KKT test of ``kkt.kkt_check`` (``make_result``); without the certificate a
feasible point is ``feasible`` (SLSQP's "optimal" at PI 1.6e7 from a random start was a point
on a flat region far from stationarity). ``infeasible`` only when no start gave a feasible
point and the best max Re(lambda) from >= 10 starts (``nlp.infeasibility_evidence``) stays
above max_real; ``failed`` for a crash of every start; else ``not_converged``.
"""
from __future__ import annotations

import time

import numpy as np
from scipy.optimize import minimize

from .nlp import (DEFAULT_GAIN_BOUND, FEAS_TOL, PHASE1_MARGIN, _bounds, _feasible, _max_real,
                  _undegenerate, free_gains, random_starts)
from .nlp_model import NLPModel
from .nlp_noise import NOISE_BANDWIDTH_RAD_S
from .nlp_noise import limits as noise_limits
from .problem import DesignProblem, make_result

INFEASIBLE_MESSAGES = ("Inequality constraints incompatible", "Positive directional derivative",
                       "Singular matrix C in LSQ subproblem")


def _constraints(problem, m):
    """SLSQP inequality constraints c(x) >= 0 with Jacobians (on the gains part of z)."""
    nx = m.nx
    cons = []

    def pad(J, nz):
        out = np.zeros((J.shape[0], nz))
        out[:, :nx] = J
        return out

    def add(fun, jac):
        cons.append({"type": "ineq", "fun": fun, "jac": jac})

    return cons, add, pad


class _Stiffness:
    """The position-loop stiffness B1 G_sys G_th G_pot on the decision vector z, and its
    gradient; ``None`` from ``of`` when the structure has no position gain on Thm."""

    def __init__(self, m, nx: int, nz: int, j: int, kfac: float):
        self.m, self.nx, self.nz, self.j, self.kfac = m, nx, nz, j, kfac

    @classmethod
    def of(cls, problem, m, nz: int):
        lp = problem.loop
        if "Thm" not in lp.structure.position:
            return None
        j = int(lp.i_pos[lp.structure.position.index("Thm")])
        return cls(m, m.nx, nz, j, float(lp.plant.B[0] * lp.plant.T[0, 0]))

    def value(self, z):
        return self.kfac * self.m.embed(z[:self.nx])[0] * self.m.embed(z[:self.nx])[self.j]

    def grad(self, z):
        G = self.m.embed(z[:self.nx])
        g = np.zeros(len(G))
        g[0], g[self.j] = self.kfac * G[self.j], self.kfac * G[0]
        out = np.zeros(self.nz)
        out[:self.nx] = g[self.m.free]
        return out


def _constraint_list(problem, m, nz: int, stiff, gain_norm: bool) -> list:
    """SLSQP's inequality constraints c(z) >= 0 with their Jacobians, in this order: the
    eigenvalue rows, the estimator window (low, high), the stiffness and noise bounds, and for
    the gain norm the rows -x + t >= 0, x + t >= 0 of |x| <= t."""
    nx = m.nx
    cons, add, pad = _constraints(problem, m)
    mr = problem.max_real
    add(lambda z: mr - m.eig_rows(z[:nx])[0], lambda z: -pad(m.eig_jac(z[:nx]), nz))
    if problem.estimator_window is not None:
        lo_w, hi_w = problem.estimator_window
        add(lambda z: m.window_rows(z[:nx])[0] - lo_w, lambda z: pad(m.window_rows(z[:nx])[1], nz))
        add(lambda z: hi_w - m.window_rows(z[:nx])[0], lambda z: -pad(m.window_rows(z[:nx])[1], nz))
    if problem.min_stiffness is not None and stiff is not None:
        add(lambda z: np.array([stiff.value(z) - problem.min_stiffness]),
            lambda z: stiff.grad(z).reshape(1, -1))
    for _, _, bound, channels in noise_limits(problem):       # the same table as the NLP's rows
        add(lambda z, b=bound, c=channels: b - m.noise_gains(z[:nx], c, 1)[0],
            lambda z, c=channels: -pad(m.noise_gains(z[:nx], c, 1)[1], nz))
    if gain_norm:
        E = np.hstack([-np.eye(nx), np.eye(nx)])
        F = np.hstack([np.eye(nx), np.eye(nx)])
        add(lambda z: E @ z, lambda z: E)
        add(lambda z: F @ z, lambda z: F)
    return cons


def _objective(objective: str, m, stiff, lo, hi):
    """((f, grad f) on z, SLSQP's bounds on z): the gain norm as sum t over the slacks t >= 0,
    log PI, or minus the stiffness. ValueError for another objective, or for the stiffness
    without a position gain on Thm."""
    nx = m.nx
    if objective == "gain_norm":
        fun = (lambda z: float(np.sum(z[nx:])), lambda z: np.concatenate([np.zeros(nx), np.ones(nx)]))
        return fun, list(zip(lo, hi)) + [(0.0, None)] * nx
    if objective == "sensitivity":
        return (lambda z: float(np.log(m.pi(z)[0])), lambda z: m.pi(z)[1] / m.pi(z)[0]), list(zip(lo, hi))
    if objective == "stiffness":
        if stiff is None:             # as nlp's builder: a failed solve, not a crash
            raise ValueError("objective stiffness needs a position gain on Thm")
        return (lambda z: -stiff.value(z), lambda z: -stiff.grad(z)), list(zip(lo, hi))
    raise ValueError(objective)


def _violation(cons, z) -> float:
    """The largest violation of the constraints c(z) >= 0 (0 when all hold)."""
    viol = 0.0
    for c in cons:
        v = np.atleast_1d(c["fun"](z))
        viol = max(viol, float(np.max(np.maximum(-v, 0.0))) if len(v) else 0.0)
    return viol


def _run(problem, m, objective, G_start, lo, hi, maxiter, ftol):
    """One SLSQP run from G_start: a dict with G, x, f, ok, message, iterations, time,
    violation, nfev; the best feasible iterate when the end point is not feasible or worse."""
    nx = m.nx
    gn = objective == "gain_norm"
    nz = 2 * nx if gn else nx
    x0 = np.clip(_undegenerate(m, G_start[m.free]), lo, hi)
    z0 = np.concatenate([x0, np.abs(x0) + 1e-3]) if gn else x0
    stiff = _Stiffness.of(problem, m, nz)
    cons = _constraint_list(problem, m, nz, stiff, gn)
    fun, bounds = _objective(objective, m, stiff, lo, hi)
    cands = []

    def record(zk):
        # the same safeguard as nlp: remember feasible iterates, fully checked at the end
        zk = np.array(zk, dtype=float)
        if _violation(cons, zk) <= FEAS_TOL:
            f = float(fun[0](zk))
            if np.isfinite(f):
                cands.append((f, m.embed(zk[:nx])))

    m.reset_tracking()
    ev0 = m.evals
    t0 = time.perf_counter()
    res = minimize(fun[0], z0, jac=fun[1], method="SLSQP", bounds=bounds, constraints=cons,
                   options={"maxiter": maxiter, "ftol": ftol}, callback=record)
    wall = time.perf_counter() - t0
    x = res.x[:nx]
    out = {"G": m.embed(x), "x": x, "f": float(res.fun), "ok": bool(res.success),
           "message": str(res.message), "iterations": int(res.nit), "time": wall,
           "violation": _violation(cons, res.x), "nfev": m.evals - ev0}
    return _best_feasible(problem, m, out, cands)


def _best_feasible(problem, m, out: dict, cands) -> dict:
    """``out`` with the best feasible recorded iterate in its place when SLSQP ended outside
    the feasible set or worse than it (never claiming success for it)."""
    for f, G in sorted(cands, key=lambda c: c[0]):
        if out["violation"] <= FEAS_TOL and f >= out["f"] - 1e-6 * max(1.0, abs(out["f"])):
            break
        if _feasible(problem, G, m):
            out.update({"G": G, "f": f, "ok": False, "violation": 0.0,
                        "message": out["message"] + " (best feasible iterate returned)"})
            break
    return out


def _phase1(problem, m, G_start, lo, hi, maxiter):
    beta = problem.max_real - PHASE1_MARGIN
    x0 = np.clip(_undegenerate(m, G_start[m.free]), lo, hi)

    def f(x):
        m.reset_tracking()
        v, g, _ = m.penalty(x, beta)
        return v, g
    ev0 = m.evals
    res = minimize(f, x0, jac=True, method="L-BFGS-B", bounds=list(zip(lo, hi)),
                   options={"maxiter": maxiter})
    return m.embed(res.x), int(res.nit), m.evals - ev0


def solve(problem: DesignProblem, **options):
    """SLSQP design (see ``_solve``), with single-threaded BLAS as ``nlp.solve``."""
    from .nlp_threads import single_thread_blas
    with single_thread_blas():
        return _solve(problem, **options)


def _solve(problem: DesignProblem, **options):
    """SLSQP design of ``problem``; options: maxiter (200), ftol (1e-8), phase1 (True),
    multistart / seed (override the config), gain_bound (see ``nlp``)."""
    t0 = time.perf_counter()
    opts = dict(problem.solver_options or {})
    opts.update(options)
    maxiter = int(opts.get("maxiter", 200))
    ftol = float(opts.get("ftol", 1e-8))
    count = int(opts.get("multistart", problem.multistart))
    seed = int(opts.get("seed", problem.seed))
    gb = opts.get("gain_bound", DEFAULT_GAIN_BOUND)
    gb = None if gb is None else float(gb)
    phase1 = bool(opts.get("phase1", True))
    obj = problem.objective
    if problem.peak_command is not None:
        return make_result(problem, problem.start_vector(), solver="scipy", status_hint="failed",
                           wall=time.perf_counter() - t0, iterations=0,
                           message="peak_command is not supported by the scipy solver (use ipopt)")
    free, G0, sys_fixed = free_gains(problem, obj)
    m = NLPModel(problem, free, G0, float(opts.get("noise_bandwidth", NOISE_BANDWIDTH_RAD_S)))
    lo, hi = _bounds(problem, gb)
    lo, hi = lo[free], hi[free]
    starts = [problem.start_vector()] + random_starts(problem, count, seed)
    runs, it_all, nfev_all = [], 0, 0
    for si, Gs in enumerate(starts):
        it1 = 0
        if phase1 and _max_real(problem, Gs) > problem.max_real - PHASE1_MARGIN / 2:
            Gs, it1, nf1 = _phase1(problem, m, Gs, lo, hi, maxiter)
            nfev_all += nf1
        try:
            r = _run(problem, m, obj, Gs, lo, hi, maxiter, ftol)
        except (ValueError, np.linalg.LinAlgError) as exc:
            r = {"G": Gs, "f": np.inf, "ok": False, "message": f"error: {exc}", "iterations": 0,
                 "time": 0.0, "violation": np.inf, "nfev": 0, "crashed": True}
        r["iterations_all"] = r["iterations"] + it1
        it_all += r["iterations_all"]
        nfev_all += r["nfev"]
        r["feasible"] = r["violation"] <= FEAS_TOL and np.all(np.isfinite(r["G"])) and _feasible(problem, r["G"], m)
        if r["feasible"]:
            r["hint"] = "optimal" if r["ok"] else "feasible"
        elif any(s in r["message"] for s in INFEASIBLE_MESSAGES) and \
                r["violation"] > 1e-3 * max(1.0, abs(problem.max_real)):
            r["hint"] = "infeasible"
        else:
            r["hint"] = "failed" if r.get("crashed") else "not_converged"
        r["start_index"] = si
        runs.append(r)
    good = [r for r in runs if r["feasible"]]
    best = min(good, key=lambda r: (r["hint"] != "optimal", r["f"])) if good else \
        min(runs, key=lambda r: r["violation"])
    hint = best["hint"]
    evidence = None
    if not good:
        hint = "failed" if all(r["hint"] == "failed" for r in runs) else "infeasible"
        if hint == "infeasible" and not opts.get("infeasibility_evidence", True):
            hint = "not_converged"
        elif hint == "infeasible":
            # the evidence an infeasible status needs (problem.make_result): the smallest
            # max Re(lambda) from >= 10 starts, by the same NLP as IPOPT's
            from .nlp import infeasibility_evidence
            try:
                evidence = infeasibility_evidence(problem, [starts[0]] + [r["G"] for r in runs][:3],
                                                  seed=seed, gain_bound=gb)
            except RuntimeError:
                hint = "not_converged"
    extra = {"method": "SLSQP", "scipy_message": best["message"], "starts": len(runs),
             "feasible_starts": len(good), "optimal_starts": sum(r["hint"] == "optimal" for r in runs),
             "best_start": best["start_index"], "G_sys_fixed": sys_fixed, "gain_bound": gb,
             "total_iterations": it_all, "objective_value": best["f"]}
    if evidence is not None:
        extra["infeasibility_evidence"] = evidence
    return make_result(problem, best["G"], solver="scipy", status_hint=hint,
                       wall=time.perf_counter() - t0, iterations=best["iterations_all"],
                       message=f"SLSQP: {best['message']}", nfev=nfev_all, extra=extra)
