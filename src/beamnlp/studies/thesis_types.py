"""The typed records of the thesis study (``beamnlp.studies.thesis``); ``to_json`` gives results.json.

Leaf records that lower layers return as fixed-schema dicts (``recheck``, the sensitivity table,
the G_sys perturbation, a design's stage one) are kept as such.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field

OPTIMAL = ("optimal", "feasible")


def stage_one(res):
    """The reference's stage one of a design result (``design.problem.Stage``: its
    min-gain-norm point), or None."""
    return res.stage("one")


def _extra(res, key):
    return res.extra.get(key)


@dataclass
class DesignRecord:
    """One reference design: the solver's result, the independent recheck and, for a design
    that succeeded, its sensitivity matrix and the +1 % G_sys perturbation."""

    result: object                      # beamnlp.design.problem.DesignResult
    recheck: dict | None
    sensitivity: dict | None = None
    gsys_plus_1_percent: dict | None = None
    start: dict | None = None
    has_start: bool = False             # the Ch. 8 runs record their start (None = small gains)

    status = property(lambda self: self.result.status)
    reason = property(lambda self: self.result.message)
    pi = property(lambda self: self.result.pi)
    gain_norm = property(lambda self: self.result.gain_norm)
    gains = property(lambda self: self.result.gains)
    max_real = property(lambda self: self.result.max_real)
    iterations = property(lambda self: self.result.iterations)
    wall_time_s = property(lambda self: self.result.wall_time_s)
    eigenvalues = property(lambda self: self.result.eigenvalues)
    success = property(lambda self: bool(self.result.success))

    @property
    def designed(self) -> bool:
        return self.status in OPTIMAL

    @property
    def stage_one(self):
        """``design.problem.Stage`` of the reference's stage one, or None."""
        return stage_one(self.result)

    @property
    def start_spread(self):
        return _extra(self.result, "start_spread")

    @property
    def history(self) -> list:
        return [{k: v for k, v in h.items() if k != "reason"} for h in self.result.history]

    def to_json(self) -> dict:
        d = self.result.to_json()
        d.pop("extra", None)
        s1 = self.stage_one
        d.update(recheck=self.recheck, stage_one=s1.to_json() if s1 is not None else None,
                 start_spread=self.start_spread,
                 estimator_window_used=_extra(self.result, "estimator_window_used"), history=self.history)
        if self.sensitivity is not None:
            d["sensitivity"] = self.sensitivity
        if self.gsys_plus_1_percent is not None:
            d["gsys_plus_1_percent"] = self.gsys_plus_1_percent
        if self.has_start:
            d["start"] = self.start
        return d


@dataclass(frozen=True)
class IpoptRun:
    """IPOPT on one of the study's problems, with the study's own recheck."""

    status: str
    reason: str
    pi: float
    gain_norm: float
    max_real: float
    wall_time_s: float
    gains: dict
    recheck: dict | None

    def to_json(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class LocalPiCheck:
    """A local SLSQP minimum of the PI from the min-gain-norm point (a cross-check of stage two)."""

    pi: float
    max_real: float
    success: bool
    message: str
    gain_norm: float
    note: str

    def to_json(self) -> dict:
        return asdict(self)


@dataclass
class PresetStudy:
    """Both objectives on one preset at b, the stage-two figures, IPOPT beside them and the
    thesis's published numbers (``thesis``: THESIS[name] with its gain norms and PI reduction)."""

    name: str
    min_norm: DesignRecord
    min_sens: DesignRecord
    ipopt: dict
    thesis: dict
    pi_reduction_percent: float | None = None
    gain_norm_change_percent: float | None = None
    stage_one_equals_min_norm_run: bool | None = None
    local_pi_check: LocalPiCheck | None = None
    local_pi_check_error: str | None = None

    @property
    def both_designed(self) -> bool:
        return self.min_norm.designed and self.min_sens.designed

    def to_json(self) -> dict:
        d = {"min_norm": self.min_norm.to_json(), "min_sens": self.min_sens.to_json()}
        if self.pi_reduction_percent is not None:
            d["pi_reduction_percent"] = self.pi_reduction_percent
            d["gain_norm_change_percent"] = self.gain_norm_change_percent
            d["stage_one_equals_min_norm_run"] = self.stage_one_equals_min_norm_run
        if self.local_pi_check is not None:
            d["local_pi_check"] = self.local_pi_check.to_json()
        elif self.local_pi_check_error is not None:
            d["local_pi_check"] = {"error": self.local_pi_check_error}
        d["ipopt"] = {k: v.to_json() for k, v in self.ipopt.items()}
        d["thesis"] = self.thesis
        return d


@dataclass(frozen=True)
class SweepRow:
    """One b of the sweep: the min-gain-norm design and the recheck of its max Re."""

    b: float
    status: str
    reason: str
    gain_norm: float
    pi: float
    max_real: float
    iterations: int
    wall_time_s: float
    recheck_max_real: float | None
    feasible: bool
    #: where the answer started (``design.sweep``): "own start", "from value -2.25" (a
    #: neighbour's solution as start) or "solution of value -2.75" (a tighter b's solution)
    started_from: str = "own start"

    def to_json(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class PublishedEval:
    """A published gain set on our model."""

    gains: dict
    max_real: float
    meets_constraint: bool
    pi: float
    gain_norm: float
    eigenvalues: list

    def to_json(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class StartRow:
    """Both stages from one small start (differing in G_th only)."""

    G_th_start: float
    status: str
    reason: str
    status_min_norm: str | None
    pi_min_norm: float | None
    gain_norm_min_norm: float | None
    pi_min_sens: float
    gain_norm_min_sens: float
    meets_constraint: bool

    @property
    def designed(self) -> bool:
        return self.status in OPTIMAL

    def to_json(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class BridgeSet:
    """One published gain set with the fitted strain scale."""

    eigenvalues: list
    pi: float
    max_relative_error: float
    max_real: float

    def to_json(self) -> dict:
        return asdict(self)


@dataclass
class BridgeFit:
    """The strain-channel scale factors beta that fit a published eigenvalue table."""

    beta: list
    rms_relative_error: float
    sets: dict

    def to_json(self) -> dict:
        return {"beta": self.beta, "rms_relative_error": self.rms_relative_error,
                "sets": {k: v.to_json() for k, v in self.sets.items()}}


@dataclass
class BridgeFitStudy:
    """Both presets' fits, and the experimental table with the example's beta (with and
    without the damping of App. B)."""

    fits: dict
    damping_thesis_rms: float
    damping_none_rms: float

    def to_json(self) -> dict:
        return {**{k: v.to_json() for k, v in self.fits.items()},
                "experimental_with_example_beta": {"damping_thesis_rms": self.damping_thesis_rms,
                                                   "damping_none_rms": self.damping_none_rms}}


@dataclass(frozen=True)
class ScaledRun:
    """The b design on a plant with the fitted strain scale."""

    status: str
    reason: str
    gains: dict
    pi: float
    gain_norm: float
    max_real_recheck: float
    meets_constraint: bool
    stage_one: dict
    eigenvalues: list
    wall_time_s: float

    @property
    def designed(self) -> bool:
        return self.status in OPTIMAL

    def to_json(self) -> dict:
        return asdict(self)


@dataclass
class ScaledBridges:
    beta: list
    results: dict

    def to_json(self) -> dict:
        return {"beta": self.beta, "results": {k: v.to_json() for k, v in self.results.items()}}


@dataclass(frozen=True)
class PresetChecks:
    stage_two_lowers_pi: bool
    default_start_designs: bool
    small_starts_designed: int | None = None
    small_starts: int | None = None


@dataclass
class Checks:
    """The study's must-show checks (``goal`` reads them)."""

    every_feasible_claim_rechecked: bool
    feasible_claims: int
    presets: dict
    chapter8_clear_status: bool

    def to_json(self) -> dict:
        d = {"every_feasible_claim_rechecked": self.every_feasible_claim_rechecked,
             "feasible_claims": self.feasible_claims}
        for name, c in self.presets.items():
            d[f"{name}_stage_two_lowers_pi"] = c.stage_two_lowers_pi
            d[f"{name}_default_start_designs"] = c.default_start_designs
            if c.small_starts is not None:
                d[f"{name}_small_starts_designed"] = c.small_starts_designed
                d[f"{name}_small_starts"] = c.small_starts
        d["chapter8_clear_status"] = self.chapter8_clear_status
        return d


@dataclass
class ThesisResult:
    """Everything ``beamnlp thesis`` reports (``figures``: the file names the report wrote)."""

    b: float
    quick: bool
    presets: dict
    sweep: dict
    published: dict
    chapter8: dict
    checks: Checks
    bridge_fit: BridgeFitStudy
    start_sensitivity: dict | None = None
    scaled_bridges: ScaledBridges | None = None
    wall_time_s: float = 0.0
    figures: list = field(default_factory=list)
    format: str = "beamnlp-thesis/1"

    def goal(self) -> tuple:
        """(passed, figure) of the study's goal (``beamnlp.studies.thesis.goal``)."""
        from .thesis import goal

        return goal(self.to_json())

    @property
    def passed(self) -> bool:
        return self.goal()[0]

    def to_json(self) -> dict:
        d = {"format": self.format, "b": self.b, "quick": self.quick,
             "presets": {k: v.to_json() for k, v in self.presets.items()},
             "sweep": {k: [r.to_json() for r in rows] for k, rows in self.sweep.items()},
             "published": {k: v.to_json() for k, v in self.published.items()},
             "chapter8": {k: v.to_json() for k, v in self.chapter8.items()},
             "checks": self.checks.to_json()}
        if self.start_sensitivity is not None:
            d["start_sensitivity"] = {k: [r.to_json() for r in rows] for k, rows in self.start_sensitivity.items()}
        d["bridge_fit"] = self.bridge_fit.to_json()
        if self.scaled_bridges is not None:
            d["scaled_bridges"] = self.scaled_bridges.to_json()
        d["wall_time_s"] = self.wall_time_s
        d["figures"] = list(self.figures)
        return d
