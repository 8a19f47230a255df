"""The candidate unmodelled effects of docs/formats.md section 4, with their parameters and bounds.

Each candidate adds one effect (docs/formats.md section 5 vocabulary) to the nominal model. Its
free parameter is searched in a unit interval u in [0, 1] mapped onto the physical bounds
(linear or logarithmic), so the same bracketing search serves every effect. Units are the
docs/formats.md §5: lb in (torque), lb in s (damping), V (saturation, offset, noise), s (delay).

Kinds:
- ``scalar``: one continuous parameter; a coarse grid brackets the minimum, bounded Brent
  refines it (works for the non-smooth ones: friction with stiction, saturation). A
  quantised parameter (the delay, on the simulator's 1 ms internal step, which keeps its
  integration grid regular and fast) is refined by an integer pattern search instead.
- ``discrete``: a list of values tried one by one (``unmodelled_modes`` counts).
- ``stochastic``: ``sensor_noise``; its simulation is the noise-free response, and its
  parameters are fitted to the residual energy it predicts (see ``noise.py``).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..plant.model import CHANNELS

EFFECTS = ("coulomb_friction", "hub_damping", "modal_damping", "actuator_saturation",
           "time_delay", "sensor_noise", "unmodelled_modes", "sensor_gain", "input_offset")


@dataclass(frozen=True)
class Param:
    """One bounded parameter: physical value = lo + u (hi - lo), or lo (hi/lo)^u if ``log``."""

    name: str
    lo: float
    hi: float
    log: bool = False
    unit: str = ""
    #: values are multiples of this (e.g. delays on the simulator's 1 ms step), 0 = continuous
    quantum: float = 0.0

    def value(self, u: float) -> float:
        u = float(np.clip(u, 0.0, 1.0))
        if self.log:
            v = float(self.lo * (self.hi / self.lo) ** u)
        else:
            v = float(self.lo + u * (self.hi - self.lo))
        if self.quantum:
            v = float(np.clip(round(v / self.quantum) * self.quantum, self.lo, self.hi))
        return v

    def unit_of(self, v: float) -> float:
        if self.log:
            return float(np.log(v / self.lo) / np.log(self.hi / self.lo))
        return float((v - self.lo) / (self.hi - self.lo))


@dataclass(frozen=True)
class Candidate:
    """One effect hypothesis; ``key`` is unique (``sensor_gain:ST1``), ``effect`` the docs/formats.md §5 name."""

    key: str
    effect: str
    kind: str                       # scalar | discrete | stochastic
    param: Param | None = None
    values: tuple = ()              # discrete values
    #: extra fixed parameters: sensor_gain's channel; coulomb_friction's fitted stiction_ratio
    fixed: dict = field(default_factory=dict)
    grid: int = 7

    def effects(self, v) -> dict:
        """docs/formats.md section 5 ``effects`` entry for parameter value v."""
        p = dict(self.fixed)
        ratio = p.pop("stiction_ratio", None)
        if self.kind == "discrete":
            p["count"] = int(v)
        elif self.param is not None:
            p[self.param.name] = float(v)
        if ratio is not None:           # breakaway torque as a multiple of the kinetic one
            p["stiction_lb_in"] = float(ratio) * float(v)
        return {self.effect: p}

    def parameters(self, v) -> dict:
        return self.effects(v)[self.effect]


#: the friction torque's upper bound in volts of amplifier input it takes to overcome it
#: (1.2 lb in on the experimental plant's 0.7625 lb in/V; the IST rig's motor is 3.7x stronger)
FRICTION_VOLTS = 1.2 / 0.7625

#: breakaway / kinetic friction ratio, searched once the kinetic torque is fitted
STICTION_RATIO = Param("stiction_ratio", 1.0, 2.0)


def catalogue(fit_exps, include=None) -> list:
    """Candidates for these fit experiments (bounds scaled to the logged commands).

    ``include``: optional iterable of effect names to restrict to.
    """
    va_max = 0.0
    for e in fit_exps:
        if "Va" in e.channels:
            va_max = max(va_max, float(np.max(np.abs(e.channels["Va"]))))
    va_max = va_max or 10.0
    n_modes = max(e.plant.n_modes for e in fit_exps)
    # friction up to FRICTION_VOLTS of amplifier input (1.2 lb in on the experimental plant)
    b1 = max(float(e.plant.motor.input_gain) for e in fit_exps)
    f_hi = max(1.2, FRICTION_VOLTS * b1)
    out = [
        Candidate("coulomb_friction", "coulomb_friction", "scalar",
                  Param("torque_lb_in", 0.0, f_hi, unit="lb in")),
        Candidate("hub_damping", "hub_damping", "scalar",
                  Param("c_lb_in_s", 0.02, 20.0, log=True, unit="lb in s")),
        Candidate("modal_damping", "modal_damping", "scalar",
                  Param("scale", 0.05, 200.0, log=True)),
        Candidate("actuator_saturation", "actuator_saturation", "scalar",
                  Param("volts", 0.03 * va_max, 1.02 * va_max, log=True, unit="V")),
        Candidate("time_delay", "time_delay", "scalar",
                  Param("seconds", 0.0, 0.08, unit="s", quantum=0.001), grid=9),
        Candidate("sensor_noise", "sensor_noise", "stochastic"),
        Candidate("unmodelled_modes", "unmodelled_modes", "discrete",
                  values=tuple(v for v in (3, 4, 5, 6, 8) if v >= n_modes)),
        Candidate("input_offset", "input_offset", "scalar",
                  Param("volts", -1.0, 1.0, unit="V")),
    ]
    chans = [c for c in CHANNELS if any(c in e.channels for e in fit_exps)]
    for c in chans:
        out.append(Candidate(f"sensor_gain:{c}", "sensor_gain", "scalar",
                             Param("scale", 0.4, 2.5, log=True), fixed={"channel": c}))
    if include is not None:
        inc = set(include)
        out = [c for c in out if c.effect in inc]
    return out
