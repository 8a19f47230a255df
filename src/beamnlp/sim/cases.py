"""Experiment files made by the second simulator (``ivp.py``), for blind benchmark cases.

Two entry points (both write docs/formats.md section 3 files, YAML + CSV side by side, and return the
YAML's path):

- ``write_experiment_ivp(exp, effects, out_dir, name=None, *, seed=0, recording_noise=0.002)``:
  an ``Experiment`` (plant, law, initial state, reference, sample times; an open-loop one
  carries its logged ``Va``) simulated by ``simulate_experiment_ivp`` with ``effects`` (the
  docs/formats.md section 5 vocabulary plus the truth-only ``slew_rate_limit``, ``backlash``,
  ``mount_resonance``); the logged channels are the simulated ones.
- ``write_ivp_experiment(spec, out_dir, name=None, *, base_dir=None)``: the same from a
  mapping in the simulation-config vocabulary (``beamnlp simulate``'s keys: plant,
  controller, initial, reference, duration_s, sample_rate_hz, control_rate_hz, effects,
  manoeuvre, seed, recording_noise, ...), validated as a config file is (a bad key is a
  ConfigError naming it).

The truth (effects) is never written into the experiment files.
"""
from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
import yaml

from ..experiment import Experiment, write_experiment
from ..plant.model import CHANNELS
from .ivp import simulate_experiment_ivp


def write_experiment_ivp(exp: Experiment, effects, out_dir, name: str | None = None, *,
                         seed: int = 0, recording_noise: float = 0.002, noise: bool = True,
                         digits: int = 17, **ivp_kw) -> Path:
    """Simulate ``exp`` with the ivp simulator and write NAME.yaml + NAME.csv into ``out_dir``."""
    res = simulate_experiment_ivp(exp, effects, seed=seed, noise=noise,
                                  recording_noise=recording_noise, **ivp_kw)
    rec = {c: np.asarray(res.channels[c], dtype=float) for c in ("Va",) + CHANNELS}
    if exp.gains is None:                 # an open-loop record logs the Va that drove it
        rec["Va"] = np.asarray(exp.channels["Va"], dtype=float)
    out = Experiment(name=name or exp.name, plant=exp.plant, plant_spec=exp.plant_spec,
                     gains=exp.gains, g2=exp.g2, t=np.asarray(exp.t, dtype=float).copy(),
                     channels=rec, initial=dict(exp.initial), reference_deg=exp.reference_deg,
                     reference_shaper=exp.reference_shaper)
    return write_experiment(out, out_dir, name or exp.name, digits=digits)


def write_ivp_experiment(spec: dict, out_dir, name: str | None = None, *,
                         base_dir=None) -> Path:
    """A simulation-config mapping, simulated by the ivp simulator, written as an experiment.

    ``base_dir`` resolves a relative plant path (default: the current directory). The
    config's ``integrator`` (if any) is overridden: this always uses the ivp simulator.
    """
    from .config import load_sim_config

    spec = dict(spec)
    base = Path(base_dir) if base_dir is not None else Path.cwd()
    plant = spec.get("plant")
    if isinstance(plant, str) and plant.endswith((".yaml", ".yml")) and not Path(plant).is_absolute():
        spec["plant"] = str((base / plant).resolve())
    integ = spec.get("integrator")
    if isinstance(integ, dict):
        spec["integrator"] = {**integ, "kind": "ivp"}
    else:
        spec["integrator"] = {"kind": "ivp"}
    nm = name or str(spec.get("name", "ivp"))
    spec["name"] = nm
    with tempfile.TemporaryDirectory() as td:
        cpath = Path(td) / f"{nm}.yaml"
        cpath.write_text(yaml.safe_dump(spec, sort_keys=False))
        setup = load_sim_config(cpath)
        res = setup.run()
    exp = setup.experiment
    rec = {c: np.asarray(res.channels[c], dtype=float) for c in ("Va",) + CHANNELS}
    out = Experiment(name=nm, plant=exp.plant, plant_spec=exp.plant_spec, gains=exp.gains,
                     g2=exp.g2, t=res.t.copy(), channels=rec, initial=dict(exp.initial),
                     reference_deg=exp.reference_deg, reference_shaper=exp.reference_shaper)
    return write_experiment(out, out_dir, nm, digits=17)
