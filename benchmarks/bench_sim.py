"""Benchmark of the simulator: 10 s of the experimental plant with hub friction,
transport delay and strain-gauge noise, continuous-time law and the law sampled at 1 kHz.

Prints the median wall time of repeated runs, the ratio to real time, and the ratio to a
baseline run in the same process: scipy's solve_ivp (RK45, max_step 1 ms) on the same
closed loop, with the friction smoothed (tanh) since solve_ivp has no stick phase, the delay
read from the command history and the noise held over 1 ms. Target: < 0.5 s (>= 20x real time).

Issue 12 adds the project's second simulator (``beamnlp.sim.ivp``, solve_ivp DOP853 with
event-located stick-slip and a continuous-time delay buffer): its medians on the same 10 s
runs (nominal; friction + delay; friction + delay + noise), the ratio to the engine's
median in the same run, and the fit % between the two.

    python benchmarks/bench_sim.py [--repeat 7] [--ivp-repeat 3]
"""
from __future__ import annotations

import os

# Small matrices (11..30 states): OpenBLAS's threads only cost time here, and on a shared
# machine they cost a lot (an 19x19 expm went from 0.04 ms to 24 ms). Both the simulator and
# the baseline below run with this same setting. Set before numpy is imported.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import statistics
import time

import numpy as np
from scipy.integrate import solve_ivp

from beamnlp.experiment import Experiment
from beamnlp.plant.model import preset
from beamnlp.sim import fit_percent, simulate_experiment
from beamnlp.sim.engine import _Law
from beamnlp.sim.ivp import simulate_experiment_ivp

DURATION = 10.0
GAINS = {"G_sys": 0.6269307861836689, "G_th": 0.6180812043546424, "G_ST1": 2.407560088031861,
         "G_ST2": -8.799649424807656, "G_ST3": 3.898837758204557, "G_thdot": 4.07624507834364,
         "G_est_th": 19.93130816400773}
EFFECTS = {"coulomb_friction": {"torque_lb_in": 0.28125, "stiction_lb_in": 0.3},
           "time_delay": {"seconds": 0.005},
           "sensor_noise": {"volts_rms": 0.01, "hum_60hz_volts": 0.02}}


def experiment():
    plant = preset("experimental")
    t = np.arange(int(DURATION * 200) + 1) / 200.0
    return Experiment(name="bench", plant=plant, plant_spec="experimental", gains=GAINS, g2=10.0,
                      t=t, channels={}, initial={"theta_deg": 0.0}, reference_deg=45.0)


def baseline(exp, noise_grid, noise):
    """solve_ivp on the same closed loop (smoothed friction, delay from the command history)."""
    p = exp.plant
    n = p.n
    law = _Law(exp.gains, exp.g2, np.asarray(p.T), p.instruments.pot_gain, np.radians(exp.reference_deg))
    Minv = np.linalg.inv(p.M)
    f = EFFECTS["coulomb_friction"]["torque_lb_in"]
    D = EFFECTS["time_delay"]["seconds"]
    h = noise_grid[1] - noise_grid[0]
    hist_t, hist_v = [], []
    import bisect

    def delayed(td):
        if td <= hist_t[0]:
            return hist_v[0]
        i = bisect.bisect_right(hist_t, td) - 1
        if i >= len(hist_t) - 1:
            return hist_v[-1]
        w = (td - hist_t[i]) / (hist_t[i + 1] - hist_t[i])
        return hist_v[i] + w * (hist_v[i + 1] - hist_v[i])

    def cmd(x, t):
        k = min(int(t / h), len(noise_grid) - 1)
        nk = noise[k]
        return float(law.Kq @ x[:n] + law.Kxi @ x[2 * n:] + law.Gs * law.r + law.Kn @ nk), nk

    def rhs(t, x):
        v, nk = cmd(x, t)
        if not hist_t or t > hist_t[-1]:
            hist_t.append(t)
            hist_v.append(v)
        u = delayed(t - D)
        q, qd, xi = x[:n], x[n:2 * n], x[2 * n:]
        tau = -f * np.tanh(qd[0] / 1e-3)
        acc = Minv @ (-p.K @ q - p.C @ qd + p.B * u + np.eye(n)[0] * tau)
        m = p.T @ q + nk
        dxi = -law.lam * xi - law.g0 * law.lam * m[law.rate]
        return np.concatenate([qd, acc, dxi])

    x0 = np.zeros(2 * n + law.nr)
    sol = solve_ivp(rhs, (0.0, DURATION), x0, method="RK45", max_step=1e-3, t_eval=exp.t,
                    rtol=1e-6, atol=1e-9)
    return sol


def median_time(fn, repeat):
    times = []
    out = None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--baseline-repeat", type=int, default=1, help="0 skips the baseline")
    ap.add_argument("--ivp-repeat", type=int, default=3, help="0 skips the second simulator")
    a = ap.parse_args(argv)
    exp = experiment()
    t_cont, r_cont = median_time(lambda: simulate_experiment(exp, EFFECTS, seed=0), a.repeat)
    t_samp, r_samp = median_time(lambda: simulate_experiment(exp, EFFECTS, seed=0, control_rate_hz=1000.0),
                                 a.repeat)
    # the baseline sees the same noise realization, on the same 1 ms grid
    from beamnlp.sim.engine import _Sim
    from beamnlp.sim.effects import parse_effects

    s = _Sim(exp, parse_effects(EFFECTS), 0, 0.0, False, 1e-3, None)   # its grid and noise
    if a.baseline_repeat > 0:
        t_base, sol = median_time(lambda: baseline(exp, s.grid, s.noise), a.baseline_repeat)
    else:                          # --baseline-repeat 0: skip the (slow) baseline
        t_base, sol = float("nan"), None
    print(f"10 s of the experimental plant, friction + delay + noise, {len(exp.t)} samples; "
          f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS')}, median of {a.repeat} runs")
    print(f"{'run':34s} {'median s':>9s} {'x real time':>12s} {'x faster than baseline':>23s}")
    for name, tt in (("exact discretization, continuous", t_cont),
                     ("exact discretization, 1 kHz law", t_samp),
                     ("baseline solve_ivp RK45", t_base)):
        print(f"{name:34s} {tt:9.4f} {DURATION / tt:12.1f} {t_base / tt:23.1f}")
    if sol is not None and sol.success:
        th = sol.y[0]
        print(f"agreement with the baseline (fit % of theta): {fit_percent(th, r_cont.theta):.2f}; "
              f"stick events {r_cont.info['events']}, stuck {r_cont.info['stuck_time_s']:.3f} s")
    ok = t_cont < 0.5 and t_samp < 0.5
    print("target < 0.5 s (>= 20x real time): " + ("met" if ok else "NOT met"))
    if a.ivp_repeat <= 0:
        return
    print()
    print(f"second simulator (solve_ivp DOP853, rtol 1e-10) vs the engine, 10 s closed loop, "
          f"median of {a.ivp_repeat} (engine: of {a.repeat})")
    print(f"{'effects':34s} {'engine s':>9s} {'ivp s':>9s} {'ivp/engine':>11s} {'min fit %':>10s}")
    no_noise = {k: v for k, v in EFFECTS.items() if k != "sensor_noise"}
    for label, eff in (("nominal", None), ("friction + delay", no_noise),
                       ("friction + delay + noise", EFFECTS)):
        te, re = median_time(lambda: simulate_experiment(exp, eff, seed=0), a.repeat)
        ti, ri = median_time(lambda: simulate_experiment_ivp(exp, eff, seed=0), a.ivp_repeat)
        fit = min(fit_percent(re.channels[c], ri.channels[c]) for c in ("Thm", "ST1", "ST2", "ST3"))
        print(f"{label:34s} {te:9.4f} {ti:9.4f} {ti / te:11.1f} {fit:10.3f}")


if __name__ == "__main__":
    main()
