"""The IST rig study: load, trim, calibrate, validate, diagnose (``beamnlp ist``).

The data path, in order: ``load`` (the runs, the start-up trim, the clipping masks, the docs/formats.md
section 3 experiments), ``calibrate`` (the linear model by simulation error, FOH and ZOH input),
``write_experiments`` (the experiment files with the calibrated plant, re-read to prove the round
trip: the diagnosis reads them as ``beamnlp diagnose`` would), ``validate`` (simulation of
every run), ``input_effect_study`` (the rig-specific refits of input-side effects) and
``run_diagnosis`` (the diagnosis library, ``beamnlp.diagnosis.core.diagnose``). The rig's own
data loader and linear model are ``beamnlp.rigs.ist``.

``run(config, out=...)`` returns an ``IstResult``; ``beamnlp.reports.ist.write`` renders it
(calibration.json, diagnosis.json, diagnosis/, report.md and the figures).
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

import numpy as np
import yaml

from ..config import Ctx, as_float, as_int, as_str, check_keys, load_yaml
from ..errors import InputError
from ..experiment import load_experiment, write_experiment
from ..plant.config import plant_from_config
from ..rigs import ist
from ..sim import simulate_experiment
from . import ExecutorSettings, executor_from_config

log = logging.getLogger(__name__)


def _omit_none_json(obj) -> dict:
    """The dataclass's fields in order, leaving out those that are None and marked optional."""
    out = {}
    for f in fields(obj):
        if f.metadata.get("json") is False:
            continue
        v = getattr(obj, f.name)
        if v is None and f.metadata.get("optional"):
            continue
        out[f.name] = v.to_json() if hasattr(v, "to_json") else v
    return out


def _opt():
    return field(default=None, metadata={"optional": True})


def _hidden(default=None):
    return field(default=default, repr=False, compare=False, metadata={"json": False})


DEFAULT_CONFIG = "configs/ist/rig.yaml"
CONFIG_KEYS = {"format", "data_dir", "trim", "clip", "model", "calibration", "diagnosis", "executor"}


@dataclass
class StudyConfig:
    """The validated ``configs/ist/rig.yaml``."""

    path: Path
    data_dir: Path
    trim_rule: str
    trim_tolerance: float
    trim_seconds: float
    clip_tol: float
    clip_guard: int
    clip_max_fraction: float
    plant_path: Path
    modes: int
    calib_run: str
    validate: list
    diag_fit: list
    diag_holdout: list
    executor: ExecutorSettings = ExecutorSettings()


def load_config(path) -> StudyConfig:
    path = Path(path)
    d = load_yaml(path)
    ctx = Ctx(path)
    check_keys(d, CONFIG_KEYS, ctx, required=("data_dir",))
    if d.get("format", "beamnlp-ist/1") != "beamnlp-ist/1":
        raise ctx.sub("format").error("must be beamnlp-ist/1")
    base = path.parent
    tr = check_keys(d.get("trim", {}) or {}, {"rule", "tolerance", "seconds"}, ctx.sub("trim"))
    cl = check_keys(d.get("clip", {}) or {}, {"tolerance_v", "guard_samples", "max_fraction"},
                    ctx.sub("clip"))
    mo = check_keys(d.get("model", {}) or {}, {"plant", "modes"}, ctx.sub("model"))
    ca = check_keys(d.get("calibration", {}) or {}, {"run", "validate"}, ctx.sub("calibration"))
    di = check_keys(d.get("diagnosis", {}) or {}, {"fit", "holdout"}, ctx.sub("diagnosis"))

    def runs(v, c):
        if not isinstance(v, list) or not all(isinstance(x, str) for x in v):
            raise c.error("must be a list of run names")
        for x in v:
            if x not in ist.RUNS:
                raise c.error(f"unknown run {x!r} (runs: {', '.join(ist.RUNS)})")
        return list(v)

    rule = as_str(tr.get("rule", "speed_settled"), ctx.sub("trim").sub("rule"),
                  ("speed_settled", "seconds"))
    calib = as_str(ca.get("run", "prbs"), ctx.sub("calibration").sub("run"), tuple(ist.RUNS))
    executor = executor_from_config(path, d)      # executor: {workers, scheduler} (docs/batches.md)
    return StudyConfig(
        path=path, data_dir=base / as_str(d["data_dir"], ctx.sub("data_dir")),
        trim_rule=rule,
        trim_tolerance=as_float(tr.get("tolerance", 0.03), ctx.sub("trim").sub("tolerance"), min=1e-6),
        trim_seconds=as_float(tr.get("seconds", 10.0), ctx.sub("trim").sub("seconds"), min=0.0),
        clip_tol=as_float(cl.get("tolerance_v", 2 * ist.LSB_V), ctx.sub("clip").sub("tolerance_v"), min=0.0),
        clip_guard=as_int(cl.get("guard_samples", 2), ctx.sub("clip").sub("guard_samples"), min=0, max=1000),
        clip_max_fraction=as_float(cl.get("max_fraction", 0.5), ctx.sub("clip").sub("max_fraction"),
                                   min=0.0, max=1.0),
        plant_path=base / as_str(mo.get("plant", "plant.yaml"), ctx.sub("model").sub("plant")),
        modes=as_int(mo.get("modes", 2), ctx.sub("model").sub("modes"), min=1, max=8),
        calib_run=calib,
        validate=runs(ca.get("validate", [r for r in ist.RUNS if r != calib]),
                      ctx.sub("calibration").sub("validate")),
        diag_fit=runs(di.get("fit", ["prbs", "saw"]), ctx.sub("diagnosis").sub("fit")),
        diag_holdout=runs(di.get("holdout", ["square"]), ctx.sub("diagnosis").sub("holdout")),
        executor=executor)




def _calibrate_task(task):
    """Executor task: one calibration (``ist.calibrate``) of (experiments, start, modes, hold)."""
    exps, start, modes, hold = task
    return ist.calibrate(exps, start, modes=modes, hold=hold)


def _input_fit_task(task):
    """Executor task: one input model refitted (``ist.fit_input_model``) on the fit runs."""
    exps, model, start, modes = task
    return ist.fit_input_model(exps, model, start, modes=modes)


def _batch(fn, tasks, keys, desc, workers, scheduler):
    """``run_batch`` whose failed task re-raises its exception (a calibration has no fallback)."""
    from ..executor import TaskError, run_batch

    out = run_batch(fn, tasks, workers=workers, scheduler=scheduler, desc=desc, keys=keys)
    for r in out:
        if isinstance(r, TaskError):
            if r.exception is not None:
                raise r.exception
            raise RuntimeError(str(r))
    return out




#: the start of the records the rig's authors scored (their cross_validation.m: data from t = 10 s)
AUTHORS_TRIM_S = 10.0
#: what the rig's authors reported (README; their cross_validation.m: RMSE of y in deg,
#: models estimated on the square run, data from t = 10 s, simulation from rest)
AUTHORS = {"model": "ARMAX, 3 to 8 poles, estimated on the square (or PRBS) run",
           "fit_percent_estimation_run": [92.8, 98.1],
           "rmse_deg": {"prbs": 28.3, "saw": [10.3, 10.8]},
           "note": "fit% is on their filtered, differenced estimation data, not a simulation fit "
                   "of the pot or gauge channel; RMSE is of y = theta + alpha in degrees over "
                   "t >= 10 s with the clipped gauge volts left in (sawtooth)."}


def derived(plant, cal) -> "Derived":
    """Physical quantities implied by the calibration (relative to the nominal mass per length)."""
    ev = plant.open_loop_eigenvalues()
    osc = [e for e in ev if e.imag > 1e-9]
    osc.sort(key=lambda e: e.imag)
    p = cal.params
    return Derived(
        frequencies_rad_s=[float(e.imag) for e in osc],
        frequencies_hz=[float(e.imag / 2 / math.pi) for e in osc],
        damping_ratios=[float(-e.real / abs(e)) for e in osc],
        real_poles=[float(e.real) for e in ev if abs(e.imag) <= 1e-9],
        EI_lb_in2=plant.beam.EI, mass_per_length=plant.beam.mass_per_length,
        hub_inertia_lb_in_s2=plant.beam.hub_inertia, total_inertia_lb_in_s2=float(plant.M[0, 0]),
        input_gain_lb_in_per_v=plant.motor.input_gain, back_emf_lb_in_s=plant.motor.back_emf,
        velocity_gain_deg_s_per_v=math.degrees(p.velocity_gain),
        gauge_ke_deg_per_v=ist.KE_DEG_PER_V / p.gauge_scale)


#: a model is named when it removes this share of the fit runs' gap and this share of the
#: held-out runs' gap (gap of docs/formats.md §4: mean over runs of the mean NRMSE over usable channels)
MIN_FIT_REDUCTION = 0.3
MIN_HOLDOUT_REDUCTION = 0.1




def _gap(exps, sims, names):
    vals = []
    for n in names:
        e = exps[n]
        nr = [ist.nrmse(e.channels[c], sims[n][c], e.channel_mask(c)) for c in e.outputs
              if e.channel_mask(c).sum() >= 2]
        vals.append(float(np.mean(nr)))
    return float(np.mean(vals)) if vals else None




#: the docs/formats.md section 4 effect names of each input model
EFFECT_NAMES_OF = {"input_offset": ["input_offset"], "deadband": ["coulomb_friction"],
                   "deadband_asymmetric": ["coulomb_friction", "input_offset"],
                   "run_offset": ["input_offset"],
                   "deadband_run_offset": ["coulomb_friction", "input_offset"]}




def simulator_check(exps, fit, plant, per_run) -> dict:
    """The verdict as effects of docs/formats.md §5 (coulomb_friction torque = half-width x input gain, and
    input_offset) simulated by ``beamnlp.sim.simulate_experiment`` on the refitted plant."""
    half = (fit.u_plus + fit.u_minus) / 2
    out = {}
    for n, e in exps.items():
        eff = {}
        if half > 0:
            eff["coulomb_friction"] = {"torque_lb_in": float(half * plant.motor.input_gain)}
        if per_run[n]["offset_v"]:
            eff["input_offset"] = {"volts": float(per_run[n]["offset_v"])}
        try:
            res = simulate_experiment(replace(e, plant=plant), eff, seed=0, noise=False)
            ch = {c: np.asarray(v) for c, v in res.channels.items()}
            out[n] = {"effects": eff, "fit_percent": ist.channel_fits(e, ch)}
        except (InputError, ValueError) as exc:  # the simulator refused the experiment: reported
            out[n] = {"effects": eff, "error": f"{type(exc).__name__}: {exc}"}
        log.info("simulator check %s: %s", n, out[n].get("fit_percent", out[n].get("error")))
    return out




#: where the generic ``beamnlp diagnose`` JSON goes (diagnosis.json is the rig's verdict)
GENERIC_JSON = "diagnosis/beamnlp_diagnose.json"




def diagnosis_json(s: dict, cfg: StudyConfig) -> dict:
    """The rig diagnosis in the docs/formats.md section 4 format (``beamnlp-diagnosis/1``), extended.

    before = the nominal model calibrated on the calibration run; after = the verdict's model
    (linear parameters refitted with its effects on the fit runs; the held-out run's own input
    offset estimated as its one nuisance parameter).
    """
    ie = s["input_effects"]
    nom = ie["nominal"]
    m = ie["verdict"][0] if ie["verdict"] else None
    after = ie["models"][m] if m else None
    exps = []
    for n in cfg.diag_fit + cfg.diag_holdout:
        exps.append({"name": n, "role": "fit" if n in cfg.diag_fit else "holdout",
                     "fit_percent_before": {c: v for c, v in nom["fit_percent"][n].items() if v is not None},
                     "fit_percent_after": ({c: v for c, v in after["fit_percent"][n].items() if v is not None}
                                           if after else {c: v for c, v in nom["fit_percent"][n].items()
                                                          if v is not None})})
    ranking = []
    for name, r in ie["models"].items():
        if name == "linear":
            continue
        half = r["thresholds_v"]["deadband_width_v"] / 2
        params = {}
        if half > 0:
            params["torque_lb_in"] = r["torque_lb_in"]
            params["deadband_half_width_v"] = half
        params["offset_v"] = {n: v["offset_v"] for n, v in r["per_run_thresholds_v"].items()}
        ranking.append({"effect": "+".join(EFFECT_NAMES_OF[name]), "model": name, "parameters": params,
                        "per_sign_thresholds_v": r["per_run_thresholds_v"],
                        "fit_gap_after": r["fit_gap"], "holdout_gap_after": r["holdout_gap"],
                        "named": bool(r.get("earns_place"))})
    ranking.sort(key=lambda e: (e["holdout_gap_after"], e["fit_gap_after"]))
    g = s.get("diagnosis", {}) or {}
    gen = g.get("result") or {}
    study = _input_study_json(s, cfg, exps, ranking, nom, after, m, ie, g, gen)
    if gen:
        # the rig's diagnosis is the library's (the same as ``beamnlp diagnose`` prints);
        # the rig-specific input-effect study rides along as a cross-check
        out = dict(gen)
        out["method"] = ("beamnlp.diagnosis.core.diagnose with the calibration refitted with every "
                         "effect (beamnlp diagnose --calibrate); see report.md")
        out["command"] = g.get("argv")
        out["input_effect_study"] = study
        return out
    return study


def _input_study_json(s, cfg, exps, ranking, nom, after, m, ie, g, gen) -> dict:
    return {"format": "beamnlp-diagnosis/1",
            "method": "input-side effects refitted together with the linear model "
                      "(beamnlp.reports.ist.input_effect_study); see report.md",
            "experiments": exps,
            "gap": {"fit_before": nom["fit_gap"], "fit_after": after["fit_gap"] if after else nom["fit_gap"],
                    "holdout_before": nom["holdout_gap"],
                    "holdout_after": after["holdout_gap"] if after else nom["holdout_gap"],
                    "linear_refit": {"fit": ie["models"]["linear"]["fit_gap"],
                                     "holdout": ie["models"]["linear"]["holdout_gap"]}},
            "where": gen.get("where", {"channel": "Thm"}),
            "ranking": ranking,
            "verdict": EFFECT_NAMES_OF.get(m, []) if m else [],
            "verdict_model": m,
            "criterion": ie["criterion"],
            "beamnlp_diagnose": {"status": g.get("status"), "argv": g.get("argv"),
                                 "json": GENERIC_JSON, "verdict": gen.get("verdict"),
                                 "gap": gen.get("gap")}}




def diagnose_command(cfg: StudyConfig, dpaths: dict, out: Path, include=None, pairs=True) -> list:
    """The ``beamnlp diagnose`` command line that gives the same diagnosis as the rig pipeline
    (``include``/``pairs``: a reduced candidate set, for tests)."""
    return (["beamnlp", "diagnose"] + [str(dpaths[n]) for n in cfg.diag_fit] + ["--holdout"]
            + [str(dpaths[n]) for n in cfg.diag_holdout]
            + ["--calibrate", "--min-holdout-reduction", f"{MIN_HOLDOUT_REDUCTION:g}"]
            + (["--effects", ",".join(include)] if include else []) + ([] if pairs else ["--no-pairs"])
            + ["--out", str(out / "diagnosis"), "--json", str(out / GENERIC_JSON)])


def diagnosis_options(progress=None, include=None, pairs=True):
    """The diagnosis options of the rig pipeline (``--calibrate --min-holdout-reduction``)."""
    from ..diagnosis.core import Options

    return Options(calibrate=True, min_holdout_reduction=MIN_HOLDOUT_REDUCTION, progress=progress,
                   include=tuple(include) if include else None, pairs=pairs)


def run_diagnosis(cfg: StudyConfig, out: Path, paths: dict, include=None, pairs=True,
                  final: Path | None = None) -> "DiagnosisRun":
    """The diagnosis library (``beamnlp.diagnosis.core.diagnose``, as ``beamnlp diagnose``
    runs it) on the written experiments, with the nominal model's calibration refitted with
    every effect. The report writes ``diagnosis/`` (report, JSON, figures) like the command.

    ``final``: where ``out`` will be after the caller's rename (see ``run_study``); the
    command line and the experiments' ``source`` are recorded under it."""
    from ..diagnosis.core import DiagnosisError, diagnose

    out = Path(out)
    shown = out if final is None else Path(final)

    def as_final(p):
        """``p`` (a file under ``out``) as it will be named under ``final``."""
        p = Path(p)
        if final is None or out not in p.parents:
            return p
        return shown / p.relative_to(out)

    # a channel excluded whole is left out of the diagnosis copy ("not recorded", docs/formats.md §3):
    # the diagnosis scores only usable samples and has nothing to score there
    dpaths = {}
    for n in cfg.diag_fit + cfg.diag_holdout:
        e = load_experiment(paths[n])
        drop = [c for c in e.outputs if not e.channel_mask(c).any()]
        if drop:
            e = replace(e, channels={c: v for c, v in e.channels.items() if c not in drop},
                        mask={c: m for c, m in e.mask.items() if c not in drop},
                        plant_spec="../../plant_calibrated.yaml",
                        notes=e.notes + f" Diagnosis copy: {', '.join(drop)} left out (no usable sample).")
            dpaths[n] = write_experiment(e, out / "experiments" / "diagnosis", n)
        else:
            dpaths[n] = paths[n]
    argv = diagnose_command(cfg, {n: as_final(p) for n, p in dpaths.items()}, shown, include, pairs)
    log.info("diagnosis (as %s)", " ".join(argv))
    fit = [replace(load_experiment(dpaths[n]), source=as_final(dpaths[n])) for n in cfg.diag_fit]
    hold = [replace(load_experiment(dpaths[n]), source=as_final(dpaths[n])) for n in cfg.diag_holdout]
    try:
        d = diagnose(fit, hold, options=diagnosis_options(lambda m: log.info("diagnose %s", m), include, pairs))
    except DiagnosisError as exc:
        log.warning("diagnosis failed: %s", exc)
        return DiagnosisRun("failed", argv, reason=str(exc))
    return DiagnosisRun("ran", argv, diagnosis=d, result=d.result())


# ----------------------------------------------------------------------------- the result
@dataclass(frozen=True)
class TrimSpeed:
    """One half period of the square run: start, input, shaft speed and relative deviation."""

    t_s: float
    u_v: float
    speed_v_per_s: float
    deviation: float

    def to_json(self) -> dict:
        return {"t_s": self.t_s, "u_v": self.u_v, "speed_v_per_s": self.speed_v_per_s,
                "deviation": self.deviation}


@dataclass(frozen=True)
class Trim:
    """The start-up trim: the one applied (``trim_s``) and the speed-settled rule's."""

    trim_s: float
    rule_s: float
    rule: str
    tolerance: float
    speeds: tuple


@dataclass
class RigData:
    """The runs as loaded: raw records, the experiments (trimmed, clipping masked), per-run
    loader facts (``loader``: rigs.ist's record, plus the clipping of the raw record)."""

    runs: dict
    trim: Trim
    experiments: dict
    loader: dict
    start_plant: object
    start: object


@dataclass
class Calibration:
    """The FOH calibration (the nominal model), the ZOH one beside it and the calibrated plant."""

    foh: object                           # rigs.ist.CalibrationResult
    zoh: object
    zoh_fit_percent: dict
    plant: object = None
    plant_config: dict = None


@dataclass
class Derived:
    """Physical quantities implied by the calibration (relative to the nominal mass per length)."""

    frequencies_rad_s: list
    frequencies_hz: list
    damping_ratios: list
    real_poles: list
    EI_lb_in2: float
    mass_per_length: float
    hub_inertia_lb_in_s2: float
    total_inertia_lb_in_s2: float
    input_gain_lb_in_per_v: float
    back_emf_lb_in_s: float
    velocity_gain_deg_s_per_v: float
    gauge_ke_deg_per_v: float
    scale_note: str = ("EI, inertias, input gain and back EMF scale with the nominal mass per "
                       "length; only their ratios are identified")

    def to_json(self) -> dict:
        return _omit_none_json(self)


@dataclass
class ValidationRow:
    """One run simulated open loop with the calibrated plant."""

    authors_protocol_rmse_deg: float
    role: str
    fit_percent: dict
    authors_metric: dict
    simulator: str = "rigs.ist.simulate_linear"
    simulate_experiment_max_dev_v: float | None = _opt()
    fit_percent_simulate_experiment: dict | None = _opt()
    simulate_experiment_error: str | None = _opt()

    def to_json(self) -> dict:
        return _omit_none_json(self)


@dataclass
class NominalScores:
    fit_gap: float
    holdout_gap: float
    fit_percent: dict

    def to_json(self) -> dict:
        return _omit_none_json(self)


@dataclass
class InputModel:
    """One input model refitted with the linear parameters on the fit runs, scored on all runs;
    ``vs`` .. ``earns_place``: its step of the parsimony chain (not for ``linear``)."""

    status: str
    success: bool
    cost: float
    thresholds_v: dict
    per_run_thresholds_v: dict
    std: dict
    params: dict
    torque_lb_in: float
    fit_gap: float
    holdout_gap: float
    fit_percent: dict
    authors_metric: dict
    authors_protocol_rmse_deg: dict | None = _opt()
    holdout_gap_mean_offset: float | None = _opt()
    holdout_fit_percent_mean_offset: dict | None = _opt()
    vs: str | None = _opt()
    fit_reduction: float | None = _opt()
    holdout_reduction: float | None = _opt()
    earns_place: bool | None = _opt()

    @property
    def half_width_v(self) -> float:
        return self.thresholds_v["deadband_width_v"] / 2

    def offsets_v(self) -> dict:
        return {n: v["offset_v"] for n, v in self.per_run_thresholds_v.items()}

    def to_json(self) -> dict:
        return _omit_none_json(self)


@dataclass
class InputEffects:
    """The rig's input-effect study: every model, the parsimony chain and its verdict;
    ``shown``: the model drawn in the figures, with its simulations (not in the JSON)."""

    fit_runs: list
    holdout_runs: list
    nominal: NominalScores
    models: dict
    chain: list
    verdict: list
    effects: list
    best_on_fit_runs: str
    criterion: dict
    simulator_check: dict | None = _opt()
    shown: dict = _hidden()

    @property
    def chosen(self) -> str | None:
        return self.verdict[0] if self.verdict else None

    def to_json(self) -> dict:
        d = _omit_none_json(self)
        d["models"] = {k: v.to_json() for k, v in self.models.items()}
        return d


@dataclass
class DiagnosisRun:
    """The diagnosis library on the written experiments (``diagnosis``: the finished
    ``Diagnosis``, for its report; ``result``: its JSON)."""

    status: str
    argv: list
    reason: str | None = None
    result: dict | None = None
    diagnosis: object = _hidden()

    def to_json(self) -> dict:
        d = {"status": self.status, "argv": self.argv}
        if self.reason is not None:
            d["reason"] = self.reason
        if self.result is not None:
            d["result"] = self.result
        return d


@dataclass
class IstResult:
    """Everything ``beamnlp ist`` reports; ``data``, ``sims``: the records for the figures."""

    config: StudyConfig
    data: RigData
    calibration: Calibration
    derived: Derived
    validation: dict
    sims: dict
    input_effects: InputEffects
    diagnosis: DiagnosisRun | None = None
    paths: dict = field(default_factory=dict)
    authors: dict = field(default_factory=lambda: dict(AUTHORS))

    @property
    def trim(self) -> Trim:
        return self.data.trim

    @property
    def passed(self) -> bool:
        """The calibration converged and the diagnosis (when asked for) ran."""
        d = self.diagnosis
        return bool(self.calibration.foh.success and (d is None or d.status in ("ran", "not_run")))

    def calibration_json(self) -> dict:
        """calibration.json: the study's summary."""
        t = self.trim
        d = {"format": "beamnlp-ist-calibration/1", "data_dir": str(self.config.data_dir),
             "trim_s": t.trim_s, "trim_rule_s": t.rule_s, "trim_rule": t.rule, "trim_tolerance": t.tolerance,
             "trim_speeds": [s.to_json() for s in t.speeds], "loader": self.data.loader,
             "calibration": self.calibration.foh.to_json(),
             "calibration_zoh": dict(self.calibration.zoh.to_json(), fit_percent=self.calibration.zoh_fit_percent),
             "derived": self.derived.to_json(),
             "validation": {n: r.to_json() for n, r in self.validation.items()},
             "authors": self.authors, "input_effects": self.input_effects.to_json()}
        if self.diagnosis is not None:
            d["diagnosis"] = self.diagnosis.to_json()
        return d

    def to_json(self) -> dict:
        return self.calibration_json()

    def diagnosis_json(self) -> dict:
        """diagnosis.json (docs/formats.md section 4 format, extended): see ``diagnosis_json``."""
        return diagnosis_json(self.calibration_json(), self.config)



# ----------------------------------------------------------------------------- the study
def load(cfg: StudyConfig) -> RigData:
    """The runs, the start-up trim, the start plant and the experiments with the gauge's
    clipped samples masked (docs/formats.md section 3)."""
    runs = ist.load_runs(cfg.data_dir)
    trim_rule_s, speed_rows = ist.startup_trim(runs["square"], cfg.trim_tolerance)
    trim_s = cfg.trim_seconds if cfg.trim_rule == "seconds" else trim_rule_s
    log.info("start-up trim %g s (speed-settled rule: %g s)", trim_s, trim_rule_s)
    trim = Trim(trim_s, trim_rule_s, cfg.trim_rule, cfg.trim_tolerance, tuple(TrimSpeed(*r) for r in speed_rows))
    start_plant = plant_from_config(str(cfg.plant_path.name), Ctx(cfg.path, "model.plant"), cfg.plant_path.parent)
    if start_plant.n_modes != cfg.modes:
        raise InputError(f"the plant has {start_plant.n_modes} modes, model.modes says {cfg.modes}",
                         file=str(cfg.path), key="model.modes")
    exps, info_of = {}, {}
    for name, raw in runs.items():
        e, info = ist.run_to_experiment(raw, "../plant_calibrated.yaml", start_plant, trim_s=trim_s,
                                        guard=cfg.clip_guard)
        gmask, ginfo = ist.clip_mask(raw.gauge[raw.t >= trim_s - 1e-9], tol=cfg.clip_tol,
                                     guard=cfg.clip_guard, max_fraction=cfg.clip_max_fraction)
        e.mask = {"ST1": gmask} if not gmask.all() else {}
        _, full = ist.clip_mask(raw.gauge, tol=cfg.clip_tol, guard=cfg.clip_guard,
                                max_fraction=cfg.clip_max_fraction)
        info.update(ginfo)
        info["raw_record"] = {"clipped_samples": full["clipped_samples"],
                              "clipped_fraction": full["clipped_fraction"]}
        exps[name], info_of[name] = e, info
    return RigData(runs, trim, exps, info_of, start_plant, ist.params_from_plant(start_plant))


def calibrate(cfg: StudyConfig, data: RigData, ex: ExecutorSettings) -> Calibration:
    """The linear model calibrated on the calibration run, with the logged u interpolated
    linearly (FOH, as the simulator drives an open-loop experiment; the nominal model) and held
    (ZOH, as the rig's D/A does; what the input reconstruction moves): one batch of two."""
    exp = data.experiments[cfg.calib_run]
    log.info("calibrating on %s (%d samples)", cfg.calib_run, len(exp.t))
    cal, cal_zoh = _batch(_calibrate_task, [([exp], data.start, cfg.modes, h) for h in ("foh", "zoh")],
                          ["calibration foh", "calibration zoh"], "ist calibration", ex.workers, ex.scheduler)
    log.info("calibration %s: cost %.5g, %d evaluations", cal.status, cal.cost, cal.nfev)
    zplant = ist.build(cal_zoh.params, cfg.modes)
    zoh_fits = {n: ist.channel_fits(e, ist.simulate(zplant, e, "zoh")) for n, e in data.experiments.items()}
    return Calibration(cal, cal_zoh, zoh_fits, plant_config=ist.plant_config(cal.params, modes=cfg.modes))


def write_experiments(cfg: StudyConfig, data: RigData, calib: Calibration, out: Path) -> dict:
    """plant_calibrated.yaml and the experiment files (docs/formats.md section 3) under ``out``, re-read
    to prove the round trip; sets ``calib.plant`` and the experiments' plant; their paths."""
    (out / "plant_calibrated.yaml").write_text(
        "# written by beamnlp ist: the linear rig model calibrated on the "
        f"{cfg.calib_run} run\n" + yaml.safe_dump({"plant": calib.plant_config}, sort_keys=False))
    calib.plant = plant_from_config("plant_calibrated.yaml", Ctx(out / "plant_calibrated.yaml"), out)
    paths, exps = {}, data.experiments
    for name, e in exps.items():
        exps[name] = replace(e, plant=calib.plant)
        paths[name] = write_experiment(exps[name], out / "experiments", name)
    reread = {n: load_experiment(p) for n, p in paths.items()}
    for n, e in reread.items():
        for c in ("Va", "Thm", "ST1"):
            if not np.allclose(e.channels[c], exps[n].channels[c], rtol=1e-9, atol=1e-9):
                raise RuntimeError(f"experiment round trip changed channel {c} of {n}")
        if not np.array_equal(e.channel_mask("ST1"), exps[n].channel_mask("ST1")):
            raise RuntimeError(f"experiment round trip changed the ST1 mask of {n}")
    data.experiments = reread
    return paths


def validate(cfg: StudyConfig, data: RigData, plant) -> tuple:
    """Every run simulated open loop (rigs.ist.simulate_linear), cross-checked with the
    project's simulator; ({name: ValidationRow}, {name: simulated channels})."""
    rows, sims = {}, {}
    for name, e in data.experiments.items():
        mine = ist.simulate(plant, e)
        row = ValidationRow(ist.authors_protocol_rmse(plant, data.runs[name]),
                            "calibration" if name == cfg.calib_run else "validation",
                            ist.channel_fits(e, mine), ist.authors_rmse_deg(e, mine))
        try:
            res = simulate_experiment(e, None, seed=0, noise=False)
        except (InputError, ValueError) as exc:     # the simulator refused the experiment: reported
            row.simulate_experiment_error = f"{type(exc).__name__}: {exc}"
        else:
            ch = {c: np.asarray(v) for c, v in res.channels.items()}
            row.simulate_experiment_max_dev_v = max(float(np.max(np.abs(ch[c] - mine[c]))) for c in ("Thm", "ST1"))
            row.fit_percent_simulate_experiment = ist.channel_fits(e, ch)
        rows[name], sims[name] = row, mine
        log.info("%s: fit%% %s", name, ", ".join(f"{c} {v:.1f}" if v is not None else f"{c} -"
                                              for c, v in row.fit_percent.items()))
    return rows, sims


def _score_model(cfg, exps, runs, m, f) -> tuple:
    """One refitted input model scored on every run: (InputModel, plant, per-run thresholds, sims)."""
    plant = ist.build(f.params, cfg.modes)
    offsets = {}
    if m in ist.PER_RUN:
        offsets = dict(zip(cfg.diag_fit, f.run_offsets))
        for n in exps:
            if n not in offsets:      # held out (or unused): only its offset is estimated
                offsets[n] = ist.fit_run_offset(plant, exps[n], f)
    sims, per_run = {}, {}
    for n, e in exps.items():
        up, um = f.for_offset(offsets[n]) if m in ist.PER_RUN else (f.u_plus, f.u_minus)
        sims[n] = ist.simulate_with_input(plant, e, up, um)
        per_run[n] = {"positive_v": up, "negative_v": -um, "offset_v": offsets.get(n, (um - up) / 2)}
    r = InputModel(f.status, f.success, f.cost, f.thresholds(), per_run, f.std, ist.param_table(f.params),
                   (f.u_plus + f.u_minus) / 2 * plant.motor.input_gain,
                   _gap(exps, sims, cfg.diag_fit), _gap(exps, sims, cfg.diag_holdout),
                   {n: ist.channel_fits(e, sims[n]) for n, e in exps.items()},
                   {n: ist.authors_rmse_deg(e, sims[n]) for n, e in exps.items()})
    if runs is not None:
        r.authors_protocol_rmse_deg = {n: ist.authors_protocol_rmse(plant, runs[n], per_run[n]["positive_v"],
                                                                    -per_run[n]["negative_v"]) for n in exps}
    if m in ist.PER_RUN:
        # transparency: the held-out run with the fit runs' mean offset instead of its own
        up, um = f.for_offset(float(np.mean(f.run_offsets)))
        ho_sims = dict(sims)
        for n in cfg.diag_holdout:
            ho_sims[n] = ist.simulate_with_input(plant, exps[n], up, um)
        r.holdout_gap_mean_offset = _gap(exps, ho_sims, cfg.diag_holdout)
        r.holdout_fit_percent_mean_offset = {n: ist.channel_fits(exps[n], ho_sims[n]) for n in cfg.diag_holdout}
    log.info("input model %s: %s, fit gap %.3f, held-out gap %.3f", m, f.status, r.fit_gap, r.holdout_gap)
    return r, plant, per_run, sims


def _parsimony_chain(models: dict) -> list:
    """In order of complexity, a model replaces the current one when it removes the required
    shares of the current model's gap on the fit runs and on the held-out runs; the chain."""
    current, chain = "linear", []
    for m in ist.INPUT_MODELS[1:]:
        r, c = models[m], models[current]
        r.vs = current
        r.fit_reduction = 1 - r.fit_gap / c.fit_gap
        r.holdout_reduction = 1 - r.holdout_gap / c.holdout_gap
        r.earns_place = bool(r.success and r.fit_reduction >= MIN_FIT_REDUCTION
                             and r.holdout_reduction >= MIN_HOLDOUT_REDUCTION)
        if r.earns_place:
            current = m
            chain.append(m)
    return chain


def input_effect_study(cfg: StudyConfig, exps: dict, cal, runs=None, *, ex: ExecutorSettings | None = None
                       ) -> InputEffects:
    """Refit the linear model with each input model on the diagnosis fit runs; score all runs.

    The refits are independent (each starts from ``cal.params``): one batch, one task per model."""
    ex = ExecutorSettings.of(ex)
    nominal = ist.build(cal.params, cfg.modes)
    nom_sims = {n: ist.simulate(nominal, e) for n, e in exps.items()}
    before = NominalScores(_gap(exps, nom_sims, cfg.diag_fit), _gap(exps, nom_sims, cfg.diag_holdout),
                           {n: ist.channel_fits(e, nom_sims[n]) for n, e in exps.items()})
    fit_exps = [exps[n] for n in cfg.diag_fit]
    refits = _batch(_input_fit_task, [(fit_exps, m, cal.params, cfg.modes) for m in ist.INPUT_MODELS],
                    [f"input model {m}" for m in ist.INPUT_MODELS], "ist input models", ex.workers, ex.scheduler)
    models, fits, all_sims = {}, {}, {}
    for m, f in zip(ist.INPUT_MODELS, refits):
        models[m], plant, per_run, all_sims[m] = _score_model(cfg, exps, runs, m, f)
        fits[m] = (f, plant, per_run)
    chain = _parsimony_chain(models)
    chosen = chain[-1] if chain else None
    best_fit = min(ist.INPUT_MODELS[1:], key=lambda m: models[m].fit_gap)
    out = InputEffects(cfg.diag_fit, cfg.diag_holdout, before, models, chain, [chosen] if chosen else [],
                       EFFECT_NAMES_OF.get(chosen, []), best_fit,
                       {"min_fit_reduction": MIN_FIT_REDUCTION, "min_holdout_reduction": MIN_HOLDOUT_REDUCTION,
                        "against": "the current model of the parsimony chain (starting from the "
                                   "linear model refitted on the same fit runs)"})
    # cross-check of the verdict in the docs/formats.md §5 effect vocabulary with the project's simulator
    # (hub Coulomb torque with stick-slip, input offset), on the refitted plant
    if chosen:
        out.simulator_check = simulator_check(exps, *fits[chosen])
    shown = chosen or best_fit
    out.shown = {"label": shown, "named": chosen is not None, "sims": all_sims[shown]}
    return out


def run(config_path=None, *, out: Path, diagnose: bool = True, final: Path | None = None,
        executor=None, progress=True) -> IstResult:
    """Run the rig study; ``out``: where its data products go (plant_calibrated.yaml and
    experiments/, which the diagnosis reads back as ``beamnlp diagnose`` would).

    ``config_path``: the rig config (a path or a loaded ``StudyConfig``; default
    configs/ist/rig.yaml). ``executor``: where the batches run (default: the config's
    ``executor:`` block). ``final``: the folder ``out`` becomes once the caller renames it
    (``beamnlp ist`` runs in a staging folder); the paths the results record are written as they
    will be there. The independent fits run as batches (``beamnlp.executor.run_batch``); each is
    a deterministic least-squares fit from the same start, so the results do not depend on where
    they ran.
    """
    cfg = config_path if isinstance(config_path, StudyConfig) else load_config(config_path or DEFAULT_CONFIG)
    ex = executor if isinstance(executor, ExecutorSettings) else cfg.executor
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    data = load(cfg)
    calib = calibrate(cfg, data, ex)
    paths = write_experiments(cfg, data, calib, out)
    validation, sims = validate(cfg, data, calib.plant)
    ie = input_effect_study(cfg, data.experiments, calib.foh, data.runs, ex=ex)
    diag = run_diagnosis(cfg, out, paths, final=final) if diagnose else None
    return IstResult(cfg, data, calib, derived(calib.plant, calib.foh), validation, sims, ie, diag, paths)
