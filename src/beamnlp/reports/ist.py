"""The IST rig study: load, trim, calibrate, validate, diagnose, report (``beamnlp ist``).

Everything in ``results/ist/`` comes from ``run_study(config, out)``: the experiment files
(``experiments/*.yaml`` + CSV, SPEC section 3, with the calibrated plant as their nominal
plant), ``plant_calibrated.yaml``, ``calibration.json``, ``diagnosis.json`` (SPEC section 4:
the rig diagnosis), ``diagnosis/`` (``beamnlp diagnose``'s own report and JSON), ``report.md``
and its figures.
"""
from __future__ import annotations

import importlib
import math
import sys
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import yaml

from ..config import Ctx, as_float, as_int, as_str, check_keys, load_yaml
from ..errors import InputError
from ..experiment import load_experiment, write_experiment
from ..jsonio import write_json
from ..plant.config import plant_from_config
from ..rigs import ist

CONFIG_KEYS = {"format", "data_dir", "trim", "clip", "model", "calibration", "diagnosis"}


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
        diag_holdout=runs(di.get("holdout", ["square"]), ctx.sub("diagnosis").sub("holdout")))


def _progress(msg):
    print(f"[ist] {msg}", file=sys.stderr, flush=True)


def _optional(modname, attr):
    try:
        mod = importlib.import_module(modname)
    except ImportError:
        return None
    return getattr(mod, attr, None)


# ----------------------------------------------------------------------------- study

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


def run_study(cfg: StudyConfig, out: Path, *, diagnose: bool = True, progress=_progress,
              final: Path | None = None, workers=None, scheduler=None) -> dict:
    """Run everything into ``out``; returns the summary (also in calibration.json).

    The independent fits (the FOH and ZOH calibrations; the input models' refits) run as
    batches of ``beamnlp.executor.run_batch`` on ``workers`` / ``scheduler``; each is a
    deterministic least-squares fit from the same start, so the results do not depend on
    where they ran.

    ``final``: the folder ``out`` becomes once the caller renames it (``beamnlp ist`` runs in
    a staging folder, ``outputs.staged_dir``). The paths the results record (the experiments'
    ``source``, the ``beamnlp diagnose`` command line) are written as they will be there, so
    the staging folder's name never appears in them. Default: ``out`` itself.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    runs = ist.load_runs(cfg.data_dir)
    # -- start-up trim
    trim_s, speed_rows = ist.startup_trim(runs["square"], cfg.trim_tolerance)
    trim_rule_s = trim_s
    if cfg.trim_rule == "seconds":
        trim_s = cfg.trim_seconds
    progress(f"start-up trim {trim_s:g} s (speed-settled rule: {trim_rule_s:g} s)")
    # -- start plant
    start_plant = plant_from_config(str(cfg.plant_path.name), Ctx(cfg.path, "model.plant"),
                                    cfg.plant_path.parent)
    if start_plant.n_modes != cfg.modes:
        raise InputError(f"the plant has {start_plant.n_modes} modes, model.modes says {cfg.modes}",
                         file=str(cfg.path), key="model.modes")
    start = ist.params_from_plant(start_plant)
    exps, load_info = {}, {}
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
        exps[name], load_info[name] = e, info
    # -- calibration
    progress(f"calibrating on {cfg.calib_run} ({len(exps[cfg.calib_run].t)} samples)")
    # systematic check: the rig's D/A holds u over each sample (ZOH); the project's simulator
    # interpolates the logged Va linearly (FOH). The nominal model follows the simulator (the
    # diagnosis uses it); the ZOH calibration shows what the input reconstruction moves.
    # Both calibrations are independent: one batch of two tasks.
    cal, cal_zoh = _batch(_calibrate_task, [([exps[cfg.calib_run]], start, cfg.modes, h) for h in ("foh", "zoh")],
                          ["calibration foh", "calibration zoh"], "ist calibration", workers, scheduler)
    progress(f"calibration {cal.status}: cost {cal.cost:.5g}, {cal.nfev} evaluations")
    zplant = ist.build(cal_zoh.params, cfg.modes)
    zoh_fits = {n: ist.channel_fits(e, ist.simulate(zplant, e, "zoh")) for n, e in exps.items()}
    pcfg = ist.plant_config(cal.params, modes=cfg.modes)
    (out / "plant_calibrated.yaml").write_text(
        "# written by beamnlp ist: the linear rig model calibrated on the "
        f"{cfg.calib_run} run\n" + yaml.safe_dump({"plant": pcfg}, sort_keys=False))
    plant = plant_from_config("plant_calibrated.yaml", Ctx(out / "plant_calibrated.yaml"), out)
    # -- experiment files (SPEC section 3), re-read to prove the round trip
    paths = {}
    for name, e in exps.items():
        e = replace(e, plant=plant)
        exps[name] = e
        paths[name] = write_experiment(e, out / "experiments", name)
    reread = {n: load_experiment(p) for n, p in paths.items()}
    for n, e in reread.items():
        for c in ("Va", "Thm", "ST1"):
            if not np.allclose(e.channels[c], exps[n].channels[c], rtol=1e-9, atol=1e-9):
                raise RuntimeError(f"experiment round trip changed channel {c} of {n}")
        if not np.array_equal(e.channel_mask("ST1"), exps[n].channel_mask("ST1")):
            raise RuntimeError(f"experiment round trip changed the ST1 mask of {n}")
    exps = reread
    # -- validation by simulation
    sim_fn = _optional("beamnlp.sim", "simulate_experiment")
    validation, sims = {}, {}
    for name, e in exps.items():
        mine = ist.simulate(plant, e)
        row = {"authors_protocol_rmse_deg": ist.authors_protocol_rmse(plant, runs[name]),
               "role": "calibration" if name == cfg.calib_run else "validation",
               "fit_percent": ist.channel_fits(e, mine), "authors_metric": ist.authors_rmse_deg(e, mine),
               "simulator": "rigs.ist.simulate_linear"}
        if sim_fn is not None:
            try:
                res = sim_fn(e, None, seed=0, noise=False)
                ch = {c: np.asarray(v) for c, v in res.channels.items()}
                dev = max(float(np.max(np.abs(ch[c] - mine[c]))) for c in ("Thm", "ST1"))
                row["simulate_experiment_max_dev_v"] = dev
                row["fit_percent_simulate_experiment"] = ist.channel_fits(e, ch)
            except Exception as exc:  # report, never hide
                row["simulate_experiment_error"] = f"{type(exc).__name__}: {exc}"
        validation[name], sims[name] = row, mine
        progress(f"{name}: fit% " + ", ".join(f"{c} {v:.1f}" if v is not None else f"{c} -"
                                              for c, v in row["fit_percent"].items()))
    summary = {
        "format": "beamnlp-ist-calibration/1",
        "data_dir": str(cfg.data_dir),
        "trim_s": trim_s, "trim_rule_s": trim_rule_s, "trim_rule": cfg.trim_rule,
        "trim_tolerance": cfg.trim_tolerance,
        "trim_speeds": [{"t_s": r[0], "u_v": r[1], "speed_v_per_s": r[2], "deviation": r[3]}
                        for r in speed_rows],
        "loader": load_info,
        "calibration": cal.to_json(),
        "calibration_zoh": dict(cal_zoh.to_json(), fit_percent=zoh_fits),
        "derived": derived(plant, cal),
        "validation": validation,
        "authors": AUTHORS,
    }
    # -- input-side effects, refitted jointly with the linear model (the rig-specific diagnosis)
    summary["input_effects"], after_sims = input_effect_study(cfg, exps, cal, progress, runs,
                                                                 workers=workers, scheduler=scheduler)
    # -- diagnosis
    diag = None
    if diagnose:
        diag = run_diagnosis(cfg, out, paths, progress, final=final)
        summary["diagnosis"] = diag
    write_json(out / "calibration.json", summary)
    write_json(out / "diagnosis.json", diagnosis_json(summary, cfg))
    all_figures(out, runs, exps, sims, summary, after_sims)
    write_report(out / "report.md", summary, cfg)
    return summary


#: what the rig's authors reported (README; their cross_validation.m: RMSE of y in deg,
#: models estimated on the square run, data from t = 10 s, simulation from rest)
AUTHORS = {"model": "ARMAX, 3 to 8 poles, estimated on the square (or PRBS) run",
           "fit_percent_estimation_run": [92.8, 98.1],
           "rmse_deg": {"prbs": 28.3, "saw": [10.3, 10.8]},
           "note": "fit% is on their filtered, differenced estimation data, not a simulation fit "
                   "of the pot or gauge channel; RMSE is of y = theta + alpha in degrees over "
                   "t >= 10 s with the clipped gauge volts left in (sawtooth)."}


def derived(plant, cal) -> dict:
    """Physical quantities implied by the calibration (relative to the nominal mass per length)."""
    ev = plant.open_loop_eigenvalues()
    osc = [e for e in ev if e.imag > 1e-9]
    osc.sort(key=lambda e: e.imag)
    p = cal.params
    return {
        "frequencies_rad_s": [float(e.imag) for e in osc],
        "frequencies_hz": [float(e.imag / 2 / math.pi) for e in osc],
        "damping_ratios": [float(-e.real / abs(e)) for e in osc],
        "real_poles": [float(e.real) for e in ev if abs(e.imag) <= 1e-9],
        "EI_lb_in2": plant.beam.EI, "mass_per_length": plant.beam.mass_per_length,
        "hub_inertia_lb_in_s2": plant.beam.hub_inertia, "total_inertia_lb_in_s2": float(plant.M[0, 0]),
        "input_gain_lb_in_per_v": plant.motor.input_gain, "back_emf_lb_in_s": plant.motor.back_emf,
        "velocity_gain_deg_s_per_v": math.degrees(p.velocity_gain),
        "gauge_ke_deg_per_v": ist.KE_DEG_PER_V / p.gauge_scale,
        "scale_note": "EI, inertias, input gain and back EMF scale with the nominal mass per "
                      "length; only their ratios are identified",
    }


#: a model is named when it removes this share of the fit runs' gap and this share of the
#: held-out runs' gap (SPEC gap: mean over runs of the mean NRMSE over usable channels)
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


def input_effect_study(cfg: StudyConfig, exps: dict, cal, progress, runs=None, *, workers=None, scheduler=None):
    """Refit the linear model with each input model on the diagnosis fit runs; score all runs.

    The refits are independent (each starts from ``cal.params``): one batch, one task per model."""
    models = {}
    nominal = ist.build(cal.params, cfg.modes)
    nom_sims = {n: ist.simulate(nominal, e) for n, e in exps.items()}
    before = {"fit_gap": _gap(exps, nom_sims, cfg.diag_fit),
              "holdout_gap": _gap(exps, nom_sims, cfg.diag_holdout),
              "fit_percent": {n: ist.channel_fits(e, nom_sims[n]) for n, e in exps.items()}}
    all_sims, fits = {}, {}
    fit_exps = [exps[n] for n in cfg.diag_fit]
    refits = _batch(_input_fit_task, [(fit_exps, m, cal.params, cfg.modes) for m in ist.INPUT_MODELS],
                    [f"input model {m}" for m in ist.INPUT_MODELS], "ist input models", workers, scheduler)
    for m, f in zip(ist.INPUT_MODELS, refits):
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
            per_run[n] = {"positive_v": up, "negative_v": -um,
                          "offset_v": offsets.get(n, (um - up) / 2)}
        all_sims[m], fits[m] = sims, (f, plant, per_run)
        models[m] = {"status": f.status, "success": f.success, "cost": f.cost,
                     "thresholds_v": f.thresholds(), "per_run_thresholds_v": per_run,
                     "std": f.std, "params": ist.param_table(f.params),
                     "torque_lb_in": (f.u_plus + f.u_minus) / 2 * plant.motor.input_gain,
                     "fit_gap": _gap(exps, sims, cfg.diag_fit),
                     "holdout_gap": _gap(exps, sims, cfg.diag_holdout),
                     "fit_percent": {n: ist.channel_fits(e, sims[n]) for n, e in exps.items()},
                     "authors_metric": {n: ist.authors_rmse_deg(e, sims[n]) for n, e in exps.items()}}
        if runs is not None:
            models[m]["authors_protocol_rmse_deg"] = {
                n: ist.authors_protocol_rmse(plant, runs[n], per_run[n]["positive_v"],
                                             -per_run[n]["negative_v"]) for n in exps}
        if m in ist.PER_RUN:
            # transparency: the held-out run with the fit runs' mean offset instead of its own
            mean_o = float(np.mean(f.run_offsets))
            ho_sims = dict(sims)
            for n in cfg.diag_holdout:
                up, um = f.for_offset(mean_o)
                ho_sims[n] = ist.simulate_with_input(plant, exps[n], up, um)
            models[m]["holdout_gap_mean_offset"] = _gap(exps, ho_sims, cfg.diag_holdout)
            models[m]["holdout_fit_percent_mean_offset"] = {
                n: ist.channel_fits(exps[n], ho_sims[n]) for n in cfg.diag_holdout}
        progress(f"input model {m}: {f.status}, fit gap {models[m]['fit_gap']:.3f}, "
                 f"held-out gap {models[m]['holdout_gap']:.3f}")
    # parsimony chain in order of complexity: a model replaces the current one when it removes
    # the required shares of the current model's gap on the fit runs and on the held-out runs
    current, chain = "linear", []
    for m in ist.INPUT_MODELS[1:]:
        r, c = models[m], models[current]
        r["vs"] = current
        r["fit_reduction"] = 1 - r["fit_gap"] / c["fit_gap"]
        r["holdout_reduction"] = 1 - r["holdout_gap"] / c["holdout_gap"]
        r["earns_place"] = bool(r["success"] and r["fit_reduction"] >= MIN_FIT_REDUCTION
                                and r["holdout_reduction"] >= MIN_HOLDOUT_REDUCTION)
        if r["earns_place"]:
            current = m
            chain.append(m)
    chosen = current if current != "linear" else None
    best_fit = min(ist.INPUT_MODELS[1:], key=lambda m: models[m]["fit_gap"])
    out = {"fit_runs": cfg.diag_fit, "holdout_runs": cfg.diag_holdout, "nominal": before,
           "models": models, "chain": chain, "verdict": [chosen] if chosen else [],
           "effects": EFFECT_NAMES_OF.get(chosen, []), "best_on_fit_runs": best_fit,
           "criterion": {"min_fit_reduction": MIN_FIT_REDUCTION,
                         "min_holdout_reduction": MIN_HOLDOUT_REDUCTION,
                         "against": "the current model of the parsimony chain (starting from the "
                                    "linear model refitted on the same fit runs)"}}
    # cross-check of the verdict in the SPEC effect vocabulary with the project's simulator
    # (hub Coulomb torque with stick-slip, input offset), on the refitted plant
    if chosen:
        out["simulator_check"] = simulator_check(exps, *fits[chosen], progress)
    shown = chosen or best_fit
    return out, {"label": shown, "named": chosen is not None, "sims": all_sims[shown]}


#: the SPEC section 4 effect names of each input model
EFFECT_NAMES_OF = {"input_offset": ["input_offset"], "deadband": ["coulomb_friction"],
                   "deadband_asymmetric": ["coulomb_friction", "input_offset"],
                   "run_offset": ["input_offset"],
                   "deadband_run_offset": ["coulomb_friction", "input_offset"]}


def simulator_check(exps, fit, plant, per_run, progress) -> dict:
    """The verdict as SPEC effects (coulomb_friction torque = half-width x input gain, and
    input_offset) simulated by ``beamnlp.sim.simulate_experiment`` on the refitted plant."""
    sim_fn = _optional("beamnlp.sim", "simulate_experiment")
    if sim_fn is None:
        return {"status": "simulator not available"}
    half = (fit.u_plus + fit.u_minus) / 2
    out = {}
    for n, e in exps.items():
        eff = {}
        if half > 0:
            eff["coulomb_friction"] = {"torque_lb_in": float(half * plant.motor.input_gain)}
        if per_run[n]["offset_v"]:
            eff["input_offset"] = {"volts": float(per_run[n]["offset_v"])}
        try:
            res = sim_fn(replace(e, plant=plant), eff, seed=0, noise=False)
            ch = {c: np.asarray(v) for c, v in res.channels.items()}
            out[n] = {"effects": eff, "fit_percent": ist.channel_fits(e, ch)}
        except Exception as exc:  # report, never hide
            out[n] = {"effects": eff, "error": f"{type(exc).__name__}: {exc}"}
        progress(f"simulator check {n}: {out[n].get('fit_percent', out[n].get('error'))}")
    return out


#: where the generic ``beamnlp diagnose`` JSON goes (diagnosis.json is the rig's verdict)
GENERIC_JSON = "diagnosis/beamnlp_diagnose.json"


def diagnosis_json(s: dict, cfg: StudyConfig) -> dict:
    """The rig diagnosis in the SPEC section 4 format (``beamnlp-diagnosis/1``), extended.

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


def run_diagnosis(cfg: StudyConfig, out: Path, paths: dict, progress, include=None, pairs=True,
                  final: Path | None = None) -> dict:
    """The diagnosis library (``beamnlp.diagnosis.core.diagnose``, as ``beamnlp diagnose``
    runs it) on the written experiments, with the nominal model's calibration refitted with
    every effect; writes ``diagnosis/`` (report, JSON, figures) like the command.

    ``final``: where ``out`` will be after the caller's rename (see ``run_study``); the
    command line and the experiments' ``source`` are recorded under it."""
    from ..diagnosis.core import DiagnosisError, diagnose
    from .diagnosis import write_report as write_diagnosis_report

    out = Path(out)
    shown = out if final is None else Path(final)

    def as_final(p):
        """``p`` (a file under ``out``) as it will be named under ``final``."""
        p = Path(p)
        if final is None or out not in p.parents:
            return p
        return shown / p.relative_to(out)

    # a channel excluded whole is left out of the diagnosis copy ("not recorded", SPEC 3):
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
    progress("diagnosis (as " + " ".join(argv) + ")")
    fit = [replace(load_experiment(dpaths[n]), source=as_final(dpaths[n])) for n in cfg.diag_fit]
    hold = [replace(load_experiment(dpaths[n]), source=as_final(dpaths[n])) for n in cfg.diag_holdout]
    try:
        d = diagnose(fit, hold, options=diagnosis_options(lambda m: progress("diagnose " + m), include, pairs))
    except DiagnosisError as exc:
        progress(f"diagnosis failed: {exc}")
        return {"status": "failed", "argv": argv, "reason": str(exc)}
    res = write_diagnosis_report(d, out / "diagnosis", out / GENERIC_JSON)
    return {"status": "ran", "argv": argv, "result": res}


# ----------------------------------------------------------------------------- report

def _f(v, nd=1):
    return "–" if v is None else f"{v:.{nd}f}"


def write_report(path: Path, s: dict, cfg: StudyConfig):
    cal = s["calibration"]
    dv = s["derived"]
    L = []
    a = L.append
    a("# The IST flexible-joint rig: calibration and diagnosis\n")
    a("_Generated by `beamnlp ist --out results/ist` (configs/ist/rig.yaml); do not edit._\n")
    v = s["validation"]
    a("## Summary\n")
    a(summary_paragraph(s))
    a("")
    a("## Data and loader\n")
    a("| run | samples (raw) | kept from t = trim | ST1 clipped (raw record) | ST1 excluded after trim |")
    a("|---|---|---|---|---|")
    for n, info in s["loader"].items():
        a(f"| {n} | {info['samples_raw']} | {info['samples']} | "
          f"{info['raw_record']['clipped_samples']} ({100 * info['raw_record']['clipped_fraction']:.0f} %) | "
          f"{info['excluded_samples']}" + (" (whole channel)" if info["whole_channel_excluded"] else "") + " |")
    a("")
    a(f"Start-up trim: **{s['trim_s']:g} s** (the rule gives {s['trim_rule_s']:g} s; the rig's authors "
      f"dropped 10 s). In the square run the shaft speed of each half period (u = ±1 V) creeps up "
      f"for the first seconds (warm-up of the gearbox friction); the trim is the first whole second "
      f"after which every half period's speed stays within {100 * cfg.trim_tolerance:g} % of its sign's "
      f"median over the second half of the run (figure `trim.png`). Every run is cut there, t is "
      f"re-zeroed, and the simulation starts from the measured angle and speed.\n")
    a("![start-up](trim.png)\n")
    a("The gauge clips at the ±10 V converter range: a sample within 2 LSB of the rail is clipped, "
      f"{cfg.clip_guard} samples around each clipped stretch are dropped too, and a channel clipped "
      f"more than {100 * cfg.clip_max_fraction:g} % of the time is excluded whole (in the sawtooth run "
      "the gauge sits at the rail; its few in-range samples are dips from an offset outside the "
      "range). Excluded samples are written as the experiment's `excluded:` key and left out of "
      "every fit and score.\n")
    a("## Calibration (linear model, simulation error, "
      f"{cfg.calib_run} run)\n")
    a(f"Status **{cal['status']}** ({cal['message']}), {cal['nfev']} evaluations, cost "
      f"{cal['cost']:.5g} (½ Σ NRMSE² over Thm and ST1). 1σ from the Jacobian (a lower bound: the "
      "simulation residuals are correlated in time).\n")
    z = s["calibration_zoh"]
    a("| parameter | value | 1σ | with a ZOH input | meaning |")
    a("|---|---|---|---|---|")
    meaning = {"velocity_gain": "steady shaft speed per volt (rad/s/V)",
               "time_constant": "J_total / back-EMF damping (s)",
               "omega_clamped": "bar's first clamped-free frequency (rad/s) → EI",
               "zeta_1": "bar mode 1 damping ratio", "zeta_2": "bar mode 2 damping ratio",
               "gauge_scale": "gauge volts / README's Ke calibration (1 = Ke)",
               "hub_ratio": "reflected motor + gearbox inertia / bar's m L³/3"}
    for k in cal["free"]:
        a(f"| {k} | {cal['values'][k]:.5g} | {cal['std'][k]:.2g} | {z['values'][k]:.5g} | "
          f"{meaning.get(k, '')} |")
    a("")
    a("The nominal model is calibrated with the logged u interpolated linearly between samples, "
      "as the project's simulator (`beamnlp.sim.simulate_experiment`, used by the diagnosis) "
      "drives an open-loop experiment; the rig's D/A converter holds u over each sample. The "
      "column 'with a ZOH input' is the same calibration with that hold (status "
      f"{z['status']}; fit% " + ", ".join(
          f"{n} Thm {_f(fp.get('Thm'))} / ST1 {_f(fp.get('ST1'))}" for n, fp in z["fit_percent"].items())
      + "). The difference between the two columns is a systematic uncertainty of the input "
      "reconstruction (half a sample, 10 ms, of timing) and is far larger than the Jacobian's 1σ.\n")
    fr = ", ".join(f"{w:.2f} rad/s ({h:.2f} Hz, ζ {z:.3f})" for w, h, z in
                   zip(dv["frequencies_rad_s"], dv["frequencies_hz"], dv["damping_ratios"]))
    a(f"Calibrated model: oscillatory modes {fr}; real poles "
      + ", ".join(f"{p:.3g}" for p in dv["real_poles"]) + " 1/s. "
      f"The gauge's implied Ke is {dv['gauge_ke_deg_per_v']:.3f} deg/V against the README's "
      f"{ist.KE_DEG_PER_V} deg/V. With the nominal mass per length {dv['mass_per_length']:g} "
      f"lb s²/in²: EI = {dv['EI_lb_in2']:.4g} lb in², reflected hub inertia "
      f"{dv['hub_inertia_lb_in_s2']:.4g} lb in s², input gain {dv['input_gain_lb_in_per_v']:.4g} "
      f"lb in/V, back EMF {dv['back_emf_lb_in_s']:.4g} lb in s (these scale together; only their "
      "ratios are identified).\n")
    a("## Validation by simulation\n")
    a("Open-loop simulation of each whole (trimmed) run from its measured initial angle and "
      "speed, driven by the logged u; fit% = 100 (1 − NRMSE) per channel (SPEC §4) over usable "
      "samples. Tip-angle RMSE is the authors' metric, y = θ + α in degrees (their script: "
      "`Kp*pot + Ke*gauge`, deg), on the samples where the gauge is usable; θ RMSE uses the pot "
      "alone and all samples.\n")
    ie = s["input_effects"]
    shown = ie["verdict"][0] if ie["verdict"] else ie["best_on_fit_runs"]
    sm = ie["models"][shown]
    a(f"'After' columns: the model with `{shown}` "
      + ("(the rig input-effect study's choice)" if ie["verdict"] else
         "(the best input model on the fit runs; the input-effect study does NOT name it, see below)")
      + ", linear parameters refitted with it on " + ", ".join(ie["fit_runs"]) + ".\n")
    a("| run | role | fit% Thm | fit% ST1 | fit% Thm after | fit% ST1 after | tip RMSE (deg) | tip RMSE after | θ RMSE (deg) | θ RMSE after | their protocol: ours | ours after | authors' ARMAX |")
    a("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for n, row in v.items():
        fa = sm["fit_percent"].get(n, {})
        am2 = sm["authors_metric"].get(n, {})
        au = s["authors"]["rmse_deg"].get(n)
        aus = ("–" if au is None else (f"{au[0]}–{au[1]}" if isinstance(au, list) else f"{au}"))
        a(f"| {n} | {row['role']} | {_f(row['fit_percent'].get('Thm'))} | {_f(row['fit_percent'].get('ST1'))} | "
          f"{_f(fa.get('Thm'))} | {_f(fa.get('ST1'))} | {_f(row['authors_metric']['rmse_deg'])} | "
          f"{_f(am2.get('rmse_deg'))} | {_f(row['authors_metric']['theta_rmse_deg'])} | "
          f"{_f(am2.get('theta_rmse_deg'))} | {_f(row['authors_protocol_rmse_deg'])} | "
          f"{_f(sm.get('authors_protocol_rmse_deg', {}).get(n))} | {aus} |")
    a("")
    a("'Their protocol' columns: the tip-angle RMSE (deg) computed as the authors' "
      "`cross_validation.m` does (from t = 10 s, model started at rest, compared with y − y(0), "
      "the square run's input mean removed, the sawtooth's clipped gauge volts kept), so that the "
      "last three columns compare like with like. Their models were estimated on the square "
      "run, ours on the PRBS run: their PRBS number is a cross-validation, ours is not; on the "
      "sawtooth both are.\n")
    a(f"The authors' ARMAX models fitted {s['authors']['fit_percent_estimation_run'][0]}–"
      f"{s['authors']['fit_percent_estimation_run'][1]} % on their estimation run; "
      + s["authors"]["note"] + "\n")
    for n in v:
        a(f"![{n}]({n}.png)\n")
    a("## Diagnosis\n")
    a(diagnosis_section(s, cfg))
    path.write_text("\n".join(L) + "\n")


def summary_paragraph(s: dict) -> str:
    v = s["validation"]
    cal = s["calibration"]
    parts = [f"A linear beam-on-motor model (voltage-driven motor with back EMF, {cal['modes']} "
             f"exact bar modes, pot and gauge with the README's constants) was calibrated on the "
             f"{[n for n, r in v.items() if r['role'] == 'calibration'][0]} run by simulation-error "
             f"minimisation (status {cal['status']})."]
    fits = "; ".join(f"{n}: Thm {_f(r['fit_percent'].get('Thm'))} %, ST1 {_f(r['fit_percent'].get('ST1'))} %"
                     for n, r in v.items())
    parts.append(f"Simulation fit per run: {fits}.")
    parts.append(f"The fitted gauge scale is {cal['values']['gauge_scale']:.3f} of the README's Ke, "
                 "an independent check of the bar model (the deflection follows from the shaft's "
                 "acceleration and the fitted frequency alone).")
    ie = s.get("input_effects") or {}
    if ie.get("verdict"):
        m = ie["verdict"][0]
        r = ie["models"][m]
        parts.append(f"The rig input-effect study (linear model refitted with each input map): the gap lies in the shaft angle below the bar's first mode; "
                     f"an input deadband (Coulomb friction) of ±{r['thresholds_v']['deadband_width_v'] / 2:.2f} V "
                     f"with a small input offset that differs from run to run "
                     + ", ".join(f"{n} {v['offset_v'] * 1000:+.0f} mV" for n, v in r['per_run_thresholds_v'].items())
                     + f" explains it: fit gap {_f(ie['models']['linear']['fit_gap'], 3)} → {_f(r['fit_gap'], 3)}, "
                     f"held-out gap {_f(ie['models']['linear']['holdout_gap'], 3)} → {_f(r['holdout_gap'], 3)} "
                     "(against the linear model refitted on the same runs; the held-out run's own "
                     "offset is its one re-estimated number). With the deadband modelled the gauge "
                     f"scale refits to {r['params']['gauge_scale']:.3f} of the README's Ke.")
    elif ie:
        parts.append("Diagnosis: no input-side effect earns its place on the held-out run.")
    d = s.get("diagnosis") or {}
    if d.get("status") == "ran":
        r = d["result"]
        cal = (r.get("calibration") or {}).get("verdict") or {}
        vp = r.get("verdict_parameters") or {}
        par = "; ".join(f"{e} " + ", ".join(f"{k} {v:.3g}" for k, v in p.items() if isinstance(v, float))
                        for e, p in vp.items())
        u = r.get("unexplained") or {}
        parts.append(f"The diagnosis library (`beamnlp diagnose --calibrate`, the same call) names "
                     f"{r.get('verdict') or 'no effect'}" + (f" ({par})" if par else "")
                     + f": gap on the fit runs {_f(r['gap'].get('fit_before'), 3)} → "
                     f"{_f(r['gap'].get('fit_after'), 3)}, held out {_f(r['gap'].get('holdout_before'), 3)} → "
                     f"{_f(r['gap'].get('holdout_after'), 3)} (against the nominal model with its input gain, "
                     "back EMF and per-run offsets refitted"
                     + (f"; with the effect the input gain refits ×{cal.get('input_gain_scale', 1):.3f}, the back EMF "
                        f"×{cal.get('back_emf_scale', 1):.3f}" if cal else "")
                     + ")" + _deadband_equivalent(r, s)
                     + f". Explained: {str(r.get('explained')).lower()}"
                     + ("" if r.get("explained") else
                        f" — the rest lies in {u.get('channel')}, {u.get('band')}, {u.get('window')}") + ".")
    else:
        parts.append(f"Diagnosis: {d.get('status', 'not run')} ({d.get('reason', '')}).")
    return " ".join(parts) + "\n"


def _deadband_equivalent(r: dict, s: dict) -> str:
    """The verdict's hub friction as the input deadband it equals in steady state."""
    fr = (r.get("verdict_parameters") or {}).get("coulomb_friction")
    cal = (r.get("calibration") or {}).get("verdict") or {}
    if not fr:
        return ""
    b1 = s["derived"]["input_gain_lb_in_per_v"] * cal.get("input_gain_scale", 1.0)
    return (f"; the friction torque {fr['torque_lb_in']:.3f} lb in over the refitted input gain "
            f"{b1:.3f} lb in/V is an input deadband of ±{fr['torque_lb_in'] / b1:.3f} V")


def diagnosis_section(s: dict, cfg: StudyConfig) -> str:
    L = [f"Fit runs: {', '.join(cfg.diag_fit)}; held out: {', '.join(cfg.diag_holdout)}. "
         "The sawtooth is the only run whose input sweeps through small amplitudes, so only it "
         "can separate a deadband from a gain (its gauge is unusable, so it enters through the "
         "pot alone); the PRBS run keeps the bar's dynamics in the fit; the square run's slow "
         "drift is the most sensitive test of a sign asymmetry (offset, unequal friction) "
         "fitted on the others, so it is held out.\n"]
    ie = s["input_effects"]
    L.append("### Input-side effects, refitted with the linear model\n")
    L.append("Every effect acting on the amplifier input is a static map before the linear "
             "plant (Coulomb friction of this back-EMF-dominated motor acts as a deadband in "
             "steady state), so each is fitted together with all linear parameters by the same "
             "simulation-error fit, on the fit runs. `run_offset` models give each run its own "
             "input offset, a nuisance parameter like an initial condition: on the held-out run "
             "that one number is estimated from its data, everything else stays as fitted on the "
             "fit runs. Gap = mean over runs of the mean NRMSE over usable channels (SPEC §4). "
             "Parsimony chain, in order of complexity: a model replaces the current one (at first "
             "the linear model refitted on the fit runs) when it removes at least "
             f"{100 * ie['criterion']['min_fit_reduction']:.0f} % of the current model's gap on the "
             f"fit runs and at least {100 * ie['criterion']['min_holdout_reduction']:.0f} % on the "
             "held-out run.\n")
    L.append("| model | status | deadband half-width (V) | offsets (V) | fit gap | held-out gap | vs | fit / held-out reduction | fit% prbs Thm/ST1 | fit% saw Thm | fit% square Thm/ST1 | replaces |")
    L.append("|---|---|---|---|---|---|---|---|---|---|---|---|")
    nom = ie["nominal"]
    fp = nom["fit_percent"]
    L.append(f"| nominal (calibrated on {cfg.calib_run}) | – | – | – | "
             f"{_f(nom['fit_gap'], 3)} | {_f(nom['holdout_gap'], 3)} | – | – | "
             f"{_f(fp['prbs'].get('Thm'))}/{_f(fp['prbs'].get('ST1'))} | {_f(fp['saw'].get('Thm'))} | "
             f"{_f(fp['square'].get('Thm'))}/{_f(fp['square'].get('ST1'))} | – |")
    for m, r in ie["models"].items():
        th = r["thresholds_v"]
        fp = r["fit_percent"]
        offs = ", ".join(f"{n} {v['offset_v']:+.3f}" for n, v in r["per_run_thresholds_v"].items())
        named = "–" if m == "linear" else ("**yes**" if r.get("earns_place") else "no")
        red = ("–" if m == "linear" else
               f"{100 * r['fit_reduction']:.0f} % / {100 * r['holdout_reduction']:.0f} %")
        L.append(f"| {m} | {r['status']} | {th['deadband_width_v'] / 2:.3f} | {offs} | "
                 f"{_f(r['fit_gap'], 3)} | {_f(r['holdout_gap'], 3)} | {r.get('vs', '–')} | {red} | "
                 f"{_f(fp['prbs'].get('Thm'))}/{_f(fp['prbs'].get('ST1'))} | {_f(fp['saw'].get('Thm'))} | "
                 f"{_f(fp['square'].get('Thm'))}/{_f(fp['square'].get('ST1'))} | {named} |")
    L.append("")
    if ie["verdict"]:
        m = ie["verdict"][0]
        r = ie["models"][m]
        L.append(f"**Input-effect study's choice: `{m}`** (SPEC effects {ie['effects']}), reached by the chain "
                 f"{' → '.join(['linear'] + ie['chain'])}. Deadband half-width "
                 f"{r['thresholds_v']['deadband_width_v'] / 2:.3f} V of amplifier input"
                 + (f" (± {r['std'].get('d', float('nan')):.3f} V, 1σ)" if 'd' in r['std'] else "")
                 + f", i.e. a hub Coulomb torque of {r['torque_lb_in']:.4g} lb in on the "
                 "nominal-mass scale. Per sign and run, in amplifier-input volts, the shaft moves for:\n")
        L.append("| run | role | u > (V) | u < (V) | input offset (V) |")
        L.append("|---|---|---|---|---|")
        for n, v in r["per_run_thresholds_v"].items():
            role = "fit" if n in ie["fit_runs"] else "held out (offset estimated)"
            L.append(f"| {n} | {role} | {v['positive_v']:+.3f} | {v['negative_v']:+.3f} | {v['offset_v']:+.4f} |")
        L.append("")
        if "holdout_gap_mean_offset" in r:
            hf = r["holdout_fit_percent_mean_offset"]
            L.append("Without re-estimating the held-out run's offset (the fit runs' mean offset "
                     f"instead) its gap is {_f(r['holdout_gap_mean_offset'], 3)} (fit% "
                     + "; ".join(f"{n} " + ", ".join(f"{c} {_f(v)}" for c, v in x.items()) for n, x in hf.items())
                     + "), worse than the nominal model: the offset does not carry over between "
                     "sessions (it changes sign), so the held-out claim rests on one re-estimated "
                     "number, and the deadband's own merit there is measured at equal freedom, "
                     "against `run_offset` (one offset per run, no deadband): "
                     f"{_f(ie['models']['run_offset']['holdout_gap'], 3)} → {_f(r['holdout_gap'], 3)}.\n")
        L.append("Linear parameters refitted with the effects, against the nominal calibration:\n")
        L.append("| parameter | nominal (" + cfg.calib_run + ") | refitted with " + m + " | 1σ |")
        L.append("|---|---|---|---|")
        calv = s["calibration"]["values"]
        rp = r["params"]
        refit = {"velocity_gain": rp["velocity_gain"], "time_constant": rp["time_constant"],
                 "omega_clamped": rp["omega_clamped"], "zeta_1": rp["zeta"][0],
                 "zeta_2": rp["zeta"][1] if len(rp["zeta"]) > 1 else rp["zeta"][0],
                 "gauge_scale": rp["gauge_scale"], "hub_ratio": rp["hub_ratio"]}
        for k, v in refit.items():
            L.append(f"| {k} | {calv[k]:.4g} | {v:.4g} | {r['std'].get(k, float('nan')):.2g} |")
        L.append("")
        sc = ie.get("simulator_check")
        if sc:
            L.append("Cross-check with the project's simulator (`simulate_experiment`, stick-slip hub "
                     "friction and input offset in the SPEC vocabulary, refitted plant): fit% "
                     + "; ".join(f"{n} " + (", ".join(f"{c} {_f(v)}" for c, v in x['fit_percent'].items())
                                          if 'fit_percent' in x else x.get('error', ''))
                                 for n, x in sc.items() if isinstance(x, dict)) + ".\n")
    else:
        b = ie["best_on_fit_runs"]
        L.append(f"**Verdict: no input-side effect earns its place on the held-out run.** The best "
                 f"model on the fit runs is `{b}`.\n")
    d = s.get("diagnosis") or {}
    L.append("### The diagnosis library (`beamnlp diagnose --calibrate`)\n")
    L.append("The general diagnosis with the calibrated nominal model held fixed finds nothing here "
             "(held-out gap 1.269 → 1.269 before issue 12), for the two reasons the table above "
             "shows: a deadband at a fixed velocity gain also slows the ±1 V motion the gain was "
             "calibrated on (the rig refit raises the gain from "
             f"{s['calibration']['values']['velocity_gain']:.2f} to "
             + (f"{ie['models'][ie['verdict'][0]]['params']['velocity_gain']:.2f}" if ie.get("verdict") else "–")
             + " rad/s/V), and the runs' input offsets differ in sign. With `--calibrate` the "
             "diagnosis refits the input gain, the back EMF and one input offset per run (the "
             "held-out run's estimated from its own data) with the nominal model and again with "
             "every effect it tries; the rig pipeline calls the same library function with the "
             "same options, so `diagnosis.json` here and the command's JSON agree. The held-out "
             f"criterion is this rig's ({100 * MIN_HOLDOUT_REDUCTION:.0f} % of the held-out excess "
             "gap, `--min-holdout-reduction`), not the default 30 %: see docs/ist.md.\n")
    if d.get("status") != "ran":
        L.append(f"Status: {d.get('status', 'not run')}. {d.get('reason', '')}\n")
        return "\n".join(L)
    r = d["result"]
    L.append("Command: `" + " ".join(d["argv"]) + "`.\n")
    L.append(f"Where: `{r.get('where')}`\n")
    eq = _deadband_equivalent(r, s)
    if eq:
        L.append(f"Verdict {r.get('verdict')}{eq}.\n")
    L.append("| effect | parameters | fit gap after | held-out gap after | input gain × | back EMF × | offsets (mV) |")
    L.append("|---|---|---|---|---|---|---|")
    for e in r.get("ranking", []) + r.get("pairs", []):
        c = e.get("calibration") or {}
        offs = ", ".join(f"{n} {1e3 * v:+.1f}" for n, v in (c.get("input_offsets_v") or {}).items())
        L.append(f"| {e['effect']} | {e.get('parameters')} | {_f(e.get('fit_gap_after'), 3)} | "
                 f"{_f(e.get('holdout_gap_after'), 3)} | {_f(c.get('input_gain_scale'), 3)} | "
                 f"{_f(c.get('back_emf_scale'), 3)} | {offs} |")
    L.append("")
    g = r.get("gap", {})
    u = r.get("unexplained") or {}
    L.append(f"Gap (mean NRMSE): fit {_f(g.get('fit_before'), 3)} → {_f(g.get('fit_after'), 3)}, "
             f"held out {_f(g.get('holdout_before'), 3)} → {_f(g.get('holdout_after'), 3)} "
             f"(uncalibrated nominal: fit {_f((r.get('calibration') or {}).get('uncalibrated_gap', {}).get('fit'), 3)}, "
             f"held out {_f((r.get('calibration') or {}).get('uncalibrated_gap', {}).get('holdout'), 3)}). "
             f"Verdict: {r.get('verdict') or '[] (no effect earns its place)'} ({r.get('reason')}). "
             f"Explained: {str(r.get('explained')).lower()} ({(r.get('explained_rule') or {}).get('rule')})"
             + ("" if r.get("explained") else
                f"; what is left lies in channel {u.get('channel')}, band {u.get('band')}, window {u.get('window')}")
             + ".\n")
    return "\n".join(L)


# ----------------------------------------------------------------------------- figures

def all_figures(out: Path, runs: dict, exps: dict, sims: dict, s: dict, after: dict | None = None):
    """trim.png and one time-response figure per run (measured, linear model, with effects)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = np.array([[r["t_s"], r["u_v"], r["speed_v_per_s"], r["deviation"]] for r in s["trim_speeds"]])
    fig, ax = plt.subplots(1, 1, figsize=(7, 3.2))
    for sgn, lab in ((1, "u = +1 V"), (-1, "u = −1 V")):
        sel = np.sign(rows[:, 1]) == sgn
        ax.plot(rows[sel, 0], 100 * rows[sel, 3], "o-", ms=3, label=lab)
    ax.axvline(s["trim_s"], color="k", ls="--", lw=1, label=f"trim {s['trim_s']:g} s")
    ax.axhline(100 * (s.get("trim_tolerance") or 0.03), color="grey", lw=0.8)
    ax.set_xlabel("start of half period (s)")
    ax.set_ylabel("|speed / late median − 1| (%)")
    ax.set_title("square run: shaft speed per half period (start-up transient)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "trim.png", dpi=110)
    plt.close(fig)
    for name, e in exps.items():
        fig, axs = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
        t = e.t
        axs[0].plot(t, e.channels["Va"], lw=0.7)
        axs[0].set_ylabel("u (V)")
        for i, c in enumerate(("Thm", "ST1"), start=1):
            m = e.channel_mask(c)
            y = np.where(m, e.channels[c], np.nan)
            axs[i].plot(t, y, lw=0.8, color="k", label="measured")
            if not m.all():
                axs[i].plot(t, np.where(~m, e.channels[c], np.nan), lw=0.6, color="0.7",
                            label="excluded (clipped)")
            axs[i].plot(t, sims[name][c], lw=0.8, color="C0", label="linear model")
            if after and name in after["sims"]:
                lab = (f"with {after['label']} (diagnosed)" if after["named"]
                       else f"with {after['label']} (best on fit runs, not named)")
                axs[i].plot(t, after["sims"][name][c], lw=0.8, color="C3", label=lab)
            axs[i].set_ylabel(f"{c} (V)")
            axs[i].legend(fontsize=7, loc="upper right")
            axs[i].grid(alpha=0.3)
        axs[-1].set_xlabel(f"t (s, from the trim at {s['trim_s']:g} s)")
        axs[0].set_title(f"{name}: open-loop simulation against the measured run")
        fig.tight_layout()
        fig.savefig(out / f"{name}.png", dpi=100)
        plt.close(fig)
