"""An independent first-order (KKT) test of a design: the certificate behind ``optimal``.

Every solver's ``optimal`` means "a certified local optimum" (docs/nlp.md, table of statuses).
IPOPT certifies with its own KKT test (``Solve_Succeeded`` at ``tol``). SLSQP's success test
is a small change of the objective, and the reference iterator's is that its PI step cannot
lower the PI any more: neither is a KKT test, so for those two solvers ``optimal`` needs this
one, computed here from the returned gains alone (nothing of the solver's state is used):

* eigenvalues, their first derivatives and the PI gradient from ``spectral.eigen``;
* active constraints: every distinct eigenvalue with Re lambda >= max_real - ``ACTIVE_TOL``
  (on every plant), the estimator eigenvalues within ``ACTIVE_TOL`` of a window edge, the
  lowest pair's |Im lambda| within ``ACTIVE_TOL`` of ``min_imag_lowest``, the stiffness floor,
  the noise H2 gain of every plant within ``ACTIVE_TOL`` (relative) of ``max_noise_gain``
  (its exact gradient from ``nlp_noise.noise_gain``; the pot's, ``max_pot_noise_gain``, too), the
  peak-command samples within ``ACTIVE_TOL`` (relative) of ``v_max`` (the NLP's rows of
  ``nlp_peak``, differentiated by CasADi), and the gain bounds within
  ``ACTIVE_TOL`` (relative) of a bound;
* stationarity: multipliers mu >= 0 by non-negative least squares for
  grad f + sum_i mu_i grad c_i = 0 (c_i <= 0 the active constraints), over the free gains
  (G_sys fixed for the objectives invariant to its scale, as the solvers do);
* the test holds when the residual, relative to max(1, |grad f|_inf), is <= ``KKT_TOL``.

The sub-windows the solvers split the estimator window into (so that estimator poles cannot
merge) are a restriction of the formulation, not constraints of the problem: a point on a
sub-window edge inside the window is not a KKT point of the problem, and is not certified.

Objectives: log PI for ``sensitivity`` (the scale every solver minimises), the gain norm
(subgradient: a gain at 0 is dropped from the stationarity rows), minus the stiffness.
A design with repeated eigenvalues (no derivatives), a non-finite value or a non-finite
noise-gain gradient cannot be certified here (``certified`` False with the reason).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import nnls

from ..spectral.eigen import derivatives, eigen, sensitivity
from .nlp_model import _share_and_grad
from .nlp_noise import NOISE_BANDWIDTH_RAD_S, noise_gain
from .nlp_noise import limits as noise_limits
from .problem import DesignProblem, estimator_eigenvalues, lowest_pair_imag

#: a constraint within this distance of its bound counts as active (1/s, rad/s; relative for gains)
ACTIVE_TOL = 1e-3
#: relative stationarity residual accepted as a KKT point
KKT_TOL = 1e-3
#: a gain below this in magnitude sits at the kink of |G| (gain-norm subgradient)
ZERO_GAIN = 1e-6
#: the share rule of docs/formats.md section 2 (> 1/2) as both solvers implement it (nlp.SHARE_MIN)
SHARE_MIN = 0.51


@dataclass
class KKTCheck:
    """The outcome of ``kkt_check``: the relative residual, active-set size, and the verdict."""

    certified: bool
    residual: float
    n_active: int
    n_free: int
    reason: str = ""

    def to_json(self) -> dict:
        return {"certified": self.certified, "residual": self.residual, "n_active": self.n_active,
                "n_free": self.n_free, "reason": self.reason, "tolerance": KKT_TOL}


def _free(problem: DesignProblem) -> np.ndarray:
    fixed = {problem.names.index(k) for k in problem.fixed}
    if problem.objective != "gain_norm" and problem.names[0] == "G_sys" and "G_sys" not in problem.bounds:
        fixed.add(0)
    return np.array([i for i in range(len(problem.names)) if i not in fixed], dtype=int)


def kkt_check(problem: DesignProblem, G, gain_bound: float | None = None, *,
              split_window: bool = False) -> KKTCheck:
    """The first-order test of the module docstring at gains G (``gain_bound``: the solver's
    |G| bound for gains without a configured one, as in ``nlp._bounds``; None: none).
    ``split_window``: test the solvers' formulation instead, with the estimator window split
    into equal sub-windows (rightmost estimator eigenvalue in the rightmost); a diagnostic."""
    G = np.asarray(G, dtype=float)
    free = _free(problem)
    if not np.all(np.isfinite(G)):
        return KKTCheck(False, np.inf, 0, len(free), "non-finite gains")
    grads, grad_f, why = _spectral_rows(problem, G, split_window)
    if why:
        return KKTCheck(False, np.nan, 0, len(free), why)
    why = _noise_rows(problem, G, grads) or _peak_rows(problem, G, grads)
    if why:
        return KKTCheck(False, np.nan, len(grads), len(free), why)
    loop = problem.loop
    kgrad = None
    if "Thm" in loop.structure.position:
        jt = int(loop.i_pos[loop.structure.position.index("Thm")])
        c = float(loop.plant.B[0] * loop.plant.T[0, 0])
        kgrad = np.zeros_like(G)
        kgrad[0], kgrad[jt] = c * G[jt], c * G[0]
    if problem.min_stiffness is not None and kgrad is not None and \
            loop.position_stiffness(G) <= problem.min_stiffness + ACTIVE_TOL:
        grads.append(-kgrad)
    rows = free
    if problem.objective == "gain_norm":
        grad_f = np.sign(G)
        rows = np.array([i for i in free if abs(G[i]) > ZERO_GAIN], dtype=int)
    elif problem.objective == "stiffness":
        if kgrad is None:
            return KKTCheck(False, np.nan, 0, len(free), "no stiffness")
        grad_f = -kgrad
    lo_b, hi_b = _gain_bounds(problem, gain_bound)
    for i in free:
        e = np.zeros_like(G)
        e[i] = 1.0
        if np.isfinite(hi_b[i]) and G[i] >= hi_b[i] - ACTIVE_TOL * max(1.0, abs(hi_b[i])):
            grads.append(e)
        if np.isfinite(lo_b[i]) and G[i] <= lo_b[i] + ACTIVE_TOL * max(1.0, abs(lo_b[i])):
            grads.append(-e)
    g = grad_f[rows]
    if not np.all(np.isfinite(g)):
        return KKTCheck(False, np.nan, len(grads), len(free), "non-finite objective gradient")
    if grads:
        J = np.array(grads)[:, rows].T                   # (rows, active)
        if not np.all(np.isfinite(J)):
            return KKTCheck(False, np.nan, len(grads), len(free), "non-finite constraint gradient")
        mu, _ = nnls(J, -g, maxiter=50 * J.shape[1] + 100)
        res = g + J @ mu
    else:
        res = g
    r = float(np.max(np.abs(res)) / max(1.0, float(np.max(np.abs(g))))) if len(g) else 0.0
    ok = r <= KKT_TOL
    return KKTCheck(ok, r, len(grads), len(free),
                    "" if ok else f"stationarity residual {r:.3g} > {KKT_TOL:g}")


def _spectral_rows(problem: DesignProblem, G, split_window: bool):
    """(gradients of the active eigenvalue, window, share and floor rows as c <= 0, the log-PI
    gradient or None, a reason when no certificate is possible)."""
    b = problem.max_real
    grads = []                                  # gradients of the active c_i <= 0 (all gains)
    grad_f = None
    for li, loop in enumerate(problem.loops):
        spec = eigen(loop.A(G))
        if spec.repeated:
            return [], None, "repeated eigenvalues (no derivatives)"
        der = derivatives(spec, loop.dA(G), loop.d2A_pairs(), second=(li == 0))
        lam = spec.values
        est = []
        if li == 0:
            est, _ = estimator_eigenvalues(loop, spec) if (problem.estimator_window is not None or
                                                           problem.min_imag_lowest is not None) else ([], None)
            if problem.objective == "sensitivity":
                sens = sensitivity(G, spec, der, gradient=True)
                if sens.grad is None or not np.isfinite(sens.pi) or sens.pi <= 0:
                    return [], None, "no PI gradient"
                grad_f = sens.grad / sens.pi
        for j in spec.distinct:
            if lam[j].real >= b - ACTIVE_TOL:
                grads.append(der.d1[j].real)
        if li == 0 and problem.estimator_window is not None:
            lo, hi = problem.estimator_window
            dAl = loop.dA(G)
            edges = np.linspace(hi, lo, len(est) + 1)
            rank = {j: r for r, j in enumerate(sorted(est, key=lambda j: -lam[j].real))}
            for j in est:
                if split_window:
                    lo, hi = float(edges[rank[j] + 1]), float(edges[rank[j]])
                v, gs = _share_and_grad(spec, j, loop.estimator_state_slice(), dAl)
                if v <= SHARE_MIN + ACTIVE_TOL:
                    grads.append(-np.asarray(gs, dtype=float))
                if lam[j].real >= hi - ACTIVE_TOL:
                    grads.append(der.d1[j].real)
                if lam[j].real <= lo + ACTIVE_TOL:
                    grads.append(-der.d1[j].real)
        if li == 0 and problem.min_imag_lowest is not None:
            im = lowest_pair_imag(spec, est)
            if im <= problem.min_imag_lowest + ACTIVE_TOL:
                cand = [j for j in spec.distinct if j not in est and lam[j].imag > 1e-9]
                jl = min(cand, key=lambda j: lam[j].imag) if cand else None
                if jl is None:
                    return [], None, "no oscillatory pair left"
                grads.append(-der.d1[jl].imag)
    return grads, grad_f, ""


def _noise_rows(problem: DesignProblem, G, grads: list) -> str:
    """Append the gradient of every active noise-gain row (H2 gain <= max_noise_gain, on every
    plant, at the solvers' sensor bandwidth) to ``grads``; a reason when one is not finite."""
    om = float((problem.solver_options or {}).get("noise_bandwidth", NOISE_BANDWIDTH_RAD_S))
    for _, _, bound, channels in noise_limits(problem):
        for lp in problem.loops:
            v, g = noise_gain(lp, G, om, gradient=True, channels=channels)
            if v >= bound - ACTIVE_TOL * max(1.0, abs(bound)):
                if not np.all(np.isfinite(g)):
                    return "non-finite noise-gain gradient"
                grads.append(np.asarray(g, dtype=float))
    return ""


def _peak_rows(problem: DesignProblem, G, grads: list) -> str:
    """Append the gradient of every active peak-command sample (|V_a(t_k)| <= v_max along the
    manoeuvre's linear response, ``nlp_peak``: the NLP's own rows, their Jacobian by CasADi's AD)
    to ``grads``; a reason when one is not finite."""
    pc = problem.peak_command
    if pc is None:
        return ""
    import casadi as ca

    from .nlp_peak import V_MARGIN, response_function
    f = response_function(problem.loop, pc, G)
    Gs = ca.MX.sym("G", len(G))
    jf = ca.Function("peak_jac", [Gs], [f(Gs), ca.jacobian(f(Gs), Gs)])
    u, J = (np.asarray(m, dtype=float) for m in jf(np.asarray(G, dtype=float)))
    u = u.ravel()
    v = float(pc["v_max"]) * (1.0 - V_MARGIN)
    tol = ACTIVE_TOL * max(1.0, v)
    for k in np.flatnonzero(np.abs(u) >= v - tol):
        if not np.all(np.isfinite(J[k])):
            return "non-finite peak-command gradient"
        grads.append(np.sign(u[k]) * J[k])
    return ""


def _gain_bounds(problem: DesignProblem, gain_bound):
    """The solver's gain box: the configured bounds, else +-gain_bound (as ``nlp._bounds``)."""
    lo, hi = problem.bounds_arrays()
    if gain_bound is not None:
        for i, k in enumerate(problem.names):
            if k not in problem.bounds and k not in problem.fixed:
                lo[i] = max(lo[i], -gain_bound)
                hi[i] = min(hi[i], gain_bound)
    return lo, hi
