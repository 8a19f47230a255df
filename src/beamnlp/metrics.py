"""The fit metrics of docs (docs/formats.md section 4), written once for every layer that scores a simulation.

Per channel (volts; only the samples a mask keeps)::

    NRMSE = ||y - yhat|| / ||y - mean(y)||,        fit% = 100 (1 - NRMSE)

``beamnlp.sim`` (``fit_percent`` of a simulated record), ``beamnlp.rigs.ist`` (calibration and
validation) and ``beamnlp.diagnosis.metrics`` (the gap, which also subtracts predicted noise
energies, ``nrmse_from_energies``) all use these functions.
"""
from __future__ import annotations

import numpy as np

__all__ = ["nrmse", "fit_percent", "fit_from_nrmse", "nrmse_from_energies"]


def nrmse(y, yhat, mask=None) -> float:
    """||y - yhat|| / ||y - mean(y)|| over the samples ``mask`` keeps (all without one).

    NaN when fewer than two samples are left or the measured channel is constant.
    """
    y, yhat = np.asarray(y, dtype=float), np.asarray(yhat, dtype=float)
    if mask is not None:
        y, yhat = y[mask], yhat[mask]
    if y.size < 2:
        return float("nan")
    den = np.linalg.norm(y - y.mean())
    return float(np.linalg.norm(y - yhat) / den) if den > 0 else float("nan")


def fit_from_nrmse(value: float) -> float:
    """fit% = 100 (1 - NRMSE)."""
    return 100.0 * (1.0 - value)


def fit_percent(y, yhat, mask=None) -> float:
    """fit% = 100 (1 - NRMSE) of ``yhat`` against ``y`` (NaN when ``nrmse`` is)."""
    return fit_from_nrmse(nrmse(y, yhat, mask))


def nrmse_from_energies(residual_energy: float, signal_energy: float) -> float:
    """NRMSE from energies (V^2 summed over samples): sqrt(max(0, residual) / signal).

    The form the diagnosis needs, where a predicted noise energy has been subtracted from the
    residual's; NaN when the signal energy is zero.
    """
    return float(np.sqrt(max(0.0, residual_energy) / signal_energy)) if signal_energy > 0 else float("nan")
