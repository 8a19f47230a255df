"""A tiny linear stand-in simulator for the diagnosis tests (not the project's simulator).

Exact zero-order-hold discretisation of the linear closed loop of ``ClosedLoop`` (or of the
open-loop plant driven by the logged Va). Effects it knows: hub_damping, modal_damping,
input_offset, sensor_gain (seen by the controller and the log), sensor_noise (added to the
logged strain channels only). The tests use it to check the diagnosis machinery on cases
whose answer is known by construction, independently of ``beamnlp.sim``.
"""
from __future__ import annotations

import copy
import math
from types import SimpleNamespace

import numpy as np
from scipy.linalg import expm

from beamnlp.experiment import gains_for_structure
from beamnlp.loop.closedloop import ClosedLoop, Structure
from beamnlp.plant.model import CHANNELS

KNOWN = {"hub_damping", "modal_damping", "input_offset", "sensor_gain", "sensor_noise"}


def _discretise(A, c, dt):
    n = A.shape[0]
    Mx = np.zeros((n + 1, n + 1))
    Mx[:n, :n] = A * dt
    Mx[:n, n] = c * dt
    E = expm(Mx)
    return E[:n, :n], E[:n, n]


def standin_simulate(exp, effects=None, *, seed=0, noise=True):
    eff = effects or {}
    unknown = set(eff) - KNOWN
    if unknown:
        raise NotImplementedError(f"stand-in does not model {sorted(unknown)}")
    p = exp.plant
    C = np.array(p.C, dtype=float)
    T = np.array(p.T, dtype=float)
    if "hub_damping" in eff:
        C[0, 0] = eff["hub_damping"]["c_lb_in_s"]
    if "modal_damping" in eff:
        C[1:, 1:] *= eff["modal_damping"]["scale"]
    if "sensor_gain" in eff:
        T[CHANNELS.index(eff["sensor_gain"]["channel"])] *= eff["sensor_gain"]["scale"]
    p2 = p.with_changes(C=C, T=T)
    off = eff.get("input_offset", {}).get("volts", 0.0)
    t = np.asarray(exp.t)
    dt = float(np.median(np.diff(t)))
    n = p.n
    q0, qd0 = exp.initial_state()
    mb = np.linalg.solve(p.M, p.B)
    if exp.gains is None:
        A, b, _ = p2.state_matrices
        x = np.concatenate([q0, qd0])
        va = np.asarray(exp.channels["Va"])
        xs = np.zeros((len(t), 2 * n))
        Phi, Gam = _discretise(A, b, dt)
        for k in range(len(t)):
            xs[k] = x
            x = Phi @ x + Gam * (va[k] + off)
        Y = xs[:, :n] @ T.T
        chans = {"Va": va.copy()}
    else:
        pos, rate = gains_for_structure(exp.gains)
        loop = ClosedLoop(p2, Structure(pos, rate, exp.g2))
        G = loop.gains_vector({k: v for k, v in exp.gains.items() if k in loop.names})
        nominal_loop = ClosedLoop(p, Structure(pos, rate, exp.g2))
        r = nominal_loop.reference_input(G, math.radians(exp.reference_deg))
        A = loop.A(G)
        cvec = loop.b_ref(G) * r
        cvec[n:2 * n] += mb * off
        Phi, Gam = _discretise(A, cvec, dt)
        z = np.zeros(loop.n_states)
        z[:n], z[n:2 * n] = q0, qd0
        zs = np.zeros((len(t), loop.n_states))
        for k in range(len(t)):
            zs[k] = z
            z = Phi @ z + Gam
        Y = zs[:, :n] @ T.T
        va = G[0] * (r - zs[:, :n] @ (G[loop.i_pos] @ loop.Tp) - zs[:, 2 * n:] @ G[loop.i_rate])
        chans = {"Va": va}
    for i, c in enumerate(CHANNELS):
        if c in exp.channels:
            chans[c] = Y[:, i].copy()
    if noise and "sensor_noise" in eff:
        rng = np.random.default_rng(seed)
        sn = eff["sensor_noise"]
        for c in ("ST1", "ST2", "ST3"):
            if c in chans:
                ph = rng.uniform(0, 2 * np.pi)
                chans[c] = chans[c] + sn.get("volts_rms", 0.0) * rng.standard_normal(len(t)) \
                    + sn.get("hum_60hz_volts", 0.0) * np.sin(2 * np.pi * 60 * t + ph)
    return SimpleNamespace(t=t, channels=chans)


def synthetic(exp, effects=None, *, recording_noise=0.002, seed=1):
    """A copy of ``exp`` whose record is the stand-in's response plus white recording noise."""
    res = standin_simulate(exp, effects, seed=seed, noise=True)
    rng = np.random.default_rng(seed + 12345)
    out = copy.copy(exp)
    out.channels = {}
    for c, v in res.channels.items():
        if c in exp.channels:
            out.channels[c] = v + (recording_noise * rng.standard_normal(len(v)) if c != "Va" else 0.0)
    out.mask = {}
    return out


def test_standin_matches_the_nominal_example():
    """The stand-in reproduces the independent simulator's nominal p45 to the noise level."""
    from beamnlp.diagnosis import metrics
    from beamnlp.experiment import load_experiment

    import pathlib

    here = pathlib.Path(__file__).resolve().parents[1]
    exp = load_experiment(here.parent / "shared" / "examples" / "nominal" / "p45.yaml")
    res = standin_simulate(exp, None)
    nr = metrics.nrmse(exp, res.channels)
    assert metrics.gap(nr) < 0.05, nr
