"""CasADi callbacks around numpy functions with exact (analytic) derivatives.

Eigenvalues of a nonsymmetric matrix are not a CasADi operation, so the eigenvalue
constraints, the sensitivity PI, the estimator-window eigenvalues and the noise H2 gain are
evaluated in numpy (``beamnlp.spectral.eigen``) and handed to CasADi as ``Callback`` objects
that provide their Jacobian as a second ``Callback`` and, when given ``hess``, the Jacobian of
that as a third (then IPOPT can use exact Hessians; the noise gain has none, so with it IPOPT
runs with ``hessian_approximation: limited-memory``). They cannot be ``expand``-ed (CasADi
docs). All three evaluate through ``eval_buffer`` (numpy views on CasADi's buffers), about a
third of the per-call overhead of ``eval`` with DM conversions.
"""
from __future__ import annotations

import logging

import casadi as ca
import numpy as np

log = logging.getLogger(__name__)

#: numerical failures expected at extreme points (non-finite gains, overflowing matrices);
#: a callback meeting one returns NaN (IPOPT then backs off or stops with a failed status)
#: and logs one line; anything else is a programming error and propagates
NUMERICAL_ERRORS = (np.linalg.LinAlgError, FloatingPointError, OverflowError, ZeroDivisionError)


def _frozen(buf) -> np.ndarray:
    """A read-only copy of a CasADi input buffer: the model may then recognise the same point
    by identity (``NLPModel._point``) as every row family of one callback evaluates it."""
    x = np.frombuffer(buf, dtype=np.float64).copy()
    x.flags.writeable = False
    return x


class _Reporter:
    """One log line per callback family (a function, its Jacobian and Hessian) and solve."""

    def __init__(self, name):
        self.name, self.count = name, 0

    def guard(self, x, res_buf, compute):
        try:
            out = compute()
        except NUMERICAL_ERRORS + (ValueError,) as exc:
            if isinstance(exc, ValueError) and np.all(np.isfinite(x)):
                raise                    # a ValueError at a finite point is a bug, not numerics
            self.count += 1
            if self.count == 1:
                log.warning("design callback %r: %s at a %s point; returning NaN (the solver "
                            "backs off or reports the run as failed)", self.name,
                            type(exc).__name__, "finite" if np.all(np.isfinite(x)) else "non-finite")
            np.frombuffer(res_buf, dtype=np.float64)[:] = np.nan
            return 0
        np.frombuffer(res_buf, dtype=np.float64)[:] = out
        return 0


class _Hessian(ca.Callback):
    """Jacobian of :class:`_Jacobian`: d vec(J) / dx (column-major vec) and d vec(J) / d y = 0."""

    def __init__(self, name, nx, ny, hess, opts=None, reporter=None):
        ca.Callback.__init__(self)
        self.nx, self.ny, self.hess = nx, ny, hess
        self.reporter = reporter or _Reporter(name)
        self.construct(name, dict(opts or {}))

    def get_n_in(self):
        return 3

    def get_n_out(self):
        return 2

    def get_sparsity_in(self, i):
        return [ca.Sparsity.dense(self.nx, 1), ca.Sparsity.dense(self.ny, 1),
                ca.Sparsity.dense(self.ny, self.nx)][i]

    def get_sparsity_out(self, i):
        if i == 0:
            return ca.Sparsity.dense(self.ny * self.nx, self.nx)
        return ca.Sparsity(self.ny * self.nx, self.ny)

    def has_eval_buffer(self):
        return True

    def eval_buffer(self, arg, res):
        # buffers, not DM conversions (about 3x less overhead per call); column-major
        x = _frozen(arg[0])

        def compute():
            H = np.asarray(self.hess(x), dtype=float).reshape(self.ny, self.nx, self.nx)
            # row i + ny * k of vec(J) is dy_i/dx_k; column l is d/dx_l
            return H.transpose(1, 0, 2).reshape(self.ny * self.nx, self.nx).ravel(order="F")
        return self.reporter.guard(x, res[0], compute)


class _Jacobian(ca.Callback):
    """d out / d x of a :class:`NumpyCallback` (inputs: x and the nominal output)."""

    def __init__(self, name, nx, ny, jac, opts=None, hess=None, reporter=None):
        ca.Callback.__init__(self)
        self.nx, self.ny, self.jac, self.hessfun = nx, ny, jac, hess
        self.reporter = reporter or _Reporter(name)
        self._hess = None
        self.construct(name, dict(opts or {}))

    def has_jacobian(self):
        return self.hessfun is not None

    def get_jacobian(self, name, inames, onames, opts):
        self._hess = _Hessian(name, self.nx, self.ny, self.hessfun, opts, self.reporter)
        return self._hess

    def get_n_in(self):
        return 2

    def get_n_out(self):
        return 1

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(self.nx, 1) if i == 0 else ca.Sparsity.dense(self.ny, 1)

    def get_sparsity_out(self, i):
        return ca.Sparsity.dense(self.ny, self.nx)

    def has_eval_buffer(self):
        return True

    def eval_buffer(self, arg, res):
        x = _frozen(arg[0])
        return self.reporter.guard(
            x, res[0], lambda: np.asarray(self.jac(x), dtype=float).reshape(self.ny, self.nx).ravel(order="F"))


class NumpyCallback(ca.Callback):
    """y = fun(x) (x in R^nx, y in R^ny) with Jacobian jac(x) of shape (ny, nx) and, optionally,
    second derivatives hess(x) of shape (ny, nx, nx) (then IPOPT can use exact Hessians).

    Keep a Python reference to the instance for as long as the NLP lives (CasADi holds only
    a weak one); the Jacobian callback is kept on the instance for the same reason.
    """

    def __init__(self, name, nx, ny, fun, jac, hess=None):
        ca.Callback.__init__(self)
        self.nx, self.ny, self.fun, self.jacfun, self.hessfun = nx, ny, fun, jac, hess
        self._jac = None
        self.reporter = _Reporter(name)
        self.construct(name, {"enable_fd": False})

    def get_n_in(self):
        return 1

    def get_n_out(self):
        return 1

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(self.nx, 1)

    def get_sparsity_out(self, i):
        return ca.Sparsity.dense(self.ny, 1)

    def has_eval_buffer(self):
        return True

    def eval_buffer(self, arg, res):
        x = _frozen(arg[0])
        return self.reporter.guard(x, res[0], lambda: np.asarray(self.fun(x), dtype=float).ravel())

    def has_jacobian(self):
        return True

    def get_jacobian(self, name, inames, onames, opts):
        self._jac = _Jacobian(name, self.nx, self.ny, self.jacfun, opts, self.hessfun, self.reporter)
        return self._jac


class StallStop(ca.Callback):
    """IPOPT's ``iteration_callback``: asks IPOPT to stop (``User_Requested_Stop``) once
    ``window`` feasible iterates in a row have not improved the run's best feasible objective
    by more than ``rel_tol`` (relative, at least ``rel_tol`` absolute). Infeasible iterates
    neither count nor reset the count: a run that leaves the feasible set and comes back lower
    is exploring, not stalled (the example preset's chain: 48.18 -> 42.68 that way).
    ``is_feasible(g)`` says whether the constraint values g of an iterate meet the run's bounds
    (the builder's own violation test).

    A run of a multistart that crawls in a narrow valley (IPOPT cutting its steps with its
    barrier parameter stuck) ends where it would have ended at its iteration cap, only sooner;
    the run's best feasible iterate is kept by the builder as before (``_Builder._record``).

    ``valid_window`` (with ``is_valid(x)``, the recheck's estimator rule at the gains x) adds a
    second rule, for runs that wander: stop once ``valid_window`` iterates in a row, feasible or
    not, have not lowered the best objective among the *valid* iterates (feasible and meeting
    that rule). A random start that never reaches a point the recheck accepts (the example
    preset's first seed-0 start: 7 NLP-feasible iterates of 184, none valid) is given up then
    instead of at its cap. Either window may be None (that rule off).
    Call ``reset()`` before each run."""

    _F, _G, _X = (ca.nlpsol_out().index(n) for n in ("f", "g", "x"))

    def __init__(self, name, nx, ng, window, rel_tol, is_feasible, valid_window=None, is_valid=None):
        ca.Callback.__init__(self)
        self.nx, self.ng = nx, ng
        self.window = None if window is None else int(window)
        self.valid_window = None if valid_window is None else int(valid_window)
        self.rel_tol, self.is_feasible, self.is_valid = float(rel_tol), is_feasible, is_valid
        self.reset()
        self.construct(name, {})

    def reset(self):
        self.k, self.best, self.flat, self.stopped_at = 0, np.inf, 0, None
        self.best_valid, self.since_valid, self.rule = np.inf, 0, None

    def _lower(self, f, best) -> bool:
        return not np.isfinite(best) or f < best - self.rel_tol * max(1.0, abs(best))

    def get_n_in(self):
        return ca.nlpsol_n_out()

    def get_n_out(self):
        return 1

    def get_name_in(self, i):
        return ca.nlpsol_out(i)

    def get_name_out(self, i):
        return "ret"

    def get_sparsity_in(self, i):
        n = ca.nlpsol_out(i)
        if n == "f":
            return ca.Sparsity.dense(1)
        if n in ("x", "lam_x"):
            return ca.Sparsity.dense(self.nx)
        if n in ("g", "lam_g"):
            return ca.Sparsity.dense(self.ng)
        return ca.Sparsity(0, 0)

    def has_eval_buffer(self):
        return True

    def eval_buffer(self, arg, res):
        # buffers, not DM conversions of IPOPT's six outputs (which cost more than the rule)
        stop = self._step(float(np.frombuffer(arg[self._F], dtype=np.float64)[0]),
                          np.frombuffer(arg[self._G], dtype=np.float64).copy(),
                          lambda: np.frombuffer(arg[self._X], dtype=np.float64).copy())
        np.frombuffer(res[0], dtype=np.float64)[:] = stop
        return 0

    def eval(self, arg):
        f = float(np.asarray(arg[self._F], dtype=float).ravel()[0])
        g = np.asarray(arg[self._G], dtype=float).ravel()
        return [self._step(f, g, lambda: np.asarray(arg[self._X], dtype=float).ravel())]

    def _step(self, f, g, get_x) -> int:
        """One iterate (objective f, constraint values g, gains get_x()): 1 asks IPOPT to stop."""
        self.k += 1
        feasible = bool(np.isfinite(f) and self.is_feasible(g))
        if feasible:
            self.flat = 0 if self._lower(f, self.best) else self.flat + 1
            self.best = min(self.best, f)
        if self.valid_window is not None:
            valid = feasible and (self.is_valid is None or self.is_valid(get_x()))
            if valid and self._lower(f, self.best_valid):
                self.since_valid = 0
            else:
                self.since_valid += 1
            if valid:
                self.best_valid = min(self.best_valid, f)
        for rule, count, window in (("feasible", self.flat, self.window),
                                    ("valid", self.since_valid, self.valid_window)):
            if window is not None and count >= window:
                self.stopped_at, self.rule = self.k, rule
                return 1
        return 0

    def describe(self) -> str:
        """What stopped the run (for the result's message)."""
        if self.rule == "valid":
            return (f"stall stop: {self.valid_window} iterates without lowering the best objective "
                    f"of the valid iterates by {self.rel_tol:g}")
        return (f"stall stop: {self.window} feasible iterates without lowering the best feasible "
                f"objective by {self.rel_tol:g}")
