"""The IST flexible-joint rig: a flexible bar on a geared, voltage-driven DC motor.

Data: three open-loop runs (square, PRBS, sawtooth amplifier inputs) published by the rig's
owners (``../shared/data/ist-flexible-joint/README.md``). This module

* reads a run (``read_run``), finds the gauge's clipped samples (``clip_mask``) and the
  start-up transient (``startup_trim``), and turns the run into a docs/formats.md section 3 experiment
  (``run_to_experiment``: ``controller: open_loop``, channels Va = u, Thm = pot volts,
  ST1 = gauge volts, clipped samples in ``mask``);
* maps the identifiable parameters of the linear model (``RigParams``) to a plant config of
  ``beamnlp.plant.config`` (``plant_config``) and back;
* simulates the linear plant open loop with the logged input held over each sample
  (``simulate_linear``: the exact discretisation ``beamnlp.sim.discrete.discretise`` of
  ``Plant.state_matrices``; the fit metrics are ``beamnlp.metrics``);
* calibrates the parameters by simulation-error minimisation (``calibrate``).

Units are the project's: lb, in, s, rad, V. Sign conventions: u > 0 turns the shaft towards
positive pot volts; the gauge volts relate to the tip deflection angle alpha (relative to the
shaft) by alpha = Ke * volts, Ke = -3.307 deg/V (README), so positive gauge volts mean the tip
lags behind a positively accelerated shaft.
"""
from __future__ import annotations

import math
import struct
import zlib
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np
import scipy.io
from scipy.optimize import least_squares

from ..errors import DataError, InputError
from ..experiment import Experiment
from ..metrics import fit_percent, nrmse  # noqa: F401  (rigs.ist.nrmse: used by the rig study)
from ..plant import beam
from ..plant.config import plant_from_config
from ..config import Ctx
from ..sim.discrete import discretise

#: bar length (README: 38.54 cm), in
LENGTH_IN = 38.54 / 2.54
#: pot: theta = Kp * volts (deg/V); gauge: alpha = Ke * volts (deg/V)   (README)
KP_DEG_PER_V = 34.18
KE_DEG_PER_V = -3.307
#: Thm volts per rad of shaft angle
POT_GAIN = (180.0 / math.pi) / KP_DEG_PER_V
#: the converter's range (V) and its step (20 V over 12 bits, as seen in the data)
RAIL_V = 10.0
LSB_V = 20.0 / 4096
#: sampling interval of the runs (s)
DT = 0.02
#: the runs shipped with the data, by experiment name
RUNS = {"prbs": "scope_data_PRBS.mat", "square": "scope_data_square.mat",
        "saw": "scope_data_saw.mat"}
#: mass per length fixed at a nominal value: only ratios of inertias, stiffness and gains are
#: identifiable from u -> (pot, gauge) data, so the absolute scale is a convention (lb s^2/in^2)
NOMINAL_MASS_PER_LENGTH = 6.9e-5
#: strain-gauge half thickness used to express the bridge gain (in); any value works, the
#: calibrated gauge scale absorbs it
HALF_THICKNESS_IN = 0.0156


# ----------------------------------------------------------------------------- data

@dataclass
class RawRun:
    """One .mat run: time (s), u (V, amplifier input), pot (V), gauge (V)."""

    name: str
    t: np.ndarray
    u: np.ndarray
    pot: np.ndarray
    gauge: np.ndarray
    source: Path


def read_run(path: str | Path, name: str | None = None) -> RawRun:
    """Read a ``ScopeData`` .mat file (README: time and signals.values = [u, theta_e, alpha_e])."""
    path = Path(path)
    if not path.is_file():
        raise DataError("data file not found", file=str(path))
    try:
        d = scipy.io.loadmat(path, squeeze_me=True, struct_as_record=False)
    except (OSError, ValueError, TypeError, KeyError, IndexError, EOFError, NotImplementedError,
            struct.error, zlib.error, scipy.io.matlab.MatReadError) as exc:  # what scipy raises for a bad or truncated file
        raise DataError(f"not a readable MATLAB file ({exc})", file=str(path))
    if "ScopeData" not in d:
        raise DataError("no 'ScopeData' struct", file=str(path), key="ScopeData")
    s = d["ScopeData"]
    try:
        t = np.asarray(s.time, dtype=float).ravel()
        v = np.asarray(s.signals.values, dtype=float)
    except AttributeError as exc:
        raise DataError(f"ScopeData lacks time or signals.values ({exc})", file=str(path))
    if v.ndim != 2 or v.shape[1] != 3 or v.shape[0] != t.size:
        raise DataError(f"signals.values must be N x 3 with N = len(time) = {t.size}, got {v.shape}",
                        file=str(path), key="ScopeData.signals.values")
    if not np.all(np.isfinite(v)) or not np.all(np.isfinite(t)):
        raise DataError("NaN or infinite samples", file=str(path))
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        raise DataError("time is not increasing", file=str(path), row=int(bad[0]) + 2)
    return RawRun(name=name or path.stem, t=t, u=v[:, 0].copy(), pot=v[:, 1].copy(),
                  gauge=v[:, 2].copy(), source=path)


def clip_mask(v: np.ndarray, *, rail: float = RAIL_V, tol: float = 2 * LSB_V, guard: int = 2,
              max_fraction: float = 0.5):
    """Usable samples of a channel that can clip at +-rail.

    A sample within ``tol`` of a rail is clipped; ``guard`` samples on either side of a clipped
    stretch are dropped too (the converter's and filter's recovery). When more than
    ``max_fraction`` of the channel is clipped, the channel sits at the rail and its in-range
    samples are brief dips carrying an offset outside the converter range: the whole channel
    is then unusable. Returns (mask, info) with mask True = usable.
    """
    v = np.asarray(v, dtype=float)
    clipped = np.abs(v) >= rail - tol
    bad = clipped.copy()
    for k in range(1, guard + 1):
        bad[k:] |= clipped[:-k]
        bad[:-k] |= clipped[k:]
    frac = float(clipped.mean()) if v.size else 0.0
    whole = frac > max_fraction
    if whole:
        bad[:] = True
    info = {"clipped_samples": int(clipped.sum()), "clipped_fraction": frac,
            "guard_samples": int(bad.sum() - clipped.sum()) if not whole else 0,
            "excluded_samples": int(bad.sum()), "whole_channel_excluded": bool(whole),
            "rail_v": rail, "tolerance_v": tol}
    return ~bad, info


def half_period_speeds(raw: RawRun, period_s: float = 2.0):
    """Shaft speed (pot V/s) in the middle of each half period of a square-wave run.

    Returns an array of (t_start, u, speed) rows. Used to see the start-up transient.
    """
    rows = []
    half = period_s / 2
    k = 0
    while (k + 1) * half <= raw.t[-1] + 1e-9:
        m = (raw.t > k * half + 0.3 * half) & (raw.t < k * half + 0.95 * half)
        if m.sum() >= 5:
            slope = np.polyfit(raw.t[m], raw.pot[m], 1)[0]
            rows.append((k * half, float(np.median(raw.u[m])), float(slope)))
        k += 1
    return np.array(rows)


def startup_trim(raw_square: RawRun, tol: float = 0.03):
    """First whole second after which the square run's shaft speed has settled.

    The speed in each half period (one sign of u at a time) must stay within ``tol``
    (relative) of that sign's median over the second half of the run from then on.
    Returns (trim_s, rows) with rows of (t_start, u, speed, relative deviation).
    """
    rows = half_period_speeds(raw_square)
    tmid = raw_square.t[-1] / 2
    dev = np.zeros(len(rows))
    for sgn in (-1.0, 1.0):
        sel = np.sign(rows[:, 1]) == sgn
        ref = np.median(rows[sel & (rows[:, 0] >= tmid), 2])
        dev[sel] = np.abs(rows[sel, 2] / ref - 1)
    trim = 0.0
    for i in range(len(rows)):
        if np.all(dev[i:] <= tol):
            trim = rows[i, 0]
            break
    else:
        trim = float(rows[-1, 0])
    return float(math.ceil(trim - 1e-9)), np.column_stack([rows, dev])


def run_to_experiment(raw: RawRun, plant_spec, plant, *, trim_s: float = 0.0, guard: int = 2,
                      name: str | None = None) -> tuple[Experiment, dict]:
    """docs/formats.md section 3 experiment of one run, starting ``trim_s`` into the record (t re-zeroed).

    Channels: Va = u (V), Thm = pot (V), ST1 = gauge (V); the gauge's clipped samples are
    False in ``mask["ST1"]``. The initial state is the pot angle at the first kept sample and
    the shaft speed from a line through the first 5 kept pot samples (modes at rest).
    Returns (experiment, loader info).
    """
    keep = raw.t >= trim_s - 1e-9
    if keep.sum() < 10:
        raise InputError(f"trim {trim_s} s leaves fewer than 10 samples", file=str(raw.source))
    t = raw.t[keep] - raw.t[keep][0]
    u, pot, gauge = raw.u[keep], raw.pot[keep], raw.gauge[keep]
    gmask, info = clip_mask(gauge, guard=guard)
    pmask, pinfo = clip_mask(pot, rail=5.0, guard=0)   # the pot's +-5 V range (README: no wrap)
    theta0 = pot[0] / POT_GAIN
    slope = np.polyfit(t[:5], pot[:5], 1)[0] / POT_GAIN
    mask = {}
    if not gmask.all():
        mask["ST1"] = gmask
    if not pmask.all():
        mask["Thm"] = pmask
    notes = (f"IST flexible-joint rig, {raw.source.name}, samples from t = {trim_s:g} s "
             f"(start-up trim; t re-zeroed). Va = u, Thm = pot volts (theta = {KP_DEG_PER_V} deg/V), "
             f"ST1 = gauge volts (alpha = {KE_DEG_PER_V} deg/V). ST1: {info['clipped_samples']} "
             f"samples at the +-10 V rail, {info['excluded_samples']} excluded"
             + (" (whole channel: it sits at the rail)" if info["whole_channel_excluded"] else "") + ".")
    exp = Experiment(name=name or raw.name, plant=plant, plant_spec=plant_spec, gains=None, g2=10.0,
                     t=t, channels={"Va": u.copy(), "Thm": pot.copy(), "ST1": gauge.copy()},
                     initial={"q": [float(theta0)], "qdot": [float(slope)]}, reference_deg=0.0,
                     mask=mask, source=raw.source, notes=notes)
    info = dict(info, trim_s=trim_s, samples=int(t.size), samples_raw=int(raw.t.size),
                pot_clipped_samples=pinfo["clipped_samples"])
    return exp, info


# ----------------------------------------------------------------------------- model

@dataclass(frozen=True)
class RigParams:
    """Identifiable parameters of the linear rig model.

    velocity_gain: steady shaft speed per amplifier volt, b / c_emf (rad/s/V).
    time_constant: rigid-body mechanical time constant, J_total / c_emf (s).
    omega_clamped: first clamped-free frequency of the bar, (beta_1 L)^2 sqrt(EI / (m L^4)) (rad/s).
    zeta: damping ratios of the bar modes (first ones; the rest follow the plant's rule).
    gauge_scale: gauge volts relative to the README calibration (1 = Ke exactly, for the
        first mode's static shape).
    hub_ratio: gearbox + motor inertia reflected to the shaft over the bar's m L^3 / 3.
    """

    velocity_gain: float = 1.3
    time_constant: float = 0.05
    omega_clamped: float = 22.0
    zeta: tuple = (0.05, 0.05)
    gauge_scale: float = 1.0
    hub_ratio: float = 10.0


def ke_bridge_gain(length: float = LENGTH_IN, half_thickness: float = HALF_THICKNESS_IN) -> float:
    """Bridge gain (V per microstrain) that gives alpha = Ke * volts for the first mode's shape.

    In the plant's coordinates (the thesis's sign: coupling m alpha_i with alpha_i = -int x psi_i)
    the deflection is w(x) = -sum psi_i(x) q_i, so alpha (rad) = w(L) / L = -psi_1(L) q_1 / L,
    while the gauge reads volts = bg 1e6 c psi_1''(0) q_1.
    """
    bl = beam.clamped_free_roots(1)[0]
    tip = beam.mode_shape(np.array([length]), bl, length)[0]
    curv0 = beam.mode_shape(np.array([0.0]), bl, length, derivative=2)[0]
    ke_rad = math.radians(KE_DEG_PER_V)
    return float(-tip / (ke_rad * 1e6 * half_thickness * curv0 * length))


def tip_deflection_deg(plant, q: np.ndarray) -> np.ndarray:
    """Model tip deflection angle alpha = w(L) / L (deg) of modal amplitudes q (..., N)."""
    L = plant.beam.length
    psi_l = np.array([beam.mode_shape(np.array([L]), bl, L)[0] for bl in plant.beta_l])
    return np.degrees(-(np.asarray(q) @ psi_l) / L)


def plant_config(p: RigParams, *, modes: int = 2, mass_per_length: float = NOMINAL_MASS_PER_LENGTH,
                 length: float = LENGTH_IN) -> dict:
    """The plant mapping (``beamnlp.plant.config``) of these parameters."""
    m, L = mass_per_length, length
    j_bar = m * L ** 3 / 3
    j_tot = (1 + p.hub_ratio) * j_bar
    c_emf = j_tot / p.time_constant
    bl1 = beam.clamped_free_roots(1)[0]
    EI = (p.omega_clamped / bl1 ** 2) ** 2 * m * L ** 4
    bg = p.gauge_scale * ke_bridge_gain(L)
    return {
        "name": "ist-flexible-joint",
        "preset": "example",
        "damping": "none",
        "hub_damping": 0.0,
        "modal_zeta": [float(z) for z in p.zeta],
        "modes": {"integrals": "exact", "count": int(modes)},
        "beam": {"length_in": float(L), "EI_lb_in2": float(EI), "mass_per_length": float(m),
                 "hub_inertia": float(p.hub_ratio * j_bar)},
        "motor": {"drive": "voltage", "input_gain": float(p.velocity_gain * c_emf),
                  "back_emf": float(c_emf)},
        "instruments": {"pot_gain": float(POT_GAIN), "half_thickness_in": HALF_THICKNESS_IN,
                        "bridge_gain": [float(bg)] * 3,
                        "gauge_positions": [0.0, 0.2164, 0.4964]},
    }


def build(p: RigParams, modes: int = 2):
    """The Plant of these parameters."""
    return plant_from_config(plant_config(p, modes=modes), Ctx("<ist rig parameters>", "plant"))


def params_from_plant(plant) -> RigParams:
    """Inverse of ``plant_config`` (for a plant built by it)."""
    bp, mp = plant.beam, plant.motor
    j_bar = bp.mass_per_length * bp.length ** 3 / 3
    c_emf = mp.back_emf
    bl1 = beam.clamped_free_roots(1)[0]
    omega = bl1 ** 2 * math.sqrt(bp.EI / (bp.mass_per_length * bp.length ** 4))
    kmod = np.diag(plant.K)[1:]
    mmod = np.diag(plant.M)[1:]
    zeta = tuple(float(c / (2 * math.sqrt(k * mm))) for c, k, mm in
                 zip(np.diag(plant.C)[1:], kmod, mmod))
    return RigParams(velocity_gain=mp.input_gain / c_emf, time_constant=plant.M[0, 0] / c_emf,
                     omega_clamped=omega, zeta=zeta,
                     gauge_scale=plant.instruments.bridge_gain[0] / ke_bridge_gain(bp.length),
                     hub_ratio=bp.hub_inertia / j_bar)


def simulate_linear(plant, t: np.ndarray, u: np.ndarray, q0=None, qdot0=None, *,
                    hold: str = "foh") -> dict:
    """Open-loop response of the linear plant to the sampled input u (exact discretisation).

    hold: ``foh`` (u linear between samples, as ``beamnlp.sim.simulate_experiment`` drives an
    open-loop experiment) or ``zoh`` (u held over each sample, as the rig's D/A converter
    does). Needs uniform sampling. Returns {"Thm", "ST1", "ST2", "ST3"} in volts.
    """
    if hold not in ("foh", "zoh"):
        raise ValueError(f"hold must be 'foh' or 'zoh', not {hold!r}")
    A, b, Cy = plant.state_matrices
    n = plant.n
    dt = float(np.median(np.diff(t)))
    if np.max(np.abs(np.diff(t) - dt)) > 1e-6 * max(dt, 1.0):
        raise InputError("simulate_linear needs uniformly sampled data")
    ns = A.shape[0]
    # exact discretisation of [x, u, du] with u' = du / dt over the step (du = 0 for a ZOH)
    Ad, g0, g1 = discretise(A, b, dt, foh=True)
    u = np.asarray(u, dtype=float)
    du = np.zeros_like(u)
    if hold == "foh":
        du[:-1] = np.diff(u)
    x = np.zeros(ns)
    if q0 is not None:
        x[:len(q0)] = q0
    if qdot0 is not None:
        x[n:n + len(qdot0)] = qdot0
    # x_k+1 = (Ad x_k + g0 u_k) + g1 du_k, the products g0 u_k and g1 du_k formed for all k at
    # once (the same multiplications) and the sums taken in the same order, in place
    X = np.empty((len(t), ns))
    GU = u[:, None] * g0[None, :]
    GD = du[:, None] * g1[None, :]
    X[0] = x
    tmp = np.empty(ns)
    for k in range(len(t) - 1):
        np.matmul(Ad, X[k], out=tmp)
        tmp += GU[k]
        np.add(tmp, GD[k], out=X[k + 1])
    Y = X @ Cy.T
    return {c: Y[:, i] for i, c in enumerate(("Thm", "ST1", "ST2", "ST3"))}


def simulate(plant, exp: Experiment, hold: str = "foh") -> dict:
    """``simulate_linear`` of an open-loop experiment (its Va and initial state)."""
    q0, qd0 = exp.initial_state()
    return simulate_linear(plant, exp.t, exp.channels["Va"], q0, qd0, hold=hold)


# ----------------------------------------------------------------------------- metrics
# nrmse and fit_percent: beamnlp.metrics (imported above; one implementation for every layer)

def tip_angle_deg(thm, st1):
    """Tip angle y = theta + alpha (deg) from pot and gauge volts (README constants)."""
    return KP_DEG_PER_V * np.asarray(thm) + KE_DEG_PER_V * np.asarray(st1)


def authors_rmse_deg(exp: Experiment, sim: dict) -> dict:
    """The rig authors' metric: RMSE (deg) of y = theta + alpha, simulated against measured.

    Their script starts the model at rest 10 s into the record and compares
    y - y(0) with the simulation; our simulation starts from the measured angle and speed,
    so the measured y is compared directly. On samples where the gauge is excluded the
    authors used the clipped volts; we report the RMSE over the usable samples
    (``rmse_deg``) and, beside it, that of the shaft angle alone over all samples
    (``theta_rmse_deg``).
    """
    y = tip_angle_deg(exp.channels["Thm"], exp.channels["ST1"])
    yhat = tip_angle_deg(sim["Thm"], sim["ST1"])
    m = exp.channel_mask("ST1") & exp.channel_mask("Thm")
    th = KP_DEG_PER_V * (exp.channels["Thm"] - sim["Thm"])
    out = {"theta_rmse_deg": float(np.sqrt(np.mean(th ** 2))), "usable_samples": int(m.sum())}
    out["rmse_deg"] = float(np.sqrt(np.mean((y - yhat)[m] ** 2))) if m.any() else None
    return out


def channel_fits(exp: Experiment, sim: dict) -> dict:
    """fit% per recorded channel over its usable samples (None when none are usable)."""
    out = {}
    for c in exp.outputs:
        m = exp.channel_mask(c)
        out[c] = float(fit_percent(exp.channels[c], sim[c], m)) if m.sum() >= 2 else None
    return out


# ----------------------------------------------------------------------------- calibration

#: the fitted parameters, their transforms and bounds (in the transformed space)
FIT_NAMES = ("velocity_gain", "time_constant", "omega_clamped", "zeta_1", "zeta_2",
             "gauge_scale", "hub_ratio")
_LOG = {"velocity_gain", "time_constant", "omega_clamped", "zeta_1", "zeta_2", "hub_ratio"}
BOUNDS = {"velocity_gain": (0.05, 50.0), "time_constant": (1e-3, 5.0),
          "omega_clamped": (3.0, 150.0), "zeta_1": (1e-4, 0.9), "zeta_2": (1e-4, 0.9),
          "gauge_scale": (-10.0, 10.0), "hub_ratio": (0.01, 1e4)}


@dataclass
class CalibrationResult:
    """Outcome of ``calibrate``: parameters, 1-sigma uncertainties, the solver's status."""

    params: RigParams
    values: dict
    std: dict
    correlation: list
    free: tuple
    success: bool
    status: str
    message: str
    cost: float
    nfev: int
    modes: int
    fit_percent: dict = field(default_factory=dict)
    hold: str = "foh"

    def to_json(self) -> dict:
        return {"success": self.success, "hold": self.hold, "status": self.status, "message": self.message,
                "cost": self.cost, "nfev": self.nfev, "modes": self.modes,
                "free": list(self.free), "values": self.values, "std": self.std,
                "correlation": self.correlation, "fit_percent": self.fit_percent,
                "params": {k: (list(v) if isinstance(v, tuple) else v)
                           for k, v in asdict(self.params).items()}}


def _to_params(x: dict) -> RigParams:
    return RigParams(velocity_gain=x["velocity_gain"], time_constant=x["time_constant"],
                     omega_clamped=x["omega_clamped"], zeta=(x["zeta_1"], x["zeta_2"]),
                     gauge_scale=x["gauge_scale"], hub_ratio=x["hub_ratio"])


def _from_params(p: RigParams) -> dict:
    z = list(p.zeta) + [p.zeta[-1]] * (2 - len(p.zeta))
    return {"velocity_gain": p.velocity_gain, "time_constant": p.time_constant,
            "omega_clamped": p.omega_clamped, "zeta_1": z[0], "zeta_2": z[1],
            "gauge_scale": p.gauge_scale, "hub_ratio": p.hub_ratio}


def residuals(plant, exps, hold: str = "foh") -> np.ndarray:
    """Stacked simulation errors, each channel scaled by 1/||y_c - mean|| over usable samples.

    The sum of squares is then the sum over runs and channels of NRMSE_c^2.
    """
    out = []
    for exp in exps:
        sim = simulate(plant, exp, hold)
        for c in exp.outputs:
            m = exp.channel_mask(c)
            if m.sum() < 2:
                continue
            y = exp.channels[c][m]
            den = np.linalg.norm(y - y.mean())
            out.append((y - sim[c][m]) / den)
    return np.concatenate(out)


def calibrate(exps, start: RigParams | None = None, *, free=FIT_NAMES, modes: int = 2,
              max_nfev: int = 400, hold: str = "foh") -> CalibrationResult:
    """Fit ``free`` parameters by simulation-error minimisation on ``exps`` (bounded, TRF).

    Log-transformed where positive; 1-sigma uncertainties from the Jacobian at the optimum,
    sigma^2 (J^T J)^-1 with sigma^2 = SSR / (n - p). Simulation residuals are correlated in
    time, so these are lower bounds of the real uncertainty.
    """
    start = start or RigParams()
    x0d = _from_params(start)
    free = tuple(free)
    for k in free:
        if k not in FIT_NAMES:
            raise InputError(f"unknown calibration parameter {k!r} (known: {', '.join(FIT_NAMES)})")

    def tr(k, v):
        return math.log(v) if k in _LOG else v

    def itr(k, v):
        return math.exp(v) if k in _LOG else v

    def unpack(z):
        d = dict(x0d)
        for k, v in zip(free, z):
            d[k] = itr(k, v)
        return d

    def fun(z):
        return residuals(build(_to_params(unpack(z)), modes), exps, hold)

    lo = np.array([tr(k, BOUNDS[k][0]) for k in free])
    hi = np.array([tr(k, BOUNDS[k][1]) for k in free])
    z0 = np.clip(np.array([tr(k, x0d[k]) for k in free]), lo + 1e-9, hi - 1e-9)
    sol = least_squares(fun, z0, bounds=(lo, hi), x_scale=1.0, max_nfev=max_nfev,
                        xtol=1e-10, ftol=1e-10, gtol=1e-10)
    d = unpack(sol.x)
    J = sol.jac
    npts, npar = J.shape
    s2 = 2 * sol.cost / max(npts - npar, 1)
    try:
        cov = s2 * np.linalg.inv(J.T @ J)
        sd = np.sqrt(np.clip(np.diag(cov), 0, None))
        corr = cov / np.outer(sd, sd)
    except np.linalg.LinAlgError:
        cov, sd, corr = None, np.full(npar, np.inf), np.full((npar, npar), np.nan)
    std = {}
    for i, k in enumerate(free):
        # transformed-space sigma -> value-space sigma (delta method)
        std[k] = float(sd[i] * d[k]) if k in _LOG else float(sd[i])
    at_bound = [k for i, k in enumerate(free) if min(sol.x[i] - lo[i], hi[i] - sol.x[i]) < 1e-6]
    ok = bool(sol.success) and not at_bound
    status = "converged" if ok else ("at_bound: " + ", ".join(at_bound) if sol.success else "failed")
    return CalibrationResult(params=_to_params(d), values={k: float(v) for k, v in d.items()},
                             std=std, correlation=np.round(corr, 4).tolist(), free=free,
                             success=ok, status=status, message=str(sol.message),
                             cost=float(sol.cost), nfev=int(sol.nfev), modes=modes, hold=hold)


def load_runs(data_dir: str | Path) -> dict:
    """The three runs of the data folder, by experiment name."""
    data_dir = Path(data_dir)
    if not data_dir.is_dir():
        raise InputError("data folder not found", file=str(data_dir))
    return {name: read_run(data_dir / fname, name) for name, fname in RUNS.items()}


def param_table(p: RigParams) -> dict:
    """Parameters as a plain mapping (for JSON)."""
    return {f.name: (list(getattr(p, f.name)) if isinstance(getattr(p, f.name), tuple)
                     else getattr(p, f.name)) for f in fields(p)}


# ----------------------------------------------------------------------------- input effects

#: input-side models fitted jointly with the linear parameters (amplifier-input volts)
INPUT_MODELS = ("linear", "input_offset", "deadband", "deadband_asymmetric", "run_offset",
                "deadband_run_offset")
#: models whose input offset is a per-run nuisance parameter (re-estimated on a held-out run)
PER_RUN = ("run_offset", "deadband_run_offset")


def input_map(u: np.ndarray, u_plus: float = 0.0, u_minus: float = 0.0) -> np.ndarray:
    """Static input nonlinearity with per-sign thresholds (V, amplifier input).

    The shaft is driven by u - u_plus above u_plus, by u + u_minus below -u_minus, and not
    at all in between: a deadband [-u_minus, u_plus] (Coulomb friction seen at the input,
    exact in steady state for this back-EMF-dominated motor). u_plus = -u_minus = -o is a
    pure input offset o; u_plus = u_minus = d a symmetric deadband of half-width d.
    """
    u = np.asarray(u, dtype=float)
    if u_plus + u_minus < 0:
        raise ValueError("thresholds overlap: need u_plus + u_minus >= 0")
    return np.where(u > u_plus, u - u_plus, np.where(u < -u_minus, u + u_minus, 0.0))


def simulate_with_input(plant, exp: Experiment, u_plus=0.0, u_minus=0.0, hold="foh") -> dict:
    q0, qd0 = exp.initial_state()
    return simulate_linear(plant, exp.t, input_map(exp.channels["Va"], u_plus, u_minus), q0, qd0,
                           hold=hold)


@dataclass
class InputFit:
    """A linear model refitted together with an input-side model."""

    model: str
    params: RigParams
    u_plus: float
    u_minus: float
    std: dict
    success: bool
    status: str
    cost: float
    #: per-run input offsets (V) of the PER_RUN models, in the order of the fitted runs
    run_offsets: list = field(default_factory=list)

    def for_offset(self, o: float) -> tuple:
        """(u_plus, u_minus) of this model's deadband with input offset o (u + o drives)."""
        half = (self.u_plus + self.u_minus) / 2
        return half - o, half + o

    def thresholds(self) -> dict:
        """Per-sign thresholds (V): motion for u > +u_plus and for u < -u_minus."""
        return {"positive_v": self.u_plus, "negative_v": -self.u_minus,
                "deadband_width_v": self.u_plus + self.u_minus,
                "offset_equivalent_v": (self.u_minus - self.u_plus) / 2}


def fit_input_model(exps, model: str, start: RigParams, *, modes: int = 2, hold: str = "foh",
                    max_nfev: int = 300) -> InputFit:
    """Refit the linear parameters together with an input model on ``exps`` (simulation error).

    Unknowns: FIT_NAMES plus, per model, the offset o (``input_offset``), the half-width d
    (``deadband``) or both thresholds (``deadband_asymmetric``); bounded, TRF.
    """
    if model not in INPUT_MODELS:
        raise InputError(f"unknown input model {model!r} (known: {', '.join(INPUT_MODELS)})")
    x0d = _from_params(start)
    lin_lo = np.array([math.log(BOUNDS[k][0]) if k in _LOG else BOUNDS[k][0] for k in FIT_NAMES])
    lin_hi = np.array([math.log(BOUNDS[k][1]) if k in _LOG else BOUNDS[k][1] for k in FIT_NAMES])
    lin0 = np.array([math.log(x0d[k]) if k in _LOG else x0d[k] for k in FIT_NAMES])
    runoff = [(f"offset_{i}", 0.0, -0.5, 0.5) for i in range(len(exps))]
    extra = {"linear": [], "input_offset": [("offset", 0.0, -0.5, 0.5)],
             "deadband": [("d", 0.05, 0.0, 0.9)],
             "deadband_asymmetric": [("u_plus", 0.05, -0.5, 0.9), ("u_minus", 0.05, -0.5, 0.9)],
             "run_offset": runoff,
             "deadband_run_offset": [("d", 0.05, 0.0, 0.9)] + runoff}[model]
    z0 = np.concatenate([np.clip(lin0, lin_lo + 1e-9, lin_hi - 1e-9), [e[1] for e in extra]])
    lo = np.concatenate([lin_lo, [e[2] for e in extra]])
    hi = np.concatenate([lin_hi, [e[3] for e in extra]])

    def split(z):
        d = {k: (math.exp(v) if k in _LOG else v) for k, v in zip(FIT_NAMES, z[:len(FIT_NAMES)])}
        ex = z[len(FIT_NAMES):]
        if model in PER_RUN:
            half = ex[0] if model == "deadband_run_offset" else 0.0
            offs = ex[1:] if model == "deadband_run_offset" else ex
            return d, [half - o for o in offs], [half + o for o in offs]
        if model == "input_offset":
            up, um = -ex[0], ex[0]
        elif model == "deadband":
            up = um = ex[0]
        elif model == "deadband_asymmetric":
            up, um = ex[0], max(ex[1], -ex[0])
        else:
            up = um = 0.0
        return d, up, um

    def fun(z):
        d, up, um = split(z)
        plant = build(_to_params(d), modes)
        out = []
        for i, exp in enumerate(exps):
            upi, umi = (up[i], um[i]) if model in PER_RUN else (up, um)
            sim = simulate_with_input(plant, exp, upi, umi, hold)
            for c in exp.outputs:
                m = exp.channel_mask(c)
                if m.sum() < 2:
                    continue
                y = exp.channels[c][m]
                out.append((y - sim[c][m]) / np.linalg.norm(y - y.mean()))
        return np.concatenate(out)

    sol = least_squares(fun, z0, bounds=(lo, hi), max_nfev=max_nfev, xtol=1e-10, ftol=1e-10)
    d, up, um = split(sol.x)
    J = sol.jac
    s2 = 2 * sol.cost / max(J.shape[0] - J.shape[1], 1)
    try:
        sd = np.sqrt(np.clip(np.diag(s2 * np.linalg.inv(J.T @ J)), 0, None))
    except np.linalg.LinAlgError:
        sd = np.full(J.shape[1], np.inf)
    names = list(FIT_NAMES) + [e[0] for e in extra]
    std = {}
    for i, k in enumerate(names):
        std[k] = float(sd[i] * d[k]) if k in _LOG else float(sd[i])
    at_bound = [k for i, k in enumerate(names) if min(sol.x[i] - lo[i], hi[i] - sol.x[i]) < 1e-6]
    ok = bool(sol.success) and not at_bound
    status = "converged" if ok else ("at_bound: " + ", ".join(at_bound) if sol.success else "failed")
    offsets = []
    if model in PER_RUN:
        offsets = [float((b - a) / 2) for a, b in zip(up, um)]
        half = float((up[0] + um[0]) / 2)
        up = um = half
    return InputFit(model=model, params=_to_params(d), u_plus=float(up), u_minus=float(um), std=std,
                    success=ok, status=status, cost=float(sol.cost), run_offsets=offsets)


def fit_run_offset(plant, exp: Experiment, fit: InputFit, hold: str = "foh") -> float:
    """The one nuisance parameter of a PER_RUN model on a new run: its input offset (V).

    Everything else stays as fitted; bounded scalar minimisation of the simulation error.
    """
    from scipy.optimize import minimize_scalar

    def cost(o):
        up, um = fit.for_offset(o)
        sim = simulate_with_input(plant, exp, up, um, hold)
        tot = 0.0
        for c in exp.outputs:
            m = exp.channel_mask(c)
            if m.sum() >= 2:
                y = exp.channels[c][m]
                tot += float(np.sum((y - sim[c][m]) ** 2) / np.sum((y - y.mean()) ** 2))
        return tot

    return float(minimize_scalar(cost, bounds=(-0.5, 0.5), method="bounded",
                                 options={"xatol": 1e-6}).x)


def authors_protocol_rmse(plant, raw: RawRun, u_plus: float = 0.0, u_minus: float = 0.0,
                          start: int = 500) -> float:
    """RMSE (deg) of y = theta + alpha by the rig authors' own protocol (cross_validation.m).

    Samples from index ``start`` (t = 10 s); the model starts at rest and y is compared with
    simulated y + y(0); the square run's input has its mean removed; in the sawtooth run the
    gauge's dip to the negative rail (their rows 445:469 after the cut) is set to 9.9951 V and
    the clipped volts are otherwise kept, as they did. The input map (deadband / offset) is
    applied after their mean removal.
    """
    u = raw.u[start:].copy()
    gauge = raw.gauge[start:].copy()
    if raw.name == "square":
        u = u - u.mean()
    if raw.name == "saw":
        gauge[444:469] = 9.9951
    y = tip_angle_deg(raw.pot[start:], gauge)
    t = raw.t[start:] - raw.t[start]
    sim = simulate_linear(plant, t, input_map(u, u_plus, u_minus))
    yhat = tip_angle_deg(sim["Thm"], sim["ST1"])
    return float(np.sqrt(np.mean((y - (yhat + y[0])) ** 2)))
