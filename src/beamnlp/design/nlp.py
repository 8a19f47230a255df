"""Gain design as a nonlinear program solved by IPOPT through CasADi (``nlpsol``).

Decision variables: the free gains x (design gains minus ``gains.fixed``; G_sys is fixed at
its start value, 1 by default, unless the config bounds it or the objective is the gain
norm, see below). Bounds: ``gains.bounds`` and G_est_* >= 1e-3 (a stable estimator).

    minimise   PI(G)              (objective: sensitivity; the nominal = first plant)
           or  sum_i |G_i|        (gain_norm; epigraph t_i >= +-G_i, so it is smooth)
           or  -B1 G_sys G_th G_pot   (stiffness: maximise the position-loop stiffness)
    subject to Re lambda_i(A_p(G)) <= max_real     every eigenvalue i of every plant p
               lo <= Re lambda_est,k <= hi         estimator window (docs/formats.md section 2)
               |Im lambda_low| >= min_imag_lowest  the lowest-frequency pair (tracked from the run's start)
               B1 G_sys G_th G_pot >= min_stiffness
               H2(strain noise -> V_a) <= max_noise_gain      on every plant
               H2(pot noise -> V_a) <= max_pot_noise_gain      on every plant (exact Hessian)

Formulations (``solver_options: {formulation: ...}``; docs/nlp.md has the measurements):

* ``eig`` (default): the eigenvalue rows, the PI, the window and the noise gain are
  ``casadi.Callback`` objects with exact analytic derivatives (``nlp_model``): second
  derivatives of the rows and of the window, the PI's exact Hessian from the third eigenvalue
  derivatives; only the noise gain has none (then IPOPT uses limited-memory Hessians). The
  tracked real parts of all eigenvalues are continuous in the gains and blind to ordering,
  swaps, coalescence and pairs turning real.
* ``lyapunov``: for each plant, P = L L^T and R R^T as extra variables with the equality
  (A - max_real I)^T P + P (A - max_real I) + R R^T + eps I = 0, written symbolically in
  CasADi (A(G) is polynomial in the gains). It certifies Re lambda < max_real without any
  eigenvalue; exact Hessians when the objective is symbolic too (gain_norm, stiffness).

Redundant G_sys: only the products G_sys G_j enter A(G), and the PI and the stiffness are
invariant under G_sys -> s G_sys, G_j -> G_j / s. We *fix* G_sys (at its start value) for
those objectives, which removes the flat direction without changing the optimum; the
gain-norm objective is not invariant, so G_sys stays free there (the norm resolves it).

Sensitivity designs run in two phases, as the thesis did: minimum gain norm first (a
feasible point from any start), then minimum PI from there.

Status: ``optimal`` only when IPOPT reports Solve_Succeeded and the independent recheck of
``make_result`` passes; ``feasible`` for a feasible point IPOPT did not certify (acceptable
level, iteration limit); ``infeasible`` for Infeasible_Problem_Detected or a failed
restoration with a constraint still violated, from every start; then the result's
``extra['best_max_real']`` is the smallest max Re lambda the NLP itself could reach
(``best_max_real``).
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field, fields, replace

import casadi as ca
import numpy as np

from ..spectral.eigen import eigen
from .nlp_callbacks import NumpyCallback, StallStop
from .nlp_model import NLPModel
from .options_check import WARM_START_IPOPT, set_keys
from .nlp_noise import NOISE_BANDWIDTH_RAD_S, POT, noise_gain
from .nlp_noise import limits as noise_limits
from .problem import DesignProblem, estimator_rule, estimator_window_eigs, make_result

log = logging.getLogger(__name__)

__all__ = ["solve", "IpoptOptions", "IpoptRun", "infeasibility_evidence", "best_max_real", "noise_gain", "free_gains",
           "random_starts", "unit_gsys"]

#: |G_i| <= this for every gain without a configured bound (``gain_bound`` option; None = off).
#: Unbounded, the NLP can wander to gains of 1e4 and more where the eigenvalue rows are
#: badly conditioned; a design tool keeps gains realisable on an analog computer anyway.
DEFAULT_GAIN_BOUND = 100.0
FEAS_TOL = 1e-6
#: Hessians of the PI objective (``pi_hessian``): third eigenvalue derivatives, or 2 J^T J
PI_HESSIANS = ("exact", "gauss-newton")
#: each estimator eigenvalue's share of participation in the estimator states, at least (the
#: window rule of docs/formats.md section 2 asks > 1/2; the margin keeps the recheck clear of the edge)
SHARE_MIN = 0.51
#: phase 1 pushes every eigenvalue this far (1/s) left of max_real, so phase 2 starts inside
PHASE1_MARGIN = 0.2


@dataclass
class IpoptRun:
    """One IPOPT run (``_Builder.run``) and what ``_assess`` / ``_solve`` learn about it.

    Fields are read by attribute; the mapping access (``run["f"]``, ``run.get``, ``update``)
    is kept for the strategy code and its tests that were written against the former dict."""

    x: np.ndarray                     # the free gains at the end
    G: np.ndarray                     # the full gain vector
    f: float                          # the NLP's objective (log PI, gain norm, -stiffness)
    ret: str                          # IPOPT's return status (or "error: ...")
    iterations: int
    time: float                       # wall time of the run (s)
    t_eval: float = 0.0               # of which in function evaluations (CasADi's count)
    violation: float = np.inf         # max constraint violation at the end
    nfev: int = 0
    s: float | None = None            # the spectral-abscissa variable (best_max_real only)
    best_iterate: tuple | None = None  # (f, G) of the best feasible accepted iterate
    #: set by _assess: the independent feasibility check, and the status hint
    feasible: bool = False
    hint: str = ""
    label: str | None = None
    #: set by _solve: the start, the phases that led here, totals over them
    start_index: int = -1
    phases: list = field(default_factory=list)
    iterations_all: int = 0
    time_all: float = 0.0

    def __getitem__(self, k):
        return getattr(self, k)

    def __setitem__(self, k, v):
        setattr(self, k, v)

    def get(self, k, default=None):
        return getattr(self, k, default)

    def update(self, d: dict):
        for k, v in d.items():
            setattr(self, k, v)


def free_gains(problem: DesignProblem, objective: str | None = None):
    """(indices of the free gains, full gain vector holding the fixed values, fixed G_sys?)."""
    objective = objective or problem.objective
    G0 = problem.start_vector()
    fixed = set(problem.names.index(k) for k in problem.fixed)
    sys_fixed = False
    if objective != "gain_norm" and "G_sys" not in problem.bounds and 0 not in fixed:
        fixed.add(0)
        sys_fixed = True
    free = [i for i in range(len(G0)) if i not in fixed]
    return np.array(free, dtype=int), G0, sys_fixed


def unit_gsys(problem: DesignProblem) -> DesignProblem:
    """``problem`` started from the same closed loop with G_sys = 1, when IPOPT fixes G_sys.

    Only the products G_sys G_j enter A(G), so G_sys -> 1, G_j -> G_sys G_j (every bilinear
    gain) is the same closed loop, PI and spectrum. It gives the gain bound (``gain_bound``,
    100) one meaning in every run: it bounds the loop gains G_sys G_j as the plant sees them.
    Fixed at another value, G_sys scaled the box instead (a run polished from the reference
    iterator's answer, G_sys 4.77 on the example preset, ended with G_sys G_thdot = 101.9 and
    no gain reported on its bound, a run from G_sys = 1 at G_thdot = 100 on it: the same
    limit). Left alone when a bilinear gain has a configured bound or a fixed nonzero value
    (their meaning is tied to the configured G_sys), or when G_sys is free."""
    _, G0, sys_fixed = free_gains(problem)
    s = float(G0[0])
    lp = problem.loop
    bil = [int(k) for k in lp.i_bil]
    tied = any(problem.names[k] in problem.bounds or problem.fixed.get(problem.names[k], 0.0) != 0.0
               for k in bil)
    if not sys_fixed or tied or s in (0.0, 1.0) or not np.isfinite(s) or "G_sys" in problem.fixed:
        return problem
    G = np.array(G0, dtype=float)
    G[bil] *= s
    G[0] = 1.0
    return replace(problem, start=lp.gains_dict(G))


def random_starts(problem: DesignProblem, count: int, seed: int) -> list:
    """``count`` seeded random gain vectors around the start (within the bounds).

    Position and rate gains: start x 10^U(-1, 1) (U(-1, 1) where the start is 0); estimator
    gains 10^U(0, 1) (estimator poles near -10 ... -100); fixed gains and G_sys keep their
    start values. The same (count, seed) always gives the same starts.
    """
    rng = np.random.default_rng(seed)
    base = problem.start_vector()
    lo, hi = problem.bounds_arrays()
    lp = problem.loop
    out = []
    for _ in range(count):
        G = base.copy()
        for i in range(1, len(G)):
            if i in lp.i_est:
                G[i] = 10 ** rng.uniform(0.0, 1.0)
            elif base[i] != 0:
                G[i] = base[i] * 10 ** rng.uniform(-1.0, 1.0)
            else:
                G[i] = rng.uniform(-1.0, 1.0)
            if np.isfinite(lo[i]) and np.isfinite(hi[i]) and hi[i] > lo[i] and problem.names[i] in problem.bounds:
                G[i] = rng.uniform(lo[i], hi[i])
        G = np.clip(G, lo, hi)
        for k, v in problem.fixed.items():
            G[problem.names.index(k)] = v
        out.append(G)
    return out


def _undegenerate(model, x):
    """Nudge x (deterministically) off coincident eigenvalues, where the eigenvalues have no
    derivatives (the default start has all estimator poles at -40)."""
    from ..spectral.eigen import eigen
    x = np.array(x, dtype=float)
    for k in range(8):
        G = model.embed(x)
        if not any(eigen(lp.A(G), tol=1e-3).repeated for lp in model.loops):
            return x
        x = x * (1.0 + 0.05 * (np.arange(len(x)) + 1) / len(x))
    return x


@dataclass
class _NLPRows:
    """The constraint rows, extra variables and Hessian mode an NLP is built from (``_Builder``)."""

    exact: bool
    parts: list = field(default_factory=list)
    lbg: list = field(default_factory=list)
    ubg: list = field(default_factory=list)
    extra_x: list = field(default_factory=list)
    extra_lb: list = field(default_factory=list)
    extra_ub: list = field(default_factory=list)
    #: the numpy row families (name, rows, value, Jacobian, Hessian, placeholder), evaluated
    #: by ONE callback (``_finish``): IPOPT's f, g, gradient, Jacobian and Hessian requests at a
    #: point are then one Python call each instead of one per family (each call costs tens of
    #: microseconds of CasADi and Python glue)
    families: list = field(default_factory=list)

    @property
    def callbacks(self) -> bool:
        """Whether the NLP has numpy rows (CasADi callbacks), derived from the families."""
        return bool(self.families)

    def rows(self, name, n, val, jac, hess):
        """A placeholder for ``n`` numpy rows, replaced by a slice of the one callback in
        ``_finish``; ``hess`` None means the family has no second derivatives."""
        ph = ca.MX.sym(name, n)
        self.families.append((name, int(n), val, jac, hess, ph))
        return ph


class _Builder:
    """One NLP (objective, formulation) for one problem, reusable from many starts."""

    def __init__(self, problem: DesignProblem, objective: str, formulation: str, ipopt_opts: dict,
                 omega_n: float, eps: float, minimise_max_real: bool = False,
                 gain_bound: float | None = DEFAULT_GAIN_BOUND, hessian: str = "exact",
                 s_floor: float = -np.inf, reg: float = 0.0, tracking: bool = True,
                 log_pi: bool = True, pi_hessian: str = "exact", stall: tuple | None = None):
        self.problem = problem
        self.stall = stall
        self.objective = objective
        self.formulation = formulation
        self.minimise_max_real = minimise_max_real
        self.free, G0, self.sys_fixed = free_gains(problem, "stiffness" if minimise_max_real else objective)
        self.model = NLPModel(problem, self.free, G0, omega_n)
        self.model.tracking = tracking
        if pi_hessian not in PI_HESSIANS:
            raise ValueError(f"unknown pi_hessian {pi_hessian!r} ({' | '.join(PI_HESSIANS)})")
        self.model.pi_hessian = pi_hessian
        self.log_pi = log_pi
        self.keep = []
        self.row_families = []          # names of the numpy row families (``_one_callback``)
        x = ca.MX.sym("x", self.model.nx)
        G = self._G_symbolic(x, G0)
        # exact: second derivatives through the callbacks (Gauss-Newton for the PI); the
        # noise gain has none, so it switches the whole NLP to limited-memory Hessians
        r = _NLPRows(exact=hessian == "exact" and problem.max_noise_gain is None)
        s_var = None
        if minimise_max_real:
            s_var = ca.MX.sym("s")
            r.extra_x.append(s_var)
            r.extra_lb.append(s_floor)
            r.extra_ub.append(np.inf)
        self._eigen_rows(r, x, G, s_var, eps)
        constrained = not minimise_max_real and objective != "penalty"
        if constrained:
            self._window_rows(r, x)
            self._imag_row(r, x)
        stiff = self._stiffness_symbolic(G)
        if constrained:
            self._peak_rows(r, G, G0)
            self._stiffness_and_noise_rows(r, x, stiff)
        f = self._objective_expr(r, x, s_var, stiff, reg)
        self._finish(r, x, f, _bounds(problem, gain_bound), ipopt_opts)

    def _eigen_rows(self, r, x, G, s_var, eps):
        """Re lambda_i <= max_real: tracked eigenvalue rows (``eig``), or the Lyapunov equality."""
        problem, m, nx = self.problem, self.model, self.model.nx
        objective, formulation, minimise_max_real = self.objective, self.formulation, self.minimise_max_real
        self.lyap_sizes = []
        self.eig_slice = None
        if objective == "penalty":
            pass                        # phase 1: the eigenvalues are in the objective
        elif formulation == "eig" or minimise_max_real:
            rows = r.rows("eig_rows", m.n_eig, m.eig_values, m.eig_jac, m.eig_hess)
            if minimise_max_real:
                r.parts.append(rows - s_var)
                r.lbg += [-np.inf] * m.n_eig
                r.ubg += [0.0] * m.n_eig
            else:
                self.eig_slice = slice(len(r.lbg), len(r.lbg) + m.n_eig)
                r.parts.append(rows)
                r.lbg += [-np.inf] * m.n_eig
                r.ubg += [problem.max_real] * m.n_eig
        elif formulation == "lyapunov":
            for lp in problem.loops:
                N = lp.n_states
                nt = N * (N + 1) // 2
                Lv, Rv = ca.MX.sym("L", nt), ca.MX.sym("R", nt)
                r.extra_x += [Lv, Rv]
                r.extra_lb += [-np.inf] * (2 * nt)
                r.extra_ub += [np.inf] * (2 * nt)
                Lm, Rm = self._tril(Lv, N), self._tril(Rv, N)
                Ab = self._A_symbolic(lp, G) - problem.max_real * ca.DM.eye(N)
                P = Lm @ Lm.T
                F = Ab.T @ P + P @ Ab + Rm @ Rm.T + eps * ca.DM.eye(N)
                r.parts.append(self._tril_vec(F, N))
                r.lbg += [0.0] * nt
                r.ubg += [0.0] * nt
                self.lyap_sizes.append(N)
        else:
            raise ValueError(f"unknown formulation {formulation!r} (eig | lyapunov)")

    def _window_rows(self, r, x):
        """The estimator window and the share rule (docs/formats.md section 2)."""
        problem, m, nx = self.problem, self.model, self.model.nx
        self.window_slice = None
        if problem.estimator_window is not None:
            nw = problem.loop.estimator_state_slice().stop - problem.loop.estimator_state_slice().start
            r.parts.append(r.rows("window", nw, m.window_values, lambda v: m.window_rows(v)[1],
                                  m.window_hess))
            self.window_slice = slice(len(r.lbg), len(r.lbg) + nw)
            wl, wh = NLPModel.window_bounds(problem.estimator_window, nw)
            r.lbg += wl
            r.ubg += wh
            # ... and each keeps more than half of its participation in the estimator states
            r.parts.append(r.rows("share", nw, m.share_values, lambda v: m.share_rows(v)[1],
                                  m.share_hess))
            r.lbg += [SHARE_MIN] * nw
            r.ubg += [np.inf] * nw

    def _imag_row(self, r, x):
        """|Im lambda| of the lowest-frequency pair >= min_imag_lowest."""
        problem, m, nx = self.problem, self.model, self.model.nx
        if problem.min_imag_lowest is not None:
            r.parts.append(r.rows("imag_low", 1, m.imag_value, lambda v: m.imag_rows(v)[1],
                                  m.imag_hess))
            r.lbg.append(problem.min_imag_lowest)
            r.ubg.append(np.inf)

    def _peak_rows(self, r, G, G0):
        """peak |V_a| along a named manoeuvre (constraints.peak_command, design/nlp_peak.py)."""
        if self.problem.peak_command is None:
            return
        from .nlp_peak import peak_rows
        rows, lo_pk, hi_pk, fpk = peak_rows(self.problem, G, G0)
        self.keep.append(fpk)
        r.parts.append(rows)
        r.lbg += lo_pk
        r.ubg += hi_pk

    def _stiffness_and_noise_rows(self, r, x, stiff):
        """B1 G_sys G_th G_pot >= min_stiffness; H2 noise gain <= max_noise_gain on every plant."""
        problem, m, nx = self.problem, self.model, self.model.nx
        if problem.min_stiffness is not None and stiff is not None:
            r.parts.append(stiff)
            r.lbg.append(problem.min_stiffness)
            r.ubg.append(np.inf)
        for key, _, bound, channels in noise_limits(problem):
            # the strain noise gain has no Hessian wired (it switches the NLP to limited-memory
            # Hessians, _NLPRows.exact); the pot's has its exact one
            exact_row = channels == POT
            npl = len(problem.loops)
            r.exact = r.exact and exact_row
            r.parts.append(r.rows("pot_noise" if exact_row else "noise", npl,
                                  lambda v, c=channels: m.noise_gains(v, c, 0)[0],
                                  lambda v, c=channels: m.noise_gains(v, c, 1)[1],
                                  m.pot_noise_hess if exact_row else None))
            r.lbg += [-np.inf] * npl
            r.ubg += [bound] * npl

    def _objective_expr(self, r, x, s_var, stiff, reg):
        """The objective: s (best_max_real), the phase-1 penalty, log PI, gain norm or -stiffness."""
        problem, m, nx = self.problem, self.model, self.model.nx
        objective, minimise_max_real, log_pi = self.objective, self.minimise_max_real, self.log_pi
        if minimise_max_real:
            # a small quadratic gain penalty keeps the search away from huge gains, where
            # the eigenvalue rows are badly conditioned; s_floor stops it once far enough
            f = s_var + reg * ca.sumsqr(x)
        elif objective == "penalty":
            # phase 1: sum_i max(0, Re lambda_i - beta)^2 with beta a margin below max_real
            beta = problem.max_real - PHASE1_MARGIN
            f = r.rows("penalty", 1, lambda v: m.penalty_value(v, beta),
                       lambda v: m.penalty(v, beta)[1].reshape(1, -1),
                       lambda v: m.penalty(v, beta)[2].reshape(1, nx, nx)) + reg * ca.sumsqr(x)
        elif objective == "sensitivity":
            # log PI: the same minimiser, but PI spans 1e1 ... 1e9 over the search region and
            # log PI's gradient and Hessian are far better scaled for IPOPT
            if log_pi:
                f = r.rows("log_pi", 1, lambda v: np.log(m.pi_value(v)),
                           lambda v: (m.pi(v)[1] / m.pi(v)[0]).reshape(1, -1), m.log_pi_hess)
            else:
                f = r.rows("pi", 1, m.pi_value, lambda v: m.pi(v)[1].reshape(1, -1), m.pi_hess)
        elif objective == "gain_norm":
            t = ca.MX.sym("t", nx)
            r.extra_x.append(t)
            r.extra_lb += [0.0] * nx
            r.extra_ub += [np.inf] * nx
            r.parts += [t - x, t + x]
            r.lbg += [0.0] * (2 * nx)
            r.ubg += [np.inf] * (2 * nx)
            f = ca.sum1(t)
        elif objective == "stiffness":
            if stiff is None:
                raise ValueError("objective stiffness needs a position gain on Thm")
            f = -stiff
        else:
            raise ValueError(objective)
        return f

    def _finish(self, r, x, f, bounds, ipopt_opts):
        """The nlpsol of the rows, objective and bounds, with this module's IPOPT defaults."""
        lo, hi = bounds
        parts, lbg, ubg, extra_x, extra_lb, extra_ub = r.parts, r.lbg, r.ubg, r.extra_x, r.extra_lb, r.extra_ub
        callbacks, exact = r.callbacks, r.exact
        self.n_extra = sum(int(v.numel()) for v in extra_x)
        X = ca.vertcat(x, *extra_x)
        self.lbx = np.concatenate([lo[self.free], extra_lb]) if extra_lb else lo[self.free]
        self.ubx = np.concatenate([hi[self.free], extra_ub]) if extra_ub else hi[self.free]
        self.lbg, self.ubg = np.array(lbg, dtype=float), np.array(ubg, dtype=float)
        opts = {"ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": False,
                "show_eval_warnings": False,
                "ipopt.max_iter": 500, "ipopt.tol": 1e-8, "ipopt.acceptable_tol": 1e-2,
                "ipopt.acceptable_iter": 5, "ipopt.acceptable_obj_change_tol": 1e-4}
        # no wall-time cap by default: it would make results depend on the machine's load
        # (same config + seed -> same numbers); max_iter bounds the work instead
        if callbacks and not exact:
            opts["ipopt.hessian_approximation"] = "limited-memory"
        self.hessian = "exact" if exact or not callbacks else "limited-memory"
        for k, v in ipopt_opts.items():
            opts[k if "." in k else f"ipopt.{k}"] = v
        self.callbacks = callbacks
        g = ca.vertcat(*parts)
        if r.families:
            f, g = self._one_callback(r.families, x, f, g, exact)
        self._stall = None
        if self.stall is not None and not self.minimise_max_real and self.objective != "penalty":
            self._stall = StallStop("stall", int(X.numel()), int(g.numel()), self.stall[0], self.stall[1],
                                    lambda gv: self._violation(gv, self._ubg_run, self._lbg_run) <= FEAS_TOL,
                                    self.stall[2], self._estimator_rule_holds if (
                                        self.problem.estimator_window is not None
                                        or self.problem.min_imag_lowest is not None) else None)
            opts["iteration_callback"] = self._stall
        self.solver = ca.nlpsol("design", "ipopt", {"x": X, "f": f, "g": g}, opts)
        self._g_fun = None
        # the warm-start solver (``warm_solver``): built when first needed
        self._nlp, self._user_ipopt, self._warm = (X, f, g, opts), set_keys(ipopt_opts), None

    @property
    def warm_solver(self):
        """The same NLP with WARM_START_IPOPT (each key the caller or config sets wins): for a
        run from a point near a minimum of a slightly different NLP (the re-split sub-windows,
        ``_resplit_runs``), where IPOPT's default barrier parameter 0.1 and bound push 0.01
        first push the iterate back into the interior and then walk down again."""
        if self._warm is None:
            X, f, g, opts = self._nlp
            warm = {f"ipopt.{k}": v for k, v in WARM_START_IPOPT.items() if k not in self._user_ipopt}
            if all(opts.get(k) == v for k, v in warm.items()):
                self._warm = self.solver
            else:
                self._warm = ca.nlpsol("design_warm", "ipopt", {"x": X, "f": f, "g": g}, {**opts, **warm})
        return self._warm

    def _one_callback(self, families, x, f, g, exact):
        """Every numpy row family as one ``NumpyCallback`` (values, Jacobians and Hessians
        stacked in the order the families were added, cached per point in the model), its
        slices substituted for the families' placeholders in f and g."""
        m, nx = self.model, self.model.nx
        names = [fam[0] for fam in families]
        sizes = [fam[1] for fam in families]
        hessian = exact and all(fam[4] is not None for fam in families)

        def val(v):
            return m.cached(v, "rows_v", lambda: np.concatenate(
                [np.asarray(fam[2](v), dtype=float).ravel() for fam in families]))

        def jac(v):
            return m.cached(v, "rows_j", lambda: np.vstack(
                [np.asarray(fam[3](v), dtype=float).reshape(n, nx) for fam, n in zip(families, sizes)]))

        def hess(v):
            return m.cached(v, "rows_h", lambda: np.concatenate(
                [np.asarray(fam[4](v), dtype=float).reshape(n, nx, nx) for fam, n in zip(families, sizes)]))

        self.row_families = names
        m.need_hessians = hessian            # limited-memory: the kernels skip the Hessians
        cb = NumpyCallback("_".join(names), nx, sum(sizes), val, jac, hess if hessian else None)
        self.keep.append(cb)
        y = cb(x)
        edges = np.cumsum([0] + sizes)
        defs = [y[int(a):int(b)] for a, b in zip(edges[:-1], edges[1:])]
        f, g = ca.substitute([f, g], [fam[5] for fam in families], defs)
        return f, g

    # ------------------------------------------------------------ symbolic pieces
    def _G_symbolic(self, x, G0):
        comps, free = [], list(self.free)
        for k in range(len(G0)):
            comps.append(x[free.index(k)] if k in free else ca.MX(float(G0[k])))
        return comps

    @staticmethod
    def _A_symbolic(lp, G):
        # the same terms as ClosedLoop.A: bilinear G_sys G_j P_j, linear G_j E_j (estimators
        # and low-pass filters)
        A = ca.DM(lp.A0)
        for j, k in enumerate(lp.i_bil):
            A = A + G[0] * G[int(k)] * ca.DM(lp.P[j])
        for j, k in enumerate(lp.i_lin):
            A = A + G[int(k)] * ca.DM(lp.E[j])
        return A

    def _stiffness_symbolic(self, G):
        lp = self.problem.loop
        if "Thm" not in lp.structure.position:
            return None
        j = lp.structure.position.index("Thm")
        return float(lp.plant.B[0] * lp.plant.T[0, 0]) * G[0] * G[int(lp.i_pos[j])]

    @staticmethod
    def _tril(v, N):
        M = ca.MX(N, N)
        k = 0
        for i in range(N):
            for j in range(i + 1):
                M[i, j] = v[k]
                k += 1
        return M

    @staticmethod
    def _tril_vec(F, N):
        return ca.vertcat(*[F[i, j] for i in range(N) for j in range(i + 1)])

    # ------------------------------------------------------------ starting values
    def x0(self, G_start, s0=None):
        x = np.asarray(G_start, dtype=float)[self.free]
        x = np.clip(x, self.lbx[:len(x)], self.ubx[:len(x)])
        extra = []
        if self.minimise_max_real:
            extra.append([self.model.max_real(x) + 1.0])
        if self.formulation == "lyapunov" and not self.minimise_max_real:
            G = self.model.embed(x)
            for lp in self.problem.loops:
                extra += self._lyap_start(lp, G)
        if self.objective == "gain_norm" and not self.minimise_max_real:
            extra.append(np.abs(x) + 1e-3)
        return np.concatenate([x] + [np.ravel(e) for e in extra]) if extra else x

    def _lyap_start(self, lp, G):
        from scipy.linalg import solve_continuous_lyapunov
        N = lp.n_states
        Ab = lp.A(G) - self.problem.max_real * np.eye(N)
        c = max(0.0, float(np.max(np.linalg.eigvals(Ab).real))) + 1.0
        P = solve_continuous_lyapunov((Ab - c * np.eye(N)).T, -np.eye(N))
        P = 0.5 * (P + P.T)
        w, U = np.linalg.eigh(P)
        P = (U * np.maximum(w, 1e-9)) @ U.T
        Q = -(Ab.T @ P + P @ Ab)
        w, U = np.linalg.eigh(0.5 * (Q + Q.T))
        Q = (U * np.maximum(w, 1e-9)) @ U.T
        Lm, Rm = np.linalg.cholesky(P), np.linalg.cholesky(Q)
        # row-major lower triangle, as in _tril
        idx = [(i, j) for i in range(N) for j in range(i + 1)]
        return [np.array([Lm[i, j] for i, j in idx]), np.array([Rm[i, j] for i, j in idx])]

    # ------------------------------------------------------------ run
    def run(self, G_start, max_real=None, window=None, warm=False):
        """One IPOPT run from G_start: dict with x (free gains), G, ret, iterations, time.

        ``max_real`` replaces the problem's bound on the eigenvalue rows (continuation);
        ``window`` = (lows, highs) the estimator sub-windows (``resplit_window``); ``warm``:
        with ``warm_solver``."""
        ubg = self.ubg.copy()
        lbg = self.lbg
        if max_real is not None and self.eig_slice is not None:
            ubg[self.eig_slice] = max_real
        if window is not None and self.window_slice is not None:
            lbg = self.lbg.copy()
            lbg[self.window_slice], ubg[self.window_slice] = window
        x0 = self.x0(G_start)
        nxg = self.model.nx
        x0[:nxg] = np.clip(_undegenerate(self.model, x0[:nxg]), self.lbx[:nxg], self.ubx[:nxg])
        self.model.reset_tracking()
        self._cands = []
        self.model.on_iterate = self._record if self.eig_slice is not None else None
        self._ubg_run, self._lbg_run = ubg, lbg
        if self._stall is not None:
            self._stall.reset()
        t0 = time.perf_counter()
        ev0 = self.model.evals
        try:
            solver = self.warm_solver if warm else self.solver
            sol = solver(x0=x0, lbx=self.lbx, ubx=self.ubx, lbg=lbg, ubg=ubg)
            stats = solver.stats()
            t_eval = sum(v for k, v in stats.items() if k.startswith("t_wall_nlp"))
            X = np.asarray(sol["x"]).ravel()
            f = float(sol["f"])
            g = np.asarray(sol["g"]).ravel()
            ret = stats.get("return_status", "unknown")
            iters = int(stats.get("iter_count", 0))
            if ret == "User_Requested_Stop" and self._stall is not None and self._stall.stopped_at is not None:
                ret += f" ({self._stall.describe()})"
        except RuntimeError as exc:          # a callback raised or IPOPT gave up hard
            X, f, g, ret, iters = x0, np.nan, np.full(len(self.lbg), np.nan), f"error: {exc}", 0
            t_eval = 0.0
        wall = time.perf_counter() - t0
        self.model.on_iterate = None
        self._best = self._best_checked()
        xg = X[:self.model.nx]
        viol = self._violation(g, ubg, lbg)
        return IpoptRun(x=xg, G=self.model.embed(xg), f=f, ret=ret, iterations=iters, time=wall,
                        t_eval=min(t_eval, wall), violation=viol, nfev=self.model.evals - ev0,
                        s=float(X[self.model.nx]) if self.minimise_max_real else None,
                        best_iterate=self._best)

    def objective_value(self, x) -> float:
        """The NLP's objective at gains x (log PI, gain norm or -stiffness), in numpy."""
        if self.objective == "sensitivity":
            v = self.model.pi_value(x)
            if not self.log_pi:
                return float(v) if np.isfinite(v) else np.inf
            return float(np.log(v)) if v > 0 else np.inf
        G = self.model.embed(x)
        if self.objective == "gain_norm":
            return float(np.sum(np.abs(x)))
        if self.objective == "stiffness":
            return -self.problem.loop.position_stiffness(G)
        return np.inf

    def _record(self, x):
        """Keep the best feasible accepted iterate: an interior-point run may pass through
        feasible points and end outside (iteration limit, restoration); the best feasible
        iterate it visited is still a valid (``feasible``) answer."""
        rows = self.model.eig_values(x)
        if np.max(rows) > self._ubg_run[self.eig_slice][0] + FEAS_TOL:
            return
        f = self.objective_value(x)
        if np.isfinite(f):
            self._cands.append((f, self.model.embed(x)))    # fully checked after the run

    def _best_checked(self):
        for f, G in sorted(self._cands, key=lambda c: c[0]):
            if _feasible(self.problem, G, self.model):
                return (f, G)
        return None

    def _estimator_rule_holds(self, X) -> bool:
        """The recheck's estimator rule at the iterate X (gains first), the very test
        ``problem.evaluate`` applies (``problem.estimator_rule``: the estimator eigenvalues
        identified by their shares inside the window with shares > 1/2, and the floor on the
        lowest pair). The NLP's window and share rows follow the eigenvalues they started on,
        so an iterate can meet them while the recheck identifies other eigenvalues (two
        estimator poles merged into a pair, finding 2 of docs/nlp.md "Speed")."""
        spec = self.model.spectrum_at(X[:self.model.nx])
        return not any(violated for _, _, violated in estimator_rule(self.problem, spec, FEAS_TOL))

    def _violation(self, g, ubg=None, lbg=None):
        if not np.all(np.isfinite(g)):
            return np.inf
        ubg = self.ubg if ubg is None else ubg
        lbg = self.lbg if lbg is None else lbg
        v = np.maximum(lbg - g, 0.0) + np.maximum(g - ubg, 0.0)
        return float(np.max(v)) if len(v) else 0.0


#: min-PI strategies of ``solve`` (``solver_options: {strategy: ...}``), see _strategy_runs;
#: the first is the default
STRATEGIES = ("gauss-newton-first", "exact-first")
#: iterations of the Gauss-Newton stage of gauss-newton-first (``gauss_newton_max_iter``)
GAUSS_NEWTON_MAX_ITER = 100


def _phase1(problem, pre, G):
    """Phase 1 from G when any eigenvalue is within PHASE1_MARGIN / 2 of max_real (or beyond):
    (the point to go on from, the phase-1 run or None). The point is phase 1's end even if not
    yet feasible (the closest point it found), G itself if that end is not finite."""
    if pre is None or _max_real(problem, G) <= problem.max_real - PHASE1_MARGIN / 2:
        return G, None
    r1 = pre.run(G)
    return (r1["G"] if np.all(np.isfinite(r1["G"])) else G), r1


def _strategy_runs(problem, main, pre, Gs, strategy, fallback, alt_builder):
    """Phase-2 runs of one start; returns (the best run, every run in order).

    gauss-newton-first (default): the NLP with the Gauss-Newton PI Hessian (positive
    semidefinite: robust far from a minimum, slow near one) for at most
    ``gauss_newton_max_iter`` (100) iterations, then an exact-Hessian polish of its end point
    (pushed 0.2 1/s inside by phase 1 first; Newton's fast local convergence certifies the
    optimum); the exact-Hessian run from Gs as well unless the best run so far is certified.
    exact-first: the exact-Hessian run from Gs; when it does not certify (and ``fallback``),
    the Gauss-Newton NLP from Gs and the polish of its end point. The best run wins
    (``_pick``). Only min-PI problems with exact Hessians have the two variants; everything
    else is one run of ``main``."""
    tries, cands = [], []          # every run in order; the phase-2 runs that may win

    def add(r, label=None):
        if label:
            r["label"] = label
        tries.append(r)
        cands.append(r)
        return r

    def exact(label=None):
        return add(_assess(problem, main, main.run(Gs)), label)

    def gauss_newton_then_polish(label):
        alt = alt_builder()
        ra = add(_assess(problem, alt, alt.run(Gs)), label)
        if not (ra["feasible"] and np.all(np.isfinite(ra["G"]))):
            return
        G, r1 = _phase1(problem, pre, ra["G"])
        if r1 is not None:
            r1["label"] = "polish phase 1"
            tries.append(r1)
        add(_assess(problem, main, main.run(G)), "exact-Hessian polish")

    two = main.objective == "sensitivity" and main.model.pi_hessian == "exact" and main.hessian == "exact"
    if not two or strategy == "exact-first":
        r = exact()
        if two and fallback and not _succeeded(r):
            gauss_newton_then_polish("fallback, Gauss-Newton PI Hessian")
    else:
        gauss_newton_then_polish("Gauss-Newton PI Hessian")
        good = [c for c in cands if c["feasible"]]
        if not good or not _succeeded(_pick(good)):
            # nothing certified, or the certified polish is worse than an uncertified point
            # (phase 1 moved it into another basin): the exact run from Gs as well
            exact("exact Hessian")
    good = [c for c in cands if c["feasible"]]
    best = _pick(good) if good else min(cands, key=lambda c: c["violation"])
    return best, tries


def _pick(runs):
    """The feasible run with the lowest objective; a certified (optimal) one when it is within
    1e-6 (relative) of that, because an uncertified point with a lower PI is the better design.
    Runs with a non-finite objective count only when no run has a finite one."""
    finite = [r for r in runs if np.isfinite(r["f"])]
    if not finite:
        return min(runs, key=lambda r: not _succeeded(r))
    runs = finite
    f_best = min(r["f"] for r in runs)
    near = [r for r in runs if r["f"] <= f_best + 1e-6 * max(1.0, abs(f_best))]
    return min(near, key=lambda r: (not _succeeded(r), r["f"]))


def _succeeded(r) -> bool:
    """IPOPT's strict test (Solve_Succeeded) on a feasible run: what the strategies aim for."""
    return r["hint"] == "optimal" and r["ret"] == "Solve_Succeeded"


def _assess(problem, builder, r):
    """Mark a run feasible/optimal by the independent check; a run that ended outside the
    feasible set (or worse than a feasible point it visited) returns that best feasible
    iterate instead, never claiming optimality for it."""
    feas = r["violation"] <= FEAS_TOL and _feasible(problem, r["G"], builder.model)
    r["feasible"] = feas
    r["hint"] = _hint(r["ret"], feas)
    bi = r.get("best_iterate")
    f_end = builder.objective_value(r["x"]) if np.all(np.isfinite(r["x"])) else np.inf
    if bi is not None and (not feas or bi[0] < f_end - 1e-6 * max(1.0, abs(f_end))):
        r.update({"G": bi[1], "f": bi[0], "feasible": True, "violation": 0.0,
                  "hint": "feasible", "ret": r["ret"] + " (best feasible iterate returned)"})
    return r


def _bounds(problem: DesignProblem, gain_bound):
    """Gain bounds of the NLP: the configured ones, else +-gain_bound (estimators (1e-3, bound])."""
    lo, hi = problem.bounds_arrays()
    if gain_bound is not None:
        for i, k in enumerate(problem.names):
            if k in problem.bounds or k in problem.fixed:
                continue
            lo[i] = max(lo[i], -gain_bound)
            hi[i] = min(hi[i], gain_bound)
    return lo, hi


def _max_real(problem, G) -> float:
    return max(float(np.max(np.linalg.eigvals(lp.A(G)).real)) for lp in problem.loops)


#: IPOPT's own convergence tests (its KKT test at ``tol``, or at ``acceptable_tol`` for
#: ``acceptable_iter`` iterations); ``make_result`` adds the independent KKT certificate
CONVERGED = ("Solve_Succeeded", "Solved_To_Acceptable_Level")


def _hint(ret: str, feasible: bool) -> str:
    if ret in CONVERGED and feasible:
        return "optimal"
    if ret in ("Infeasible_Problem_Detected", "Restoration_Failed") and not feasible:
        return "infeasible"
    if ret.startswith("error:"):
        return "failed"
    return "feasible" if feasible else "not_converged"


@dataclass
class IpoptOptions:
    """Settings of ``solve`` (``solver_options`` of the design config, or keywords), in the
    style of the reference iterator's ``reference.Options``. Every other key of
    ``solver_options`` that no solver of the project knows is an IPOPT option (``ipopt``);
    keys of the other solvers (scipy's ``maxiter``/``ftol``, the reference's fields and its
    ``reference:`` mapping) are theirs and skipped here. An IPOPT option IPOPT does not know is
    a ConfigError naming ``solver_options.<key>`` (exit 2)."""

    formulation: str = "eig"
    #: phase 1 (None: on, except for min gain norm with the window or the floor, see _solve)
    phase1: bool | None = None
    phase1_hessian: str = "limited-memory"
    phase1_reg: float = 0.0
    hessian: str = "exact"
    #: |G| bound of the gains without a configured bound (None: off)
    gain_bound: float | None = DEFAULT_GAIN_BOUND
    #: random starts / seed of this solve (None: the config's ``multistart``)
    multistart: int | None = None
    seed: int | None = None
    tracking: bool = True
    log_pi: bool = True
    pi_hessian: str = "exact"
    strategy: str = "gauss-newton-first"
    gauss_newton_max_iter: int = 100            # GAUSS_NEWTON_MAX_ITER
    fallback: bool = True
    lyapunov_eps: float = 1e-3
    noise_bandwidth: float = NOISE_BANDWIDTH_RAD_S
    verbose: bool = False
    #: no feasible start: gather the evidence an ``infeasible`` status needs (10 NLP runs)
    infeasibility_evidence: bool = True
    #: stop a run once its best feasible objective has not improved (by ``stall_tol``,
    #: relative) for this many iterations (None: off; a multistart's runs set it,
    #: ``multistart.capped_options``); ``nlp_callbacks.StallStop``
    stall_iterations: int | None = None
    stall_tol: float = 1e-4
    #: ... and once this many iterates in a row, feasible or not, have not improved the best
    #: objective of the valid iterates (None: off; a multistart's random starts and a sweep's
    #: neighbour starts set it, ``multistart.RANDOM_START_STALL_VALID``)
    stall_valid_iterations: int | None = None
    #: continuation in model order: ``auto``, false or a list of mode counts (``order_ladder``)
    order_continuation: object = "auto"
    #: the start is a coarser model's answer: IPOPT starts warm (``_solve_by_order``; set by
    #: ``multistart``'s refinement of its coarse answers)
    order_warm_start: bool = False
    #: IPOPT's own options (``max_iter``, ``tol`` ...)
    ipopt: dict = field(default_factory=dict)

    @classmethod
    def build(cls, problem: DesignProblem, options: dict | None = None) -> "IpoptOptions":
        from ..config import Ctx
        from ..errors import ConfigError
        from .options_check import SCHEMA, other_solver_keys

        opts = dict(problem.solver_options or {})
        opts.update(options or {})
        known = {f.name for f in fields(cls)} - {"ipopt"}
        mine = {k: opts.pop(k) for k in list(opts) if k in known}
        others = other_solver_keys()
        ipopt = {k: v for k, v in opts.items() if k not in others and k != "reference"}
        o = cls(**mine, ipopt=ipopt)
        if o.phase1 is None:
            with_rows = problem.estimator_window is not None or problem.min_imag_lowest is not None
            o.phase1 = not (problem.objective == "gain_norm" and with_rows)
        o.multistart = int(problem.multistart if o.multistart is None else o.multistart)
        o.seed = int(problem.seed if o.seed is None else o.seed)
        o.gain_bound = None if o.gain_bound is None else float(o.gain_bound)
        choices = {"formulation": ("eig", "lyapunov"), "strategy": STRATEGIES, "pi_hessian": PI_HESSIANS,
                   "hessian": ("exact", "limited-memory"), "phase1_hessian": ("exact", "limited-memory")}
        for k, vals in choices.items():
            if getattr(o, k) not in vals:
                raise ConfigError(f"unknown {k} {getattr(o, k)!r} (one of {', '.join(vals)})",
                                  file=problem.source, key=f"solver_options.{k}")
        ctx = Ctx(problem.source, "solver_options")
        for k in ("gauss_newton_max_iter", "stall_iterations", "stall_tol", "stall_valid_iterations",
                  "order_continuation"):
            if isinstance(getattr(o, k), np.integer):        # a keyword caller's numpy integer
                setattr(o, k, int(getattr(o, k)))
            SCHEMA[k](getattr(o, k), ctx.sub(k))            # keywords too, as in a config
        g = o.gauss_newton_max_iter
        if "max_iter" in ipopt:             # a user's iteration cap caps this stage too
            o.gauss_newton_max_iter = min(int(g), int(ipopt["max_iter"]))
        return o


def check_ipopt_options(problem: DesignProblem, options=None) -> None:
    """Bad solver options of ``problem`` and ``options`` as one ConfigError naming the key, before
    any run: the design's own keys through ``IpoptOptions.build``, the IPOPT ones on a
    one-variable NLP (a few milliseconds). A batch of starts calls it first, so that a key IPOPT
    does not know is said once, not once per failed start (``multistart``, ``sweep``)."""
    o = IpoptOptions.build(unit_gsys(problem), options)
    if not o.ipopt:
        return
    try:
        _probe_ipopt(o.ipopt)
    except RuntimeError:
        _name_rejected_option(problem, o.ipopt)


def _probe_ipopt(ipopt_opts: dict) -> None:
    """IPOPT with these options on a one-variable NLP (RuntimeError when it rejects one)."""
    x = ca.MX.sym("x")
    ca.nlpsol("probe", "ipopt", {"x": x, "f": x ** 2},
              {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
               **{(k if "." in k else f"ipopt.{k}"): v for k, v in ipopt_opts.items()}})(x0=1.0)


def _name_rejected_option(problem: DesignProblem, ipopt_opts: dict):
    """The NLP build failed with IPOPT options given: find the one IPOPT rejects (each alone on
    a one-variable NLP) and raise a ConfigError naming it; return if all are accepted."""
    from ..errors import ConfigError
    for k, v in ipopt_opts.items():
        try:
            _probe_ipopt({k: v})
        except RuntimeError as exc:
            raise ConfigError(f"IPOPT rejected this option: {str(exc).splitlines()[-1][:200]}",
                              file=problem.source, key=f"solver_options.{k}") from None


def _feasible(problem, G, model=None, tol=FEAS_TOL) -> bool:
    """Own feasibility check of a gain vector, on every plant, with every configured constraint."""
    from .problem import evaluate
    ok = evaluate(problem, G, tol=tol).feasible
    if ok:      # the noise gains again at the solver's own sensor bandwidth
        om = model.omega_n if model is not None else NOISE_BANDWIDTH_RAD_S
        ok = all(noise_gain(lp, G, om, channels=channels) <= bound * (1 + 1e-6) + tol
                 for _, _, bound, channels in noise_limits(problem) for lp in problem.loops)
    return ok


#: the evidence runs floor s this far (1/s) below max_real: reaching it answers the question
EVIDENCE_FLOOR_MARGIN = 0.05


def best_max_real(problem: DesignProblem, starts=None, gain_bound=DEFAULT_GAIN_BOUND, hessian="exact",
                  stop_at: float | None = None, **ipopt_opts):
    """Smallest max Re(lambda) over all plants the NLP reaches within the gain bounds.

    minimise s subject to Re lambda_i(G) <= s (all i, all plants), gains within bounds and
    fixed values. Returns (max_real, G, ipopt return status) of the best of ``starts``
    (default: the problem's start). A local answer: it shows what the NLP can reach.

    ``stop_at``: the question is only "can max Re(lambda) reach stop_at?" -- s is floored just
    below it (each run stops there) and no further start runs once one got there. Evidence of
    infeasibility asks exactly that; it made a failed scipy solve on the experimental preset
    take 38 s (ten full runs), against about 1 s for the solve itself.
    """
    ipopt_opts = {"max_iter": 200, **ipopt_opts}
    s_floor = -np.inf if stop_at is None else float(stop_at) - EVIDENCE_FLOOR_MARGIN
    b = _Builder(problem, problem.objective, "eig", ipopt_opts, NOISE_BANDWIDTH_RAD_S, 1e-3,
                 minimise_max_real=True, gain_bound=gain_bound, hessian=hessian, s_floor=s_floor)
    best = None
    for G0 in (starts or [problem.start_vector()]):
        if best is not None and stop_at is not None and best[0] <= stop_at:
            break
        G0 = np.asarray(G0, dtype=float)
        if np.all(np.isfinite(G0)):
            mr0 = _max_real(problem, G0)
            if best is None or mr0 < best[0]:
                best = (mr0, G0, "start")
        r = b.run(G0)
        mr = _max_real(problem, r["G"]) if np.all(np.isfinite(r["G"])) else np.inf
        if best is None or mr < best[0]:
            best = (mr, r["G"], r["ret"])
    return best


def infeasibility_evidence(problem: DesignProblem, starts=(), *, seed: int = 0, gain_bound=DEFAULT_GAIN_BOUND,
                           **ipopt_opts) -> dict:
    """The evidence an ``infeasible`` status needs (``problem.make_result``): the smallest
    max Re(lambda) ``best_max_real`` reaches from ``starts`` padded with seeded random starts to
    at least MIN_EVIDENCE_STARTS. Returns {"best_max_real", "starts", "gains", "bound", "ipopt_status"}."""
    from .problem import MIN_EVIDENCE_STARTS
    starts = [np.asarray(G, dtype=float) for G in starts if np.all(np.isfinite(G))]
    if len(starts) < MIN_EVIDENCE_STARTS:
        starts += random_starts(problem, MIN_EVIDENCE_STARTS - len(starts), seed + 104729)
    mr, Gb, ret = best_max_real(problem, starts, gain_bound=gain_bound, stop_at=problem.max_real, **ipopt_opts)
    return {"best_max_real": float(mr), "starts": len(starts), "gains": problem.loop.gains_dict(Gb),
            "bound": problem.max_real, "ipopt_status": ret,
            "stopped_at_bound": bool(mr <= problem.max_real)}


def solve(problem: DesignProblem, **options):
    """Design gains for ``problem`` with IPOPT (see ``_solve``), with single-threaded BLAS;
    a plant of more than ORDER_DIRECT_MAX_MODES modes by continuation in model order
    (``order_ladder``, ``_solve_by_order``)."""
    from .nlp_threads import single_thread_blas
    with single_thread_blas():
        ladder = order_ladder(problem, options)
        warm = bool({**(problem.solver_options or {}), **options}.get("order_warm_start", False))
        if ladder or warm:
            return _solve_by_order(problem, options, ladder, warm)
        return _solve(problem, **options)


#: continuation in model order (``solver_options.order_continuation``, default ``auto``): a
#: plant of at most this many beam modes is designed directly ...
ORDER_DIRECT_MAX_MODES = 6
#: ... a larger one first on its truncation to ORDER_FIRST_MODES modes, then on truncations
#: ORDER_RATIO times larger each (3, 10, 33, ...) below its own count, each from the previous
#: answer, and last on the whole plant from the last answer. Measured on the experimental
#: preset with the constraint set of configs/experimental.yaml (exact integrals, one run each,
#: docs/nlp.md "Continuation in model order"): with 12, 15, 20 and 25 modes this ladder ended
#: ``optimal`` at PI 97.96, 99.49, 121.4, 124.0 in 0.9-1.6 s, where the direct run ended
#: ``feasible`` at 9.5e5, 4516, 2.37e4, 5995 in 4.2-39 s; ratios 2 and 1.5 (3, 6, 12, ... and
#: 3, 4, 6, 9, ...) ended uncertified at 15, 20 and 25 modes
ORDER_FIRST_MODES = 3
ORDER_RATIO = 10.0 / 3.0
#: IPOPT from a coarser model's answer: the exact-Hessian run alone, IPOPT's barrier parameter
#: and bound push small, as from a sweep neighbour (``options_check.WARM_START_IPOPT``); each
#: key the caller or the config sets wins
ORDER_STEP_IPOPT = {"strategy": "exact-first", "fallback": False, **WARM_START_IPOPT}


def _plant_modes(problem: DesignProblem) -> int:
    return min(lp.plant.n_modes for lp in problem.loops)


def order_ladder(problem: DesignProblem, options=None) -> list:
    """The coarse mode counts a design of ``problem`` goes through before the whole plant
    (empty: designed directly). ``order_continuation`` (options first, then the config's
    ``solver_options``): ``auto`` (default; ORDER_DIRECT_MAX_MODES, ORDER_FIRST_MODES,
    ORDER_RATIO), ``false`` (off) or a list of mode counts, each below the plant's."""
    from ..config import Ctx
    from ..errors import ConfigError
    from .options_check import SCHEMA
    opts = {**(problem.solver_options or {}), **(options or {})}
    setting = opts.get("order_continuation", "auto")
    if setting is not None:              # a keyword caller's value too, as in a config
        setting = SCHEMA["order_continuation"](setting, Ctx(problem.source, "solver_options").sub("order_continuation"))
    n = _plant_modes(problem)
    if setting is False or setting is None:
        return []
    if setting is True or setting == "auto":
        if n <= ORDER_DIRECT_MAX_MODES:
            return []
        out = [ORDER_FIRST_MODES]
        while (nxt := int(round(out[-1] * ORDER_RATIO))) < n:
            out.append(nxt)
        return out
    counts = sorted(set(setting))              # a non-empty list of counts >= 1 (SCHEMA)
    if counts[-1] >= n:
        raise ConfigError(f"mode counts must be between 1 and the plant's {n} - 1, got {list(setting)}",
                          file=problem.source, key="solver_options.order_continuation")
    return counts


def coarse_problem(problem: DesignProblem, n_modes: int) -> DesignProblem:
    """``problem`` on its plants truncated to ``n_modes`` beam modes (``Plant.truncated``)."""
    from ..loop.closedloop import ClosedLoop
    return replace(problem, loops=[ClosedLoop(lp.plant.truncated(n_modes), lp.structure) for lp in problem.loops])


def _solve_by_order(problem: DesignProblem, options: dict, ladder: list, warm_start: bool = False):
    """Continuation in model order: ``problem`` on each coarse model of ``ladder`` in turn, the
    first from the problem's start (and its random starts), each next one and last the whole
    problem from the previous answer (ORDER_STEP_IPOPT, multistart 0). ``warm_start``: the
    problem's start is itself a coarser model's answer (``multistart``'s refinement), so the
    first stage starts warm too. When the whole problem's run from there fails, it runs again
    directly, as without continuation. The result is the whole problem's;
    ``extra["order_continuation"]`` lists the stages."""
    t0 = time.perf_counter()
    options = dict(options or {})
    base = {**options, "order_continuation": False, "order_warm_start": False}
    user = set_keys(options, problem.solver_options)
    warm = {**{k: v for k, v in ORDER_STEP_IPOPT.items() if k not in user}, **base, "multistart": 0,
            "infeasibility_evidence": False}
    G, stages, sums = (problem.start_vector() if warm_start else None), [], {"total_iterations": 0, "time_ipopt_runs_s": 0.0,
                                 "time_function_evaluations_s": 0.0, "time_ipopt_itself_s": 0.0}
    nfev = 0

    def run(q, modes, label):
        nonlocal nfev
        if G is None:
            r = _solve(q, **base)
        else:
            r = _solve(replace(q, start=q.loop.gains_dict(G), multistart=0), **warm)
        stages.append({"modes": modes, "from": label, "status": r.status, "pi": r.pi,
                       "iterations": r.extra.get("total_iterations", r.iterations),
                       "wall_time_s": r.wall_time_s})
        for k in sums:
            sums[k] += r.extra.get(k, 0)
        nfev += r.function_evaluations
        return r

    n = _plant_modes(problem)
    prev = "the start (a coarser model's answer)" if warm_start else "the start"
    for c in ladder:
        q = coarse_problem(problem, c)
        r = run(q, c, prev)
        if r.success:
            G, prev = q.loop.gains_vector(r.gains), f"the {c}-mode answer"
    r = run(problem, n, prev)
    if not r.success and G is not None:
        G = None
        r = run(problem, n, "the start (direct, the continuation's run failed)")
    extra = {**r.extra, **sums, "order_continuation": {"ladder": list(ladder) + [n], "stages": stages}}
    return replace(r, wall_time_s=time.perf_counter() - t0, iterations=sums["total_iterations"],
                    function_evaluations=nfev, extra=extra)


def _solve(problem: DesignProblem, **options):
    """Design gains for ``problem`` with IPOPT; returns a ``DesignResult`` (never raises for a
    failed solve). ``options`` (and ``problem.solver_options``): formulation (eig |
    lyapunov), phase1 (bool), phase1_hessian, phase1_reg, hessian (exact | limited-memory),
    gain_bound (default 100; None = off), multistart / seed (override the config),
    tracking, log_pi (variants for the formulation benchmark), pi_hessian (exact |
    gauss-newton), strategy (gauss-newton-first | exact-first, see _strategy_runs),
    gauss_newton_max_iter (100), fallback (exact-first only), lyapunov_eps,
    noise_bandwidth (rad/s), verbose; any other key is an IPOPT option (``max_iter``, ``tol``
    ...). An option IPOPT does not know is a ``ConfigError`` naming ``solver_options``."""
    t0 = time.perf_counter()
    problem = unit_gsys(problem)
    o = IpoptOptions.build(problem, options)
    try:
        main, pre = _builders(problem, o)
    except (ValueError, RuntimeError) as exc:
        if o.ipopt:
            _name_rejected_option(problem, o.ipopt)
        return make_result(problem, problem.start_vector(), solver="ipopt", status_hint="failed",
                           wall=time.perf_counter() - t0, iterations=0, message=f"NLP build: {exc}")
    starts = [problem.start_vector()] + random_starts(problem, o.multistart, o.seed)
    alt_builder = _GaussNewtonBuilder(problem, o)
    runs, totals = [], _Totals()
    for si, G0 in enumerate(starts):
        r = _run_start(problem, o, main, pre, alt_builder, si, G0, totals)
        runs.append(r)
        if o.verbose:
            log.info("  start %d: %s f=%.6g viol=%.2e it=%d", si, r.ret, r.f, r.violation,
                     r.iterations)
    good = [r for r in runs if r.feasible]
    best = _pick(good) if good else min(runs, key=lambda r: r.violation)
    hint = best.hint
    message = f"IPOPT: {best.ret}"
    extra = _extra(o, main, runs, good, best, totals)
    if not good:
        hint, message, more = _no_feasible_start(problem, o, starts, runs, message)
        extra.update(more)
    for _, detail, _, channels in noise_limits(problem):
        extra[detail] = [noise_gain(lp, best.G, o.noise_bandwidth, channels=channels) for lp in problem.loops]
    wall = time.perf_counter() - t0
    return make_result(problem, best.G, solver="ipopt", status_hint=hint, wall=wall,
                       iterations=best.iterations_all, message=message, nfev=totals.nfev,
                       extra=extra)


def _builders(problem: DesignProblem, o: IpoptOptions):
    """The NLPs of a solve: (the problem's, phase 1's penalty NLP or None without phase 1).
    Raises ValueError / RuntimeError when CasADi cannot build them (a bad IPOPT option too)."""
    variant = {"tracking": o.tracking, "log_pi": o.log_pi, "pi_hessian": o.pi_hessian}
    main = _Builder(problem, problem.objective, o.formulation, o.ipopt, o.noise_bandwidth,
                    o.lyapunov_eps, gain_bound=o.gain_bound, hessian=o.hessian, stall=_stall(o), **variant)
    pre = _Builder(problem, "penalty", o.formulation, o.ipopt, o.noise_bandwidth, o.lyapunov_eps,
                   gain_bound=o.gain_bound, hessian=o.phase1_hessian, reg=float(o.phase1_reg),
                   **variant) if o.phase1 else None
    return main, pre


def _stall(o: IpoptOptions):
    """(feasible window, tol, valid window) of the stall stop, or None when both are off."""
    if o.stall_iterations is None and o.stall_valid_iterations is None:
        return None
    return (o.stall_iterations, float(o.stall_tol), o.stall_valid_iterations)


class _GaussNewtonBuilder:
    """The problem's NLP with the Gauss-Newton PI Hessian, built once, when first called for
    (the ``alt_builder`` of ``_strategy_runs``)."""

    def __init__(self, problem: DesignProblem, o: IpoptOptions):
        self.problem, self.o = problem, o
        self._built = None

    def __call__(self) -> "_Builder":
        if self._built is None:
            o = self.o
            opts_gn = dict(o.ipopt)
            if o.strategy == "gauss-newton-first" and o.gauss_newton_max_iter is not None:
                opts_gn["max_iter"] = int(o.gauss_newton_max_iter)  # the exact polish finishes the job
            self._built = _Builder(self.problem, self.problem.objective, o.formulation, opts_gn,
                                   o.noise_bandwidth, o.lyapunov_eps, gain_bound=o.gain_bound,
                                   hessian=o.hessian, tracking=o.tracking, log_pi=o.log_pi,
                                   pi_hessian="gauss-newton", stall=_stall(o))
        return self._built


@dataclass
class _Totals:
    """Sums over every IPOPT run of a solve (all starts, all phases)."""

    iterations: int = 0
    nfev: int = 0
    #: wall time inside the runs, and of it in function evaluations (s)
    t_runs: float = 0.0
    t_evals: float = 0.0


#: at most this many re-splits of the estimator sub-windows after a run (``resplit_window``)
RESPLIT_ROUNDS = 3
#: ... each a warm start (``_Builder.warm_solver``)
RESPLIT_WARM = True
#: an estimator pole this close (1/s) to an inner sub-window edge sits on it
EDGE_TOL = 1e-5


def resplit_window(problem: DesignProblem, G, current):
    """New estimator sub-windows when an estimator pole of G sits on an inner edge of
    ``current`` = (lows, highs) (rightmost sub-window first), else None.

    The window is split into one sub-window per estimator pole so that the poles cannot pass
    each other and merge into a pair (``NLPModel.window_bounds``). An inner edge is a
    restriction of the formulation, not of the problem: a pole on one is not at a KKT point of
    the problem (kkt.kkt_check), and IPOPT stops there. The new inner edges are the midpoints
    between neighbouring poles, so every pole starts inside its own sub-window again and the
    run can go on from G; None when two poles are already within 1e-3 1/s (they would merge)."""
    lows, highs = (list(map(float, v)) for v in current)
    n = len(lows)
    if n < 2:
        return None
    r = sorted(estimator_window_eigs(problem.loop, eigen(problem.loop.A(G))), reverse=True)[:n]
    if len(r) < n:
        return None
    on_inner = any(abs(r[k] - highs[k]) < EDGE_TOL for k in range(1, n)) or \
        any(abs(r[k] - lows[k]) < EDGE_TOL for k in range(n - 1))
    if not on_inner or min(r[k] - r[k + 1] for k in range(n - 1)) < 1e-3:
        return None
    mids = [0.5 * (r[k] + r[k + 1]) for k in range(n - 1)]
    return [*mids, lows[-1]], [highs[0], *mids]


def _resplit_runs(problem, main, r):
    """Up to RESPLIT_ROUNDS runs of ``main`` from the best run's point with re-split estimator
    sub-windows (``resplit_window``), each kept when it is feasible and lowers the objective."""
    if main.window_slice is None or not r.feasible or not np.all(np.isfinite(r.G)):
        return r, []
    cur = (main.lbg[main.window_slice], main.ubg[main.window_slice])      # the NLP's own split
    tries = []
    for k in range(RESPLIT_ROUNDS):
        new = resplit_window(problem, r.G, cur)
        if new is None:
            break
        rr = _assess(problem, main, main.run(r.G, window=new, warm=RESPLIT_WARM))
        rr.label = f"estimator sub-windows re-split {k + 1}"
        tries.append(rr)
        if not (rr.feasible and np.isfinite(rr.f) and rr.f < r.f - 1e-9 * max(1.0, abs(r.f))):
            break
        r, cur = rr, new
    return r, tries


def _run_start(problem, o: IpoptOptions, main, pre, alt_builder, si: int, G0, totals: _Totals) -> IpoptRun:
    """Phase 1 (when needed) and the strategy's phase-2 runs from start ``si``: the start's best
    run, with the phases that led there and their totals; ``totals`` gathers them too."""
    phases = []
    Gs, r1 = _phase1(problem, pre, G0)
    if r1 is not None:
        phases.append(r1)
    r, tries = _strategy_runs(problem, main, pre, Gs, o.strategy, bool(o.fallback), alt_builder)
    phases += tries
    if main.objective == "sensitivity" and problem.estimator_window is not None:
        r, more = _resplit_runs(problem, main, r)
        phases += more
    for p in phases:
        totals.iterations += p.iterations
        totals.nfev += p.nfev
    r.start_index = si
    r.phases = [((p.label + ": " if p.label else "") + p.ret, p.iterations) for p in phases]
    totals.t_runs += sum(p.time for p in phases)
    totals.t_evals += sum(p.t_eval for p in phases)
    r.iterations_all = sum(p.iterations for p in phases)
    r.time_all = sum(p.time for p in phases)
    return r


def _extra(o: IpoptOptions, main, runs, good, best, totals: _Totals) -> dict:
    """``DesignResult.extra`` of an IPOPT solve: the chosen run, counts over the starts and the
    wall time inside IPOPT runs, split: function evaluations (the numpy callbacks, CasADi's own
    count) and the rest (IPOPT's algorithm and CasADi's glue)."""
    return {"formulation": o.formulation, "hessian": main.hessian, "ipopt_status": best.ret,
            "objective_value": best.f, "starts": len(runs), "feasible_starts": len(good),
            "optimal_starts": sum(r.hint == "optimal" for r in runs),
            "best_start": best.start_index, "phases": best.phases,
            "G_sys_fixed": main.sys_fixed, "total_iterations": totals.iterations,
            "gain_bound": o.gain_bound,
            "time_ipopt_runs_s": totals.t_runs, "time_function_evaluations_s": totals.t_evals,
            "time_ipopt_itself_s": totals.t_runs - totals.t_evals}


def _no_feasible_start(problem, o: IpoptOptions, starts, runs, message: str):
    """No start gave a feasible point: (status hint, message, extra keys).

    With ``infeasibility_evidence``, ask the NLP how far left it can push the spectrum
    (minimise s s.t. Re lambda_i <= s) from >= MIN_EVIDENCE_STARTS starts: ``infeasible`` only
    when even that stays right of max_real (a local statement: from these starts, within these
    bounds); otherwise, or without the evidence, ``not_converged``."""
    if not o.infeasibility_evidence:
        return "not_converged", message, {}
    try:
        evd = infeasibility_evidence(problem, [starts[0]] + [r.G for r in runs][:3], seed=o.seed,
                                     gain_bound=o.gain_bound, **o.ipopt)
    except RuntimeError as exc:
        return "not_converged", message + f"; no infeasibility evidence: {exc}", {}
    more = {"infeasibility_evidence": evd, "best_max_real": evd["best_max_real"],
            "best_max_real_gains": evd["gains"]}
    message += (f"; smallest max Re(lambda) the NLP reaches from {evd['starts']} starts: "
                f"{evd['best_max_real']:.6g} (needed {problem.max_real})")
    return "infeasible", message, more
