"""The gap metric of docs/formats.md section 4, per channel and per experiment.

Per channel c (volts; only the samples the experiment's ``mask`` keeps):

    NRMSE_c = ||y_c - yhat_c|| / ||y_c - mean(y_c)||,        fit% = 100 (1 - NRMSE_c)

and the gap of an experiment is the mean NRMSE over its recorded output channels
(``Thm``, ``ST1``, ``ST2``, ``ST3``; the logged command ``Va`` is an input, not scored).
A model with a stochastic effect predicts E_c, the energy (V^2 summed over samples) its
noise adds to channel c; its NRMSE is sqrt(max(0, ||y_c - yhat_c||^2 - E_c)) / ||y_c - mean||.

The formulas are written once, in ``beamnlp.metrics`` (this module computes the experiment-level,
noise-corrected values from them).

The diagnosis also uses an *excess* gap: the same with the recording-noise energy
n_c sigma_rec^2 subtracted too, so that a gap made only of recording noise reads ~0.
"""
from __future__ import annotations

import numpy as np

from ..metrics import fit_from_nrmse, nrmse_from_energies
from ..metrics import fit_percent as fit_percent_of_arrays  # noqa: F401  (the one implementation)
from ..metrics import nrmse as nrmse_of_arrays  # noqa: F401


def channel_energy(exp, c: str) -> float:
    """||y_c - mean(y_c)||^2 over the kept samples (V^2)."""
    m = exp.channel_mask(c)
    y = np.asarray(exp.channels[c])[m]
    if y.size == 0:
        return 0.0
    return float(np.sum((y - y.mean()) ** 2))


def residual(exp, sim_channels: dict, c: str) -> np.ndarray:
    """y_c - yhat_c over the kept samples (V); non-finite simulations give inf."""
    m = exp.channel_mask(c)
    y = np.asarray(exp.channels[c])[m]
    yh = np.asarray(sim_channels[c], dtype=float)[m]
    r = y - yh
    if not np.all(np.isfinite(r)):
        return np.full_like(r, np.inf)
    return r


def nrmse(exp, sim_channels: dict, noise_energy: dict | None = None,
          floor_energy: dict | None = None) -> dict:
    """NRMSE per recorded output channel; ``noise_energy``/``floor_energy`` are subtracted (V^2)."""
    out = {}
    for c in exp.outputs:
        r = residual(exp, sim_channels, c)
        e = float(np.sum(r ** 2))
        if noise_energy:
            e -= noise_energy.get(c, 0.0)
        if floor_energy:
            e -= floor_energy.get(c, 0.0)
        out[c] = nrmse_from_energies(e, channel_energy(exp, c))
    return out


def fit_percent(nr: dict) -> dict:
    """fit% = 100 (1 - NRMSE) per channel, from ``nrmse``'s dict (``beamnlp.metrics.fit_from_nrmse``).

    The fit% of two arrays is ``beamnlp.metrics.fit_percent`` (re-exported here as
    ``fit_percent_of_arrays``; ``nrmse_of_arrays`` likewise)."""
    return {c: fit_from_nrmse(v) for c, v in nr.items()}


def gap(nr: dict) -> float:
    """Mean NRMSE over the channels that have a finite value."""
    v = [x for x in nr.values() if np.isfinite(x)]
    if not v:
        return float("inf")
    return float(np.mean(v))


def mean_gap(per_exp: list) -> float:
    """Mean over experiments of their gaps (each experiment weighs the same); nan if none."""
    if not per_exp:
        return float("nan")
    return float(np.mean(per_exp))
