"""The "true" plant a simulation runs: the nominal Plant with the effects that change the model.

Only the plant changes here (damping, unmodelled modes, gauge/pot calibration); the
controller keeps the gains it was designed with, and it reads the true plant's measurements.
"""
from __future__ import annotations

import numpy as np

from ..plant.model import CHANNELS, THESIS_B, Plant, build_plant
from .effects import Effects


def true_plant(nominal: Plant, eff: Effects) -> Plant:
    """The plant the simulation integrates (same units and coordinate conventions)."""
    p = nominal
    if eff.modes is not None:
        kw = {}
        damping = p.damping
        if damping not in ("thesis", "none"):
            # custom damping: keep the nominal hub coefficient and modal damping ratios
            # (further modes follow the D ~ 1/omega rule of build_plant)
            damping = "thesis"
            kw["hub_damping"] = float(p.C[0, 0] - p.motor.back_emf)
            kd = np.diag(p.K)[1:]
            md = np.diag(p.M)[1:]
            kw["zeta"] = tuple(float(z) for z in np.diag(p.C)[1:] / (2 * np.sqrt(kd * md)))
        p = build_plant(nominal.name, integrals="exact", count=eff.modes, damping=damping,
                        beam_p=nominal.beam, motor=nominal.motor, instruments=nominal.instruments,
                        **kw)
    if eff.hub_damping is not None or eff.modal_damping_scale != 1.0:
        C = np.array(p.C, dtype=float)
        if eff.hub_damping is not None:
            C[0, 0] = eff.hub_damping + p.motor.back_emf
        C[1:, 1:] *= eff.modal_damping_scale
        C.setflags(write=False)
        p = p.with_changes(C=C)
    return p


def measurement_matrix(plant: Plant, eff: Effects) -> np.ndarray:
    """Rows Thm, ST1, ST2, ST3 (V per unit coordinate), with the calibration errors applied."""
    T = np.array(plant.T, dtype=float)
    for ch, s in eff.sensor_gain.items():
        T[CHANNELS.index(ch)] *= s
    return T


def map_coordinates(nominal: Plant, true: Plant, v: np.ndarray) -> np.ndarray:
    """Map a coordinate vector [theta, q_1..] of ``nominal`` into ``true``'s coordinates.

    The tabulated modes are sqrt(b_i) psi_i, so their amplitudes become sqrt(b_i) q_i in the
    exact (psi_i) basis; exact -> exact copies the common modes (extra modes start at 0).
    """
    v = np.asarray(v, dtype=float)
    if true.n == nominal.n and true.integrals == nominal.integrals:
        return v.copy()
    out = np.zeros(true.n)
    out[0] = v[0]
    modal = v[1:].copy()
    if nominal.integrals == "thesis" and true.integrals == "exact":
        modal = modal * np.sqrt(np.array(THESIS_B))
    elif nominal.integrals == "exact" and true.integrals == "thesis":
        modal = modal[:3] / np.sqrt(np.array(THESIS_B))[:len(modal[:3])]
    k = min(len(modal), true.n - 1)
    if np.any(modal[k:] != 0):
        raise ValueError("initial modal amplitudes beyond the true plant's modes")
    out[1:1 + k] = modal[:k]
    return out
