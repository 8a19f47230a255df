"""Recording-noise floor and the stochastic ``sensor_noise`` effect.

Recording noise: every logged channel carries white noise from the data acquisition that is
not fed back. Its level is estimated from the residual's energy spectrum above the modelled
dynamics (above 1.5x the highest nominal mode and above half the Nyquist frequency, the
55-65 Hz mains band left out), by the median bin (robust to stray peaks): for white noise
of variance s^2 every one-sided bin has mean 2 s^2, median 2 s^2 ln 2. The channels share
one acquisition, so the quietest channel sets the floor sigma_rec (V rms) for all of them;
``sensor_noise`` adds noise to the strain channels only, which is what sets it apart.

sensor_noise {volts_rms, hum_60hz_volts}: its simulation is the noise-free response, and
the energy E_c it adds to channel c is predicted by Monte Carlo with the simulator at two
reference settings (white only, hum only). In a linear loop E scales with the square of
each setting, so E_c = s_w A_c + s_h B_c with s = (setting / reference)^2. The two
settings are fitted by non-negative least squares to the residual energy above the floor,
split into the mains band (58-62 Hz) and the rest of each channel, so hum and broadband
noise are told apart.
"""
from __future__ import annotations

import numpy as np
from scipy.optimize import nnls

from ..sim.engine import SimulationFailed
from .residuals import spectrum

HUM_BAND = (58.0, 62.0)
MAINS_EXCLUDE = (55.0, 65.0)
REF_WHITE = 0.01
REF_HUM = 0.01
MC_RUNS = 1
TRIM = 0.95
#: relative allowance on the estimated floor energy (about 3 standard errors of the
#: high-band estimate from ~300 independent bins): only energy above it counts as a gap
FLOOR_MARGIN = 0.15


def _features(exp, r_by_channel: dict, top_mode_hz: float) -> np.ndarray:
    """[hum-band energy, high-band white level x bins, total energy] per output channel (V^2).

    Only the first two are fitted: a deterministic residual lives mostly below the high band
    and away from the mains line, so it cannot pass for sensor noise.
    """
    out = []
    for c in exp.outputs:
        r = r_by_channel[c]
        f, e = spectrum(exp.t, r)
        _, ew = spectrum(exp.t, r, window=True)
        hb = (f >= HUM_BAND[0]) & (f <= HUM_BAND[1])
        sel = _high_band(f, top_mode_hz)
        out += [float(np.sum(ew[hb])), 2.0 * white_level(ew[sel]) * np.count_nonzero(sel),
                float(np.sum(e))]
    return np.array(out)


def _high_band(f, top_mode_hz):
    nyq = f[-1]
    lo = max(1.5 * top_mode_hz, 0.3 * nyq)
    sel = (f >= lo) & (f < nyq) & ~((f >= MAINS_EXCLUDE[0]) & (f <= MAINS_EXCLUDE[1]))
    if np.count_nonzero(sel) < 8:
        sel = (f >= 0.5 * nyq) & (f < nyq)
    return sel


def white_level(e: np.ndarray) -> float:
    """Variance (V^2) of white noise from one-sided spectrum bins ``e`` (mean 2 s^2 each).

    Trimmed mean: the top 5 % of bins (stray peaks) are dropped and the exponential
    distribution's trimmed mean (0.8423 of the mean) is corrected for.
    """
    if e.size == 0:
        return 0.0
    q = np.quantile(e, TRIM)
    kept = e[e <= q]
    corr = 1.0 - (-np.log(1 - TRIM)) * (1 - TRIM) / TRIM
    return float(np.mean(kept)) / (2.0 * corr)


def floor_sigma(exp, r_by_channel: dict, top_mode_hz: float) -> float:
    """Recording-noise rms (V): the pot channel's high-frequency residual level (the
    quietest channel's when Thm is not recorded)."""
    levels = {}
    for c in exp.outputs:
        f, e = spectrum(exp.t, r_by_channel[c], window=True)
        sel = _high_band(f, top_mode_hz)
        if np.count_nonzero(sel) < 2:
            continue
        levels[c] = np.sqrt(white_level(e[sel]))
    if not levels:
        return 0.0
    return float(levels["Thm"] if "Thm" in levels else min(levels.values()))


def floor_features(exp, sigma: float, top_mode_hz: float) -> np.ndarray:
    """Expected features (see ``_features``) of white recording noise of rms ``sigma``."""
    t = np.asarray(exp.t)
    dt = float(np.median(np.diff(t)))
    n = len(t)
    f = np.fft.rfftfreq(n, dt)
    hb = np.count_nonzero((f >= HUM_BAND[0]) & (f <= HUM_BAND[1]))
    hi = np.count_nonzero(_high_band(f, top_mode_hz))
    out = []
    for c in exp.outputs:
        m = int(np.count_nonzero(exp.channel_mask(c)))
        per_bin = 2.0 * sigma ** 2 * m / n
        out += [per_bin * hb, per_bin * hi, m * sigma ** 2]
    return np.array(out)


class NoiseModel:
    """Monte Carlo response of one experiment to reference sensor-noise settings (module doc).

    ``top_mode_hz``: highest nominal modal frequency, which sets the high band.
    """

    def __init__(self, exp, simulate, clean: dict, top_mode_hz: float, seed: int = 0):
        self.exp = exp
        self.top = top_mode_hz
        nf = 3 * len(exp.outputs)
        feats = []
        for k, eff in enumerate(({"volts_rms": REF_WHITE, "hum_60hz_volts": 0.0},
                                 {"volts_rms": 0.0, "hum_60hz_volts": REF_HUM})):
            acc = np.zeros(nf)
            ok = True
            for run in range(MC_RUNS):
                try:
                    res = simulate(exp, {"sensor_noise": eff}, seed=seed + 1000 * k + run, noise=True)
                    d = {c: np.where(exp.channel_mask(c), np.asarray(res.channels[c]) - np.asarray(clean[c]), 0.0)
                         for c in exp.outputs}
                    f = _features(exp, d, top_mode_hz)
                # a noisy run that cannot be simulated (diverging record, numpy's floating-point
                # errors, a singular matrix, the second simulator's failure): this setting predicts
                # nothing usable. Anything else is a bug and surfaces (as in core.Evaluator.sim).
                except (FloatingPointError, OverflowError, ZeroDivisionError, np.linalg.LinAlgError,
                        SimulationFailed):
                    ok = False
                    break
                if not np.all(np.isfinite(f)):
                    ok = False
                    break
                acc += f
            feats.append(acc / MC_RUNS if ok else np.full(nf, np.nan))
        self.A, self.B = feats

    @property
    def ok(self) -> bool:
        return bool(np.all(np.isfinite(self.A)) and np.all(np.isfinite(self.B)))

    def energy(self, s_white: float, s_hum: float) -> dict:
        """E_c (V^2) per channel for squared setting ratios s = (setting/reference)^2."""
        if not self.ok:
            return {c: 0.0 for c in self.exp.outputs}
        e = s_white * self.A + s_hum * self.B
        return {c: float(e[3 * i + 2]) for i, c in enumerate(self.exp.outputs)}


def fit_noise(models: list, residuals: list, sigmas: list, max_volts: float = 0.3):
    """Fit (volts_rms, hum_60hz_volts) to the residual's mains-band and high-band energy
    above the recording floor; returns (volts_rms, hum_volts, ok).

    ``models``: NoiseModel per fit experiment; ``residuals``: channel -> residual (V) of the
    deterministic model; ``sigmas``: recording-noise rms per experiment. Rows are weighted
    by each channel's signal energy so that every channel counts like its NRMSE^2.
    """
    from .metrics import channel_energy

    rows, rhs = [], []
    for m, r, s in zip(models, residuals, sigmas):
        exp = m.exp
        if not m.ok:
            continue
        F = _features(exp, {c: np.where(exp.channel_mask(c), r[c], 0.0) for c in exp.outputs}, m.top) \
            - (1.0 + FLOOR_MARGIN) * floor_features(exp, s, m.top)
        if not np.all(np.isfinite(F)):
            continue
        sel = np.array([k % 3 != 2 for k in range(len(F))])
        w = np.repeat([1.0 / max(channel_energy(exp, c), 1e-30) for c in exp.outputs], 3)
        rows.append(np.column_stack([m.A * w, m.B * w])[sel])
        rhs.append((F * w)[sel])
    if not rows:
        return 0.0, 0.0, False
    x, _ = nnls(np.vstack(rows), np.concatenate(rhs))
    vw = min(REF_WHITE * np.sqrt(x[0]), max_volts)
    vh = min(REF_HUM * np.sqrt(x[1]), max_volts)
    return float(vw), float(vh), True
