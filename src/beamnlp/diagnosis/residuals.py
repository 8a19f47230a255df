"""Where the gap lies: residual energy by channel, frequency band and time window, and the
residual tests of system identification (whiteness, cross-correlation with the input).

Residuals r_c = y_c - yhat_c are in volts. Spectral work resamples onto a uniform grid
(median sample interval) and sets excluded (masked) samples to zero. Energies are
normalised per channel by ||y_c - mean(y_c)||^2, so the shares compare NRMSE^2 and are
independent of each channel's volts-per-unit.

Frequency bands come from the *nominal* model of the experiment: the closed-loop
eigenvalues (or the open-loop plant's for ``open_loop``), each oscillatory pair at
f_k = |lambda_k| / 2 pi (Hz). Bands: ``below mode 1`` [0, f_1/1.5), ``mode k`` split at the
geometric means of neighbouring modes, ``above mode m`` (> 1.5 f_m, up to Nyquist).
Windows: ``transient`` before the nominal response settles (every channel within 5 % of its
peak excursion from its final value) and ``settled`` after; the split is kept within
[10 %, 90 %] of the record so both windows exist.
"""
from __future__ import annotations

import numpy as np
from scipy import stats

from ..experiment import gains_for_structure
from ..loop.closedloop import ClosedLoop, Structure
from . import metrics

BAND_MARGIN = 1.5          # mode band half-width factor at the outer edges
SETTLE_FRACTION = 0.05
MAX_LAGS = 50


def uniform(t: np.ndarray, x: np.ndarray):
    """(tu, xu, dt) with x resampled on a uniform grid of the median sample interval."""
    t = np.asarray(t, dtype=float)
    dt = float(np.median(np.diff(t)))
    if np.allclose(np.diff(t), dt, rtol=1e-6, atol=1e-12):
        return t, np.asarray(x, dtype=float), dt
    tu = t[0] + dt * np.arange(int(np.floor((t[-1] - t[0]) / dt)) + 1)
    return tu, np.interp(tu, t, x), dt


def nominal_loop(exp):
    """(ClosedLoop, G) of the experiment's nominal law, or (None, None) for open loop."""
    if exp.gains is None:
        return None, None
    pos, rate = gains_for_structure(exp.gains)
    loop = ClosedLoop(exp.plant, Structure(pos, rate, exp.g2))
    G = loop.gains_vector({k: v for k, v in exp.gains.items() if k in loop.names})
    return loop, G


def modal_frequencies(exp) -> np.ndarray:
    """Frequencies (Hz, ascending) of the oscillatory modes of the nominal model of ``exp``."""
    loop, G = nominal_loop(exp)
    ev = np.linalg.eigvals(loop.A(G)) if loop is not None else exp.plant.open_loop_eigenvalues()
    osc = ev[(ev.imag > 1e-6) & (-ev.real < 0.95 * np.abs(ev))]
    f = np.sort(np.abs(osc)) / (2 * np.pi)
    if f.size == 0:
        f = exp.plant.frequencies() / (2 * np.pi)
    keep = [f[0]] if f.size else []
    for v in f[1:]:
        if v > keep[-1] * 1.02:
            keep.append(v)
    return np.array(keep)


def bands(freqs_hz: np.ndarray, nyquist: float) -> list:
    """[(key, label, lo_hz, hi_hz)] covering [0, nyquist] (see the module docstring)."""
    f = [float(v) for v in freqs_hz if v < nyquist]
    if not f:
        return [("all", f"all (0-{nyquist:.3g} Hz)", 0.0, nyquist)]
    m = len(f)
    edges = [f[0] / BAND_MARGIN] + [np.sqrt(f[k] * f[k + 1]) for k in range(m - 1)] \
        + [min(f[-1] * BAND_MARGIN, nyquist)]
    out = [("below mode 1", f"below mode 1 (< {edges[0]:.3g} Hz)", 0.0, edges[0])]
    for k in range(m):
        out.append((f"mode {k + 1}", f"mode {k + 1} ({f[k]:.3g} Hz)", edges[k], edges[k + 1]))
    if edges[-1] < nyquist:
        out.append((f"above mode {m}", f"above mode {m} (> {edges[-1]:.3g} Hz)", edges[-1], nyquist))
    return out


def spectrum(t, r, window: bool = False):
    """One-sided energy spectrum of r: (f_hz, e) with sum(e) = sum(r^2) on the uniform grid.

    ``window``: Hann taper (renormalised so white noise keeps its level), which keeps the
    leakage of a large low-frequency residual out of the high band.
    """
    tu, ru, dt = uniform(t, r)
    n = len(ru)
    if window:
        w = np.hanning(n)
        ru = ru * w / np.sqrt(np.mean(w ** 2))
    X = np.fft.rfft(ru)
    e = np.abs(X) ** 2 / n
    if n % 2 == 0:
        e[1:-1] *= 2
    else:
        e[1:] *= 2
    return np.fft.rfftfreq(n, dt), e


def settle_time(t, sim_channels: dict, channels) -> float:
    """Time after which every nominal channel stays within 5 % of its peak excursion."""
    t = np.asarray(t)
    last = 0
    for c in channels:
        y = np.asarray(sim_channels[c], dtype=float)
        if not np.all(np.isfinite(y)):
            continue
        d = np.abs(y - y[-1])
        pk = d.max()
        if pk <= 0:
            continue
        idx = np.flatnonzero(d > SETTLE_FRACTION * pk)
        if idx.size:
            last = max(last, int(idx[-1]))
    ts = t[min(last + 1, len(t) - 1)]
    return float(np.clip(ts, t[0] + 0.1 * (t[-1] - t[0]), t[0] + 0.9 * (t[-1] - t[0])))


def _acf(x, lags):
    x = x - x.mean()
    d = float(np.dot(x, x))
    if d <= 0:
        return np.zeros(lags)
    return np.array([np.dot(x[:-k], x[k:]) / d for k in range(1, lags + 1)])


def whiteness(t, r) -> dict:
    """Autocorrelation test: rho_k, k = 1..L, 95 % bounds +-1.96/sqrt(N), Ljung-Box p-value."""
    _, ru, _ = uniform(t, r)
    n = len(ru)
    L = int(min(MAX_LAGS, max(1, n // 4)))
    rho = _acf(ru, L)
    bound = 1.96 / np.sqrt(n)
    q = n * (n + 2) * np.sum(rho ** 2 / (n - np.arange(1, L + 1)))
    return {"lags": L, "bound": float(bound), "acf": rho.tolist(),
            "fraction_outside": float(np.mean(np.abs(rho) > bound)),
            "ljung_box_q": float(q), "p_value": float(stats.chi2.sf(q, L)),
            "white": bool(stats.chi2.sf(q, L) > 0.05)}


def cross_correlation(t, r, u) -> dict:
    """Cross-correlation of the residual with the input u at lags -L..L (u leads for k > 0).

    ``bound`` is the per-lag 95 % bound 1.96/sqrt(N); ``correlated`` uses the family-wise
    (Bonferroni) bound over all 2L+1 lags.
    """
    _, ru, _ = uniform(t, r)
    _, uu, _ = uniform(t, u)
    n = len(ru)
    L = int(min(MAX_LAGS, max(1, n // 4)))
    a = ru - ru.mean()
    b = uu - uu.mean()
    den = np.sqrt(np.dot(a, a) * np.dot(b, b))
    if den <= 0:
        rho = np.zeros(2 * L + 1)
    else:
        rho = np.array([np.dot(a[k:], b[:n - k]) if k >= 0 else np.dot(a[:n + k], b[-k:])
                        for k in range(-L, L + 1)]) / den
    bound = 1.96 / np.sqrt(n)
    # family-wise 5 % over the 2L+1 lags (Bonferroni), so white residuals pass
    fw = float(stats.norm.isf(0.025 / (2 * L + 1)) / np.sqrt(n))
    return {"lags": L, "bound": float(bound), "familywise_bound": fw, "ccf": rho.tolist(),
            "fraction_outside": float(np.mean(np.abs(rho) > bound)),
            "max_abs": float(np.max(np.abs(rho))), "correlated": bool(np.max(np.abs(rho)) > fw)}


def _resid_masked(exp, sim, c):
    r = np.asarray(exp.channels[c], dtype=float) - np.asarray(sim[c], dtype=float)
    r = np.where(exp.channel_mask(c), r, 0.0)
    return np.where(np.isfinite(r), r, 0.0)


def analyse_experiment(exp, sim: dict) -> dict:
    """Residual analysis of one experiment against the nominal simulation ``sim`` (channel -> V)."""
    t = np.asarray(exp.t)
    _, _, dt = uniform(t, t)
    nyq = 0.5 / dt
    fr = modal_frequencies(exp)
    bl = bands(fr, nyq)
    ts = settle_time(t, sim, exp.outputs)
    u = exp.channels.get("Va", sim.get("Va"))
    out = {"name": exp.name, "modes_hz": fr.tolist(), "bands": [list(b) for b in bl],
           "settle_time_s": ts, "channels": {}, "band": {}, "window": {}, "spectra": {}}
    band_tot = {b[0]: 0.0 for b in bl}
    win_tot = {"transient": 0.0, "settled": 0.0}
    for c in exp.outputs:
        den = metrics.channel_energy(exp, c)
        if not den > 0:          # every sample excluded (e.g. a clipped gauge) or a constant record
            out.setdefault("skipped_channels", []).append(c)
            continue
        r = _resid_masked(exp, sim, c)
        f, e = spectrum(t, r)
        tot_e = float(np.sum(e)) or 1.0
        re = float(np.sum(r ** 2))
        share_b = {}
        for key, _, lo, hi in bl:
            sel = (f >= lo) & ((f < hi) | (hi >= nyq))
            share_b[key] = float(np.sum(e[sel]) / tot_e) * re / den
            band_tot[key] += share_b[key]
        early = t < ts
        w = {"transient": float(np.sum(r[early] ** 2)) / den, "settled": float(np.sum(r[~early] ** 2)) / den}
        for k in w:
            win_tot[k] += w[k]
        info = {"nrmse2": re / den, "band": share_b, "window": w, "whiteness": whiteness(t, r)}
        if u is not None and np.all(np.isfinite(u)):
            info["input_xcorr"] = cross_correlation(t, r, u)
        out["channels"][c] = info
        out["spectra"][c] = (f, e / den)
    out["band"] = band_tot
    out["window"] = win_tot
    return out


def _shares(d: dict) -> dict:
    s = sum(d.values())
    return {k: (v / s if s > 0 else 0.0) for k, v in d.items()}


def where(analyses: list) -> dict:
    """Combine per-experiment analyses into docs/formats.md section 4's ``where``: dominant channel,
    band and window, and ``breakdown`` with the shares (each summing to 1)."""
    ch, bd, wn = {}, {}, {}
    for a in analyses:
        for c, info in a["channels"].items():
            ch[c] = ch.get(c, 0.0) + info["nrmse2"]
        for k, v in a["band"].items():
            bd[k] = bd.get(k, 0.0) + v
        for k, v in a["window"].items():
            wn[k] = wn.get(k, 0.0) + v
    ch, bd, wn = _shares(ch), _shares(bd), _shares(wn)
    top = lambda d: max(d, key=d.get) if d else None  # noqa: E731
    band_key = top(bd)
    label = band_key
    for a in analyses:
        for key, lab, _, _ in a["bands"]:
            if key == band_key:
                label = lab
                break
        else:
            continue
        break
    white = {f"{a['name']}/{c}": info["whiteness"]["white"] for a in analyses
             for c, info in a["channels"].items()}
    xc = {f"{a['name']}/{c}": info["input_xcorr"]["correlated"] for a in analyses
          for c, info in a["channels"].items() if "input_xcorr" in info}
    return {"channel": top(ch), "band": label, "window": top(wn),
            "breakdown": {"channel": ch, "band": bd, "window": wn,
                          "residual_white": white, "input_correlated": xc}}
