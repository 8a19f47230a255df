"""Simulation configs (docs/formats.md section 5): an experiment's keys plus the simulation's own.

```yaml
plant: experimental                 # preset, plant YAML path or mapping (docs/formats.md section 5)
controller:                         # as in an experiment file, or open_loop
  gains: {G_sys: 1.0, G_th: 1.8}
  g2: 10.0
  gains_file: design.json           # own, optional: the gains of a `design --json` result
                                    # (explicit gains override it)
initial: {theta_deg: 45.0}          # optional q: [...], qdot: [...] (the plant's coordinates)
reference: {theta_deg: 0.0}
duration_s: 10.0
sample_rate_hz: 200.0
control_rate_hz: null               # null = continuous law; a rate = sampled law with ZOH
effects: {coulomb_friction: {torque_lb_in: 0.28125}}
# the project's own keys, all optional:
manoeuvre: initial                  # initial (as given) | slew (from rest, reference 45 deg
                                    # unless given) | impulse (tip impulse, see below)
impulse: {tip_lb_s: 0.002, x_over_L: 1.0}   # impulse manoeuvre: a transverse impulse (lb s) at x
seed: 0                             # sensor and recording noise
recording_noise: {volts_rms: 0.002} # added to the logged Thm..ST3, not fed back
gain_rounding: 3                    # round every gain to 3 significant digits (analog pots)
nonlinear_beam: false               # App. A.2's q_i^2 and q_i theta' terms
integrator: {step_s: 0.001}         # largest internal step (the engine's; the noise grid)
integrator: {kind: ivp, step_s: 0.001, method: DOP853, rtol: 1.0e-10, atol: 1.0e-12}
                                    # kind: engine (default, exact discretization) | ivp (the
                                    # second simulator, scipy solve_ivp with events, which also
                                    # runs the truth-only effects); `integrator: ivp` is short
data: p45.csv                       # an experiment's record: simulate on its sample times
                                    # (and drive an open-loop run with its Va); fit% reported
```
Unknown keys are a ConfigError naming the file and the key.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..config import Ctx, as_bool, as_float, as_int, as_str, check_keys, load_yaml, read_text
from ..errors import ConfigError
from ..experiment import (FORMAT, Experiment, check_some_sample_usable, parse_excluded, parse_gains,
                          parse_initial, read_csv, resolve_data)
from ..plant import beam
from ..plant.config import plant_from_config
from ..plant.model import THESIS_B, Plant
from .effects import Effects, parse_effects
from .engine import DEFAULT_STEP_S, SimResult, simulate_experiment

SIM_FORMAT = "beamnlp-sim/1"
SIM_KEYS = {"format", "name", "plant", "controller", "initial", "reference", "data", "notes",
            "duration_s", "sample_rate_hz", "control_rate_hz", "effects", "manoeuvre", "seed",
            "recording_noise", "impulse", "gain_rounding", "nonlinear_beam", "integrator",
            "excluded"}
MANOEUVRES = ("initial", "slew", "impulse")
INTEGRATORS = ("engine", "ivp")
IVP_METHODS = ("DOP853", "RK45", "Radau", "LSODA", "BDF")
DEFAULT_IMPULSE_LB_S = 0.002
#: a simulation's working memory may not exceed this (bytes); the estimate is checked before
#: anything is allocated (``check_sim_budget``)
MAX_SIM_BYTES = 2 * 2**30
#: the highest control rate of a sampled law (Hz)
MAX_CONTROL_RATE_HZ = 1e5
#: the largest seed (numpy's SeedSequence takes any int >= 0; this keeps seeds printable)
MAX_SEED = 2**63 - 1


def estimate_sim_bytes(t, step_s: float, control_rate_hz, n_states: int, delay_s: float = 0.0) -> tuple:
    """(grid points, bytes) a simulation of sample times ``t`` would allocate, an upper bound:
    the internal grid has a point every min(step, sample interval, control period, delay) (the
    step is refined so that it divides the delay) plus the samples (twice, for an open-loop
    delay), and each point holds about 8 (2 n_states + 16) bytes."""
    t = np.asarray(t, dtype=float)
    span = float(t[-1] - t[0]) if len(t) > 1 else 0.0
    d = np.diff(t)
    h = float(step_s)
    if len(d):
        h = min(h, float(np.median(d)))
    if control_rate_hz:
        h = min(h, 1.0 / float(control_rate_hz))
    if delay_s and delay_s > 0:
        h = min(h, float(delay_s))
    h = max(h, 1e-12)
    points = span / h + 2 * len(t) + (span * float(control_rate_hz) if control_rate_hz else 0.0) + 1
    return points, points * 8.0 * (2 * n_states + 16)


def check_sim_budget(exp: Experiment, step_s: float, control_rate_hz, ctx: Ctx, key: str = "",
                     delay_s: float = 0.0) -> None:
    """ConfigError (exit 2) with the estimate when a simulation of ``exp`` would exceed MAX_SIM_BYTES."""
    points, nbytes = estimate_sim_bytes(exp.t, step_s, control_rate_hz, 2 * exp.plant.n + 8, delay_s)
    if nbytes > MAX_SIM_BYTES:
        span = float(exp.t[-1] - exp.t[0])
        c = ctx.sub(key) if key else ctx
        raise c.error(f"simulating {span:.6g} s would need about {points:.3g} grid points and "
                      f"{nbytes / 2**30:.3g} GiB (at most {MAX_SIM_BYTES / 2**30:g} GiB): shorten "
                      "the record or lower the rates"
                      + (" (the internal step divides the delay: lengthen it)" if delay_s and delay_s < step_s
                         else ""))


@dataclass
class SimSetup:
    """Everything a simulation config says: the experiment to run and how to run it."""

    experiment: Experiment
    effects: Effects = field(default_factory=Effects)
    seed: int = 0
    recording_noise: float = 0.0
    nonlinear: bool = False
    control_rate_hz: float | None = None
    step_s: float = DEFAULT_STEP_S
    manoeuvre: str = "initial"
    recorded: bool = False              # the config names a data file (exp.channels are measured)
    source: Path | None = None
    gain_rounding: int | None = None
    integrator: str = "engine"          # engine | ivp
    ivp_options: dict = field(default_factory=dict)   # method, rtol, atol for solve_ivp

    def run(self, integrator: str | None = None, **over) -> SimResult:
        kw = dict(seed=self.seed, recording_noise=self.recording_noise, nonlinear=self.nonlinear,
                  step_s=self.step_s, control_rate_hz=self.control_rate_hz)
        kw.update(over)
        kind = integrator or self.integrator
        if kind == "ivp":
            from .ivp import simulate_experiment_ivp

            return simulate_experiment_ivp(self.experiment, self.effects, **{**self.ivp_options, **kw})
        if kind != "engine":
            raise ValueError(f"integrator must be one of {INTEGRATORS}, not {kind!r}")
        return simulate_experiment(self.experiment, self.effects, **kw)


def round_sig(x: float, digits: int) -> float:
    """x rounded to ``digits`` significant digits (as a pot set by hand)."""
    return float(f"{x:.{digits}g}") if x != 0 else 0.0


def impulse_velocity(plant: Plant, impulse_lb_s: float, x_over_L: float = 1.0) -> np.ndarray:
    """Initial q' after a transverse impulse P (lb s) at x on a beam at rest: M q' = P dy(x)/dq.

    The deflection is y(x) = x theta - sum_i phi_i(x) q_i (the sign that makes the coupling
    m alpha_i with alpha_i = -int x phi_i dx of the plant), phi_i = sqrt(b_i) psi_i for the
    tabulated modes and psi_i for exact integrals. Every mode is excited.
    """
    L = plant.beam.length
    x = x_over_L * L
    scale = np.sqrt(np.array(THESIS_B)) if plant.integrals == "thesis" else np.ones(plant.n_modes)
    Q = np.zeros(plant.n)
    Q[0] = x
    for i, bl in enumerate(plant.beta_l):
        Q[1 + i] = -scale[i] * beam.mode_shape(np.array([x]), bl, L)[0]
    return np.linalg.solve(np.asarray(plant.M), impulse_lb_s * Q)


def _gains_file(spec, cc: Ctx, base: Path) -> dict:
    """The ``gains`` mapping of a ``design --json`` result (or any JSON/YAML with ``gains``)."""
    import json

    fc = cc.sub("gains_file")
    path = base / as_str(spec, fc)
    if not path.is_file():
        raise fc.error(f"file not found: {path}")
    try:
        doc = json.loads(read_text(path, what="gains file")) if path.suffix == ".json" else load_yaml(path)
    except (ValueError, RecursionError) as exc:
        raise fc.error(f"not valid JSON: {str(exc)[:200]}")
    g = doc.get("gains") if isinstance(doc, dict) else None
    if not isinstance(g, dict):
        raise fc.error(f"{path} has no 'gains' mapping")
    return {k: v for k, v in g.items() if v is not None}


def _controller(ctl, cc: Ctx, rounding, base: Path):
    if ctl == "open_loop":
        return None, 10.0
    check_keys(ctl, {"gains", "g2", "gains_file"}, cc)
    g2 = as_float(ctl.get("g2", 10.0), cc.sub("g2"), min=1e-9)
    raw = ctl.get("gains", {}) or {}
    if not isinstance(raw, dict):
        raise cc.sub("gains").error("must be a mapping of gain names to numbers")
    if "gains_file" in ctl:
        raw = {**_gains_file(ctl["gains_file"], cc, base), **raw}
    gains = parse_gains(raw, cc.sub("gains"))
    if rounding:
        gains = {k: round_sig(v, rounding) for k, v in gains.items()}
    return gains, g2


def load_sim_config(path, *, seed: int | None = None, allow_outside_data: bool = False) -> SimSetup:
    """Read a simulation config into a SimSetup (errors name the file and the key).

    ``data:`` must name a file inside the config's folder unless ``allow_outside_data``; the
    simulation's memory estimate is checked here (``check_sim_budget``)."""
    path = Path(path)
    ctx = Ctx(path)
    data = load_yaml(path)
    check_keys(data, SIM_KEYS, ctx)
    if data.get("format", FORMAT) not in (FORMAT, SIM_FORMAT):
        raise ctx.sub("format").error(f"must be {FORMAT} or {SIM_FORMAT}")
    name = as_str(data.get("name", path.stem), ctx.sub("name"))
    plant_spec = data.get("plant", "experimental")
    plant = plant_from_config(plant_spec, ctx.sub("plant"), path.parent)
    rounding = None
    if data.get("gain_rounding") is not None:
        rounding = as_int(data["gain_rounding"], ctx.sub("gain_rounding"), min=1, max=17)
    gains, g2 = _controller(data.get("controller", "open_loop"), ctx.sub("controller"), rounding,
                            path.parent)
    man, initial, ref_deg, shaper = _manoeuvre(data, ctx, plant)
    crate = data.get("control_rate_hz")
    if crate is not None:
        crate = as_float(crate, ctx.sub("control_rate_hz"), min=1e-6, max=MAX_CONTROL_RATE_HZ)
    eff = parse_effects(data.get("effects"), ctx.sub("effects"))
    sd, rec, nl = _seed_and_noise(data, ctx, seed)
    step, kind, ivp_opts = _integrator(data, ctx, eff)
    recorded = "data" in data
    t, channels, mask = _sample_times(data, ctx, path, gains, allow_outside_data)
    exp = Experiment(name=name, plant=plant, plant_spec=plant_spec, gains=gains, g2=g2, t=t,
                     channels=channels, initial=initial, reference_deg=ref_deg, source=path,
                     mask=mask, notes=str(data.get("notes", "")), reference_shaper=shaper)
    delay = float(eff.delay_s or 0.0)
    if delay > 0 and delay < step and (not crate or delay * crate < 1):
        budget_key = "effects.time_delay.seconds"
    elif crate and crate * step > 1:
        budget_key = "control_rate_hz"
    else:
        budget_key = "data" if recorded else "duration_s"
    check_sim_budget(exp, step, crate, ctx, budget_key, delay_s=delay)
    return SimSetup(experiment=exp, effects=eff, seed=sd, recording_noise=rec, nonlinear=nl,
                    control_rate_hz=crate, step_s=step, manoeuvre=man, recorded=recorded,
                    source=path, gain_rounding=rounding, integrator=kind, ivp_options=ivp_opts)


def _manoeuvre(data, ctx: Ctx, plant) -> tuple:
    """(manoeuvre, initial state, reference deg, shaper omega or None) of a simulation config."""
    man = as_str(data.get("manoeuvre", "initial"), ctx.sub("manoeuvre"), MANOEUVRES)
    ic = ctx.sub("initial")
    initial = parse_initial(data.get("initial"), ic, plant)
    imp = data.get("impulse")
    if imp is not None and man != "impulse":
        raise ctx.sub("impulse").error("only used with manoeuvre: impulse")
    if man == "impulse":
        imc = ctx.sub("impulse")
        imp = check_keys(imp or {}, {"tip_lb_s", "x_over_L"}, imc)
        P = as_float(imp.get("tip_lb_s", DEFAULT_IMPULSE_LB_S), imc.sub("tip_lb_s"))
        xl = as_float(imp.get("x_over_L", 1.0), imc.sub("x_over_L"), min=0.0, max=1.0)
        if "qdot" in initial:
            raise ic.sub("qdot").error("manoeuvre: impulse sets the initial velocities; drop qdot")
        initial["qdot"] = [float(v) for v in impulse_velocity(plant, P, xl)]
    ref = data.get("reference", {}) or {}
    rc = ctx.sub("reference")
    check_keys(ref, {"theta_deg", "shaper_omega_rad_s"}, rc)
    ref_default = 45.0 if man == "slew" else 0.0
    ref_deg = as_float(ref.get("theta_deg", ref_default), rc.sub("theta_deg"))
    shaper = as_float(ref.get("shaper_omega_rad_s"), rc.sub("shaper_omega_rad_s"), min=1e-6,
                      allow_none=True)
    if man == "slew" and any(initial.get("qdot", [])):
        raise ic.sub("qdot").error("a slew starts from rest")
    return man, initial, ref_deg, shaper


def _seed_and_noise(data, ctx: Ctx, seed) -> tuple:
    """(seed, recording noise V rms, nonlinear_beam); ``seed`` (--seed) overrides the config's."""
    sd = 0 if data.get("seed") is None else as_int(data["seed"], ctx.sub("seed"), min=0, max=MAX_SEED)
    if seed is not None:
        if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= MAX_SEED:
            raise ConfigError(f"must be an integer in [0, {MAX_SEED}], got {seed!r}", key="--seed")
        sd = int(seed)
    rn = data.get("recording_noise") or {}
    rnc = ctx.sub("recording_noise")
    check_keys(rn, {"volts_rms"}, rnc)
    rec = as_float(rn.get("volts_rms", 0.0), rnc.sub("volts_rms"), min=0.0)
    nl = as_bool(data.get("nonlinear_beam", False), ctx.sub("nonlinear_beam"))
    return sd, rec, nl


def _integrator(data, ctx: Ctx, eff) -> tuple:
    """(step s, integrator kind, solve_ivp options) of the ``integrator:`` block."""
    integ = data.get("integrator") or {}
    itc = ctx.sub("integrator")
    if isinstance(integ, str):
        integ = {"kind": integ}
    check_keys(integ, {"step_s", "kind", "method", "rtol", "atol"}, itc)
    step = as_float(integ.get("step_s", DEFAULT_STEP_S), itc.sub("step_s"), min=1e-7, max=0.1)
    kind = as_str(integ.get("kind", "engine"), itc.sub("kind"), INTEGRATORS)
    ivp_opts = {}
    for key in ("method", "rtol", "atol"):
        if key in integ and kind != "ivp":
            raise itc.sub(key).error("only with kind: ivp")
    if "method" in integ:
        ivp_opts["method"] = as_str(integ["method"], itc.sub("method"), IVP_METHODS)
    for key in ("rtol", "atol"):
        if key in integ:
            ivp_opts[key] = as_float(integ[key], itc.sub(key), min=1e-14, max=1e-3)
    if eff.truth_only and kind != "ivp":
        raise ctx.sub("effects").sub(eff.truth_only[0]).error(
            "a truth-only effect (not in the diagnosis vocabulary): only the second simulator "
            "runs it; set integrator: ivp")
    return step, kind, ivp_opts


def _sample_times(data, ctx: Ctx, path: Path, gains, allow_outside_data) -> tuple:
    """(t, channels, excluded-sample mask): from the ``data:`` file, or duration and rate."""
    if "data" in data:
        for k in ("duration_s", "sample_rate_hz"):
            if k in data:
                raise ctx.sub(k).error("the data file fixes the sample times; drop this key")
        cols = read_csv(resolve_data(path.parent, data["data"], ctx.sub("data"), allow_outside_data))
        t = cols.pop("t")
        channels = cols
        if gains is None and "Va" not in channels:
            raise ctx.sub("data").error("open_loop needs the logged 'Va' column")
        mask = parse_excluded(data.get("excluded"), ctx.sub("excluded"), len(t))
        check_some_sample_usable(mask, channels, ctx.sub("excluded"))
        return t, channels, mask
    dur = as_float(data.get("duration_s", 10.0), ctx.sub("duration_s"), min=1e-6, max=1e5)
    rate = as_float(data.get("sample_rate_hz", 200.0), ctx.sub("sample_rate_hz"), min=1e-3)
    ns = int(math.floor(dur * rate + 1e-9)) + 1
    if ns > 5_000_000:
        raise ctx.sub("sample_rate_hz").error(f"{ns} samples is too many")
    t = np.arange(ns) / rate
    channels = {} if gains is not None else {"Va": np.zeros(ns)}
    if data.get("excluded"):
        raise ctx.sub("excluded").error("only with a data file")
    return t, channels, {}


def simulate_config(path, *, seed: int | None = None):
    """(SimSetup, SimResult) of the simulation config at ``path``."""
    setup = load_sim_config(path, seed=seed)
    return setup, setup.run()


def result_experiment(setup: SimSetup, res: SimResult) -> Experiment:
    """The simulated record as an Experiment (what ``simulate --experiment`` writes)."""
    src = setup.experiment
    chans = {c: np.asarray(v, dtype=float) for c, v in res.channels.items()}
    return Experiment(name=src.name, plant=src.plant, plant_spec=src.plant_spec, gains=src.gains,
                      g2=src.g2, t=res.t.copy(), channels=chans, initial=dict(src.initial),
                      reference_deg=src.reference_deg, reference_shaper=src.reference_shaper)
