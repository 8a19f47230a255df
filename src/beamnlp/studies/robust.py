"""The design the thesis could not reach: deadband- and noise-robust at once (the study).

The robust law (configs/robust.yaml; README "The robust law"):

    V_a = G_sys (r(t) - G_th Thm - sum_c G_c x_c - G_thdot w_th)
    x_c' = G_lp_c (m_c - x_c)            c = ST1, ST2, ST3  (first-order low-pass per gauge)
    w_th' = G_est_th (Thm' - g2 w_th)      (the thesis's rate estimator, on the pot only)
    r(t) = G_th G_pot theta_f(t),  theta_f = omega^3/(s + omega)^3 theta_ref, from theta(0)

No strain-rate estimator (the thesis's noise instability), strain fed back only through
low-passes (a strictly proper noise path to V_a), a stiff position loop (the deadband
f / stiffness <= 0.5 deg) and a reference shaper so that the stiff loop does not saturate the
amplifier on large manoeuvres. The gains come from one multi-model NLP (IPOPT): every
eigenvalue of every plant variant left of -2.5, stiffness bound, noise H2 bound, then the
minimum PI on the nominal plant.

Verification runs the nonlinear simulator on the exact 6-mode plant with Coulomb friction
and stiction, saturation, strain noise with 60 Hz hum and gains rounded to three significant
digits, and the same for the thesis-style designs, so that the trade-off is visible.

``run(config)`` returns a ``RobustResult``; ``beamnlp.reports.robust.write`` renders it.
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from scipy.signal import butter, sosfiltfilt

from ..design.nlp_noise import noise_gain
from ..design.problem import DesignProblem, failed_result, problem_from_config
from ..design.solvers import solve
from ..experiment import Experiment
from ..loop.closedloop import ClosedLoop, Structure, thesis_law_equivalent
from ..plant.model import preset
from ..sim import simulate_experiment
from ..sim.config import round_sig
from . import ExecutorSettings
from .thesis_published import THESIS

log = logging.getLogger(__name__)

#: the rig of docs/robust.md (docs/formats.md section 5 vocabulary)
RIG_EFFECTS = {"coulomb_friction": {"torque_lb_in": 0.28125},
               "actuator_saturation": {"volts": 10.0},
               "sensor_noise": {"volts_rms": 0.02, "hum_60hz_volts": 0.03},
               "unmodelled_modes": {"count": 6}}
MANOEUVRES = (("slew45", 0.0, 45.0), ("init20", 20.0, 0.0))
DURATION_S = 8.0
SAMPLE_S = 0.001
#: the acceptance criteria of docs/robust.md
CRIT = {"final_error_deg": 0.5, "limit_cycle_deg": 0.2, "settle_s": 5.0, "va_hf_rms": 0.05,
        "va_peak": 10.0}
#: plant variants the design must be stable on: (label, preset kwargs)
VARIANTS = (("thesis integrals, hub 0.72", {}),
            ("exact 6 modes, hub 0.72", {"integrals": "exact", "count": 6}),
            ("thesis integrals, hub 0.36", {"hub_damping": 0.36}),
            ("thesis integrals, hub 1.44", {"hub_damping": 1.44}),
            ("exact 6 modes, hub 0.36", {"integrals": "exact", "count": 6, "hub_damping": 0.36}),
            ("exact 6 modes, hub 1.44", {"integrals": "exact", "count": 6, "hub_damping": 1.44}))


#: the split frequency (Hz) of the V_a noise criterion and of the settling judged on ST1
HF_SPLIT_HZ = 20.0
#: the window (s) at the end of a run over which the limit cycle (theta range) is measured
LAST_WINDOW_S = 2.0
#: the hub dampings (lb in s) of the nonlinear check on the plant variants
HUB_DAMPINGS = (0.36, 0.72, 1.44)


def round3(x: float) -> float:
    """Three significant digits, as the analog computer's pots were set."""
    return round_sig(x, 3)


@dataclass
class Candidate:
    """One controller to verify: its law, gains (named) and optional reference shaper."""

    label: str
    structure: Structure
    gains: dict
    shaper: float | None = None
    source: str = ""
    design: dict = field(default_factory=dict)

    def vector(self, loop: ClosedLoop, rounded: bool) -> np.ndarray:
        G = loop.gains_vector(self.gains)
        return np.array([round3(v) for v in G]) if rounded else G

    def sim_gains(self, rounded: bool = True) -> dict:
        """Gains of the thesis's law that implement this controller exactly (for the simulator)."""
        loop = ClosedLoop(preset("experimental"), self.structure)
        G = self.vector(loop, rounded)
        eq = thesis_law_equivalent(self.structure, G)
        if eq is None:
            raise ValueError(f"{self.label}: no thesis-law equivalent for the simulator")
        return {k: float(v) for k, v in eq[1].items()}


def _hf_rms(x: np.ndarray, dt: float, f0: float = HF_SPLIT_HZ) -> float:
    """RMS of the part of x above f0 Hz (FFT brick-wall high-pass over the whole record)."""
    F = np.fft.rfft(x - np.mean(x))
    f = np.fft.rfftfreq(len(x), dt)
    F[f < f0] = 0.0
    return float(np.sqrt(np.mean(np.fft.irfft(F, len(x)) ** 2)))


def _settle(t, y, target, band):
    """Last time |y - target| > band (0 if never outside)."""
    out = np.flatnonzero(np.abs(y - target) > band)
    if len(out) == 0:
        return 0.0
    if out[-1] == len(t) - 1:
        return float("inf")
    return float(t[out[-1] + 1])


def simulate_candidate(c: Candidate, init_deg: float, ref_deg: float, *, effects=None, seed=1,
                       duration=DURATION_S, plant_kwargs=None):
    """One nonlinear run of a candidate (gains rounded); returns (SimResult, metrics)."""
    t = np.arange(0.0, duration + 1e-9, SAMPLE_S)
    plant = preset("experimental", **(plant_kwargs or {}))
    e = Experiment(name=c.label, plant=plant, plant_spec="experimental", gains=c.sim_gains(True),
                   g2=c.structure.g2, t=t, channels={}, initial={"theta_deg": init_deg},
                   reference_deg=ref_deg, reference_shaper=c.shaper)
    res = simulate_experiment(e, RIG_EFFECTS if effects is None else effects, seed=seed)
    th = np.degrees(res.theta)
    if not np.all(np.isfinite(th)):
        return res, {"diverged": True}
    amp = abs(ref_deg - init_deg)
    n = res.plant.n
    st1_raw = res.states[:, :n] @ res.plant.T[1]      # root strain of the beam, noise-free gauge (V)
    # the noise-driven jitter above 20 Hz is the noise criterion's business (the same 20 Hz
    # split the V_a criterion uses); settling is judged on the vibration below it
    st1 = sosfiltfilt(butter(4, HF_SPLIT_HZ, fs=1.0 / SAMPLE_S, output="sos"), st1_raw)
    pk = float(np.max(np.abs(st1))) or 1.0
    va = res.channels["Va"]
    last = th[t >= duration - LAST_WINDOW_S]
    m = {"diverged": False,
         "final_error_deg": float(abs(th[-1] - ref_deg)),
         "limit_cycle_deg": float(np.ptp(last)),
         "settle_theta_s": _settle(t, th, ref_deg, max(0.02 * amp, 0.5)),
         "settle_st1_s": _settle(t, st1, 0.0, 0.02 * pk),
         "settle_st1_raw_s": _settle(t, st1_raw, 0.0, 0.02 * float(np.max(np.abs(st1_raw)))),
         "peak_torque_lb_in": res.peak_torque,
         "rms_torque_lb_in": res.rms_torque,
         "va_peak_v": float(np.max(np.abs(va))),
         "va_hf_rms_v": _hf_rms(va, SAMPLE_S),
         "stuck_s": float(res.info.get("stuck_time_s", 0.0))}
    return res, m


def passes(m: dict) -> dict:
    """Which acceptance criteria a run meets."""
    if m.get("diverged"):
        return {k: False for k in ("final", "limit_cycle", "settle", "noise", "amplifier")}
    return {"final": m["final_error_deg"] <= CRIT["final_error_deg"],
            "limit_cycle": m["limit_cycle_deg"] < CRIT["limit_cycle_deg"],
            "settle": m["settle_theta_s"] <= CRIT["settle_s"] and m["settle_st1_s"] <= CRIT["settle_s"],
            "noise": m["va_hf_rms_v"] < CRIT["va_hf_rms"],
            "amplifier": m["va_peak_v"] <= CRIT["va_peak"]}


def eigen_check(c: Candidate, max_real: float = -2.5) -> list:
    """Max Re lambda of the candidate (exact and rounded gains) on every plant variant."""
    rows = []
    for label, kw in VARIANTS:
        loop = ClosedLoop(preset("experimental", **kw), c.structure)
        mr = [float(np.max(np.linalg.eigvals(loop.A(c.vector(loop, r))).real)) for r in (False, True)]
        nz = noise_gain(loop, c.vector(loop, False))
        rows.append({"plant": label, "max_real": mr[0], "max_real_rounded": mr[1],
                     "meets": mr[0] <= max_real + 1e-6, "noise_gain": float(nz)})
    return rows


def _candidate_from_result(label, problem: DesignProblem, res, source) -> Candidate:
    return Candidate(label=label, structure=problem.loop.structure, gains=dict(res.gains),
                     shaper=(problem.prefilter or {}).get("omega_rad_s"), source=source,
                     design=res.to_json())


#: the frontier: each bound moved to these values (None: the constraint removed), the rest as configured
FRONTIER = (("min_stiffness", (None, 16.0, 32.2, 40.0, 60.0)), ("max_noise_gain", (None, 60.0, 40.0, 30.0)))
#: looseness of a frontier bound: +1 a larger value is looser (None loosest of all)
LOOSER = {"min_stiffness": -1, "max_noise_gain": +1}
#: IPOPT iterations for a row tighter than configured (the robust design violates its bound;
#: it is the row's only start). Such rows did not converge in 5 x 500 iterations before
#: (stiffness 60, noise 30) and take 15-20 s of CPU each at 500; None: IPOPT's default (500)
FRONTIER_TIGHT_MAX_ITER = 150


def _task(task):
    """Every task of the study's batches (top level: a pool or Dask can run it), by kind:

    * ``("multistart", problem)``: a design as ``beamnlp design`` makes it (``design.multistart``;
      its batch runs serially inside a worker); (result, wall s);
    * ``("design", problem)``: one IPOPT call (``beamnlp design --single``); (result, wall s);
    * ``("start", problem, G, options)``: one IPOPT solve from gains G (a frontier start); result;
    * ``("sim", candidate, init, ref, seed, effects, keep)``: one nonlinear run, ``_sim_task``."""
    kind = task[0]
    if kind == "sim":
        return _sim_task(task[1:])
    t0 = time.perf_counter()
    if kind == "multistart":
        from ..design.multistart import multistart
        res = multistart(task[1], solver="ipopt", executor=1)
        return res, time.perf_counter() - t0
    if kind == "design":
        return solve(task[1], "ipopt"), time.perf_counter() - t0
    if kind == "start":
        from ..design.multistart import solve_from
        _, problem, G, options = task
        return solve_from(problem, G, "ipopt", options)
    raise ValueError(f"unknown task kind {kind!r}")


def _batch(tasks, keys, ex: ExecutorSettings, desc: str) -> list:
    from ..executor import run_batch
    return run_batch(_task, tasks, workers=ex.workers, scheduler=ex.scheduler, desc=desc, keys=keys)


def _needed(r):
    """A design the study needs: a task that raised stops it here (bad input re-raised)."""
    from ..errors import InputError
    from ..executor import TaskError

    if isinstance(r, TaskError):
        if isinstance(r.exception, InputError):
            raise r.exception
        raise RuntimeError(f"robust study: design {r}")
    return r


def _thesis_style_problems(configs: Path) -> list:
    out = []
    for label, cfg, objective in (("min gain norm (full)", "experimental.yaml", "gain_norm"),
                                  ("min sensitivity (full)", "experimental.yaml", None),
                                  ("min PI (partial)", "partial_min_pi.yaml", None),
                                  ("max stiffness (partial)", "partial_max_stiffness.yaml", None)):
        pr = problem_from_config(configs / cfg)
        if objective:
            pr = replace(pr, objective=objective)
        out.append((label, pr, f"configs/{cfg}"))
    return out


def _thesis_style_from(solved) -> list:
    out = []
    for (label, pr, cfg), (res, wall) in solved:
        log.info("   %s: %s, PI %.4g, stiffness %.3g lb in/rad, %.1f s", label, res.status, res.pi,
                 pr.loop.position_stiffness(pr.loop.gains_vector(res.gains)), wall)
        if res.success:
            out.append(_candidate_from_result(label, pr, res, cfg))
    t81 = dict(THESIS["table_8_1"])
    out.append(Candidate("thesis Table 8.1 'robust' (full)", Structure.named("full"), t81,
                         source="seed Table 8.1"))
    return out


def thesis_style_candidates(configs: Path, workers=None, scheduler=None) -> list:
    """The project's min-gain-norm, min-sensitivity (full) and partial designs, and Table 8.1."""
    probs = _thesis_style_problems(configs)
    ex = ExecutorSettings(workers, scheduler)
    solved = [_needed(r) for r in _batch([("multistart", pr) for _, pr, _ in probs], [lb for lb, _, _ in probs],
                                         ex, "robust designs")]
    return _thesis_style_from(list(zip(probs, solved)))


# ---------------------------------------------------------------------------- the frontier
class _Frontier:
    """What each constraint costs: the robust problem re-solved with one bound moved.

    A row whose problem is the configured one (the bound moved to its configured value) *is*
    the robust design: reused, not solved again. Every other row is solved from

    1. the robust design's gains (continuation: for a looser bound a feasible start; phase 1
       off, as for ``design.multistart.reference_chain``'s polish; for a tighter bound, its only
       start, with at most ``FRONTIER_TIGHT_MAX_ITER`` IPOPT iterations);
    2. for a removed constraint (None), also from the problem's own starts (the configured
       start and its ``multistart`` random starts, as the configured solve would);
    3. then, as a second batch, from its looser neighbour's answer when that is better than
       its own (a nearly feasible start for a slightly tighter bound; phase 1 off too);

    each start one single-start IPOPT task (``design.multistart.solve_from``: one start is no
    evidence of infeasibility, so a row no start solves is ``not_converged``). The row's answer
    is the best (``design.multistart.pick_best``); ``started_from`` names its start."""

    def __init__(self, problem: DesignProblem):
        self.problem = problem
        self.rows = [(key, v) for key, values in FRONTIER for v in values]
        self.probs = [replace(problem, **{key: v}) for key, v in self.rows]
        self.same = [getattr(problem, key) == v for key, v in self.rows]
        self.best = [None] * len(self.rows)          # (DesignResult, started_from, n starts)

    def own_tasks(self) -> list:
        """(row, label, task) of every row's own starts (they do not need the robust design)."""
        from ..design.nlp import random_starts
        out = []
        for i, ((key, v), pr) in enumerate(zip(self.rows, self.probs)):
            if v is None:
                starts = [pr.start_vector()] + random_starts(pr, pr.multistart, pr.seed)
                out += [(i, "own start" if k == 0 else f"own random start {k}", ("start", pr, G, None))
                        for k, G in enumerate(starts)]
        return out

    def tighter(self, i: int) -> bool:
        """Row i's bound is tighter than the configured one."""
        key, v = self.rows[i]
        conf = getattr(self.problem, key)
        return v is not None and conf is not None and LOOSER[key] * (v - conf) < 0

    def continuation_tasks(self, robust_res) -> list:
        G = self.problem.loop.gains_vector(robust_res.gains)
        out = []
        for i, pr in enumerate(self.probs):
            if self.same[i]:
                continue
            if self.tighter(i) and FRONTIER_TIGHT_MAX_ITER is not None:
                out.append((i, f"robust design (at most {FRONTIER_TIGHT_MAX_ITER} iterations)",
                            ("start", pr, G, {"phase1": False, "max_iter": int(FRONTIER_TIGHT_MAX_ITER)})))
            else:
                out.append((i, "robust design", ("start", pr, G, {"phase1": False})))
        return out

    def take(self, jobs, results):
        from ..design.multistart import pick_best
        from ..executor import TaskError

        for (i, label, _), r in zip(jobs, results):
            pr = self.probs[i]
            if isinstance(r, TaskError):
                r = failed_result(pr, "ipopt", f"task failed: {r.error}")
            cur = self.best[i]
            n, wall = (cur[2] + 1, cur[3] + r.wall_time_s) if cur else (1, r.wall_time_s)
            if cur is None or pick_best([cur[0], r], pr.objective) == 1:
                self.best[i] = (r, label, n, wall)
            else:
                self.best[i] = (cur[0], cur[1], n, wall)

    def reuse(self, robust_res):
        for i, same in enumerate(self.same):
            if same:
                self.best[i] = (robust_res, "the robust design (the same problem)", 0, 0.0)

    def neighbour_tasks(self) -> list:
        """Second pass: each row from its looser neighbour's answer, when that is better."""
        from ..design.multistart import objective_value
        out = []
        for key, values in FRONTIER:
            idx = [i for i, (k, _) in enumerate(self.rows) if k == key]
            order = sorted(idx, key=lambda i: (self.rows[i][1] is not None,
                                               -LOOSER[key] * (self.rows[i][1] or 0.0)))   # loosest first
            for a, b in zip(order[:-1], order[1:]):
                ra, rb = self.best[a][0], self.best[b][0]
                if self.same[b] or self.same[a] or not ra.success:   # the robust design: tried already
                    continue
                obj = self.probs[b].objective
                if not rb.success or objective_value(ra, obj) < objective_value(rb, obj) - 1e-9:
                    G = self.probs[a].loop.gains_vector(ra.gains)
                    out.append((b, f"from {key} = {_fmt_bound(self.rows[a][1])}",
                                ("start", self.probs[b], G, {"phase1": False})))
        return out

    def answers(self) -> list:
        """(row index, problem, result, started_from, starts, summed wall s) of every row."""
        return [(i, self.probs[i], *self.best[i]) for i in range(len(self.rows))]


def _fmt_bound(v) -> str:
    return "None" if v is None else f"{v:g}"


def _frontier_row(key, v, pr, res, started_from, n, wall, slew) -> "FrontierRow":
    G = pr.loop.gains_vector(res.gains) if res.success else None
    return FrontierRow(key, v, res.status, res.pi,
                       pr.loop.position_stiffness(G) if G is not None else None,
                       max(noise_gain(lp, G) for lp in pr.loops) if G is not None else None,
                       wall, slew, None, started_from, n)


def _sim_task(task):
    """One nonlinear run of the verification batch (top level: a pool or Dask can run it).

    Returns (SimResult or None, metrics); the SimResult only when ``keep`` (it is plotted)."""
    c, init, ref, seed, effects, keep = task
    r, m = simulate_candidate(c, init, ref, effects=effects, seed=seed)
    return (r if keep else None), m


def _sim_keys(tasks) -> list:
    return [f"{c.label} {init:g}->{ref:g} deg, seed {s}" + (f", hub {e['hub_damping']['c_lb_in_s']}" if e else "")
            for c, init, ref, s, e, _ in tasks]


def _sim_results(out) -> list:
    from ..executor import TaskError
    out = list(out)
    for i, r in enumerate(out):
        if isinstance(r, TaskError):     # reported by the executor; here a failed run fails every criterion
            log.warning("   run failed: %s", r)
            out[i] = (None, {"diverged": True, "error": r.error})
    return out


def _run_sims(tasks, workers, scheduler) -> list:
    from ..executor import run_batch

    out = run_batch(_sim_task, tasks, workers=workers, scheduler=scheduler, desc="robust verification",
                    keys=_sim_keys(tasks))
    return _sim_results(out)


# ---------------------------------------------------------------------------- the result
@dataclass
class ManoeuvreVerdict:
    """One candidate on one manoeuvre over the noise seeds: the worst metrics, each seed's
    metrics (``simulate_candidate``'s record) and which criteria hold on every seed."""

    worst_over_seeds: dict
    per_seed: list
    passes: dict

    @property
    def ok(self) -> bool:
        return all(self.passes.values())

    def failed(self) -> list:
        return [k for k, v in self.passes.items() if not v]

    def to_json(self) -> dict:
        return {"worst_over_seeds": self.worst_over_seeds, "per_seed": self.per_seed, "passes": self.passes}


@dataclass
class CandidateResult:
    """A verified controller: its law and gains, the eigenvalue check on every plant variant,
    the nonlinear runs per manoeuvre; ``candidate`` and ``traces`` (the first seed's SimResult
    per manoeuvre, for the figures) stay out of the JSON."""

    candidate: Candidate
    eigen_check: list
    runs: dict
    stiffness_lb_in_per_rad: float
    traces: dict = field(default_factory=dict)

    @property
    def label(self) -> str:
        return self.candidate.label

    @property
    def eig_ok_all_variants(self) -> bool:
        return all(r["meets"] for r in self.eigen_check)

    @property
    def eig_ok_required(self) -> bool:
        return all(r["meets"] for r in self.eigen_check[:4])

    @property
    def meets_every_criterion(self) -> bool:
        return all(v.ok for v in self.runs.values())

    def failed(self) -> list:
        """The criteria missed on some manoeuvre, sorted."""
        return sorted({k for v in self.runs.values() for k in v.failed()})

    def to_json(self) -> dict:
        c = self.candidate
        return {"label": c.label, "source": c.source, "gains": c.gains, "shaper_omega_rad_s": c.shaper,
                "law": {"position": list(c.structure.position), "rate": list(c.structure.rate),
                        "lowpass": list(c.structure.lowpass)},
                "eigen_check": self.eigen_check, "runs": {m: v.to_json() for m, v in self.runs.items()},
                "stiffness_lb_in_per_rad": self.stiffness_lb_in_per_rad,
                "eig_ok_all_variants": self.eig_ok_all_variants, "eig_ok_required": self.eig_ok_required}


@dataclass(frozen=True)
class SeedStatistics:
    """On how many of ``seeds`` independent noise realisations each criterion holds."""

    seeds: int
    counts: dict
    all: int

    def short(self) -> list:
        """(criterion, count) of the criteria that do not hold on every seed."""
        return [(k, v) for k, v in self.counts.items() if v < self.seeds]

    def to_json(self) -> dict:
        return {"seeds": self.seeds, **self.counts, "all": self.all}


@dataclass(frozen=True)
class HubVariantRun:
    """The robust design in the nonlinear simulator with the hub damping changed."""

    hub_damping: float
    manoeuvre: str
    metrics: dict
    passes: dict

    def to_json(self) -> dict:
        return {"hub_damping": self.hub_damping, "manoeuvre": self.manoeuvre, **self.metrics,
                "passes": self.passes}


@dataclass(frozen=True)
class FrontierRow:
    """One frontier point: the robust problem re-solved with one bound ``vary`` moved to
    ``value`` (None: removed); ``slew``: the 45 deg slew's final error, V_a above the split
    and settling time when the design solved; ``error``: a failed task's message;
    ``started_from``: the start of the answer (``_Frontier``), ``starts``: how many starts were
    solved for the row (0: the robust design reused), ``wall_s`` their summed solve time."""

    vary: str
    value: float | None
    status: str
    pi: float
    stiffness: float | None
    noise_gain: float | None
    wall_s: float
    slew: dict | None = None
    error: str | None = None
    started_from: str = ""
    starts: int = 0

    def to_json(self) -> dict:
        d = {"vary": self.vary, "value": self.value, "status": self.status, "pi": self.pi,
             "stiffness": self.stiffness, "noise_gain": self.noise_gain, "wall_s": self.wall_s,
             "started_from": self.started_from, "starts": self.starts}
        if self.error is not None:
            d["error"] = self.error
        d.update(self.slew or {})
        return d


@dataclass
class RobustResult:
    """Everything ``beamnlp robust`` reports."""

    config: str
    design: object                  # the robust DesignResult
    design_wall_s: float
    seeds: tuple
    candidates: list
    robust: Candidate | None
    max_real: float
    seed_statistics: dict | None = None
    hub_variants: list | None = None
    frontier: list = field(default_factory=list)
    wall_s: float = 0.0
    quick: bool = False
    criteria: dict = field(default_factory=lambda: dict(CRIT))
    effects: dict = field(default_factory=lambda: dict(RIG_EFFECTS))

    @property
    def robust_candidate(self) -> CandidateResult | None:
        """The robust design's verification (None when it did not solve)."""
        c = self.candidates[0] if self.candidates else None
        return c if c is not None and self.design.success and c.candidate is self.robust else None

    @property
    def passed(self) -> bool:
        """The robust design solved, meets every criterion on every manoeuvre (worst over the
        seeds) and is left of max_real on every plant variant."""
        r = self.robust_candidate
        return bool(r is not None and r.meets_every_criterion and r.eig_ok_all_variants)

    def to_json(self) -> dict:
        d = {"config": self.config, "design": self.design.to_json(), "design_wall_s": self.design_wall_s,
             "criteria": self.criteria, "effects": self.effects, "seeds": list(self.seeds),
             "candidates": [c.to_json() for c in self.candidates]}
        if self.seed_statistics is not None:
            d["robust_seed_statistics"] = {m: s.to_json() for m, s in self.seed_statistics.items()}
        if self.hub_variants is not None:
            d["robust_hub_variants_sim"] = [v.to_json() for v in self.hub_variants]
        d["frontier"] = [r.to_json() for r in self.frontier]
        d["wall_s"] = self.wall_s
        return d


# ---------------------------------------------------------------------------- the study
@dataclass
class _Designs:
    problem: DesignProblem
    res: object
    design_s: float
    robust: Candidate
    candidates: list


def _designs_from(problem, config, solved, styles, pr_i, alt) -> _Designs:
    """The candidates from batch 1's designs: the robust one, the thesis-style ones, the robust
    gains without the shaper and the integral-action one."""
    res, design_s = solved[0]
    log.info("   %s: PI %.4g, max Re %.4g, %.1f s", res.status, res.pi, res.max_real, design_s)
    if not res.success:
        log.warning("   the robust design failed; see design.json")
    robust = _candidate_from_result("robust (this design)", problem, res, str(config))
    cands = [robust] if res.success else []
    log.info("thesis-style designs:")
    cands += _thesis_style_from(list(zip(styles, solved[1:1 + len(styles)])))
    if res.success:
        cands.append(replace(robust, label="robust gains, step reference (no shaper)", shaper=None))
    if pr_i is not None:
        # the other road to a small final error: integral action instead of a stiff loop
        res_i, wall_i = solved[1 + len(styles)]
        log.info("   integral action instead of stiffness: %s, PI %.4g, %.1f s", res_i.status, res_i.pi, wall_i)
        if res_i.success:
            cands.append(_candidate_from_result("integral action, no stiffness bound", pr_i, res_i, str(alt)))
    return _Designs(problem, res, design_s, robust, cands)


class _Tasks:
    """The verification runs as one batch: (candidate, manoeuvre, noise seed, hub damping);
    the noise seed is part of the task, so where and in which order the runs happen changes
    nothing; identical runs are done once."""

    def __init__(self, cands, seeds):
        self.cands, self.seeds, self.tasks, self.index = cands, tuple(seeds), [], {}

    def add(self, ci, man, s, hub=None) -> int:
        k = (ci, man, s, hub)
        if k not in self.index:
            self.index[k] = len(self.tasks)
            _, init, ref = next(m for m in MANOEUVRES if m[0] == man)
            eff = None
            if hub is not None:
                eff = dict(RIG_EFFECTS)
                eff["hub_damping"] = {"c_lb_in_s": hub}
            self.tasks.append((self.cands[ci], init, ref, s, eff, hub is None and s == self.seeds[0]))
        return self.index[k]

    def run(self, ex: ExecutorSettings):
        self.runs = _run_sims(self.tasks, ex.workers, ex.scheduler)

    def get(self, ci, man, s, hub=None):
        return self.runs[self.index[(ci, man, s, hub)]]


def _verification_tasks(cands, seeds, nseed, robust_ok) -> _Tasks:
    T = _Tasks(cands, seeds)
    for ci in range(len(cands)):
        for man, _, _ in MANOEUVRES:
            for s in seeds:
                T.add(ci, man, s)
    if robust_ok:                       # cands[0] is the robust design
        for man, _, _ in MANOEUVRES:
            for s in range(1, nseed + 1):
                T.add(0, man, s)
        for hub in HUB_DAMPINGS:
            for man, _, _ in MANOEUVRES:
                T.add(0, man, 1, hub)
    return T


def _verdict(per_seed: list) -> ManoeuvreVerdict:
    ok = [passes(m) for m in per_seed]
    allok = {k: all(o[k] for o in ok) for k in ok[0]}
    num = [k for k in per_seed[0] if k not in ("diverged", "error")]
    worst = {"diverged": any(m.get("diverged") for m in per_seed)}
    if not worst["diverged"]:
        worst.update({k: max(m[k] for m in per_seed) for k in num})
    return ManoeuvreVerdict(worst, per_seed, allok)


def _candidate_result(ci: int, c: Candidate, T: _Tasks) -> CandidateResult:
    loop0 = ClosedLoop(preset("experimental"), c.structure)
    out = CandidateResult(c, eigen_check(c), {}, loop0.position_stiffness(c.vector(loop0, False)))
    for man, _, _ in MANOEUVRES:
        per_seed = []
        for s in T.seeds:
            r, m = T.get(ci, man, s)
            per_seed.append(m)
            if s == T.seeds[0]:
                out.traces[man] = (r, m)
        out.runs[man] = _verdict(per_seed)
    log.info("   verified %s", c.label)
    return out


def _seed_statistics(T: _Tasks, nseed: int) -> dict:
    """How often the criteria hold for the robust design over many noise realisations."""
    out = {}
    for man, _, _ in MANOEUVRES:
        oks = [passes(T.get(0, man, s)[1]) for s in range(1, nseed + 1)]
        out[man] = SeedStatistics(nseed, {k: sum(o[k] for o in oks) for k in oks[0]},
                                  sum(all(o.values()) for o in oks))
    log.info("   noise-seed statistics: %s", {m: s.to_json() for m, s in out.items()})
    return out


def _hub_variants(T: _Tasks) -> list:
    """The robust design in the nonlinear simulator on the hub-damping variants."""
    out = []
    for hub in HUB_DAMPINGS:
        for man, _, _ in MANOEUVRES:
            m = T.get(0, man, 1, hub)[1]
            out.append(HubVariantRun(hub, man, m, passes(m)))
    return out


def run(config_path=Path("configs/robust.yaml"), *, configs=None, quick: bool = False, seeds=None,
        executor=None, progress=True) -> RobustResult:
    """Design ``config_path`` with IPOPT, verify it and the thesis-style designs (from the folder
    ``configs``, default the config's) in the nonlinear simulator, map the frontier.

    ``seeds``: the noise seeds of the verification table (default (1, 2, 3), (1,) with ``quick``).

    Four batches of the executor, each of independent tasks: (1) the robust, thesis-style and
    integral-action designs (each the multistart of ``beamnlp design``) and the frontier's own
    starts; (2) every verification run and the frontier's continuation from the
    robust design; (3) the frontier rows from their looser neighbours; (4) the frontier slews."""
    ex = ExecutorSettings.of(executor)
    t_start = time.perf_counter()
    config = Path(config_path)
    configs_dir = Path(configs) if configs is not None else config.parent
    seeds = tuple(seeds) if seeds is not None else ((1,) if quick else (1, 2, 3))
    nseed = 5 if quick else 20
    problem = problem_from_config(config)
    log.info("robust design: %s (%d plants)", config, len(problem.loops))
    styles = _thesis_style_problems(configs_dir)
    alt = configs_dir / "robust_integral.yaml"
    pr_i = problem_from_config(alt) if alt.is_file() and not quick else None
    F = None if quick else _Frontier(problem)

    # 1. designs, and the frontier's own starts (they do not need the robust design)
    # every design is what ``beamnlp design <config>`` gives: the project's default multistart
    jobs = [("robust design", ("multistart", problem))] + [(label, ("multistart", pr)) for label, pr, _ in styles]
    if pr_i is not None:
        jobs.append(("integral action", ("multistart", pr_i)))
    own = F.own_tasks() if F is not None else []
    # the long tasks first (the robust multistart, the designs with several starts), so that
    # the short ones fill the end of the batch; the results are put back in job order
    order = sorted(range(len(jobs)), key=lambda j: (j != 0, jobs[j][1][1].multistart == 0, j))
    tasks = [jobs[j][1] for j in order] + [t for _, _, t in own]
    keys = [jobs[j][0] for j in order] + [f"frontier {_row_key(F, i)}: {lb}" for i, lb, _ in own]
    out = _batch(tasks, keys, ex, "robust designs")
    solved = [None] * len(jobs)
    for j, r in zip(order, out):
        solved[j] = _needed(r)
    D = _designs_from(problem, config, solved, styles, pr_i, alt)
    ok = bool(D.res.success)
    if F is not None:
        F.take(own, out[len(jobs):])

    # 2. the verification runs, and the frontier from the robust design
    T = _verification_tasks(D.candidates, seeds, nseed, ok)
    cont = F.continuation_tasks(D.res) if F is not None and ok else []
    out = _batch([("sim",) + t for t in T.tasks] + [t for _, _, t in cont],
                 _sim_keys(T.tasks) + [f"frontier {_row_key(F, i)}: {lb}" for i, lb, _ in cont], ex,
                 "robust verification")
    T.runs = _sim_results(out[:len(T.tasks)])
    cands = [_candidate_result(ci, c, T) for ci, c in enumerate(D.candidates)]
    result = RobustResult(str(config), D.res, D.design_s, seeds, cands, D.robust if ok else None,
                          D.problem.max_real, quick=quick)
    if ok:
        result.seed_statistics = _seed_statistics(T, nseed)
        result.hub_variants = _hub_variants(T)
        if F is not None:
            F.take(cont, out[len(T.tasks):])
            F.reuse(D.res)
            result.frontier = _finish_frontier(F, T, ex)
    result.wall_s = time.perf_counter() - t_start
    log.info("robust study done in %.0f s", result.wall_s)
    return result


def _row_key(F: _Frontier, i: int) -> str:
    key, v = F.rows[i]
    return f"{key} = {_fmt_bound(v)}"


def _finish_frontier(F: _Frontier, T: _Tasks, ex: ExecutorSettings) -> list:
    """Batches 3 and 4: the rows from their looser neighbours, then the 45 deg slew of every
    row's answer (the reused rows: the robust design's own run, seed 1, already made)."""
    log.info("frontier:")
    nb = F.neighbour_tasks()
    if nb:
        F.take(nb, _batch([t for _, _, t in nb], [f"frontier {_row_key(F, i)}: {lb}" for i, lb, _ in nb], ex,
                          "robust frontier"))
    answers = F.answers()
    todo = [(i, _candidate_from_result(_row_key(F, i), pr, res, "frontier"))
            for i, pr, res, *_ in answers if res.success and not F.same[i]]
    sims = [("sim", c, 0.0, 45.0, 1, None, False) for _, c in todo]
    got = dict(zip([i for i, _ in todo], _sim_results(_batch(sims, _sim_keys([t[1:] for t in sims]), ex,
                                                                 "robust frontier slews")))) if sims else {}
    rows = []
    for i, pr, res, started, n, wall in answers:
        key, v = F.rows[i]
        m = T.get(0, "slew45", 1)[1] if F.same[i] else (got[i][1] if i in got else None)
        slew = {k: m.get(k) for k in ("final_error_deg", "va_hf_rms_v", "settle_theta_s")} if m else None
        row = _frontier_row(key, v, pr, res, started, n, wall, slew)
        log.info("   frontier %s = %s: %s, PI %.4g (from %s, %d starts)", key, _fmt_bound(v), row.status, row.pi,
                 started, n)
        rows.append(row)
    return rows
