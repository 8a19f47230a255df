"""Calibration nuisances refitted with every model (``beamnlp diagnose --calibrate``).

A rig's nominal model is usually calibrated without the effects the diagnosis looks for: on
the IST rig, a linear model calibrated on the PRBS run has absorbed part of an input
deadband into a lower velocity gain, and every run has its own small input offset (the
amplifier's bias drifts between sessions). Holding such a model fixed and adding one effect
with parameters common to all runs finds nothing. With ``calibrate`` the diagnosis refits,
with the nominal model and again with every effect it tries (at equal freedom):

- ``input_gain_scale`` a: the motor's input gain B1 times a (common to all runs);
- ``back_emf_scale`` b: the motor's back-EMF coefficient times b (common; only for a plant
  with back EMF, i.e. a voltage-driven motor: a and b set its velocity gain and time constant);
- one input offset per run (V, added to the amplifier input), fitted on each run's own data,
  the held-out runs included: a session's bias, a nuisance like its initial state. The
  ``input_offset`` candidate is then left out (the per-run offsets contain it).

The common scales are fitted on the fit runs only (with their offsets), by
``scipy.optimize.least_squares`` on the channel residuals normalised by each channel's signal
energy; each held-out run's offset is then fitted alone with the scales held. A diverged
simulation gives a large constant residual.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from scipy.optimize import least_squares

from . import metrics

#: large residual per sample for a simulation that diverged
BAD = 10.0


@dataclass(frozen=True)
class Calibration:
    """The nuisance values; ``offsets`` maps experiment index -> input offset (V)."""

    gain: float = 1.0
    back_emf: float = 1.0
    offsets: dict = field(default_factory=dict)

    def key(self, i):
        return (round(self.gain, 12), round(self.back_emf, 12), round(float(self.offsets.get(i, 0.0)), 12))

    def apply(self, i, exp, effects):
        """(experiment with the scaled plant, effects with the run's offset added)."""
        p = exp.plant
        if self.gain != 1.0 or self.back_emf != 1.0:
            C = np.array(p.C, dtype=float)
            C[0, 0] += (self.back_emf - 1.0) * p.motor.back_emf
            B = np.array(p.B, dtype=float) * self.gain
            C.setflags(write=False)
            B.setflags(write=False)
            motor = replace(p.motor, input_gain=p.motor.input_gain * self.gain,
                            back_emf=p.motor.back_emf * self.back_emf)
            exp = replace(exp, plant=p.with_changes(C=C, B=B, motor=motor))
        o = float(self.offsets.get(i, 0.0))
        if o:
            effects = dict(effects or {})
            prev = effects.get("input_offset", {}).get("volts", 0.0)
            effects["input_offset"] = {"volts": prev + o}
        return exp, effects

    def to_json(self, exps) -> dict:
        return {"input_gain_scale": self.gain, "back_emf_scale": self.back_emf,
                "input_offsets_v": {exps[i].name: float(v) for i, v in sorted(self.offsets.items())}}


def _resid(ev, i, effects, cal):
    e = ev.exps[i]
    s = ev.sim(i, effects, cal)
    out = []
    for c in e.outputs:
        m = e.channel_mask(c)
        w = 1.0 / np.sqrt(max(metrics.channel_energy(e, c), 1e-30))
        if s is None:
            out.append(np.full(int(np.count_nonzero(m)), BAD))
        else:
            out.append(w * (e.channels[c][m] - s[c][m]))
    return np.concatenate(out) if out else np.zeros(0)


def fit(ev, effects: dict, start: Calibration | None = None, max_nfev: int = 40, cand=None, u0=None):
    """The nuisances of the module docstring for the model ``effects`` (see there).

    With ``cand`` (a scalar candidate) and ``u0`` its unit-interval start, the candidate's
    parameter is fitted jointly with the nuisances (its effect merged into ``effects``), and
    ``(calibration, u)`` is returned; otherwise the calibration alone.
    """
    start = start or Calibration()
    emf = any(ev.exps[i].plant.motor.back_emf > 0 for i in ev.fit_idx)
    fit_idx = list(ev.fit_idx)
    nf = len(fit_idx)
    joint = cand is not None

    def unpack(x):
        offs = dict(start.offsets)
        offs.update({i: float(x[1 + k]) for k, i in enumerate(fit_idx)})
        return Calibration(float(np.exp(x[0])), float(np.exp(x[1 + nf])) if emf else 1.0, offs)

    def model(x):
        if not joint:
            return effects
        return {**effects, **cand.effects(cand.param.value(float(x[-1])))}

    def f(x):
        cal, eff = unpack(x), model(x)
        return np.concatenate([_resid(ev, i, eff, cal) for i in fit_idx])

    x0 = ([np.log(start.gain)] + [start.offsets.get(i, 0.0) for i in fit_idx]
          + ([np.log(start.back_emf)] if emf else []) + ([float(u0)] if joint else []))
    xs = [0.1] + [0.02] * nf + ([0.1] if emf else []) + ([0.1] if joint else [])
    lo = [-3.0] + [-2.0] * nf + ([-3.0] if emf else []) + ([0.0] if joint else [])
    hi = [3.0] + [2.0] * nf + ([3.0] if emf else []) + ([1.0] if joint else [])
    x0 = np.clip(np.array(x0, dtype=float), lo, hi)
    r = least_squares(f, x0, diff_step=1e-3, x_scale=xs, bounds=(lo, hi), max_nfev=max_nfev)
    cal, eff = unpack(r.x), model(r.x)
    offs = dict(cal.offsets)
    for i in ev.ho_idx:
        def g(x, i=i):
            return _resid(ev, i, eff, replace(cal, offsets={**offs, i: float(x[0])}))
        rh = least_squares(g, [start.offsets.get(i, 0.0)], diff_step=1e-3, x_scale=[0.02], max_nfev=max_nfev)
        offs[i] = float(rh.x[0])
    cal = replace(cal, offsets=offs)
    return (cal, float(r.x[-1])) if joint else cal
