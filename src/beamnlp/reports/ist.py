"""The IST rig study's report: renders an ``IstResult`` (``beamnlp.studies.ist``).

``write(result, out)`` writes calibration.json, diagnosis.json (docs/formats.md section 4: the rig
diagnosis), diagnosis/ (``beamnlp diagnose``'s own report and JSON), report.md and its
figures. Every number in the prose is read from the result.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..jsonio import write_json
from ..rigs import ist
from ..studies.ist import AUTHORS_TRIM_S, GENERIC_JSON, MIN_HOLDOUT_REDUCTION, IstResult
from .diagnosis import write_report as write_diagnosis_report


def _f(v, nd=1):
    return "–" if v is None else f"{v:.{nd}f}"


def _offsets_differ(offsets: dict) -> bool:
    """Whether the per-run offsets differ as printed (mV, no decimals)."""
    return len({f"{v * 1000:+.0f}" for v in offsets.values()}) > 1


def _signs_differ(offsets: dict) -> bool:
    return len({np.sign(round(v * 1000)) for v in offsets.values()}) > 1


# ----------------------------------------------------------------------------- summary
def _input_effect_summary(R: IstResult) -> str:
    ie = R.input_effects
    if not ie.verdict:
        return "Diagnosis: no input-side effect earns its place on the held-out run."
    r = ie.models[ie.chosen]
    offs = r.offsets_v()
    how = "that differs from run to run" if _offsets_differ(offs) else "the same on every run"
    lin = ie.models["linear"]
    return (f"The rig input-effect study (linear model refitted with each input map): the gap lies in the shaft angle below the bar's first mode; "
            f"an input deadband (Coulomb friction) of ±{r.half_width_v:.2f} V "
            f"with a small input offset {how} "
            + ", ".join(f"{n} {v * 1000:+.0f} mV" for n, v in offs.items())
            + f" explains it: fit gap {_f(lin.fit_gap, 3)} → {_f(r.fit_gap, 3)}, "
            f"held-out gap {_f(lin.holdout_gap, 3)} → {_f(r.holdout_gap, 3)} "
            "(against the linear model refitted on the same runs; the held-out run's own "
            "offset is its one re-estimated number). With the deadband modelled the gauge "
            f"scale refits to {r.params['gauge_scale']:.3f} of the README's Ke.")


def _library_summary(R: IstResult) -> str:
    d = R.diagnosis
    if d is None or d.status != "ran":
        return (f"Diagnosis: {d.status if d else 'not run'} ({(d.reason or '') if d else ''}).")
    r = d.result
    cal = (r.get("calibration") or {}).get("verdict") or {}
    vp = r.get("verdict_parameters") or {}
    par = "; ".join(f"{e} " + ", ".join(f"{k} {v:.3g}" for k, v in p.items() if isinstance(v, float))
                    for e, p in vp.items())
    u = r.get("unexplained") or {}
    return (f"The diagnosis library (`beamnlp diagnose --calibrate`, the same call) names "
            f"{r.get('verdict') or 'no effect'}" + (f" ({par})" if par else "")
            + f": gap on the fit runs {_f(r['gap'].get('fit_before'), 3)} → "
            f"{_f(r['gap'].get('fit_after'), 3)}, held out {_f(r['gap'].get('holdout_before'), 3)} → "
            f"{_f(r['gap'].get('holdout_after'), 3)} (against the nominal model with its input gain, "
            "back EMF and per-run offsets refitted"
            + (f"; with the effect the input gain refits ×{cal.get('input_gain_scale', 1):.3f}, the back EMF "
               f"×{cal.get('back_emf_scale', 1):.3f}" if cal else "")
            + ")" + _deadband_equivalent(r, R)
            + f". Explained: {str(r.get('explained')).lower()}"
            + ("" if r.get("explained") else
               f" — the rest lies in {u.get('channel')}, {u.get('band')}, {u.get('window')}") + ".")


def summary_paragraph(R: IstResult) -> str:
    cal = R.calibration.foh
    v = R.validation
    parts = [f"A linear beam-on-motor model (voltage-driven motor with back EMF, {cal.modes} "
             f"exact bar modes, pot and gauge with the README's constants) was calibrated on the "
             f"{[n for n, r in v.items() if r.role == 'calibration'][0]} run by simulation-error "
             f"minimisation (status {cal.status}).",
             "Simulation fit per run: " + "; ".join(
                 f"{n}: Thm {_f(r.fit_percent.get('Thm'))} %, ST1 {_f(r.fit_percent.get('ST1'))} %"
                 for n, r in v.items()) + ".",
             f"The fitted gauge scale is {cal.values['gauge_scale']:.3f} of the README's Ke, "
             "an independent check of the bar model (the deflection follows from the shaft's "
             "acceleration and the fitted frequency alone).",
             _input_effect_summary(R), _library_summary(R)]
    return " ".join(parts) + "\n"


def _deadband_equivalent(r: dict, R: IstResult) -> str:
    """The verdict's hub friction as the input deadband it equals in steady state."""
    fr = (r.get("verdict_parameters") or {}).get("coulomb_friction")
    cal = (r.get("calibration") or {}).get("verdict") or {}
    if not fr:
        return ""
    b1 = R.derived.input_gain_lb_in_per_v * cal.get("input_gain_scale", 1.0)
    return (f"; the friction torque {fr['torque_lb_in']:.3f} lb in over the refitted input gain "
            f"{b1:.3f} lb in/V is an input deadband of ±{fr['torque_lb_in'] / b1:.3f} V")


# ----------------------------------------------------------------------------- diagnosis
def _model_fit_cells(fp: dict) -> str:
    return (f"{_f(fp['prbs'].get('Thm'))}/{_f(fp['prbs'].get('ST1'))} | {_f(fp['saw'].get('Thm'))} | "
            f"{_f(fp['square'].get('Thm'))}/{_f(fp['square'].get('ST1'))}")


def _input_effect_table(R: IstResult) -> list:
    ie, cfg = R.input_effects, R.config
    L = ["### Input-side effects, refitted with the linear model\n",
         "Every effect acting on the amplifier input is a static map before the linear "
         "plant (Coulomb friction of this back-EMF-dominated motor acts as a deadband in "
         "steady state), so each is fitted together with all linear parameters by the same "
         "simulation-error fit, on the fit runs. `run_offset` models give each run its own "
         "input offset, a nuisance parameter like an initial condition: on the held-out run "
         "that one number is estimated from its data, everything else stays as fitted on the "
         "fit runs. Gap = mean over runs of the mean NRMSE over usable channels (docs/formats.md § 4). "
         "Parsimony chain, in order of complexity: a model replaces the current one (at first "
         "the linear model refitted on the fit runs) when it removes at least "
         f"{100 * ie.criterion['min_fit_reduction']:.0f} % of the current model's gap on the "
         f"fit runs and at least {100 * ie.criterion['min_holdout_reduction']:.0f} % on the "
         "held-out run.\n",
         "| model | status | deadband half-width (V) | offsets (V) | fit gap | held-out gap | vs | fit / held-out reduction | fit% prbs Thm/ST1 | fit% saw Thm | fit% square Thm/ST1 | replaces |",
         "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    nom = ie.nominal
    L.append(f"| nominal (calibrated on {cfg.calib_run}) | – | – | – | "
             f"{_f(nom.fit_gap, 3)} | {_f(nom.holdout_gap, 3)} | – | – | {_model_fit_cells(nom.fit_percent)} | – |")
    for m, r in ie.models.items():
        offs = ", ".join(f"{n} {v:+.3f}" for n, v in r.offsets_v().items())
        named = "–" if m == "linear" else ("**yes**" if r.earns_place else "no")
        red = "–" if m == "linear" else f"{100 * r.fit_reduction:.0f} % / {100 * r.holdout_reduction:.0f} %"
        L.append(f"| {m} | {r.status} | {r.half_width_v:.3f} | {offs} | "
                 f"{_f(r.fit_gap, 3)} | {_f(r.holdout_gap, 3)} | {r.vs or '–'} | {red} | "
                 f"{_model_fit_cells(r.fit_percent)} | {named} |")
    return L + [""]


def _mean_offset_note(R: IstResult, r) -> list:
    if r.holdout_gap_mean_offset is None:
        return []
    hf = r.holdout_fit_percent_mean_offset
    offs = r.offsets_v()
    sign = " (it changes sign)" if _signs_differ(offs) else ""
    worse = ("worse than" if r.holdout_gap_mean_offset > R.input_effects.nominal.holdout_gap
             else "not worse than")
    return ["Without re-estimating the held-out run's offset (the fit runs' mean offset "
            f"instead) its gap is {_f(r.holdout_gap_mean_offset, 3)} (fit% "
            + "; ".join(f"{n} " + ", ".join(f"{c} {_f(v)}" for c, v in x.items()) for n, x in hf.items())
            + f"), {worse} the nominal model: the offset does not carry over between "
            f"sessions{sign}, so the held-out claim rests on one re-estimated "
            "number, and the deadband's own merit there is measured at equal freedom, "
            "against `run_offset` (one offset per run, no deadband): "
            f"{_f(R.input_effects.models['run_offset'].holdout_gap, 3)} → {_f(r.holdout_gap, 3)}.\n"]


def _refit_table(R: IstResult, m: str, r) -> list:
    L = ["Linear parameters refitted with the effects, against the nominal calibration:\n",
         "| parameter | nominal (" + R.config.calib_run + ") | refitted with " + m + " | 1σ |",
         "|---|---|---|---|"]
    calv = R.calibration.foh.values
    rp = r.params
    refit = {"velocity_gain": rp["velocity_gain"], "time_constant": rp["time_constant"],
             "omega_clamped": rp["omega_clamped"], "zeta_1": rp["zeta"][0],
             "zeta_2": rp["zeta"][1] if len(rp["zeta"]) > 1 else rp["zeta"][0],
             "gauge_scale": rp["gauge_scale"], "hub_ratio": rp["hub_ratio"]}
    for k, v in refit.items():
        L.append(f"| {k} | {calv[k]:.4g} | {v:.4g} | {r.std.get(k, float('nan')):.2g} |")
    L.append("")
    sc = R.input_effects.simulator_check
    if sc:
        L.append("Cross-check with the project's simulator (`simulate_experiment`, stick-slip hub "
                 "friction and input offset in the vocabulary of docs/formats.md §5, refitted plant): fit% "
                 + "; ".join(f"{n} " + (", ".join(f"{c} {_f(v)}" for c, v in x['fit_percent'].items())
                                      if 'fit_percent' in x else x.get('error', ''))
                             for n, x in sc.items() if isinstance(x, dict)) + ".\n")
    return L


def _input_effect_choice(R: IstResult) -> list:
    ie = R.input_effects
    if not ie.verdict:
        return [f"**Verdict: no input-side effect earns its place on the held-out run.** The best "
                f"model on the fit runs is `{ie.best_on_fit_runs}`.\n"]
    m = ie.chosen
    r = ie.models[m]
    L = [f"**Input-effect study's choice: `{m}`** (effects of docs/formats.md §5 {ie.effects}), reached by the chain "
         f"{' → '.join(['linear'] + ie.chain)}. Deadband half-width "
         f"{r.half_width_v:.3f} V of amplifier input"
         + (f" (± {r.std.get('d', float('nan')):.3f} V, 1σ)" if 'd' in r.std else "")
         + f", i.e. a hub Coulomb torque of {r.torque_lb_in:.4g} lb in on the "
         "nominal-mass scale. Per sign and run, in amplifier-input volts, the shaft moves for:\n",
         "| run | role | u > (V) | u < (V) | input offset (V) |", "|---|---|---|---|---|"]
    for n, v in r.per_run_thresholds_v.items():
        role = "fit" if n in ie.fit_runs else "held out (offset estimated)"
        L.append(f"| {n} | {role} | {v['positive_v']:+.3f} | {v['negative_v']:+.3f} | {v['offset_v']:+.4f} |")
    L.append("")
    return L + _mean_offset_note(R, r) + _refit_table(R, m, r)


def _library_intro(R: IstResult) -> list:
    ie = R.input_effects
    vg = R.calibration.foh.values["velocity_gain"]
    vg2 = f"{ie.models[ie.chosen].params['velocity_gain']:.2f}" if ie.verdict else "–"
    sign = "differ in sign" if _signs_differ(ie.models["run_offset"].offsets_v()) else "differ"
    return ["### The diagnosis library (`beamnlp diagnose --calibrate`)\n",
            "The general diagnosis with the calibrated nominal model held fixed finds nothing here "
            "(as it did before the delay fix), for the two reasons the table above "
            "shows: a deadband at a fixed velocity gain also slows the ±1 V motion the gain was "
            f"calibrated on (the rig refit raises the gain from {vg:.2f} to {vg2} rad/s/V), and the runs' "
            f"input offsets {sign}. With `--calibrate` the "
            "diagnosis refits the input gain, the back EMF and one input offset per run (the "
            "held-out run's estimated from its own data) with the nominal model and again with "
            "every effect it tries; the rig pipeline calls the same library function with the "
            "same options, so `diagnosis.json` here and the command's JSON agree. The held-out "
            f"criterion is this rig's ({100 * MIN_HOLDOUT_REDUCTION:.0f} % of the held-out excess "
            "gap, `--min-holdout-reduction`), not the default 30 %: see docs/ist.md.\n"]


def _library_section(R: IstResult) -> list:
    d = R.diagnosis
    if d is None or d.status != "ran":
        return [f"Status: {d.status if d else 'not run'}. {(d.reason or '') if d else ''}\n"]
    r = d.result
    L = ["Command: `" + " ".join(d.argv) + "`.\n", f"Where: `{r.get('where')}`\n"]
    eq = _deadband_equivalent(r, R)
    if eq:
        L.append(f"Verdict {r.get('verdict')}{eq}.\n")
    L += ["| effect | parameters | fit gap after | held-out gap after | input gain × | back EMF × | offsets (mV) |",
          "|---|---|---|---|---|---|---|"]
    for e in r.get("ranking", []) + r.get("pairs", []):
        c = e.get("calibration") or {}
        offs = ", ".join(f"{n} {1e3 * v:+.1f}" for n, v in (c.get("input_offsets_v") or {}).items())
        L.append(f"| {e['effect']} | {e.get('parameters')} | {_f(e.get('fit_gap_after'), 3)} | "
                 f"{_f(e.get('holdout_gap_after'), 3)} | {_f(c.get('input_gain_scale'), 3)} | "
                 f"{_f(c.get('back_emf_scale'), 3)} | {offs} |")
    L.append("")
    g = r.get("gap", {})
    u = r.get("unexplained") or {}
    ug = (r.get("calibration") or {}).get("uncalibrated_gap", {})
    L.append(f"Gap (mean NRMSE): fit {_f(g.get('fit_before'), 3)} → {_f(g.get('fit_after'), 3)}, "
             f"held out {_f(g.get('holdout_before'), 3)} → {_f(g.get('holdout_after'), 3)} "
             f"(uncalibrated nominal: fit {_f(ug.get('fit'), 3)}, held out {_f(ug.get('holdout'), 3)}). "
             f"Verdict: {r.get('verdict') or '[] (no effect earns its place)'} ({r.get('reason')}). "
             f"Explained: {str(r.get('explained')).lower()} ({(r.get('explained_rule') or {}).get('rule')})"
             + ("" if r.get("explained") else
                f"; what is left lies in channel {u.get('channel')}, band {u.get('band')}, window {u.get('window')}")
             + ".\n")
    return L


def diagnosis_section(R: IstResult) -> str:
    cfg = R.config
    L = [f"Fit runs: {', '.join(cfg.diag_fit)}; held out: {', '.join(cfg.diag_holdout)}. "
         "The sawtooth is the only run whose input sweeps through small amplitudes, so only it "
         "can separate a deadband from a gain (its gauge is unusable, so it enters through the "
         "pot alone); the PRBS run keeps the bar's dynamics in the fit; the square run's slow "
         "drift is the most sensitive test of a sign asymmetry (offset, unequal friction) "
         "fitted on the others, so it is held out.\n"]
    L += _input_effect_table(R) + _input_effect_choice(R) + _library_intro(R) + _library_section(R)
    return "\n".join(L)


# ----------------------------------------------------------------------------- report
def _data_section(R: IstResult) -> list:
    cfg, t = R.config, R.trim
    L = ["## Data and loader\n",
         "| run | samples (raw) | kept from t = trim | ST1 clipped (raw record) | ST1 excluded after trim |",
         "|---|---|---|---|---|"]
    for n, info in R.data.loader.items():
        L.append(f"| {n} | {info['samples_raw']} | {info['samples']} | "
                 f"{info['raw_record']['clipped_samples']} ({100 * info['raw_record']['clipped_fraction']:.0f} %) | "
                 f"{info['excluded_samples']}" + (" (whole channel)" if info["whole_channel_excluded"] else "") + " |")
    L.append("")
    L.append(f"Start-up trim: **{t.trim_s:g} s** (the rule gives {t.rule_s:g} s; the rig's authors "
             f"dropped {AUTHORS_TRIM_S:g} s). In the square run the shaft speed of each half period (u = ±1 V) "
             f"creeps up for the first seconds (warm-up of the gearbox friction); the trim is the first whole second "
             f"after which every half period's speed stays within {100 * cfg.trim_tolerance:g} % of its sign's "
             f"median over the second half of the run (figure `trim.png`). Every run is cut there, t is "
             f"re-zeroed, and the simulation starts from the measured angle and speed.\n")
    L.append("![start-up](trim.png)\n")
    L.append(f"The gauge clips at the ±{ist.RAIL_V:g} V converter range: a sample within "
             f"{cfg.clip_tol / ist.LSB_V:g} LSB of the rail is clipped, "
             f"{cfg.clip_guard} samples around each clipped stretch are dropped too, and a channel clipped "
             f"more than {100 * cfg.clip_max_fraction:g} % of the time is excluded whole (in the sawtooth run "
             "the gauge sits at the rail; its few in-range samples are dips from an offset outside the "
             "range). Excluded samples are written as the experiment's `excluded:` key and left out of "
             "every fit and score.\n")
    return L


MEANING = {"velocity_gain": "steady shaft speed per volt (rad/s/V)",
           "time_constant": "J_total / back-EMF damping (s)",
           "omega_clamped": "bar's first clamped-free frequency (rad/s) → EI",
           "zeta_1": "bar mode 1 damping ratio", "zeta_2": "bar mode 2 damping ratio",
           "gauge_scale": "gauge volts / README's Ke calibration (1 = Ke)",
           "hub_ratio": "reflected motor + gearbox inertia / bar's m L³/3"}


def _calibration_section(R: IstResult) -> list:
    cal, z, dv = R.calibration.foh, R.calibration.zoh, R.derived
    L = [f"## Calibration (linear model, simulation error, {R.config.calib_run} run)\n",
         f"Status **{cal.status}** ({cal.message}), {cal.nfev} evaluations, cost "
         f"{cal.cost:.5g} (½ Σ NRMSE² over Thm and ST1). 1σ from the Jacobian (a lower bound: the "
         "simulation residuals are correlated in time).\n",
         "| parameter | value | 1σ | with a ZOH input | meaning |", "|---|---|---|---|---|"]
    for k in cal.free:
        L.append(f"| {k} | {cal.values[k]:.5g} | {cal.std[k]:.2g} | {z.values[k]:.5g} | {MEANING.get(k, '')} |")
    L.append("")
    L.append("The nominal model is calibrated with the logged u interpolated linearly between samples, "
             "as the project's simulator (`beamnlp.sim.simulate_experiment`, used by the diagnosis) "
             "drives an open-loop experiment; the rig's D/A converter holds u over each sample. The "
             "column 'with a ZOH input' is the same calibration with that hold (status "
             f"{z.status}; fit% " + ", ".join(
                 f"{n} Thm {_f(fp.get('Thm'))} / ST1 {_f(fp.get('ST1'))}" for n, fp in R.calibration.zoh_fit_percent.items())
             + "). The difference between the two columns is a systematic uncertainty of the input "
             f"reconstruction (half a sample, {1000 * ist.DT / 2:g} ms, of timing) and is far larger than the "
             "Jacobian's 1σ.\n")
    fr = ", ".join(f"{w:.2f} rad/s ({h:.2f} Hz, ζ {zz:.3f})" for w, h, zz in
                   zip(dv.frequencies_rad_s, dv.frequencies_hz, dv.damping_ratios))
    L.append(f"Calibrated model: oscillatory modes {fr}; real poles "
             + ", ".join(f"{p:.3g}" for p in dv.real_poles) + " 1/s. "
             f"The gauge's implied Ke is {dv.gauge_ke_deg_per_v:.3f} deg/V against the README's "
             f"{ist.KE_DEG_PER_V} deg/V. With the nominal mass per length {dv.mass_per_length:g} "
             f"lb s²/in²: EI = {dv.EI_lb_in2:.4g} lb in², reflected hub inertia "
             f"{dv.hub_inertia_lb_in_s2:.4g} lb in s², input gain {dv.input_gain_lb_in_per_v:.4g} "
             f"lb in/V, back EMF {dv.back_emf_lb_in_s:.4g} lb in s (these scale together; only their "
             "ratios are identified).\n")
    return L


def _validation_section(R: IstResult) -> list:
    ie, v = R.input_effects, R.validation
    shown = ie.chosen or ie.best_on_fit_runs
    sm = ie.models[shown]
    L = ["## Validation by simulation\n",
         "Open-loop simulation of each whole (trimmed) run from its measured initial angle and "
         "speed, driven by the logged u; fit% = 100 (1 − NRMSE) per channel (docs/formats.md § 4) over usable "
         "samples. Tip-angle RMSE is the authors' metric, y = θ + α in degrees (their script: "
         "`Kp*pot + Ke*gauge`, deg), on the samples where the gauge is usable; θ RMSE uses the pot "
         "alone and all samples.\n",
         f"'After' columns: the model with `{shown}` "
         + ("(the rig input-effect study's choice)" if ie.verdict else
            "(the best input model on the fit runs; the input-effect study does NOT name it, see below)")
         + ", linear parameters refitted with it on " + ", ".join(ie.fit_runs) + ".\n",
         "| run | role | fit% Thm | fit% ST1 | fit% Thm after | fit% ST1 after | tip RMSE (deg) | tip RMSE after | θ RMSE (deg) | θ RMSE after | their protocol: ours | ours after | authors' ARMAX |",
         "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for n, row in v.items():
        fa = sm.fit_percent.get(n, {})
        am2 = sm.authors_metric.get(n, {})
        au = R.authors["rmse_deg"].get(n)
        aus = ("–" if au is None else (f"{au[0]}–{au[1]}" if isinstance(au, list) else f"{au}"))
        L.append(f"| {n} | {row.role} | {_f(row.fit_percent.get('Thm'))} | {_f(row.fit_percent.get('ST1'))} | "
                 f"{_f(fa.get('Thm'))} | {_f(fa.get('ST1'))} | {_f(row.authors_metric['rmse_deg'])} | "
                 f"{_f(am2.get('rmse_deg'))} | {_f(row.authors_metric['theta_rmse_deg'])} | "
                 f"{_f(am2.get('theta_rmse_deg'))} | {_f(row.authors_protocol_rmse_deg)} | "
                 f"{_f((sm.authors_protocol_rmse_deg or {}).get(n))} | {aus} |")
    L.append("")
    L.append("'Their protocol' columns: the tip-angle RMSE (deg) computed as the authors' "
             f"`cross_validation.m` does (from t = {AUTHORS_TRIM_S:g} s, model started at rest, compared "
             "with y − y(0), the square run's input mean removed, the sawtooth's clipped gauge volts kept), so "
             "that the last three columns compare like with like. Their models were estimated on the square "
             "run, ours on the PRBS run: their PRBS number is a cross-validation, ours is not; on the "
             "sawtooth both are.\n")
    fe = R.authors["fit_percent_estimation_run"]
    L.append(f"The authors' ARMAX models fitted {fe[0]}–{fe[1]} % on their estimation run; "
             + R.authors["note"] + "\n")
    for n in v:
        L.append(f"![{n}]({n}.png)\n")
    return L


def report(R: IstResult) -> str:
    """report.md's text."""
    L = ["# The IST flexible-joint rig: calibration and diagnosis\n",
         "_Generated by `beamnlp ist --out results/ist` (configs/ist/rig.yaml); do not edit._\n",
         "## Summary\n", summary_paragraph(R), ""]
    L += _data_section(R) + _calibration_section(R) + _validation_section(R)
    L += ["## Diagnosis\n", diagnosis_section(R)]
    return "\n".join(L) + "\n"


# ----------------------------------------------------------------------------- figures
def all_figures(out: Path, R: IstResult) -> list:
    """trim.png and one time-response figure per run (measured, linear model, with effects)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    exps, sims, after, tr = R.data.experiments, R.sims, R.input_effects.shown, R.trim
    files = [out / "trim.png"] + [out / f"{n}.png" for n in exps]
    rows = np.array([[r.t_s, r.u_v, r.speed_v_per_s, r.deviation] for r in tr.speeds])
    fig, ax = plt.subplots(1, 1, figsize=(7, 3.2))
    for sgn, lab in ((1, "u = +1 V"), (-1, "u = −1 V")):
        sel = np.sign(rows[:, 1]) == sgn
        ax.plot(rows[sel, 0], 100 * rows[sel, 3], "o-", ms=3, label=lab)
    ax.axvline(tr.trim_s, color="k", ls="--", lw=1, label=f"trim {tr.trim_s:g} s")
    ax.axhline(100 * tr.tolerance, color="grey", lw=0.8)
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
        axs[-1].set_xlabel(f"t (s, from the trim at {tr.trim_s:g} s)")
        axs[0].set_title(f"{name}: open-loop simulation against the measured run")
        fig.tight_layout()
        fig.savefig(out / f"{name}.png", dpi=100)
        plt.close(fig)
    return files


def write(R: IstResult, out: Path) -> list:
    """diagnosis/ (``beamnlp diagnose``'s report), calibration.json, diagnosis.json, the figures
    and report.md into ``out`` (where ``beamnlp.studies.ist.run`` wrote the experiments)."""
    out = Path(out)
    files = []
    if R.diagnosis is not None and R.diagnosis.diagnosis is not None:
        write_diagnosis_report(R.diagnosis.diagnosis, out / "diagnosis", out / GENERIC_JSON)
        files += [out / "diagnosis" / "report.md", out / GENERIC_JSON]
    write_json(out / "calibration.json", R.calibration_json())
    write_json(out / "diagnosis.json", R.diagnosis_json())
    files += [out / "calibration.json", out / "diagnosis.json"]
    files += all_figures(out, R)
    write_report(out / "report.md", R)
    return files + [out / "report.md"]


def write_report(path: Path, R: IstResult) -> None:
    """report.md."""
    Path(path).write_text(report(R))
