"""The thesis's manoeuvres for its own kind of designs (Figs. 7.3-7.22 analogues): the study.

For each preset the minimum-gain-norm and minimum-sensitivity designs (configs/thesis/, the
reference iterator) are simulated on the linear model:

- the impulse at the beam tip (initial velocities that excite every mode), open loop and
  closed loop;
- the slewing manoeuvre from rest.

``run(configs)`` returns a ``ResponsesResult``; ``beamnlp.reports.responses.write`` renders it.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..design.problem import problem_from_config
from ..design.solvers import solve
from ..experiment import Experiment
from ..sim import simulate_experiment
from ..sim.config import DEFAULT_IMPULSE_LB_S, impulse_velocity

log = logging.getLogger(__name__)

PRESETS = ("example", "experimental")
DESIGNS = (("min gain norm", "gain_norm"), ("min sensitivity", "sensitivity"))
#: (manoeuvre, duration s) of the closed-loop runs; the open-loop impulse lasts IMPULSE_S
MANOEUVRES = (("impulse", 5.0), ("slew", 6.0))
IMPULSE_S = 5.0
SLEW_DEG = 45.0
RATE_HZ = 500.0
G2 = 10.0
#: the thesis's conclusion 6: the torque-controlled system needs about this many times less torque
THESIS_TORQUE_RATIO = 5.0


@dataclass(frozen=True)
class ManoeuvreMetrics:
    """Peak and RMS motor torque (lb in), final angle (deg) and peak |ST1| (V) of one run."""

    peak_torque_lb_in: float
    rms_torque_lb_in: float
    theta_end_deg: float
    max_abs_st1_v: float

    @classmethod
    def of(cls, r) -> "ManoeuvreMetrics":
        return cls(r.peak_torque, r.rms_torque, float(np.degrees(r.theta[-1])),
                   float(np.max(np.abs(r.channels["ST1"]))))

    def to_json(self) -> dict:
        return {"peak_torque_lb_in": self.peak_torque_lb_in, "rms_torque_lb_in": self.rms_torque_lb_in,
                "theta_end_deg": self.theta_end_deg, "max_abs_st1_v": self.max_abs_st1_v}


@dataclass
class DesignResponses:
    """One design of a preset and its closed-loop runs (``runs``: manoeuvre -> metrics, empty
    when the design failed; ``traces``: manoeuvre -> the SimResult, for the figures)."""

    label: str
    objective: str
    status: str
    message: str
    success: bool
    pi: float
    gains: dict
    runs: dict = field(default_factory=dict)
    traces: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        return {"status": self.status, "pi": self.pi, "gains": self.gains,
                **{m: v.to_json() for m, v in self.runs.items()}}


@dataclass
class PresetResponses:
    """The designs of one preset, and its open-loop impulse response (``open_impulse``)."""

    name: str
    designs: list
    open_impulse: object = None

    def simulated(self) -> list:
        return [d for d in self.designs if d.success]

    def to_json(self) -> dict:
        return {"designs": {d.label: d.to_json() for d in self.simulated()}}


@dataclass
class ResponsesResult:
    """Everything ``beamnlp responses`` reports."""

    configs: Path
    max_real: float
    impulse_tip_lb_s: float
    presets: dict
    back_emf_lb_in_s: dict
    slew_deg: float = SLEW_DEG
    thesis_torque_ratio: float = THESIS_TORQUE_RATIO

    @property
    def failed_designs(self) -> list:
        """'preset label: status (message)' of every design that did not end optimal/feasible."""
        return [f"{p.name} {d.label}: {d.status} ({d.message})"
                for p in self.presets.values() for d in p.designs if not d.success]

    def slew_peak_torque(self, preset: str, label: str | None = None) -> float:
        """Peak slew torque of a design (``label``) or the largest of the preset's designs."""
        ds = [d for d in self.presets[preset].simulated() if label is None or d.label == label]
        return max(d.runs["slew"].peak_torque_lb_in for d in ds)

    @property
    def slew_peak_torque_ratio(self) -> float | None:
        """Peak slew torque example / experimental (None when a preset has no simulated design)."""
        try:
            return self.slew_peak_torque("example") / self.slew_peak_torque("experimental")
        except (ValueError, ZeroDivisionError):
            return None

    @property
    def passed(self) -> bool:
        return not self.failed_designs

    def to_json(self) -> dict:
        d = {"impulse_tip_lb_s": self.impulse_tip_lb_s,
             "presets": {n: p.to_json() for n, p in self.presets.items()}}
        if self.slew_peak_torque_ratio is not None:
            d["slew_peak_torque_ratio_example_over_experimental"] = self.slew_peak_torque_ratio
        d["failed_designs"] = self.failed_designs
        return d


def simulate_manoeuvre(plant, plant_name, gains, manoeuvre, duration, rate=RATE_HZ):
    """The linear simulation of a manoeuvre (``gains`` None: open loop, Va = 0)."""
    t = np.arange(0.0, duration + 1e-9, 1.0 / rate)
    initial, ref = {}, 0.0
    if manoeuvre == "impulse":
        initial = {"qdot": [float(v) for v in impulse_velocity(plant, DEFAULT_IMPULSE_LB_S)]}
    else:
        ref = SLEW_DEG
    channels = {} if gains is not None else {"Va": np.zeros_like(t)}
    e = Experiment(name=manoeuvre, plant=plant, plant_spec=plant_name, gains=gains, g2=G2, t=t,
                   channels=channels, initial=initial, reference_deg=ref)
    return simulate_experiment(e)


def config_paths(configs: Path) -> list:
    """The design configs the study reads, in order (preset, objective)."""
    return [Path(configs) / f"{p}_{obj}.yaml" for p in PRESETS for _, obj in DESIGNS]


def _preset(configs: Path, name: str) -> tuple:
    designs, problems = [], []
    for label, obj in DESIGNS:
        pr = problem_from_config(Path(configs) / f"{name}_{obj}.yaml")
        res = solve(pr, "reference")
        log.info("   %s %s: %s, PI %.4g", name, label, res.status, res.pi)
        designs.append(DesignResponses(label, obj, res.status, res.message, bool(res.success), res.pi,
                                       res.gains))
        problems.append(pr)
    plant = problems[0].loop.plant
    out = PresetResponses(name, designs, simulate_manoeuvre(plant, name, None, "impulse", IMPULSE_S))
    for man, dur in MANOEUVRES:
        for d in out.simulated():
            r = simulate_manoeuvre(plant, name, d.gains, man, dur)
            d.traces[man] = r
            d.runs[man] = ManoeuvreMetrics.of(r)
    return out, problems


def run(configs=Path("configs/thesis"), *, executor=None, progress=True) -> ResponsesResult:
    """Design and simulate both presets from the configs in the folder ``configs``."""
    presets, bemf, max_real = {}, {}, None
    for name in PRESETS:
        presets[name], problems = _preset(Path(configs), name)
        bemf[name] = float(problems[0].loop.plant.motor.back_emf)
        max_real = problems[0].max_real if max_real is None else max_real
    return ResponsesResult(Path(configs), float(max_real), DEFAULT_IMPULSE_LB_S, presets, bemf)
