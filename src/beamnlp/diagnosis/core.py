"""Sim-to-real gap diagnosis (docs/formats.md section 4): where the gap lies, which effect causes it,
how far it shrinks.

Procedure
1. Simulate every experiment with the nominal model (noise-free) and analyse the residual
   (``residuals.where``); estimate the recording-noise floor (``noise.floor_sigma``).
2. For every candidate (``candidates.catalogue``) fit its parameter on the fit experiments:
   coarse grid in the unit interval, then bounded Brent on the bracket around the best grid
   point; discrete candidates are enumerated; ``sensor_noise`` is fitted to residual energy.
   A simulation that raises or returns non-finite values scores a fixed large penalty, so
   bad parameter values steer the search away instead of stopping it.
3. Score each fitted model on the fit and held-out experiments: gap of docs/formats.md §4 (mean NRMSE) and
   *excess* gap: the residual energy above the recording-noise floor's upper bound
   (1 + FLOOR_MARGIN) n sigma_rec^2, so it reads 0 when only recording noise is left even
   where a channel's signal is barely above the noise.
4. Parsimony: nothing is named when the nominal excess gap on the fit set is below
   ``min_gap``. An effect is named when it removes at least ``min_reduction`` of the
   excess gap on the fit set and at least ``min_holdout_reduction`` on the held-out set (or
   does not worsen a held-out set that shows no gap). When the best single effect leaves an
   excess gap above ``min_gap``, pairs are grown from it (forward selection: every other
   effect screened with the single's parameter held, the best refined, then the single's
   parameter re-fitted; from the runner-up too when the best single was not accepted); a
   pair replaces the single when it removes at least ``pair_reduction`` of what the single
   left, on both sets.
5. Parameter uncertainty: Gauss-Newton standard errors from a central-difference Jacobian
   of the normalised residuals, with the sample count reduced by the residual's lag-1
   autocorrelation (AR(1) effective sample size). Coloured residuals make it approximate.
"""
from __future__ import annotations

import json
import logging
import math
import time
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.optimize import minimize_scalar

from ..experiment import gains_for_structure
from ..sim.engine import SimulationDiverged, SimulationFailed
from . import calibration, metrics, noise, residuals
from .candidates import EFFECTS, STICTION_RATIO, Candidate, catalogue

log = logging.getLogger(__name__)

PENALTY = 1e3
#: ``explained`` needs the judged gap within this multiple of the recording-noise floor
EXPLAINED_FLOOR = 2.0


def explained_rule(after: float, before: float, floor: float | None):
    """The explained-or-not rule (docs/diagnosis.md): ``(ok, threshold, text)``. ``ok`` when the
    judged gap ``after`` is at most ``EXPLAINED_FLOOR`` x the noise floor ``floor``, or, with no
    floor estimate (None), at most half the nominal gap ``before``. The text prints the
    threshold itself and the comparison's outcome, so that it cannot be read the wrong way."""
    if floor is not None:
        thr = EXPLAINED_FLOOR * floor
        how = f"{EXPLAINED_FLOOR:g} x noise floor {floor:.4f}"
    else:
        thr = 0.5 * before
        how = f"half the nominal gap {before:.4f}; no noise-floor estimate"
    ok = bool(np.isfinite(after) and after <= thr)      # an inf gap is never explained
    rule = f"gap {after:.4f} {'<=' if ok else '>'} threshold {thr:.4f} ({how})"
    return ok, thr, rule


@dataclass
class Options:
    """Diagnosis settings (defaults were tuned on the blind *dev* set only)."""

    pairs: bool = True
    pair_refine: int = 2                # effects refined after screening, per starting single
    min_gap: float = 0.01               # excess gap (mean NRMSE) below which nothing is named
    min_reduction: float = 0.5          # share of the fit excess gap an effect must remove
    min_holdout_reduction: float = 0.3  # ... and of the held-out excess gap
    pair_reduction: float = 0.5         # share of the single's remaining excess a pair must remove
    recording_noise: float | None = None   # V rms; None: estimate from the data
    include: tuple | None = None        # restrict the candidate effects
    seed: int = 0
    uncertainty: bool = True
    stiction: bool = True               # fit a breakaway torque above the kinetic friction torque
    stiction_gain: float = 0.05         # ... kept when it lowers the fit gap by this share
    progress: object = None             # callable(str) or None
    #: refit the nominal model's calibration nuisances with every model (``Calibration``)
    calibrate: bool = False
    calibrate_top: int = 3              # singles whose calibration is refitted after screening


@dataclass
class ModelScore:
    """A model (set of effects with parameters) scored on every experiment."""

    label: str
    effects: dict
    members: list
    nrmse: list                          # per experiment: channel -> NRMSE (gap of docs/formats.md §4)
    excess: list                         # per experiment: channel -> excess NRMSE
    fit_gap: float
    holdout_gap: float
    fit_excess: float
    holdout_excess: float
    noise_energy: list | None = None     # per experiment: channel -> E_c (V^2)
    sims: list | None = None             # per experiment: channel -> simulated V
    uncertainty: dict = field(default_factory=dict)
    u: dict = field(default_factory=dict)   # unit-interval parameter per member key
    nfev: int = 0
    cal: object = None                   # the Calibration this model was scored with


class DiagnosisError(Exception):
    """The diagnosis could not run (e.g. the nominal simulation failed)."""


def _key(effects):
    return json.dumps(effects, sort_keys=True)


class Evaluator:
    """Runs (and caches) noise-free simulations and scores models on all experiments."""

    def __init__(self, exps, roles, simulate, opts: Options):
        self.exps, self.roles, self.simulate, self.opts = exps, roles, simulate, opts
        self.cache = {}
        self.nsim = 0
        self.fit_idx = [i for i, r in enumerate(roles) if r == "fit"]
        self.ho_idx = [i for i, r in enumerate(roles) if r == "holdout"]
        #: the calibration nuisances every simulation uses (None: the nominal model as given)
        self.cal = None

    def sim(self, i, effects, cal=None):
        cal = self.cal if cal is None else cal
        k = (i, _key(effects), cal.key(i) if cal is not None else None)
        if k in self.cache:
            return self.cache[k]
        exp = self.exps[i]
        self.nsim += 1
        try:
            if cal is not None:
                exp, effects = cal.apply(i, exp, effects)
            res = self.simulate(exp, effects or None, seed=self.opts.seed, noise=False)
            out = {}
            for c in list(exp.outputs) + ["Va"]:
                if c in res.channels:
                    v = np.asarray(res.channels[c], dtype=float)
                    if v.shape != np.shape(exp.t) or not np.all(np.isfinite(v)) or np.max(np.abs(v)) > 1e6:
                        raise SimulationDiverged(f"{exp.name}: {c} diverged")
                    out[c] = v
            for c in exp.outputs:
                if c not in out:
                    raise KeyError(f"{exp.name}: the simulator returned no channel {c}")
        # what a model that cannot be simulated raises: a diverging run (non-finite or huge
        # record, numpy's floating-point errors), a singular matrix, the second simulator's
        # failure; the model then scores PENALTY. Anything else is a bug and surfaces.
        except (FloatingPointError, OverflowError, ZeroDivisionError, np.linalg.LinAlgError,
                SimulationFailed):
            out = None
        self.cache[k] = out
        return out

    def score(self, label, effects, members, idx=None, noise_energy=None, floors=None) -> ModelScore:
        idx = range(len(self.exps)) if idx is None else idx
        nr, ex, sims = [None] * len(self.exps), [None] * len(self.exps), [None] * len(self.exps)
        for i in idx:
            exp = self.exps[i]
            s = self.sim(i, effects)
            sims[i] = s
            ne = noise_energy[i] if noise_energy else None
            if s is None:
                nr[i] = {c: float("inf") for c in exp.outputs}
                ex[i] = dict(nr[i])
                continue
            nr[i] = metrics.nrmse(exp, s, ne)
            ex[i] = metrics.nrmse(exp, s, ne, floors[i] if floors else None)
        g = lambda sel, d: metrics.mean_gap([metrics.gap(d[i]) for i in sel if d[i] is not None])  # noqa: E731
        return ModelScore(label, effects, members, nr, ex,
                          g(self.fit_idx, nr), g(self.ho_idx, nr), g(self.fit_idx, ex), g(self.ho_idx, ex),
                          noise_energy=noise_energy, sims=sims, cal=self.cal)

    def objective(self, effects) -> float:
        """Mean gap of docs/formats.md §4 over the fit experiments; a diverged simulation scores PENALTY."""
        gaps = []
        for i in self.fit_idx:
            s = self.sim(i, effects)
            if s is None:
                return PENALTY
            gaps.append(metrics.gap(metrics.nrmse(self.exps[i], s)))
        v = float(np.mean(gaps))
        return v if np.isfinite(v) else PENALTY


def _dot(a, b) -> float:
    """sum(a * b), correctly rounded (``math.fsum``): the same bits whatever the arrays' memory
    alignment, which BLAS's dot and gemm kernels are not (one ulp apart on a Dask worker)."""
    return math.fsum((np.asarray(a, dtype=float) * np.asarray(b, dtype=float)).tolist())


def _lag1(x) -> float:
    """Lag-1 autocorrelation of ``x`` (``np.corrcoef(x[:-1], x[1:])[0, 1]``) with ``_dot``'s sums."""
    a, b = np.asarray(x[:-1], dtype=float), np.asarray(x[1:], dtype=float)
    a = a - math.fsum(a.tolist()) / len(a)
    b = b - math.fsum(b.tolist()) / len(b)
    den = math.sqrt(_dot(a, a) * _dot(b, b))
    return float(np.clip(_dot(a, b) / den, -1.0, 1.0)) if den > 0 else float("nan")


def _fed_back(exp, channel) -> bool:
    if exp.gains is None:
        return False
    pos, rate = gains_for_structure(exp.gains)
    return channel in pos or channel in rate


def _merge(*effs):
    out = {}
    for e in effs:
        out.update(e)
    return out


class Diagnosis:
    """Runs the procedure of the module docstring; ``result()`` gives the docs/formats.md §4 JSON dict."""

    def __init__(self, fit_exps, holdout_exps=(), simulate=None, options: Options | None = None):
        if simulate is None:
            from ..sim import simulate_experiment as simulate
        if not fit_exps:
            raise ValueError("at least one fit experiment is needed")
        self.opts = options or Options()
        self.exps = list(fit_exps) + list(holdout_exps)
        self.roles = ["fit"] * len(fit_exps) + ["holdout"] * len(holdout_exps)
        self.ev = Evaluator(self.exps, self.roles, simulate, self.opts)
        self.simulate = simulate
        self.t0 = time.perf_counter()

    def log(self, msg):
        if self.opts.progress:
            self.opts.progress(f"[{time.perf_counter() - self.t0:6.1f} s] {msg}")

    # ------------------------------------------------------------------ stages
    def run(self):
        ev, o = self.ev, self.opts
        self.nominal_sims = []
        for i, e in enumerate(self.exps):
            s = ev.sim(i, {})
            if s is None:
                raise DiagnosisError(f"{e.name}: the nominal simulation failed or diverged")
            self.nominal_sims.append(s)
        self.log(f"nominal simulations done ({len(self.exps)} experiments)")
        self.uncalibrated = None
        if o.calibrate:
            self.uncalibrated = ev.score("uncalibrated", {}, [])
            n0 = ev.nsim
            ev.cal = calibration.fit(ev, {})
            self.log(f"calibrated the nominal model: {json.dumps(ev.cal.to_json(self.exps))} "
                     f"[{ev.nsim - n0} sims]")
            self.nominal_sims = []
            for i, e in enumerate(self.exps):
                s = ev.sim(i, {})
                if s is None:
                    raise DiagnosisError(f"{e.name}: the calibrated nominal simulation failed or diverged")
                self.nominal_sims.append(s)
        self.analyses = [residuals.analyse_experiment(e, s) for e, s in zip(self.exps, self.nominal_sims)]
        self.where = residuals.where([a for a, r in zip(self.analyses, self.roles) if r == "fit"])
        self.sigmas = []
        for e, s, a in zip(self.exps, self.nominal_sims, self.analyses):
            if o.recording_noise is not None:
                self.sigmas.append(float(o.recording_noise))
            else:
                r = {c: np.where(e.channel_mask(c), e.channels[c] - s[c], 0.0) for c in e.outputs}
                self.sigmas.append(noise.floor_sigma(e, r, self._top(len(self.sigmas))))
        k = 1.0 + noise.FLOOR_MARGIN
        self.floors = [{c: k * int(np.count_nonzero(e.channel_mask(c))) * sg ** 2 for c in e.outputs}
                       for e, sg in zip(self.exps, self.sigmas)]
        self.nominal = ev.score("nominal", {}, [], floors=self.floors)
        self.log(f"nominal gap fit {self.nominal.fit_gap:.4f} (excess {self.nominal.fit_excess:.4f}), "
                 f"holdout {self.nominal.holdout_gap:.4f}; recording noise "
                 + ", ".join(f"{s * 1e3:.2f} mV" for s in self.sigmas))
        self.cands = catalogue([self.exps[i] for i in ev.fit_idx], o.include)
        if o.calibrate:        # the per-run offsets of the calibration contain a common one
            self.cands = [c for c in self.cands if c.effect != "input_offset"]
        self.singles = {}
        self.noise_models = None
        for cand, sc in self.screen():
            if sc is None:
                continue
            self.singles[cand.key] = sc
            self.log(f"{cand.key:24s} fit gap {sc.fit_gap:.4f} (excess {sc.fit_excess:.4f}), "
                     f"holdout {sc.holdout_gap:.4f}  {json.dumps(sc.effects)}  [{sc.nfev} sims]")
        if o.calibrate:
            self.recalibrate_singles()
        self.pairs = {}
        self.decide()
        self.judge()
        return self

    # ------------------------------------------------------------------ independent fits
    def screen(self) -> list:
        """[(candidate, its single fit or None)] for every candidate, in catalogue order (``_map``)."""
        return self._map("_single", [(c.key,) for c in self.cands], [c.key for c in self.cands],
                         "diagnosis singles", [{c.effect} for c in self.cands])

    def _single(self, key):
        n0 = self.ev.nsim
        sc = self.fit_single(self._cand(key))
        if sc is not None:
            sc.nfev = self.ev.nsim - n0
        return self._cand(key), sc           # the stiction fit may have replaced the candidate

    def _map(self, method: str, args: list, keys: list, desc: str, needs: list) -> list:
        """``[getattr(self, method)(*a) for a in args]`` for fits that are independent of each
        other (each its own effects, so its own simulations).

        With more than one worker (``beamnlp.executor``) they run as one batch, each task on a
        copy of this diagnosis; the simulations a task ran are merged back into the cache and
        counted, so the results and the counts are those of the serial run. Serial with one
        worker, inside a batch's task (nested batches run serially), or when the simulator
        cannot be sent to a worker (a closure). ``needs[i]``: the effect names task i's models
        are made of; it gets the cached simulations of models made of those only.
        """
        from ..executor import resolve

        workers, scheduler = resolve()
        if (workers == 1 and scheduler is None) or len(args) < 2 or not self._picklable():
            return [getattr(self, method)(*a) for a in args]
        from ..executor import TaskError, run_batch

        ev = self.ev
        prog, cache = self.opts.progress, ev.cache
        # each task gets the simulations its fits may meet again: the nominal model's at the
        # current calibration and those of models made of its own effects (every other entry
        # has an effect its fits never simulate)
        cal = ev.cal
        nominal = {k: v for k, v in cache.items()
                   if k[1] == _key({}) and k[2] == (cal.key(k[0]) if cal is not None else None)}
        names = {k: set(json.loads(k[1])) for k in cache if k[1] != _key({})}
        tasks = []
        for a, need in zip(args, needs):
            own = {k: cache[k] for k, nm in names.items() if nm <= set(need)}
            tasks.append((self, method, a, {**nominal, **own}))
        ev.cache = {}
        self.opts.progress = None        # a callable of this process: not for the workers
        try:
            rows = run_batch(_copy_task, tasks, desc=desc, keys=keys, progress=False)
        finally:
            self.opts.progress, ev.cache = prog, cache
        if rows and all(isinstance(r, TaskError) and r.error.startswith("BrokenProcessPool") for r in rows):
            # no worker could start (e.g. a script without the ``if __name__ == "__main__":``
            # guard that process pools need): the same fits, serially
            log.warning("%s: the process pool could not run (%s); running serially", desc, rows[0].error[:80])
            return [getattr(self, method)(*a) for a in args]
        out = []
        for r in rows:
            if isinstance(r, TaskError):
                if r.exception is not None:
                    raise r.exception
                raise DiagnosisError(f"{desc}: {r}")
            value, nsim, new_cache, noise_models = r
            ev.cache.update(new_cache)
            ev.nsim += nsim
            if noise_models is not None and self.noise_models is None:
                self.noise_models = noise_models
            out.append(value)
        for value in out:                # a candidate a task replaced (stiction) replaces ours
            if isinstance(value, tuple) and isinstance(value[0], Candidate):
                self.cands = [value[0] if c.key == value[0].key else c for c in self.cands]
        return out

    def _picklable(self) -> bool:
        import pickle

        try:
            pickle.dumps(self.simulate)
        except (pickle.PicklingError, AttributeError, TypeError):
            return False
        return True

    # ------------------------------------------------------------------ calibration
    def _using(self, cal):
        ev = self.ev

        class _Ctx:
            def __enter__(self_):
                self_.prev = ev.cal
                ev.cal = cal

            def __exit__(self_, *a):
                ev.cal = self_.prev
        return _Ctx()

    def recalibrate_singles(self):
        """With ``calibrate``: the best ``calibrate_top`` scalar singles (screened at the
        nominal model's calibration) get their parameter refitted jointly with the
        calibration nuisances (least squares from the screened value), the held-out runs'
        offsets then refitted with both held."""
        ev, o = self.ev, self.opts
        top = sorted((s for s in self.singles.values()
                      if self._cand(s.label).kind == "scalar" and not self._logged_only(self._cand(s.label))),
                     key=lambda s: s.fit_excess)[:o.calibrate_top]
        for new, cal, nsim in self._map("_recalibrate", [(sc.label,) for sc in top], [sc.label for sc in top],
                                        "diagnosis recalibrations", [{self._cand(sc.label).effect} for sc in top]):
            self.singles[new.label] = new
            self.log(f"{new.label:24s} recalibrated: fit gap {new.fit_gap:.4f} (excess {new.fit_excess:.4f}), "
                     f"holdout {new.holdout_gap:.4f}  {json.dumps(new.effects)} "
                     f"{json.dumps(cal.to_json(self.exps))} [{nsim} sims]")

    def _recalibrate(self, label):
        """One single's parameter refitted jointly with the calibration: (score, calibration, sims)."""
        ev = self.ev
        sc = self.singles[label]
        n0 = ev.nsim
        cand = self._cand(sc.label)
        cal, u = calibration.fit(ev, {}, start=ev.cal, cand=cand, u0=sc.u[cand.key])
        eff = cand.effects(cand.param.value(u))
        with self._using(cal):
            new = ev.score(cand.key, eff, [cand.key], floors=self.floors)
        new.u = {cand.key: u}
        new.nfev = sc.nfev + ev.nsim - n0
        return new, cal, ev.nsim - n0

    # ------------------------------------------------------------------ fitting
    def fit_scalar(self, cand: Candidate, base: dict | None = None, u0=None, grid=None, maxiter=10,
                   bracket=None):
        """(u, value, objective) minimising the fit gap over cand's parameter, others in ``base``.

        Without ``bracket``: a grid of ``grid`` points brackets the minimum first; with
        ``bracket=(lo, hi)`` (unit interval) the search starts at u0 inside that bracket.
        """
        ev = self.ev
        base = base or {}
        f = lambda u: ev.objective(_merge(base, cand.effects(cand.param.value(u))))  # noqa: E731
        if bracket is not None:
            us = [float(u0)]
            vals = [f(us[0])]
            lo, hi = max(0.0, bracket[0]), min(1.0, bracket[1])
            k = 0
        else:
            n = grid or cand.grid
            us = list(np.linspace(0.0, 1.0, n))
            if u0 is not None:
                us.append(float(u0))
            vals = [f(u) for u in us]
            order = np.argsort(us)
            us = [us[k] for k in order]
            vals = [vals[k] for k in order]
            k = int(np.argmin(vals))
            lo, hi = us[max(k - 1, 0)], us[min(k + 1, len(us) - 1)]
        best_u, best_v = us[k], vals[k]
        P = cand.param
        if P.quantum and not P.log:
            # integer pattern search on the quantised values around the best grid point
            nq = int(round((P.hi - P.lo) / P.quantum))
            qb = int(round((P.value(best_u) - P.lo) / P.quantum))
            step = max(1, int(round((hi - lo) * nq / 4)))
            while step >= 1:
                moved = False
                for q in (qb - step, qb + step):
                    if 0 <= q <= nq:
                        uq = q / nq
                        j = f(uq)
                        if j < best_v:
                            best_u, best_v, qb, moved = uq, j, q, True
                if not moved:
                    step //= 2
        elif hi > lo:
            r = minimize_scalar(f, bounds=(lo, hi), method="bounded",
                                options={"xatol": 1e-4, "maxiter": maxiter})
            if r.fun < best_v:
                best_u, best_v = float(r.x), float(r.fun)
        return best_u, cand.param.value(best_u), best_v

    def fit_single(self, cand: Candidate):
        ev = self.ev
        if cand.kind == "stochastic":
            return self.fit_noise({}, [cand.key])
        if cand.kind == "discrete":
            best = None
            for v in cand.values:
                eff = cand.effects(v)
                j = ev.objective(eff)
                if best is None or j < best[0]:
                    best = (j, v, eff)
            if best is None:
                return None
            sc = ev.score(cand.key, best[2], [cand.key], floors=self.floors)
            sc.u = {cand.key: best[1]}
            return sc
        if self._logged_only(cand):
            # the channel is only logged: the scale is linear least squares on the nominal run
            u = self._gain_closed_form(cand, self.nominal_sims)
            s = cand.param.value(u)
        else:
            u, s, j = self.fit_scalar(cand)
            if cand.effect == "coulomb_friction" and self.opts.stiction and s > 0:
                cand, u, s = self.fit_stiction(cand, u, s, j)
        eff = cand.effects(s)
        sc = ev.score(cand.key, eff, [cand.key], floors=self.floors)
        sc.u = {cand.key: u}
        return sc

    def fit_stiction(self, cand: Candidate, u, s, j):
        """Breakaway torque above the kinetic one: ratio searched with the torque held (grid of
        5 and Brent), then the torque re-fitted near its value; kept only if the fit gap drops
        by at least ``stiction_gain`` (relative), else stiction = torque (the simpler model)."""
        ev = self.ev
        P = STICTION_RATIO
        with_ratio = lambda r: replace(cand, fixed=dict(cand.fixed, stiction_ratio=r))  # noqa: E731
        f = lambda ur: ev.objective(with_ratio(P.value(ur)).effects(s))  # noqa: E731
        us = np.linspace(0.0, 1.0, 5)
        js = [j] + [f(x) for x in us[1:]]
        k = int(np.argmin(js))
        ub, jb = float(us[k]), js[k]
        lo, hi = us[max(k - 1, 0)], us[min(k + 1, 4)]
        r = minimize_scalar(f, bounds=(lo, hi), method="bounded", options={"xatol": 1e-3, "maxiter": 6})
        if r.fun < jb:
            ub, jb = float(r.x), float(r.fun)
        if jb >= (1.0 - self.opts.stiction_gain) * j:
            return cand, u, s
        c2 = with_ratio(P.value(ub))
        u2, s2, j2 = self.fit_scalar(c2, u0=u, bracket=(u - 0.05, u + 0.05), maxiter=6)
        self.cands = [c2 if c.key == cand.key else c for c in self.cands]
        return c2, u2, s2

    def _noise_models(self):
        if self.noise_models is None:
            self.noise_models = [noise.NoiseModel(e, self._simulate_for(i), s, self._top(i),
                                                  seed=self.opts.seed + 17 * i)
                                 for i, (e, s) in enumerate(zip(self.exps, self.nominal_sims))]
            self.log("sensor-noise Monte Carlo done")
        return self.noise_models

    def _simulate_for(self, i):
        """The simulator for experiment i with the nominal model's calibration (if any)."""
        cal = self.ev.cal
        if cal is None:
            return self.simulate

        def sim(exp, effects, **kw):
            exp, effects = cal.apply(i, exp, effects)
            return self.simulate(exp, effects or None, **kw)
        return sim

    def _top(self, i):
        m = self.analyses[i]["modes_hz"]
        return max(m) if m else 0.0

    def fit_noise(self, det_effects: dict, members: list, det_score: ModelScore | None = None):
        """sensor_noise on top of the deterministic ``det_effects`` (fit to residual energy)."""
        ev = self.ev
        models = self._noise_models()
        sims = [ev.sim(i, det_effects) for i in range(len(self.exps))]
        if any(sims[i] is None for i in ev.fit_idx):
            return None
        fit_res = [{c: self.exps[i].channels[c] - sims[i][c] for c in self.exps[i].outputs} for i in ev.fit_idx]
        vw, vh, ok = noise.fit_noise([models[i] for i in ev.fit_idx], fit_res,
                                     [self.sigmas[i] for i in ev.fit_idx])
        if not ok:
            return None
        sw, sh = (vw / noise.REF_WHITE) ** 2, (vh / noise.REF_HUM) ** 2
        ne = [m.energy(sw, sh) for m in models]
        eff = _merge(det_effects, {"sensor_noise": {"volts_rms": vw, "hum_60hz_volts": vh}})
        label = "+".join(members)
        sc = ev.score(label, det_effects, members, noise_energy=ne, floors=self.floors)
        sc.effects = eff
        return sc

    # ------------------------------------------------------------------ pairs
    def _cand(self, key):
        return next(c for c in self.cands if c.key == key)

    def _gain_closed_form(self, cand, base_sims):
        """Least-squares scale of a logged-only channel on top of simulations ``base_sims``."""
        c = cand.fixed["channel"]
        num = den = 0.0
        for i in self.ev.fit_idx:
            e = self.exps[i]
            if c not in e.outputs or base_sims[i] is None:
                continue
            m = e.channel_mask(c)
            yh = base_sims[i][c][m]
            w = 1.0 / max(metrics.channel_energy(e, c), 1e-30)
            num += w * float(np.dot(e.channels[c][m], yh))
            den += w * float(np.dot(yh, yh))
        s = float(np.clip(num / den if den > 0 else 1.0, cand.param.lo, cand.param.hi))
        return cand.param.unit_of(s)

    def _logged_only(self, cand):
        return cand.effect == "sensor_gain" and not any(
            _fed_back(self.exps[i], cand.fixed["channel"]) for i in self.ev.fit_idx)

    def forward_pairs(self, base: ModelScore, n_refine: int | None = None):
        """Pairs grown from the single model ``base``: every other effect is screened with
        ``base``'s parameter held (5-point grid and a short Brent, enumeration or closed form), the best
        ``n_refine`` are refined (Brent on the screening bracket) and then ``base``'s own
        parameter is re-fitted around its single optimum; sensor noise is added by its
        energy fit."""
        ev = self.ev
        n_refine = self.opts.pair_refine if n_refine is None else n_refine
        ka = base.members[0]
        ca = self._cand(ka)
        eff_a = base.effects
        base_sims = [ev.sim(i, eff_a) for i in range(len(self.exps))]
        others = [c for c in self.cands if c.effect != ca.effect and c.kind != "stochastic"]
        need = [self._names(eff_a) | {c.effect} for c in others]
        # every partner is screened independently of the others, then the best are refined
        # independently: two batches (``_map``)
        screened = self._map("_screen_partner", [(eff_a, base_sims, c.key) for c in others],
                             [f"{ka}+{c.key}" for c in others], "diagnosis pair screening", need)
        screened.sort(key=lambda x: x[0])
        best = screened[:n_refine]
        out = self._map("_refine_pair", [(ka, eff_a, base.u.get(ka), kb, ub, br) for _, kb, ub, br in best],
                        [f"{ka}+{kb}" for _, kb, _, _ in best], "diagnosis pair refinement",
                        [self._names(eff_a) | {self._cand(kb).effect} for _, kb, _, _ in best])
        if "sensor_noise" in self.singles and ca.effect != "sensor_noise":
            sc = self.fit_noise(eff_a, [ka, "sensor_noise"])
            if sc is not None:
                out.append(sc)
        return out

    def _screen_partner(self, eff_a, base_sims, key):
        """(objective, key, u, refinement bracket or None): partner ``key`` screened with the
        base model's effects ``eff_a`` held (5-point grid and a short Brent, enumeration or
        closed form)."""
        ev, c = self.ev, self._cand(key)
        if c.kind == "discrete":
            j, v = min((ev.objective(_merge(eff_a, c.effects(v))), v) for v in c.values)
            return j, c.key, v, None
        if self._logged_only(c):
            u = self._gain_closed_form(c, base_sims)
            return ev.objective(_merge(eff_a, c.effects(c.param.value(u)))), c.key, u, (u, u)
        u, _, j = self.fit_scalar(c, base=eff_a, grid=5, maxiter=4)
        w = 0.25 * (1.0 if c.param.quantum else 0.5)
        return j, c.key, u, (u - w, u + w)

    def _refine_pair(self, ka, eff_a, ua, kb, ub, br) -> ModelScore:
        """The pair ka + kb: kb refined on its screening bracket with ka held, then ka re-fitted
        around its single optimum ``ua`` with kb held; scored."""
        ev, ca, cb = self.ev, self._cand(ka), self._cand(kb)
        if cb.kind != "discrete" and br[1] > br[0]:
            ub, _, _ = self.fit_scalar(cb, base=eff_a, u0=ub, bracket=br, maxiter=6)
        eff_b = cb.effects(ub if cb.kind == "discrete" else cb.param.value(ub))
        if ca.kind == "discrete":
            ua = min((ev.objective(_merge(eff_b, ca.effects(v))), v) for v in ca.values)[1]
            eff_a2 = ca.effects(ua)
        elif self._logged_only(ca):
            sims_b = [ev.sim(i, eff_b) for i in range(len(self.exps))]
            ua = self._gain_closed_form(ca, sims_b)
            eff_a2 = ca.effects(ca.param.value(ua))
        else:
            ua, _, _ = self.fit_scalar(ca, base=eff_b, u0=ua, bracket=(ua - 0.1, ua + 0.1), maxiter=6)
            eff_a2 = ca.effects(ca.param.value(ua))
        sc = ev.score(f"{ka}+{kb}", _merge(eff_a2, eff_b), [ka, kb], floors=self.floors)
        sc.u = {ka: ua, kb: ub}
        return sc

    def _recalibrated_n(self, sc: ModelScore):
        """(``_recalibrated(sc)``, the simulations it ran)."""
        n0 = self.ev.nsim
        new = self._recalibrated(sc)
        return new, self.ev.nsim - n0

    @staticmethod
    def _names(effects) -> set:
        return set(effects)

    def _recalibrated(self, sc: ModelScore) -> ModelScore:
        """``sc`` rescored with its calibration refitted (deterministic models only)."""
        if "sensor_noise" in sc.effects:
            return sc
        cal = calibration.fit(self.ev, sc.effects, start=sc.cal)
        with self._using(cal):
            new = self.ev.score(sc.label, sc.effects, sc.members, floors=self.floors)
        new.u = sc.u
        return new

    # ------------------------------------------------------------------ verdict
    def _improves(self, before, after, ratio, has_sets=True):
        o = self.opts
        if not has_sets or not np.isfinite(before):
            return True
        if before < o.min_gap:          # this set shows no gap: only require it not to get worse
            return after <= before + 0.5 * o.min_gap
        return after <= (1.0 - ratio) * before and before - after >= 0.5 * o.min_gap

    def _passes(self, sc: ModelScore, ref: ModelScore, ratio_fit, ratio_ho):
        has_ho = bool(self.ev.ho_idx)
        return (self._improves(ref.fit_excess, sc.fit_excess, ratio_fit)
                and ref.fit_excess >= self.opts.min_gap
                and self._improves(ref.holdout_excess, sc.holdout_excess, ratio_ho, has_ho))

    def decide(self):
        o = self.opts
        nom = self.nominal
        ranked = sorted(self.singles.values(), key=lambda s: (s.fit_excess, s.fit_gap))
        self.ranked = ranked
        self.verdict_model = nom
        self.reason = ""
        if nom.fit_excess < o.min_gap:
            self.reason = (f"the nominal excess gap {nom.fit_excess:.4f} is below {o.min_gap}: "
                           "what is left is recording noise")
            return
        best = ranked[0] if ranked else None
        single_ok = best is not None and self._passes(best, nom, o.min_reduction, o.min_holdout_reduction)
        if single_ok:
            self.verdict_model = best
            self.reason = f"{best.label} removes {100 * (1 - best.fit_excess / nom.fit_excess):.0f} % of the fit excess gap"
        left = (best.fit_excess if single_ok else nom.fit_excess)
        if o.pairs and len(ranked) >= 2 and left >= o.min_gap:
            starts = [s for s in ranked if self._cand(s.label).effect != "sensor_noise"][:1 if single_ok else 2]
            for st in starts:
                n0 = self.ev.nsim
                with self._using(st.cal):
                    found = self.forward_pairs(st)
                nsim = self.ev.nsim - n0
                if o.calibrate:
                    rec = self._map("_recalibrated_n", [(sc,) for sc in found], [sc.label for sc in found],
                                    "diagnosis pair recalibrations", [self._names(sc.effects) for sc in found])
                    found = [sc for sc, _ in rec]
                    nsim += sum(n for _, n in rec)
                for i, sc in enumerate(found):
                    sc.nfev = nsim if i == 0 else 0    # the first pair found carries the search's sims
                    key = "+".join(sorted(sc.members))
                    if key in self.pairs and self.pairs[key].fit_excess <= sc.fit_excess:
                        continue
                    self.pairs[key] = sc
                    self.log(f"pair {sc.label:32s} fit gap {sc.fit_gap:.4f} (excess {sc.fit_excess:.4f}), "
                             f"holdout {sc.holdout_gap:.4f} [{sc.nfev} sims]")
            if self.pairs:
                bp = min(self.pairs.values(), key=lambda s: s.fit_excess)
                ref = self.verdict_model
                ok = (self._passes(bp, ref, o.pair_reduction, o.pair_reduction) if single_ok
                      else self._passes(bp, nom, o.min_reduction, o.min_holdout_reduction))
                if ok:
                    # strongest first: the member whose single fit removes more
                    bp.members = sorted(bp.members, key=lambda k: self.singles[k].fit_excess)
                    self.verdict_model = bp
                    self.reason = (f"{' + '.join(bp.members)} removes "
                                   f"{100 * (1 - bp.fit_excess / nom.fit_excess):.0f} % of the fit excess gap")
        if self.verdict_model is nom and not self.reason:
            self.reason = "no candidate removes enough of the gap on both the fit and held-out sets"
        if o.uncertainty and self.verdict_model is not nom:
            with self._using(self.verdict_model.cal):
                self.verdict_model.uncertainty = self.uncertainty(self.verdict_model)

    # ------------------------------------------------------------------ explained or not
    def floor_gap(self, idx) -> float | None:
        """The recording-noise floor in gap units over experiments ``idx``: the mean over
        experiments of the mean over channels of sqrt(n_c sigma^2 / ||y_c - mean||^2); None
        when no experiment has a noise-floor estimate."""
        vals = []
        for i in idx:
            sg = self.sigmas[i]
            if not (sg and np.isfinite(sg) and sg > 0):
                return None
            e = self.exps[i]
            per = [np.sqrt(np.count_nonzero(e.channel_mask(c)) * sg ** 2 / metrics.channel_energy(e, c))
                   for c in e.outputs if metrics.channel_energy(e, c) > 0]
            if per:
                vals.append(float(np.mean(per)))
        return float(np.mean(vals)) if vals else None

    def judge(self):
        """``explained``: the verdict's model brings the judged gap (held-out, or the fit gap
        without holdouts) to within ``EXPLAINED_FLOOR`` x the recording-noise floor, or, with no
        floor estimate, to at most half the nominal one. ``unexplained``: where the verdict
        model's remaining residual lies on the judged experiments (as ``where``)."""
        ev, vm, nom = self.ev, self.verdict_model, self.nominal
        idx = ev.ho_idx or ev.fit_idx
        after = vm.holdout_gap if ev.ho_idx else vm.fit_gap
        before = nom.holdout_gap if ev.ho_idx else nom.fit_gap
        fl = self.floor_gap(idx)
        ok, thr, rule = explained_rule(after, before, fl)
        self.explained = ok
        self.explained_rule = {"set": "holdout" if ev.ho_idx else "fit", "gap_after": after,
                               "gap_before": before, "noise_floor_gap": fl,
                               "threshold": thr, "rule": rule}
        an = []
        for i in idx:
            s = vm.sims[i] if vm.sims and vm.sims[i] is not None else ev.sim(i, self._det_effects(vm), vm.cal)
            if s is not None:
                an.append(residuals.analyse_experiment(self.exps[i], s))
        self.unexplained = residuals.where(an) if an else {}
        self.log(f"explained: {ok} ({rule}); rest in {self.unexplained.get('channel')}, "
                 f"{self.unexplained.get('band')}, {self.unexplained.get('window')}")

    # ------------------------------------------------------------------ uncertainty
    def uncertainty(self, sc: ModelScore) -> dict:
        """Standard errors of the scalar parameters of ``sc`` (see the module docstring)."""
        ev = self.ev
        keys = [k for k in sc.members if self._cand(k).kind == "scalar"]
        if not keys:
            return {}

        def resid(eff):
            out = []
            for i in ev.fit_idx:
                e = self.exps[i]
                s = ev.sim(i, eff)
                if s is None:
                    return None
                for c in e.outputs:
                    m = e.channel_mask(c)
                    out.append((e.channels[c][m] - s[c][m]) / np.sqrt(max(metrics.channel_energy(e, c), 1e-30)))
            return out

        base_parts = resid(self._det_effects(sc))
        if base_parts is None:
            return {}
        r0 = np.concatenate(base_parts)
        J = []
        for k in keys:
            c = self._cand(k)
            v = sc.effects[c.effect][c.param.name]
            h = 0.01 * (c.param.hi - c.param.lo) if not c.param.log else 0.02 * v
            cols = []
            for sgn in (1, -1):
                vv = float(np.clip(v + sgn * h, c.param.lo, c.param.hi))
                eff = dict(self._det_effects(sc))
                eff.update(c.effects(vv))
                parts = resid(eff)
                if parts is None:
                    return {}
                cols.append((np.concatenate(parts), vv))
            (rp, vp), (rm, vm) = cols
            if vp == vm:
                return {}
            J.append(-(rp - rm) / (vp - vm))
        J = np.array(J).T
        n, p = J.shape
        rho = [_lag1(x) for x in base_parts if len(x) > 2 and np.std(x) > 0]
        rho1 = float(np.clip(np.nanmean(rho), 0.0, 0.999)) if rho else 0.0
        n_eff = max(p + 1.0, n * (1 - rho1) / (1 + rho1))
        s2 = _dot(r0, r0) / max(n_eff - p, 1.0)
        try:
            JtJ = np.array([[_dot(J[:, a], J[:, b]) for b in range(p)] for a in range(p)])
            cov = s2 * np.linalg.inv(JtJ) * (n / n_eff)
        except np.linalg.LinAlgError:
            return {}
        out = {}
        for j, k in enumerate(keys):
            c = self._cand(k)
            out[f"{c.effect}.{c.param.name}"] = float(np.sqrt(max(cov[j, j], 0.0)))
        return out

    def residual_tests(self, sc: ModelScore) -> list:
        """Per experiment, channel -> (whiteness, input cross-correlation) of ``sc``'s residual."""
        out = []
        for i, e in enumerate(self.exps):
            s = sc.sims[i] if sc.sims and sc.sims[i] is not None else self.ev.sim(i, self._det_effects(sc), sc.cal)
            d = {}
            for c in e.outputs:
                r = np.where(e.channel_mask(c), e.channels[c] - s[c], 0.0) if s is not None else np.zeros(len(e.t))
                u = e.channels.get("Va", s.get("Va") if s is not None else None)
                d[c] = (residuals.whiteness(e.t, r),
                        residuals.cross_correlation(e.t, r, u) if u is not None else {})
            out.append(d)
        return out

    @staticmethod
    def _det_effects(sc):
        return {k: v for k, v in sc.effects.items() if k != "sensor_noise"}

    # ------------------------------------------------------------------ output
    def result(self) -> dict:
        """The JSON of docs/formats.md section 4 (plus extra keys of the project's own)."""
        vm, nom = self.verdict_model, self.nominal
        verdict = [self._cand(k).effect for k in vm.members] if vm is not nom else []
        exps = []
        for i, e in enumerate(self.exps):
            exps.append({"name": e.name, "role": self.roles[i],
                         "source": str(e.source) if e.source else None,
                         "fit_percent_before": metrics.fit_percent(nom.nrmse[i]),
                         "fit_percent_after": metrics.fit_percent(vm.nrmse[i]),
                         "gap_before": metrics.gap(nom.nrmse[i]), "gap_after": metrics.gap(vm.nrmse[i]),
                         "recording_noise_volts_rms": self.sigmas[i]})

        def entry(sc):
            d = {"effect": "+".join(self._cand(k).effect for k in sc.members),
                 "effects": [self._cand(k).effect for k in sc.members],
                 "parameters": (sc.effects[self._cand(sc.members[0]).effect] if len(sc.members) == 1
                                else {self._cand(k).effect: sc.effects[self._cand(k).effect] for k in sc.members}),
                 "fit_gap_after": sc.fit_gap, "holdout_gap_after": sc.holdout_gap,
                 "fit_excess_gap_after": sc.fit_excess, "holdout_excess_gap_after": sc.holdout_excess,
                 "simulations": sc.nfev}
            if sc.uncertainty:
                d["uncertainty"] = sc.uncertainty
            if self.opts.calibrate and sc.cal is not None:
                d["calibration"] = sc.cal.to_json(self.exps)
            return d

        ranking = [entry(s) for s in self.ranked]
        pairs = [entry(s) for s in sorted(self.pairs.values(), key=lambda s: s.fit_excess)]
        return {"format": "beamnlp-diagnosis/1",
                "experiments": exps,
                "gap": {"fit_before": nom.fit_gap, "fit_after": vm.fit_gap,
                        "holdout_before": nom.holdout_gap if self.ev.ho_idx else None,
                        "holdout_after": vm.holdout_gap if self.ev.ho_idx else None,
                        "fit_excess_before": nom.fit_excess, "fit_excess_after": vm.fit_excess,
                        "holdout_excess_before": nom.holdout_excess if self.ev.ho_idx else None,
                        "holdout_excess_after": vm.holdout_excess if self.ev.ho_idx else None},
                "where": self.where,
                "ranking": ranking,
                "pairs": pairs,
                "verdict": verdict,
                "explained": self.explained,
                "unexplained": self.unexplained,
                "explained_rule": self.explained_rule,
                "calibration": ({"nominal": nom.cal.to_json(self.exps),
                                 "verdict": vm.cal.to_json(self.exps),
                                 "uncalibrated_gap": {"fit": self.uncalibrated.fit_gap,
                                                      "holdout": (self.uncalibrated.holdout_gap
                                                                  if self.ev.ho_idx else None)}}
                                if self.opts.calibrate else None),
                "verdict_parameters": ({self._cand(k).effect: vm.effects[self._cand(k).effect] for k in vm.members}
                                       if vm is not nom else {}),
                "uncertainty": vm.uncertainty if vm is not nom else {},
                "reason": self.reason,
                "criterion": {"min_gap": self.opts.min_gap, "min_reduction": self.opts.min_reduction,
                              "min_holdout_reduction": self.opts.min_holdout_reduction,
                              "pair_reduction": self.opts.pair_reduction},
                "simulations": self.ev.nsim,
                "wall_time_s": time.perf_counter() - self.t0,
                "candidates": list(EFFECTS) if self.opts.include is None else list(self.opts.include)}


def _copy_task(task):
    """``Diagnosis._map``'s task: one method call on a copy of the diagnosis; (its value, the
    simulations it ran, the cache entries they added, the noise models if it built them)."""
    diag, method, args, cache = task
    ev = diag.ev
    ev.cache = cache
    n0, before = ev.nsim, set(ev.cache)
    value = getattr(diag, method)(*args)
    new = {k: v for k, v in ev.cache.items() if k not in before}
    return value, ev.nsim - n0, new, diag.noise_models


def diagnose(fit_exps, holdout_exps=(), simulate=None, options: Options | None = None) -> Diagnosis:
    """Run a diagnosis; returns the finished ``Diagnosis`` (``.result()`` is the JSON dict)."""
    return Diagnosis(fit_exps, holdout_exps, simulate, options).run()


def stderr_progress(msg):
    """The diagnose command's progress: one INFO line per stage (``cli.main`` sets the handler)."""
    log.info(msg)
