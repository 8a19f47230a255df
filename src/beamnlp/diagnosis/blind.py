"""Blind benchmark of the diagnosis: seeded cases from the project's simulator, answers kept apart.

``generate(config)`` draws cases: no effect, one effect, or two, each with a random size in
the ranges of ``SIZES`` and random test manoeuvres from ``MANOEUVRES`` (random amplitudes,
gains, set-points), simulated with ``beamnlp.sim.simulate_experiment`` and white recording
noise on the logged channels (0.002 V rms like the shared examples; Va is the logged command,
not noised). Each case directory holds only experiment files and ``case.yaml`` (which files
are fit and which held-out); the true effects go to a separate answers file that
``score`` reads only after the diagnosis has run.

A draw whose true loop runs away (any logged channel beyond +-10 V) or whose hub never moves
(pot swing under 0.2 V, e.g. stuck behind a saturated amplifier) is redrawn: such a test
would be stopped or repeated on the rig and never reach a diagnosis.

Two sets are fixed by configs in ``configs/blind/``: ``dev`` (for tuning) and ``eval`` (the
held-out evaluation set, never used for tuning). Same config, same cases, bit for bit.
"""
from __future__ import annotations

import json
import logging
import math
import signal
from dataclasses import replace
from pathlib import Path

import numpy as np
import yaml

from ..config import Ctx, as_float, as_int, check_keys, load_yaml
from ..experiment import Experiment, load_experiment, write_experiment
from ..jsonio import write_json
from ..plant.model import CHANNELS, preset
from .candidates import EFFECTS

log = logging.getLogger(__name__)

CONFIG_KEYS = {"name", "seed", "cases", "none", "pairs", "recording_noise", "duration_s",
               "sample_rate_hz", "three_experiment_fraction", "delay_ms", "delay_alone",
               "delay_friction", "delay_saturation", "out_of_vocabulary", "ivp_cases",
               "mount_resonance"}

#: default size ranges of the motor-mount resonance draw (frequency Hz, housing coupling)
MOUNT_DEFAULT = {"freq_hz": [12.0, 25.0], "coupling": [0.15, 0.35]}

#: truth-only effects outside the diagnosis vocabulary (run by the second simulator only)
OUT_OF_VOCABULARY = ("slew_rate_limit", "backlash", "mount_resonance")

#: the slew law of the shared friction example (partial output feedback)
SLEW_GAINS = {"G_sys": 0.6269307861836689, "G_th": 0.6180812043546424, "G_ST1": 2.407560088031861,
              "G_ST2": -8.799649424807656, "G_ST3": 3.898837758204557, "G_thdot": 4.07624507834364,
              "G_est_th": 19.93130816400773}

MANOEUVRES = ("position", "pd", "slew", "doublet")
VOLT_RANGE = 10.0      # V, the acquisition range every logged channel must stay inside
MAX_DRAWS = 100
MIN_THM_SWING = 0.2    # V of pot signal (3.6 deg) every test must move the hub


def _manoeuvre(kind, rng, t):
    """(name, gains or None, initial theta deg, reference deg, logged Va or None)."""
    if kind == "position":
        k = rng.uniform(1.2, 2.5)
        return "p", {"G_sys": 1.0, "G_th": round(k, 3)}, round(rng.uniform(20, 50), 1), 0.0, None
    if kind == "pd":
        return "pd", {"G_sys": 1.0, "G_th": round(rng.uniform(1.2, 2.5), 3),
                      "G_thdot": round(rng.uniform(8, 16), 2), "G_est_th": 4.0}, \
            round(rng.uniform(15, 40), 1), 0.0, None
    if kind == "slew":
        return "slew", dict(SLEW_GAINS), 0.0, round(rng.uniform(15, 40), 1), None
    if kind == "doublet":
        a = rng.uniform(0.8, 2.0)
        w = rng.uniform(0.4, 0.9)
        t0 = 0.2
        va = np.where((t >= t0) & (t < t0 + w), a, 0.0) + np.where((t >= t0 + w) & (t < t0 + 2 * w), -a, 0.0)
        return "ol", None, 0.0, 0.0, va
    raise KeyError(kind)


def _size(effect, rng, va_max, delay_ms=(10, 50), mount=None):
    """A random size of ``effect`` (docs/formats.md section 5 vocabulary, or a truth-only effect of
    ``OUT_OF_VOCABULARY``) that a record can show."""
    if effect == "slew_rate_limit":
        return {"volts_per_s": round(rng.uniform(15.0, 40.0), 2)}
    if effect == "backlash":
        return {"rad": round(rng.uniform(0.01, 0.03), 4)}
    if effect == "mount_resonance":
        m = mount or MOUNT_DEFAULT
        return {"freq_hz": round(rng.uniform(*m["freq_hz"]), 2), "zeta": round(rng.uniform(0.03, 0.08), 3),
                "coupling": round(rng.uniform(*m["coupling"]), 3)}
    if effect == "coulomb_friction":
        tq = rng.uniform(0.08, 0.4)
        return {"torque_lb_in": round(tq, 4), "stiction_lb_in": round(tq * rng.uniform(1.0, 1.3), 4)}
    if effect == "hub_damping":
        f = rng.uniform(1.6, 5.0)
        return {"c_lb_in_s": round(0.72 * (f if rng.random() < 0.5 else 1.0 / f), 4)}
    if effect == "modal_damping":
        return {"scale": round(float(np.exp(rng.uniform(np.log(3.0), np.log(30.0)))), 3)}
    if effect == "actuator_saturation":
        return {"volts": round(va_max * rng.uniform(0.3, 0.7), 4)}
    if effect == "time_delay":
        if tuple(delay_ms) == (10, 50):        # the dev/eval sets' draw (1 ms lattice)
            return {"seconds": int(rng.integers(10, 51)) / 1000.0}
        return {"seconds": round(rng.uniform(*delay_ms) / 1000.0, 5)}   # off the lattice
    if effect == "sensor_noise":
        return {"volts_rms": round(rng.uniform(0.005, 0.03), 4),
                "hum_60hz_volts": round(rng.uniform(0.0, 0.04) if rng.random() < 0.7 else 0.0, 4)}
    if effect == "unmodelled_modes":
        return {"count": int(rng.choice([4, 5, 6]))}
    if effect == "sensor_gain":
        s = rng.uniform(1.15, 1.4)
        return {"channel": str(rng.choice(CHANNELS)), "scale": round(s if rng.random() < 0.5 else 1.0 / s, 4)}
    if effect == "input_offset":
        return {"volts": round(rng.uniform(0.06, 0.25) * (1 if rng.random() < 0.5 else -1), 4)}
    raise KeyError(effect)


def load_config(path):
    path = Path(path)
    d = load_yaml(path)
    ctx = Ctx(path)
    check_keys(d, CONFIG_KEYS, ctx, required=("seed", "cases"))
    cfg = {"name": str(d.get("name", path.stem)),
           "seed": as_int(d["seed"], ctx.sub("seed"), min=0),
           "cases": as_int(d["cases"], ctx.sub("cases"), min=1),
           "none": as_int(d.get("none", 4), ctx.sub("none"), min=0),
           "pairs": as_int(d.get("pairs", 5), ctx.sub("pairs"), min=0),
           "recording_noise": as_float(d.get("recording_noise", 0.002), ctx.sub("recording_noise"), min=0),
           "duration_s": as_float(d.get("duration_s", 8.0), ctx.sub("duration_s"), min=0.5),
           "sample_rate_hz": as_float(d.get("sample_rate_hz", 200.0), ctx.sub("sample_rate_hz"), min=1.0),
           "three_experiment_fraction": as_float(d.get("three_experiment_fraction", 0.3),
                                                 ctx.sub("three_experiment_fraction"), min=0, max=1),
           "delay_alone": as_int(d.get("delay_alone", 0), ctx.sub("delay_alone"), min=0),
           "delay_friction": as_int(d.get("delay_friction", 0), ctx.sub("delay_friction"), min=0),
           "delay_saturation": as_int(d.get("delay_saturation", 0), ctx.sub("delay_saturation"), min=0),
           "ivp_cases": as_int(d.get("ivp_cases", 0), ctx.sub("ivp_cases"), min=0)}
    dm = d.get("delay_ms", [10, 50])
    if not (isinstance(dm, list) and len(dm) == 2):
        raise ctx.sub("delay_ms").error("must be [low, high] in ms")
    cfg["delay_ms"] = [as_float(dm[0], ctx.sub("delay_ms"), min=1.0), as_float(dm[1], ctx.sub("delay_ms"), min=1.0)]
    if cfg["delay_ms"][1] <= cfg["delay_ms"][0]:
        raise ctx.sub("delay_ms").error("high must be above low")
    mr = d.get("mount_resonance", None) or {}
    check_keys(mr, set(MOUNT_DEFAULT), ctx.sub("mount_resonance"))
    cfg["mount_resonance"] = {}
    for k, dv in MOUNT_DEFAULT.items():
        v = mr.get(k, dv)
        c = ctx.sub("mount_resonance").sub(k)
        if not (isinstance(v, list) and len(v) == 2):
            raise c.error("must be [low, high]")
        lo, hi = as_float(v[0], c, min=0.0), as_float(v[1], c, min=0.0)
        if hi <= lo:
            raise c.error("high must be above low")
        cfg["mount_resonance"][k] = [lo, hi]
    oov = d.get("out_of_vocabulary", []) or []
    if not isinstance(oov, list) or any(x not in OUT_OF_VOCABULARY for x in oov):
        raise ctx.sub("out_of_vocabulary").error(f"must be a list of {', '.join(OUT_OF_VOCABULARY)}")
    cfg["out_of_vocabulary"] = list(oov)
    forced = cfg["delay_alone"] + cfg["delay_friction"] + cfg["delay_saturation"] + len(oov)
    if cfg["none"] + cfg["pairs"] + forced > cfg["cases"]:
        raise ctx.sub("cases").error("must be at least none + pairs + the delay and out-of-vocabulary cases")
    if cfg["ivp_cases"] > cfg["cases"] or cfg["ivp_cases"] < len(oov):
        raise ctx.sub("ivp_cases").error("must be between the out-of-vocabulary cases and cases")
    return cfg


#: wall-clock budget (s) of one ivp simulation in the generator: a draw whose stick-slip
#: chatters (tens of thousands of events; normal records take ~5-15 s here) is drawn again.
#: Machine-dependent only for such draws, which would take minutes each.
SIM_BUDGET_S = 120


class _budget:
    """SIGALRM after ``seconds`` raises TimeoutError in the running simulation (Unix)."""

    def __init__(self, seconds):
        self.s = seconds if (seconds and hasattr(signal, "SIGALRM")) else None

    def __enter__(self):
        if self.s:
            def fire(signum, frame):
                raise TimeoutError(f"simulation over its {self.s} s budget")
            self.prev = signal.signal(signal.SIGALRM, fire)
            signal.alarm(self.s)

    def __exit__(self, *a):
        if self.s:
            signal.alarm(0)
            signal.signal(signal.SIGALRM, self.prev)


def ivp_simulate():
    """The second simulator (``beamnlp.sim.ivp``), same call as ``simulate_experiment``."""
    from ..sim import ivp

    return ivp.simulate_experiment_ivp


def generate(cfg: dict, cases_dir, answers_path, simulate=None) -> list:
    """Write the cases of ``cfg`` into ``cases_dir`` and their answers into ``answers_path``."""
    if simulate is None:
        from ..sim import simulate_experiment as simulate
    engine = simulate
    rng = np.random.default_rng(cfg["seed"])
    n = cfg["cases"]
    kinds = _case_kinds(cfg, rng)
    sim_of = _simulators(cfg, kinds, rng)
    singles = list(EFFECTS) * (1 + n // len(EFFECTS))
    singles = [singles[k] for k in rng.permutation(len(singles))]
    cases_dir, answers_path = Path(cases_dir), Path(answers_path)
    if cases_dir.resolve() in answers_path.resolve().parents:
        raise ValueError("the answers must not live inside the cases directory")
    dt = 1.0 / cfg["sample_rate_hz"]
    t = np.round(dt * np.arange(int(round(cfg["duration_s"] / dt)) + 1), 9)
    answers = {}
    for ci, kind in enumerate(kinds):
        name = f"case_{ci:02d}"
        simulate = engine if sim_of[ci] == "engine" else ivp_simulate()
        forced_effects = None
        if isinstance(kind, tuple):
            kind, forced_effects = kind
        exps, records, effects, kinds_m = _draw_case(cfg, rng, t, name, ci, kind, forced_effects, singles,
                                                     simulate, sim_of[ci])
        if kind == "single":
            singles.pop()
        _write_case(cases_dir / name, exps, records)
        oov = kind == "oov"
        answers[name] = {"effects": effects, "verdict": [] if oov else sorted(effects),
                         "kind": ("single" if len(effects) == 1 else "pair") if kind == "forced" else kind,
                         "out_of_vocabulary": oov, "simulator": sim_of[ci], "manoeuvres": kinds_m}
    write_json(answers_path, {"config": cfg, "cases": answers})
    return list(answers)


def _case_kinds(cfg, rng) -> list:
    """Each case's kind in case order: "none", "single", "pair", or ("forced" | "oov", effects)."""
    n, nn, npair = cfg["cases"], cfg["none"], cfg["pairs"]
    forced = ([("forced", ("time_delay",))] * cfg.get("delay_alone", 0)
              + [("forced", ("coulomb_friction", "time_delay"))] * cfg.get("delay_friction", 0)
              + [("forced", ("actuator_saturation", "time_delay"))] * cfg.get("delay_saturation", 0)
              + [("oov", (x,)) for x in cfg.get("out_of_vocabulary", [])])
    kinds = ["none"] * nn + ["pair"] * npair + ["single"] * (n - nn - npair - len(forced))
    if forced:
        kinds = kinds + forced
        order = rng.permutation(len(kinds))
        return [kinds[k] for k in order]
    rng.shuffle(kinds)
    return kinds


def _simulators(cfg, kinds, rng) -> list:
    """"engine" or "ivp" per case (``ivp_cases`` of them to the second simulator)."""
    n = cfg["cases"]
    sim_of = ["engine"] * n
    n_ivp = cfg.get("ivp_cases", 0)
    if n_ivp:
        # the out-of-vocabulary cases need the second simulator; every other forced delay case
        # goes to it too, so that both simulators make delays alone and paired
        oov_idx = [k for k, kd in enumerate(kinds) if isinstance(kd, tuple) and kd[0] == "oov"]
        first = list(oov_idx)
        for fe in sorted({kd[1] for kd in kinds if isinstance(kd, tuple) and kd[0] == "forced"}):
            first += [k for k, kd in enumerate(kinds) if isinstance(kd, tuple) and kd[1] == fe][::2]
        first = first[:n_ivp]
        rest = [k for k in range(n) if k not in first]
        pick = first + [rest[k] for k in rng.permutation(len(rest))[:n_ivp - len(first)]]
        for k in pick:
            sim_of[k] = "ivp"
    return sim_of


def _effects_draw(cfg, rng, kind, forced_effects, singles, va_max) -> dict:
    delay_ms = tuple(cfg.get("delay_ms", (10, 50)))
    if forced_effects is not None:
        return {x: _size(x, rng, va_max, delay_ms, cfg.get("mount_resonance")) for x in forced_effects}
    if kind == "none":
        return {}
    if kind == "single":
        eff = singles[-1]
        return {eff: _size(eff, rng, va_max, delay_ms)}
    a, b = rng.choice(len(EFFECTS), size=2, replace=False)
    return {EFFECTS[a]: _size(EFFECTS[a], rng, va_max, delay_ms),
            EFFECTS[b]: _size(EFFECTS[b], rng, va_max, delay_ms)}


def _draw_case(cfg, rng, t, name, ci, kind, forced_effects, singles, simulate, sim_kind):
    """(experiments, records, effects, manoeuvres) of one case: manoeuvres and effect sizes
    drawn until every test stays in the acquisition range and moves the hub."""
    plant = preset("experimental")
    nexp = 3 if rng.random() < cfg["three_experiment_fraction"] else 2
    for attempt in range(MAX_DRAWS):
        kinds_m = list(rng.choice(MANOEUVRES, size=nexp, replace=False))
        exps = []
        for j, mk in enumerate(kinds_m):
            label, gains, th0, ref, va = _manoeuvre(mk, rng, t)
            exps.append(Experiment(name=f"{label}{j}", plant=plant, plant_spec="experimental", gains=gains,
                                   g2=10.0, t=t.copy(), channels=({"Va": va} if va is not None else {}),
                                   initial={"theta_deg": th0} if th0 else {}, reference_deg=ref))
        va_max = min(float(np.max(np.abs(simulate(e, None, noise=False).channels["Va"]))) for e in exps[:-1])
        effects = _effects_draw(cfg, rng, kind, forced_effects, singles, va_max)
        records = []
        try:
            for j, e in enumerate(exps):
                with _budget(SIM_BUDGET_S if sim_kind == "ivp" else None):
                    res = simulate(e, effects or None, seed=cfg["seed"] * 1000 + ci * 10 + j, noise=True,
                                   recording_noise=cfg["recording_noise"])
                records.append({c: np.asarray(res.channels[c]) for c in ("Va",) + CHANNELS})
        except (RuntimeError, TimeoutError) as exc:
            # the simulator gave up on this draw (e.g. the ivp simulator's event limit on a
            # chattering stick-slip, SimulationFailed): draw again, as for a run-away test
            log.warning("%s: draw %d not simulated (%s); drawing again", name, attempt, exc)
            continue
        # a test whose true loop runs away past the +-10 V acquisition range would be stopped
        # on a real rig, and one in which the hub never moves (e.g. stuck by friction behind a
        # saturated amplifier) shows nothing to diagnose: draw manoeuvres and sizes again
        if all(np.all(np.isfinite(v)) and np.max(np.abs(v)) <= VOLT_RANGE for r in records for v in r.values()) \
                and all(np.ptp(r["Thm"]) >= MIN_THM_SWING for r in records):
            return exps, records, effects, kinds_m
    raise RuntimeError(f"{name}: no physical draw in {MAX_DRAWS} attempts")


def _write_case(cdir: Path, exps, records):
    files = []
    for e, rec in zip(exps, records):
        e.channels = rec
        files.append(write_experiment(e, cdir, e.name).name)
    (cdir / "case.yaml").write_text(yaml.safe_dump({"fit": files[:-1], "holdout": files[-1:]}, sort_keys=False))


def run_case(cdir, options=None):
    """Diagnose one case directory (reads only its experiment files and case.yaml)."""
    from .core import diagnose

    cdir = Path(cdir)
    spec = yaml.safe_load((cdir / "case.yaml").read_text())
    fit = [load_experiment(cdir / f) for f in spec["fit"]]
    hold = [load_experiment(cdir / f) for f in spec["holdout"]]
    return diagnose(fit, hold, options=options).result()


def _case_task(task):
    """One blind case as an executor task: (case directory, options) -> its result dict."""
    cdir, options = task
    res = run_case(cdir, options)
    res["case"] = Path(cdir).name
    return res


def diagnose_all(cases_dir, results_dir, options=None, progress=print, only=None, *,
                 workers=None, scheduler=None) -> dict:
    """Run the diagnosis on every case (answers unseen); writes results_dir/<case>.json.

    Every case is one independent task of one batch (``beamnlp.executor.run_batch``): serial
    with ``workers=1``, a local process pool with ``workers=N`` (default: ``$BEAMNLP_WORKERS``,
    else the machine's cores), a Dask cluster with ``scheduler``. A case's randomness comes from
    ``options.seed`` only, the same for every case wherever it runs, so the results are those of
    the serial run, returned in case order. A case that raises does not stop the others: their
    results are written, then a RuntimeError names the failed cases with their error.
    """
    from ..executor import TaskError, run_batch

    cases_dir, results_dir = Path(cases_dir), Path(results_dir)
    cdirs = [p for p in sorted(cases_dir.iterdir()) if (p / "case.yaml").is_file()
             and not (only and p.name not in only)]
    if options is not None and options.progress is not None:
        options = replace(options, progress=None)   # a callable of this process: not for the workers

    def done(i, res):
        if isinstance(res, TaskError):
            return
        write_json(results_dir / f"{cdirs[i].name}.json", res)
        if progress:
            progress(f"{cdirs[i].name}: verdict {res['verdict']} ({res.get('wall_time_s', float('nan')):.1f} s)")

    rows = run_batch(_case_task, [(str(c), options) for c in cdirs], workers=workers, scheduler=scheduler,
                     desc="blind", keys=[c.name for c in cdirs], progress=bool(progress), on_result=done)
    failed = [r for r in rows if isinstance(r, TaskError)]
    if failed:
        raise RuntimeError(f"{len(failed)} of {len(rows)} blind cases failed: " + "; ".join(str(r) for r in failed))
    return {c.name: r for c, r in zip(cdirs, rows)}


def score(results: dict, answers_path) -> dict:
    """Compare verdicts with the answers: accuracy, top-1, confusion matrix, held-out shrink."""
    answers = json.loads(Path(answers_path).read_text())["cases"]
    rows = []
    for name, ans in sorted(answers.items()):
        if name not in results:
            continue
        r = results[name]
        truth = sorted(ans["verdict"])
        pred = list(r["verdict"])
        g = r["gap"]
        shrink = (g["holdout_after"] / g["holdout_before"]
                  if g.get("holdout_before") not in (None, 0) and g.get("holdout_after") is not None else None)
        oov = bool(ans.get("out_of_vocabulary"))
        if oov:
            # outside the vocabulary: right when the diagnosis says it is not explained, or
            # names effects that really do halve the held-out gap
            right = (r.get("explained") is False) or bool(pred and shrink is not None and shrink <= 0.5)
        else:
            right = sorted(pred) == truth
        rows.append({"case": name, "kind": "out_of_vocabulary" if oov else ans["kind"], "truth": truth,
                     "verdict": pred, "right": right, "explained": r.get("explained"),
                     "simulator": ans.get("simulator", "engine"),
                     "truth_effects": sorted(ans["effects"]),
                     "top1": (pred[0] in truth) if pred else (not truth),
                     "holdout_before": g.get("holdout_before"), "holdout_after": g.get("holdout_after"),
                     "holdout_ratio": shrink, "effects": ans["effects"],
                     "fitted": r.get("verdict_parameters", {})})
    labels = ["none"] + list(EFFECTS)
    conf = {a: {b: 0 for b in labels + ["other"]} for a in labels}
    for row in rows:
        if row["kind"] in ("pair", "out_of_vocabulary"):
            continue
        tr = row["truth"][0] if row["truth"] else "none"
        pr = "none" if not row["verdict"] else (row["verdict"][0] if len(row["verdict"]) == 1 else "other")
        conf[tr][pr] += 1
    singles = [r for r in rows if r["kind"] == "single"]
    ratios = [r["holdout_ratio"] for r in singles if r["holdout_ratio"] is not None]
    voc = [r for r in rows if r["kind"] != "out_of_vocabulary"]
    by_sim = {}
    for sname in sorted({r["simulator"] for r in voc}):
        sel = [r for r in voc if r["simulator"] == sname]
        by_sim[sname] = [sum(r["right"] for r in sel), len(sel)]
    delays = []
    for r in voc:
        if "time_delay" in r["truth"]:
            true_d = (r["effects"].get("time_delay") or {}).get("seconds")
            if not true_d:
                continue
            got = (r["fitted"].get("time_delay") or {}).get("seconds")
            delays.append({"case": r["case"], "truth": r["truth"], "verdict": r["verdict"], "right": r["right"],
                           "simulator": r["simulator"], "true_s": true_d, "fitted_s": got,
                           "rel_error": (abs(got - true_d) / true_d) if got is not None else None})
    oov = [r for r in rows if r["kind"] == "out_of_vocabulary"]
    return {"cases": len(voc),
            "right": sum(r["right"] for r in voc),
            "accuracy": float(np.mean([r["right"] for r in voc])) if voc else float("nan"),
            "top1_accuracy": float(np.mean([r["top1"] for r in voc])) if voc else float("nan"),
            "by_simulator": by_sim, "delay_cases": delays,
            "out_of_vocabulary": {"cases": len(oov), "right": sum(r["right"] for r in oov)},
            "by_kind": {k: [sum(r["right"] for r in rows if r["kind"] == k),
                            sum(1 for r in rows if r["kind"] == k)] for k in ("none", "single", "pair")},
            "single_holdout_ratio_max": max(ratios) if ratios else None,
            "single_holdout_ratio_median": float(np.median(ratios)) if ratios else None,
            "singles_halved": sum(1 for x in ratios if x <= 0.5), "singles": len(singles),
            "confusion": conf, "rows": rows}


def format_score(s: dict) -> str:
    """Plain-text summary: accuracy, top-1, confusion matrix, pairs, held-out gap shrink."""
    L = [f"cases: {s['cases']}   verdict right: {s['right']}/{s['cases']} = {100 * s['accuracy']:.1f} %   "
         f"top-1: {100 * s['top1_accuracy']:.1f} %"]
    L.append("by kind (right/total): " + ", ".join(f"{k} {v[0]}/{v[1]}" for k, v in s["by_kind"].items()))
    for sname, (ok, tot) in s.get("by_simulator", {}).items():
        L.append(f"simulator {sname}: verdict right {ok}/{tot} = {100 * ok / max(tot, 1):.1f} %")
    if s.get("delay_cases"):
        L.append("delay cases (true -> fitted delay):")
        for d in s["delay_cases"]:
            fe = "-" if d["fitted_s"] is None else f"{1e3 * d['fitted_s']:.1f} ms"
            er = "-" if d["rel_error"] is None else f"{100 * d['rel_error']:.0f} %"
            L.append(f"  {d['case']} [{d['simulator']}] {'+'.join(d['truth']):36s} "
                     f"{'yes' if d['right'] else 'NO ':3s} {1e3 * d['true_s']:.1f} ms -> {fe} (error {er})")
    o = s.get("out_of_vocabulary", {})
    if o.get("cases"):
        L.append(f"out-of-vocabulary cases (right = explained: false, or a named effect halves the held-out gap): "
                 f"{o['right']}/{o['cases']}")
    L.append(f"single-effect cases with the held-out gap at least halved: {s['singles_halved']}/{s['singles']}"
             f"   (after/before: median {_f(s['single_holdout_ratio_median'])}, worst {_f(s['single_holdout_ratio_max'])})")
    labels = list(s["confusion"])
    short = {k: k[:8] for k in labels + ["other"]}
    L += ["", "confusion matrix, none and single-effect cases (rows truth, columns verdict; 'other' = several named):"]
    L.append(" " * 20 + " ".join(f"{short[c]:>8s}" for c in labels + ["other"]))
    for a in labels:
        L.append(f"{a:20s}" + " ".join(f"{s['confusion'][a][c]:8d}" for c in labels + ["other"]))
    L += ["", "all cases:", f"{'case':8s} {'kind':6s} {'sim':6s} {'ok':3s} {'truth':40s} {'verdict':40s} "
          "held-out gap      explained"]
    for r in s["rows"]:
        tr = "+".join(r.get("truth_effects", r["truth"])) or "-"
        L.append(f"{r['case']:8s} {r['kind'][:6]:6s} {r.get('simulator', 'engine'):6s} {'yes' if r['right'] else 'NO':3s} "
                 f"{tr:40s} {'+'.join(r['verdict']) or '-':40s} "
                 f"{_f(r['holdout_before'])} -> {_f(r['holdout_after'])}  {r.get('explained')}")
    return "\n".join(L)


def _f(v):
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.4f}"
