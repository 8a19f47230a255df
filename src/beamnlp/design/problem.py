"""The gain-design problem and the result every solver returns (problem, solver, result).

Design config (docs/formats.md section 2, ``beamnlp-design/1``) plus the project's own keys:

```yaml
plant: experimental              # preset, plant YAML path, or mapping (docs/formats.md section 5)
plants: [...]                    # own: more plants for a multi-model design (same gains)
controller:
  structure: full                # full | partial | position   (own: g2, position, rate)
  g2: 10.0
constraints:
  max_real: -2.5
  estimator_window: [-55, -35]
  min_imag_lowest: 3.0           # the lowest-frequency oscillatory pair keeps |Im lambda| >= this (rad/s)
  min_stiffness: 1.0             # own: B1 G_sys G_th G_pot >= this (lb in / rad)
  max_noise_gain: 0.1            # own: H2 gain from strain noise to V_a (V per V/sqrt(Hz))
  max_pot_noise_gain: 3400.0     # own: H2 gain from pot noise to V_a (same units, nlp_noise.POT)
  peak_command: {manoeuvre: slew, v_max: 10.0}   # own: |V_a| <= v_max in that response (nlp_peak.py)
objective: sensitivity           # sensitivity | gain_norm | stiffness (own: maximise stiffness)
solver: ipopt                    # ipopt | reference | scipy
gains:                           # own
  fixed: {G_sys: 1.0}
  bounds: {G_est_th: [0.5, 10]}
  start: {G_sys: 1.0, ...}       # starting gains (default: small gains, as the thesis did)
multistart: {count: 0, seed: 0}  # own
solver_options: {}               # own, passed to the solver
```
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from ..config import Ctx, as_bool, as_float, as_float_list, as_int, as_str, check_keys, load_yaml
from ..errors import ConfigError
from ..jsonio import jsonable
from ..loop.closedloop import ClosedLoop, Structure
from ..plant.config import plant_from_config
from ..plant.model import CHANNELS
from ..spectral.eigen import analyse

OBJECTIVES = ("sensitivity", "gain_norm", "stiffness")
SOLVERS = ("ipopt", "reference", "scipy")
#: docs/formats.md section 1; the meanings are in docs/nlp.md ("Statuses") and ``make_result``
STATUSES = ("optimal", "feasible", "infeasible", "not_converged", "failed")
#: an ``infeasible`` claim needs the best spectral abscissa from at least this many starts
MIN_EVIDENCE_STARTS = 10


@dataclass
class DesignProblem:
    """What to design: the loops (one per plant), constraints, objective and starting point."""

    loops: list                         # list[ClosedLoop], all of the same Structure
    max_real: float = -2.5
    estimator_window: tuple | None = None
    #: the lowest-frequency oscillatory pair keeps |Im lambda| >= this (rad/s; docs/formats.md section 2)
    min_imag_lowest: float | None = None
    objective: str = "sensitivity"
    solver: str = "ipopt"
    fixed: dict = field(default_factory=dict)
    bounds: dict = field(default_factory=dict)
    start: dict | None = None
    min_stiffness: float | None = None
    max_noise_gain: float | None = None
    #: H2 gain from potentiometer noise to V_a <= this, on every plant (``nlp_noise.POT``)
    max_pot_noise_gain: float | None = None
    multistart: int = 0
    seed: int = 0
    #: the config gave ``multistart:`` (then ``beamnlp design`` uses its count, else its default)
    multistart_set: bool = False
    solver_options: dict = field(default_factory=dict)
    source: str | None = None           # the config file, for reports
    #: reference shaper outside the loop (``controller.prefilter``), see loop/prefilter.py
    prefilter: dict | None = None
    #: |V_a| <= v_max along a named manoeuvre's linear response (``nlp_peak.parse_peak_command``)
    peak_command: dict | None = None

    @property
    def loop(self) -> ClosedLoop:
        return self.loops[0]

    @property
    def names(self) -> tuple:
        return self.loop.names

    def start_vector(self) -> np.ndarray:
        """The starting gains: given ones, else small gains (the thesis's min-norm start)."""
        if self.start is not None:
            G = self.loop.gains_vector(self.start)
        else:
            G = np.full(self.loop.n_gains, 0.1)
            G[0] = 1.0
            G[self.loop.i_est] = 4.0     # estimator poles near -g0 g2 = -40, as in the thesis
            G[self.loop.i_lp] = 30.0     # low-pass filters at 30 rad/s
        for k, v in self.fixed.items():
            G[self.names.index(k)] = v
        return G

    def bounds_arrays(self):
        lo = np.full(self.loop.n_gains, -np.inf)
        hi = np.full(self.loop.n_gains, np.inf)
        lo[self.loop.i_est] = 1e-3       # estimator gains must stay positive (a stable filter)
        lo[self.loop.i_lp] = 1e-3
        for k, (a, b) in self.bounds.items():
            i = self.names.index(k)
            lo[i], hi[i] = a, b
        for k, v in self.fixed.items():
            i = self.names.index(k)
            lo[i] = hi[i] = v
        return lo, hi


@dataclass
class Stage:
    """One stage of a solver's run (the reference iterator's stage one, its min-gain-norm point,
    and stage two, the PI descent): how it ended and where. ``to_json`` is the record written
    as ``extra["stage_one"]`` in the design JSON."""

    name: str                           # "one" | "two"
    status: str
    message: str
    iterations: int
    pi: float
    gain_norm: float
    gains: dict | None                  # None when the stage ended on a refused point

    def to_json(self) -> dict:
        return {"status": self.status, "message": self.message, "iterations": self.iterations,
                "pi": self.pi, "gain_norm": self.gain_norm, "gains": self.gains}


@dataclass
class DesignResult:
    """What every solver returns. ``status`` is honest: feasibility is rechecked here."""

    status: str
    solver: str
    objective: str
    gains: dict
    eigenvalues: list
    max_real: float
    pi: float
    gain_norm: float
    wall_time_s: float
    iterations: int
    message: str = ""
    function_evaluations: int = 0
    history: list = field(default_factory=list)
    extra: dict = field(default_factory=dict)
    #: gains on one of their bounds (``active_bounds``): the bound, not the design, sets them
    bound_active: list = field(default_factory=list)
    #: the solver's stages (``Stage``; the reference iterator's one and two), typed; their JSON
    #: is in ``extra`` (``extra["stage_one"]``), as the design JSON has always had it
    stages: list = field(default_factory=list)

    @property
    def success(self) -> bool:
        return self.status in ("optimal", "feasible")

    def stage(self, name: str) -> "Stage | None":
        """The stage called ``name`` ("one", "two"), or None when the solver has no such stage."""
        return next((st for st in self.stages if st.name == name), None)

    def to_json(self) -> dict:
        d = {k: v for k, v in asdict(self).items() if k not in ("history", "stages")}
        d["reason"] = d.pop("message")
        return jsonable(d)


def gain_norm(G, problem: DesignProblem | None = None) -> float:
    """sum_i |G_i| over the design gains (eq. 7.3)."""
    return float(np.sum(np.abs(G)))


@dataclass
class Recheck:
    """The independent recheck of a gain set (``evaluate``).

    ``feasible``: max Re lambda <= max_real + tol on every plant and every configured bound
    (window, share rule, floor, stiffness, noise) holds; ``details`` has the per-plant max
    Re lambda, the estimator eigenvalues and shares, the floor's value, the violated bounds.
    Unpacks as the former 5-tuple (feasible, max_real, eigenvalues, pi, details).
    """

    feasible: bool
    max_real: float
    eigenvalues: np.ndarray
    pi: float
    details: dict

    def __iter__(self):
        return iter((self.feasible, self.max_real, self.eigenvalues, self.pi, self.details))

    def __getitem__(self, i):
        return tuple(self)[i]


def evaluate(problem: DesignProblem, G, *, tol: float = 1e-6) -> Recheck:
    """Independent recheck of a gain set: eigenvalues recomputed from the gains on every plant
    (``Recheck``; max Re lambda and PI over the plants / of the first plant)."""
    G = np.asarray(G, dtype=float)
    details = {"per_plant_max_real": []}
    ok = True
    for loop in problem.loops:
        ev = np.linalg.eigvals(loop.A(G))          # independent of the solver's machinery
        mr = float(np.max(ev.real))
        details["per_plant_max_real"].append(mr)
        if not np.isfinite(mr) or mr > problem.max_real + tol:
            ok = False
    spec, der, sens = analyse(problem.loop, G)
    for key, value, violated in estimator_rule(problem, spec, tol):
        details[key] = value
        if violated:
            ok = False
            details.setdefault("violated", []).append(violated)
    if problem.min_stiffness is not None:
        k = problem.loop.position_stiffness(G)
        details["stiffness"] = k
        if k < problem.min_stiffness - tol:
            ok = False
    if problem.max_noise_gain is not None or problem.max_pot_noise_gain is not None:
        from .nlp_noise import limits, noise_gain

        for key, detail, bound, channels in limits(problem):
            ng = [float(noise_gain(lp, G, channels=channels)) for lp in problem.loops]
            details[detail] = ng
            if max(ng) > bound * (1 + 1e-6) + tol:
                ok = False
                details.setdefault("violated", []).append(key)
    if problem.peak_command is not None:
        from .nlp_peak import peak_command_v

        pc = problem.peak_command
        details["peak_command_v"] = pk = peak_command_v(problem.loop, G, pc)
        details["peak_command_v_fine"] = peak_command_v(problem.loop, G, pc, refine=10)
        if pk > pc["v_max"] * (1 + 1e-6) + tol:
            ok = False
            details.setdefault("violated", []).append("peak_command")
    return Recheck(ok, max(details["per_plant_max_real"]), spec.values, sens.pi, details)


def estimator_rule(problem: DesignProblem, spec, tol: float = 1e-6) -> list:
    """The estimator window (with the share rule) and the floor on the lowest pair at the
    nominal plant's spectrum ``spec``, as the recheck applies them: [(detail key, value,
    the violated bound's name or None)] -- estimator_eigs, estimator_shares (window),
    lowest_pair_imag (floor), for the bounds ``problem`` sets."""
    if problem.estimator_window is None and problem.min_imag_lowest is None:
        return []
    est, share = estimator_eigenvalues(problem.loop, spec)
    out = []
    if problem.estimator_window is not None:
        win = [float(spec.values[j].real) for j in est]
        lo, hi = problem.estimator_window
        bad = any(not (lo - tol <= w <= hi + tol) for w in win) or any(share[j] <= 0.5 for j in est)
        out += [("estimator_eigs", win, None),
                ("estimator_shares", [float(share[j]) for j in est], "estimator_window" if bad else None)]
    if problem.min_imag_lowest is not None:
        im = lowest_pair_imag(spec, est)
        out.append(("lowest_pair_imag", im, "min_imag_lowest" if im < problem.min_imag_lowest - tol else None))
    return out


def estimator_eigenvalues(loop: ClosedLoop, spec):
    """The estimator eigenvalues by the rule of docs/formats.md section 2: (indices, shares).

    Share of eigenvalue j = its participation |left_jk right_kj| summed over the estimator
    states k, over its participation summed over all states. The estimator eigenvalues are the
    ``n_est`` distinct eigenvalues with the largest share; the rule asks each to have more than
    half (the caller checks ``share > 0.5``).
    """
    sl = loop.estimator_state_slice()
    n_est = sl.stop - sl.start
    part = np.abs(spec.left.T * spec.right)         # participation, (N states, N eigs)
    share = part[sl].sum(axis=0) / np.maximum(part.sum(axis=0), 1e-300)
    if n_est <= 0:
        return [], share
    dist = spec.distinct
    order = dist[np.argsort(-share[dist], kind="stable")]
    return [int(j) for j in order[:n_est]], share


def estimator_window_eigs(loop: ClosedLoop, spec) -> list:
    """Real parts of the estimator eigenvalues (``estimator_eigenvalues``), most estimator-like first."""
    return [float(spec.values[j].real) for j in estimator_eigenvalues(loop, spec)[0]]


def lowest_pair_imag(spec, exclude=()) -> float:
    """|Im lambda| of the lowest-frequency oscillatory pair (estimator eigenvalues ``exclude``-d);
    0 when no pair is left (every pair fell onto the real axis)."""
    lam = spec.values
    ims = [abs(lam[j].imag) for j in spec.distinct
           if j not in exclude and abs(lam[j].imag) > 1e-9 * max(1.0, abs(lam[j]))]
    return float(min(ims)) if ims else 0.0


def active_bounds(problem: DesignProblem, G, gain_bound=None, rtol: float = 1e-4) -> list:
    """Names of the free gains within rtol (relative to max(1, |bound|)) of a bound: the
    configured ones, the estimators' 1e-3 floor, and |G| <= gain_bound where none is configured."""
    lo, hi = problem.bounds_arrays()
    out = []
    for i, k in enumerate(problem.names):
        if k in problem.fixed or not np.isfinite(G[i]):
            continue
        l, h = lo[i], hi[i]
        if gain_bound is not None and k not in problem.bounds:
            l, h = max(l, -gain_bound), min(h, gain_bound)
        if any(np.isfinite(b) and abs(G[i] - b) <= rtol * max(1.0, abs(b)) for b in (l, h)):
            out.append(k)
    return out


def make_result(problem: DesignProblem, G, *, solver: str, status_hint: str, wall: float,
                iterations: int, message: str = "", nfev: int = 0, history=None,
                extra=None) -> DesignResult:
    """Build a DesignResult whose status never claims more than the independent checks show.

    ``status_hint`` is what the solver believes: ``optimal`` (its own convergence test
    passed), ``feasible``, ``infeasible``, ``not_converged`` or ``failed`` (a crash). The
    status, one meaning for every solver (docs/formats.md section 1, docs/nlp.md):

    * ``optimal``: the solver's test passed, the recheck (``evaluate``) holds and the
      independent first-order test (``kkt.kkt_check`` at the gains, with the solver's gain box
      ``extra["gain_bound"]``) certifies a KKT point; a hint ``optimal`` without the
      certificate is ``feasible`` (the reason is added to the message);
    * ``feasible``: the recheck holds, no certificate;
    * ``infeasible``: only with evidence, ``extra["infeasibility_evidence"]`` =
      {"best_max_real": the smallest max Re lambda reached, "starts": from how many starts},
      with starts >= MIN_EVIDENCE_STARTS and best_max_real > max_real; otherwise
      ``not_converged``;
    * ``not_converged``: everything else that did not crash, e.g. a point the recheck rejects;
    * ``failed``: the solver crashed (an exception, a non-finite build).
    """
    G = np.asarray(G, dtype=float)
    finite = bool(np.all(np.isfinite(G)))
    if finite:
        ok, mr, ev, pi, details = evaluate(problem, G)
    else:
        ok, mr, ev, pi, details = False, float("nan"), np.array([]), float("nan"), {}
    ex = dict(extra or {})
    status, why = _status(problem, G, status_hint, ok, mr, details, ex)
    if why:
        message = (message + "; " if message else "") + why
    st = problem.loop.structure
    ex["law"] = {"position": list(st.position), "rate": list(st.rate), "g2": st.g2,
                 "lowpass": list(st.lowpass), "integral": st.integral}
    if problem.prefilter:
        ex["prefilter"] = dict(problem.prefilter)
    ex.update({"recheck": details, "structure": problem.loop.structure.label,
               "stiffness_lb_in_per_rad": problem.loop.position_stiffness(G) if finite else None})
    return DesignResult(
        status=status, solver=solver, objective=problem.objective,
        gains=problem.loop.gains_dict(G) if finite else {k: None for k in problem.names},
        eigenvalues=[[float(e.real), float(e.imag)] for e in ev],
        max_real=mr, pi=float(pi), gain_norm=gain_norm(G) if finite else float("nan"),
        wall_time_s=float(wall), iterations=int(iterations), message=message,
        function_evaluations=int(nfev), history=list(history or []), extra=ex,
        bound_active=active_bounds(problem, G, ex.get("gain_bound")) if finite else [])


def failed_result(problem: DesignProblem, solver: str, message: str) -> DesignResult:
    """A ``failed`` result of ``problem`` without gains (NaN), saying why: a run or a batch task
    that crashed, reported in its slot instead of stopping the batch."""
    return make_result(problem, np.full(problem.loop.n_gains, np.nan), solver=solver, status_hint="failed",
                       wall=0.0, iterations=0, message=message)


def _status(problem, G, hint, ok, mr, details, ex):
    """(status, reason to add) by the rules of ``make_result``; records ``ex["kkt"]``."""
    if hint not in STATUSES:
        raise ValueError(f"unknown status hint {hint!r}")
    if hint == "failed":
        return "failed", ""
    if hint in ("optimal", "feasible") and not ok:
        viol = f" ({', '.join(details['violated'])})" if details.get("violated") else ""
        return "not_converged", (f"independent recheck: max Re(lambda) = {mr:.6g} > {problem.max_real} "
                                 f"or a bound violated{viol}")
    if ok and hint in ("optimal", "feasible", "not_converged", "infeasible"):
        from .kkt import kkt_check
        kc = kkt_check(problem, G, ex.get("gain_bound"))
        ex["kkt"] = kc.to_json()
        if problem.estimator_window is not None and not kc.certified:
            # the same test on the solvers' split window: a KKT point of the formulation only
            ex["kkt"]["certified_split_window"] = kkt_check(problem, G, ex.get("gain_bound"),
                                                            split_window=True).certified
        if hint == "optimal":
            if kc.certified:
                return "optimal", ""
            return "feasible", f"no KKT certificate: {kc.reason}"
        if hint == "infeasible":
            return "feasible", "solver reported infeasible but the recheck passes"
        return ("feasible" if hint == "not_converged" else hint), ""
    if hint == "infeasible":
        evd = ex.get("infeasibility_evidence") or {}
        n, best = int(evd.get("starts", 0)), evd.get("best_max_real")
        if n >= MIN_EVIDENCE_STARTS and best is not None and best > problem.max_real + 1e-6:
            return "infeasible", ""
        return "not_converged", ("infeasible not claimed: needs the best max Re(lambda) from >= "
                                 f"{MIN_EVIDENCE_STARTS} starts above {problem.max_real} (evidence: "
                                 + (f"{best:.6g} from {n} starts)" if best is not None else "none)"))
    return "not_converged", ""


# ---------------------------------------------------------------------- config reader
DESIGN_KEYS = {"format", "plant", "plants", "controller", "constraints", "objective", "solver",
               "gains", "multistart", "solver_options", "name",
               "executor"}     # read by the commands that run batches (commands/_executor.py)


def structure_from_config(spec, ctx: Ctx) -> Structure:
    if spec is None:
        return Structure.named("full")
    check_keys(spec, {"structure", "g2", "position", "rate", "integral", "lowpass", "prefilter"}, ctx)
    spec = {k: v for k, v in spec.items() if k != "prefilter"}
    g2 = as_float(spec.get("g2", 10.0), ctx.sub("g2"), min=1e-9)
    name = spec.get("structure", "full")
    integral = as_bool(spec.get("integral", False), ctx.sub("integral"))
    lowpass = spec.get("lowpass", [])
    if not isinstance(lowpass, list) or any(c not in CHANNELS for c in lowpass):
        raise ctx.sub("lowpass").error(f"must be a list of channels from {', '.join(CHANNELS)}")
    if integral or lowpass:
        base = structure_from_config({k: v for k, v in spec.items() if k not in ("integral", "lowpass")}, ctx)
        missing = [c for c in lowpass if c not in base.position]
        if missing:
            raise ctx.sub("lowpass").error(f"channels without a position gain: {', '.join(missing)}")
        return Structure(base.position, base.rate, base.g2, integral, tuple(lowpass))
    if name == "custom" or "position" in spec or "rate" in spec:
        pos = spec.get("position", list(CHANNELS))
        rate = spec.get("rate", [])
        for key, lst in (("position", pos), ("rate", rate)):
            if not isinstance(lst, list) or any(c not in CHANNELS for c in lst):
                raise ctx.sub(key).error(f"must be a list of channels from {', '.join(CHANNELS)}")
        if "Thm" not in pos and not rate:
            raise ctx.sub("position").error("needs at least one measurement")
        return Structure(tuple(pos), tuple(rate), g2)
    name = as_str(name, ctx.sub("structure"), ("full", "partial", "position", "custom"))
    return Structure.named(name, g2)


def problem_from_config(path: str | Path, solver_override: str | None = None) -> DesignProblem:
    """A ``DesignProblem`` from a design config (docs/formats.md, section 2).

    ``solver_override`` replaces the config's ``solver``. Raises ``ConfigError`` (exit 2 on
    the command line) naming the file and key for any bad value or unknown key. The sections
    are read in a fixed order, so that of several bad keys the same one is always named.
    """
    path = Path(path)
    data = load_yaml(path)
    ctx = Ctx(path)
    check_keys(data, DESIGN_KEYS, ctx)
    if "format" in data and data["format"] != "beamnlp-design/1":
        raise ctx.sub("format").error("must be beamnlp-design/1")
    structure = structure_from_config(data.get("controller"), ctx.sub("controller"))
    prefilter = _prefilter(data.get("controller"), ctx.sub("controller"))
    loops = [ClosedLoop(p, structure) for p in _plants(data, ctx, path.parent)]
    cons, cc, allow_nn = _constraints_section(data, ctx)
    max_real, win, min_imag = _spectral_constraints(cons, cc, structure, allow_nn)
    objective = as_str(data.get("objective", "sensitivity"), ctx.sub("objective"), OBJECTIVES)
    solver = _solver(data, ctx, solver_override)
    fixed, bounds, start = _gains(data, ctx, loops[0].names)
    ms = data.get("multistart", {}) or {}
    mc = ctx.sub("multistart")
    check_keys(ms, {"count", "seed"}, mc)
    opts = data.get("solver_options", {}) or {}
    from .options_check import check_solver_options
    check_solver_options(opts, ctx.sub("solver_options"))
    min_stiffness, max_noise_gain, max_pot_noise_gain = _gain_constraints(cons, cc)
    count, seed = _multistart(ms, mc)
    return DesignProblem(
        loops=loops, max_real=max_real, estimator_window=win, min_imag_lowest=min_imag, objective=objective, solver=solver,
        fixed=fixed, bounds=bounds, start=start,
        min_stiffness=min_stiffness, max_noise_gain=max_noise_gain,
        max_pot_noise_gain=max_pot_noise_gain, multistart=count, seed=seed,
        multistart_set="multistart" in data and "count" in ms,
        solver_options=opts, source=str(path), prefilter=prefilter,
        peak_command=_peak_command(cons.get("peak_command"), cc.sub("peak_command")))


def _prefilter(ctl, ctx: Ctx) -> dict | None:
    """``controller.prefilter``: the third-order reference shaper, or None."""
    ctl = ctl or {}
    if not (isinstance(ctl, dict) and ctl.get("prefilter") is not None):
        return None
    pc = ctx.sub("prefilter")
    check_keys(ctl["prefilter"], {"omega_rad_s"}, pc, required=("omega_rad_s",))
    return {"omega_rad_s": as_float(ctl["prefilter"]["omega_rad_s"], pc.sub("omega_rad_s"), min=1e-6),
            "order": 3}


def _plants(data: dict, ctx: Ctx, base: Path) -> list:
    """``plant`` (the nominal one, default experimental) followed by the ``plants`` list."""
    plants = [plant_from_config(data.get("plant", "experimental"), ctx.sub("plant"), base)]
    extra = data.get("plants", [])
    if not isinstance(extra, list):
        raise ctx.sub("plants").error("must be a list of plants")
    for i, p in enumerate(extra):
        plants.append(plant_from_config(p, ctx.sub("plants").sub(i), base))
    return plants


def _constraints_section(data: dict, ctx: Ctx):
    """(the ``constraints`` mapping with its keys checked, its context, the own safety flag
    ``allow_nonnegative_max_real`` (docs/input_safety.md): max_real >= 0 asks for an unstable
    loop), the flag taken out of the mapping."""
    cons = data.get("constraints", {}) or {}
    cc = ctx.sub("constraints")
    allow_nn = False
    if isinstance(cons, dict) and "allow_nonnegative_max_real" in cons:
        cons = dict(cons)
        allow_nn = as_bool(cons.pop("allow_nonnegative_max_real"), cc.sub("allow_nonnegative_max_real"))
    check_keys(cons, {"max_real", "estimator_window", "min_imag_lowest", "min_stiffness", "max_noise_gain",
                      "max_pot_noise_gain", "peak_command"}, cc)
    return cons, cc, allow_nn


def _spectral_constraints(cons: dict, cc: Ctx, structure: Structure, allow_nn: bool):
    """The eigenvalue constraints: (max_real, estimator_window or None, min_imag_lowest or None)."""
    max_real = as_float(cons.get("max_real", -2.5), cc.sub("max_real"))
    if max_real >= 0 and not allow_nn:
        raise cc.sub("max_real").error(f"must be < 0 (a stable loop), got {max_real}; set "
                                       "constraints.allow_nonnegative_max_real: true to design anyway")
    win = None
    if cons.get("estimator_window") is not None:
        win = tuple(as_float_list(cons["estimator_window"], cc.sub("estimator_window"), 2))
        if win[0] >= win[1]:
            raise cc.sub("estimator_window").error("must be [low, high] with low < high")
        if not structure.rate:
            raise cc.sub("estimator_window").error("this structure has no estimators")
    min_imag = as_float(cons.get("min_imag_lowest"), cc.sub("min_imag_lowest"), allow_none=True)
    if min_imag is not None and not min_imag > 0:
        raise cc.sub("min_imag_lowest").error(f"must be a number > 0 (rad/s), got {min_imag}")
    return max_real, win, min_imag


def _gain_constraints(cons: dict, cc: Ctx):
    """The constraints on the gains themselves: (min_stiffness, max_noise_gain,
    max_pot_noise_gain), each or None."""
    return (as_float(cons.get("min_stiffness"), cc.sub("min_stiffness"), allow_none=True),
            as_float(cons.get("max_noise_gain"), cc.sub("max_noise_gain"), min=0.0, allow_none=True),
            as_float(cons.get("max_pot_noise_gain"), cc.sub("max_pot_noise_gain"), min=0.0, allow_none=True))


def _solver(data: dict, ctx: Ctx, solver_override: str | None) -> str:
    """``solver`` (default ipopt), or ``--solver`` when given."""
    solver = as_str(data.get("solver", "ipopt"), ctx.sub("solver"), SOLVERS)
    if solver_override is not None:
        if solver_override not in SOLVERS:
            raise ConfigError(f"--solver must be one of {', '.join(SOLVERS)}", key="--solver")
        solver = solver_override
    return solver


def _gains(data: dict, ctx: Ctx, names):
    """``gains``: (fixed values, bounds (low, high), start or None), by gain name."""
    gains = data.get("gains", {}) or {}
    gc = ctx.sub("gains")
    check_keys(gains, {"fixed", "bounds", "start"}, gc)
    fixed = _gain_map(gains, "fixed", names, gc, lambda v, c: as_float(v, c))
    bounds = _gain_map(gains, "bounds", names, gc, lambda v, c: tuple(as_float_list(v, c, 2)))
    for k, (a, b) in bounds.items():
        if a > b:
            raise gc.sub("bounds").sub(k).error("must be [low, high] with low <= high")
    start = _gain_map(gains, "start", names, gc, lambda v, c: as_float(v, c)) if "start" in gains else None
    return fixed, bounds, start


def _gain_map(gains: dict, key: str, names, gc: Ctx, value_fn) -> dict:
    """``gains.<key>``: a mapping of gain names (of this structure) to ``value_fn(value, ctx)``."""
    m = gains.get(key, {}) or {}
    if not isinstance(m, dict):
        raise gc.sub(key).error("must be a mapping of gain names")
    out = {}
    for k, v in m.items():
        if k not in names:
            raise gc.sub(key).sub(k).error(f"unknown gain for this structure (gains: {', '.join(names)})")
        out[k] = value_fn(v, gc.sub(key).sub(k))
    return out


def _multistart(ms: dict, mc: Ctx):
    """``multistart``: (count, seed), default (0, 0)."""
    from .options_check import MAX_MULTISTART, MAX_SEED
    return (as_int(ms.get("count", 0), mc.sub("count"), min=0, max=MAX_MULTISTART),
            as_int(ms.get("seed", 0), mc.sub("seed"), min=0, max=MAX_SEED))


def _peak_command(spec, ctx):
    if spec is None:
        return None
    from .nlp_peak import parse_peak_command
    return parse_peak_command(spec, ctx)
