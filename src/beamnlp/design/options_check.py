"""Validation of a design config's ``solver_options`` (exit 2 naming ``solver_options.<key>``).

``solver_options`` is shared by the three solvers (docs: design/nlp.py, design/reference.py,
design/scipy_solver.py). Every key one of them understands is checked for its type and range
when the config is read, so that ``max_iter: abc`` or ``formulation: bogus`` is a ConfigError
(exit 2) and not a traceback or a ``failed`` run. Keys no solver of this project knows are
passed to IPOPT, which must know them (a ConfigError otherwise, raised by design/nlp.py); the
reference iterator and scipy ignore them. A ``reference:`` sub-mapping holds options of the
reference iterator only: an unknown key there is an error.
"""
from __future__ import annotations

from dataclasses import MISSING, fields

from ..config import Ctx, as_bool, as_float, as_float_list, as_int, as_str

#: IPOPT from a point near a minimum (a sweep neighbour's answer, ``multistart.NEIGHBOUR_IPOPT``;
#: a coarser model's answer, ``nlp.ORDER_STEP_IPOPT``): the barrier parameter and the bound push
#: small (reasons and measurements at ``multistart.NEIGHBOUR_IPOPT``)
WARM_START_IPOPT = {"mu_init": 1e-3, "bound_push": 1e-8, "bound_frac": 1e-8}


def set_keys(*mappings) -> set:
    """The option names the given mappings set, an IPOPT option spelled ``ipopt.<key>`` as
    ``<key>``: what a caller or config has chosen, which the design's own defaults for a run
    (``WARM_START_IPOPT``, ``multistart``'s run settings) must not override."""
    return {k[len("ipopt."):] if k.startswith("ipopt.") else k for m in mappings for k in (m or {})}


#: the most random starts a design may ask for (``multistart.count``, ``solver_options.multistart``)
MAX_MULTISTART = 1000
MAX_ITER = 1_000_000
MAX_SEED = 2**63 - 1


def _int(lo=0, hi=MAX_ITER):
    return lambda v, c: as_int(v, c, min=lo, max=hi)


def _pos(v, c):
    x = as_float(v, c)
    if x <= 0:
        raise c.error(f"must be > 0, got {x}")
    return x


def _choice(*vals):
    return lambda v, c: as_str(v, c, vals)


def _opt_pos(v, c):
    return None if v is None else _pos(v, c)


_NONNEG = lambda v, c: as_float(v, c, min=0.0)  # noqa: E731


def _bound_frac(v, c):
    x = _pos(v, c)
    if x > 0.5:
        raise c.error(f"must be in (0, 0.5], got {x}")
    return x


def _order(v, c):
    """``order_continuation``: auto, true, false or a list of mode counts (design/nlp.py
    ``order_ladder``; that the counts lie below the plant's is checked there)."""
    if isinstance(v, bool) or v == "auto":
        return v
    if isinstance(v, (list, tuple)) and v:
        return [as_int(x, c.sub(i), min=1, max=MAX_ITER) for i, x in enumerate(v)]
    raise c.error(f"must be auto, true, false or a non-empty list of mode counts, got {v!r}")


#: ipopt (design/nlp.py OWN_OPTIONS) and scipy (design/scipy_solver.py) options, and the
#: IPOPT options with a known type
SCHEMA = {
    "formulation": _choice("eig", "lyapunov"),
    "phase1": as_bool, "verbose": as_bool, "tracking": as_bool, "log_pi": as_bool,
    "fallback": as_bool, "infeasibility_evidence": as_bool,
    "multistart": _int(0, MAX_MULTISTART), "seed": _int(0, MAX_SEED),
    "lyapunov_eps": _pos, "noise_bandwidth": _pos, "gain_bound": _opt_pos,
    "hessian": _choice("exact", "limited-memory"),
    "phase1_hessian": _choice("exact", "limited-memory"),
    "pi_hessian": _choice("exact", "gauss-newton"),
    "strategy": _choice("gauss-newton-first", "exact-first"),
    "gauss_newton_max_iter": _int(1), "phase1_reg": _NONNEG,
    "stall_iterations": lambda v, c: None if v is None else _int(1)(v, c), "stall_tol": _NONNEG,
    "stall_valid_iterations": lambda v, c: None if v is None else _int(1)(v, c),
    "order_continuation": _order,
    "maxiter": _int(1), "ftol": _pos,
    # IPOPT's own, typed
    "max_iter": _int(0), "tol": _pos, "acceptable_tol": _pos, "constr_viol_tol": _pos,
    "acceptable_iter": _int(0), "print_level": _int(0, 12), "max_cpu_time": _pos,
    "max_wall_time": _pos, "mu_init": _pos, "bound_relax_factor": _NONNEG,
    "bound_push": _pos, "bound_frac": _bound_frac,
}


#: ``solver_options`` keys of design/nlp.py that the design sets for its own runs, never a config
INTERNAL = ("order_warm_start",)

#: IPOPT's own options with a known type (also names some fields of the other solvers: max_iter)
IPOPT_TYPED = ("max_iter", "tol", "acceptable_tol", "constr_viol_tol", "acceptable_iter", "print_level",
               "max_cpu_time", "max_wall_time", "mu_init", "bound_relax_factor", "bound_push",
               "bound_frac")
#: scipy's own options (design/scipy_solver.py)
SCIPY_KEYS = ("maxiter", "ftol")


def other_solver_keys() -> set:
    """Keys of ``solver_options`` that belong to the reference iterator or scipy only, so that
    IPOPT skips them (``nlp.IpoptOptions.build``) as those solvers skip IPOPT's."""
    from .nlp import IpoptOptions
    from .reference import Options

    mine = {f.name for f in fields(IpoptOptions)}
    return ({f.name for f in fields(Options)} | set(SCIPY_KEYS)) - set(IPOPT_TYPED) - mine


def _reference_schema() -> dict:
    from .reference import Options

    out = {}
    for f in fields(Options):
        d = f.default if f.default is not MISSING else None
        if f.name == "imag_mode":
            out[f.name] = _choice("hold", "band", "floor", "off")
        elif f.name == "estimator_window":
            out[f.name] = lambda v, c: None if v is None else tuple(as_float_list(v, c, 2))
        elif f.name == "weights":
            out[f.name] = _weights
        elif f.name == "rcond":
            out[f.name] = _opt_pos
        elif isinstance(d, bool):
            out[f.name] = as_bool
        elif isinstance(d, int):
            out[f.name] = _int(0)
        elif isinstance(d, float):
            out[f.name] = lambda v, c: as_float(v, c)
        else:
            out[f.name] = lambda v, c: v
    return out


def _weights(v, c):
    if v is None:
        return None
    if not isinstance(v, dict):
        raise c.error("must be a mapping of gain names to weights > 0")
    return {k: _pos(x, c.sub(k)) for k, x in v.items()}


def _scalar(v, c):
    if isinstance(v, (dict, list)) or v is None:
        raise c.error(f"an IPOPT option must be a number or a string, got {type(v).__name__}")
    if isinstance(v, float):
        as_float(v, c)
    return v


def check_solver_options(opts, ctx: Ctx) -> dict:
    """``opts`` validated in place of use; returns it. ``ctx`` is the ``solver_options`` key."""
    if not isinstance(opts, dict):
        raise ctx.error("must be a mapping")
    ref = _reference_schema()
    for k, v in opts.items():
        c = ctx.sub(k)
        if not isinstance(k, str):
            raise c.error("option names must be strings")
        if k == "reference":
            if not isinstance(v, dict):
                raise c.error("must be a mapping of reference-iterator options")
            for rk, rv in v.items():
                if rk not in ref:
                    raise c.sub(rk).error(f"unknown reference solver option (known: {', '.join(sorted(ref))})")
                ref[rk](rv, c.sub(rk))
        elif k in INTERNAL:
            raise c.error("is set by the design itself (continuation in model order), not by a config")
        elif k in SCHEMA:
            SCHEMA[k](v, c)
        elif k in ref:
            ref[k](v, c)
        else:
            _scalar(v, c)
    return opts
