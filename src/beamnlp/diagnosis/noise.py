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

from .residuals import spectrum

HUM_BAND = (58.0, 62.0)
MAINS_EXCLUDE = (55.0, 65.0)
REF_WHITE = 0.01
REF_HUM = 0.01
MC_RUNS = 2


def _features(exp, r_by_channel: dict) -> np.ndarray:
    """[hum-band energy, other energy] per output channel (V^2), flattened."""
    out = []
    for c in exp.outputs:
        r = r_by_channel[c]
        f, e = spectrum(exp.t, r)
        hb = (f >= HUM_BAND[0]) & (f <= HUM_BAND[1])
        out += [float(np.sum(e[hb])), float(np.sum(e[~hb]))]
    return np.array(out)


def floor_sigma(exp, r_by_channel: dict, top_mode_hz: float) -> float:
    """Recording-noise rms (V) from the quietest channel's high-frequency residual."""
    best = np.inf
    for c in exp.outputs:
        f, e = spectrum(exp.t, r_by_channel[c])
        nyq = f[-1]
        lo = max(1.5 * top_mode_hz, 0.5 * nyq)
        sel = (f >= lo) & (f < nyq) & ~((f >= MAINS_EXCLUDE[0]) & (f <= MAINS_EXCLUDE[1]))
        if np.count_nonzero(sel) < 8:
            sel = (f >= 0.5 * nyq) & (f < nyq)
        if np.count_nonzero(sel) < 2:
            continue
        s2 = float(np.median(e[sel])) / (2 * np.log(2))
        best = min(best, np.sqrt(s2))
    return float(best) if np.isfinite(best) else 0.0


def floor_features(exp, sigma: float) -> np.ndarray:
    """Expected [hum-band, other] recording-noise energies per channel for white noise sigma."""
    out = []
    _, _, dt = _dt(exp)
    nyq = 0.5 / dt
    frac = (HUM_BAND[1] - HUM_BAND[0]) / nyq if nyq > HUM_BAND[1] else 0.0
    for c in exp.outputs:
        n = int(np.count_nonzero(exp.channel_mask(c)))
        tot = n * sigma ** 2
        out += [tot * frac, tot * (1 - frac)]
    return np.array(out)


def _dt(exp):
    t = np.asarray(exp.t)
    return t, None, float(np.median(np.diff(t)))


class NoiseModel:
    """Monte Carlo response of one experiment to unit sensor-noise settings (see module doc)."""

    def __init__(self, exp, simulate, clean: dict, base_effects: dict | None = None, seed: int = 0):
        self.exp = exp
        feats = []
        for k, eff in enumerate(({"volts_rms": REF_WHITE, "hum_60hz_volts": 0.0},
                                 {"volts_rms": 0.0, "hum_60hz_volts": REF_HUM})):
            acc = None
            effects = dict(base_effects or {})
            effects["sensor_noise"] = eff
            ok = True
            for run in range(MC_RUNS):
                try:
                    res = simulate(exp, effects, seed=seed + 1000 * k + run, noise=True)
                    d = {c: np.where(exp.channel_mask(c), np.asarray(res.channels[c]) - np.asarray(clean[c]), 0.0)
                         for c in exp.outputs}
                    f = _features(exp, d)
                except Exception:  # a diverging noisy run: this setting predicts nothing usable
                    ok = False
                    break
                if not np.all(np.isfinite(f)):
                    ok = False
                    break
                acc = f if acc is None else acc + f
            feats.append(acc / MC_RUNS if ok else np.full(2 * len(exp.outputs), np.inf))
        self.A, self.B = feats

    def energy(self, s_white: float, s_hum: float) -> dict:
        """E_c (V^2) per channel for squared setting ratios s = (setting/reference)^2."""
        e = s_white * np.nan_to_num(self.A, posinf=0.0) + s_hum * np.nan_to_num(self.B, posinf=0.0)
        return {c: float(e[2 * i] + e[2 * i + 1]) for i, c in enumerate(self.exp.outputs)}


def fit_noise(models: list, residuals: list, sigmas: list, max_volts: float = 0.3):
    """Fit (volts_rms, hum_60hz_volts) to the residual energies above the recording floor.

    ``models``: NoiseModel per fit experiment; ``residuals``: channel -> residual (V) of the
    deterministic model; ``sigmas``: recording-noise rms per experiment. Rows are weighted
    by each channel's signal energy so that every channel counts like its NRMSE^2.
    """
    rows, rhs = [], []
    for m, r, s in zip(models, residuals, sigmas):
        exp = m.exp
        F = _features(exp, {c: np.where(exp.channel_mask(c), r[c], 0.0) for c in exp.outputs}) \
            - floor_features(exp, s)
        from .metrics import channel_energy

        w = np.repeat([1.0 / max(channel_energy(exp, c), 1e-30) for c in exp.outputs], 2)
        if not (np.all(np.isfinite(m.A)) and np.all(np.isfinite(m.B)) and np.all(np.isfinite(F))):
            continue
        rows.append(np.column_stack([m.A * w, m.B * w]))
        rhs.append(F * w)
    if not rows:
        return 0.0, 0.0, False
    x, _ = nnls(np.vstack(rows), np.concatenate(rhs))
    vw = min(REF_WHITE * np.sqrt(x[0]), max_volts)
    vh = min(REF_HUM * np.sqrt(x[1]), max_volts)
    return float(vw), float(vh), True
