"""Benchmark: one fit + one held-out experiment, all candidate effects (and pairs if triggered).

    python benchmarks/bench_diagnose.py [--repeat N] [--fit EXP.yaml --holdout EXP.yaml]

Default case: the shared friction example, p45 fitted, slew30 held out; then (unless
``--fit`` is given) a second case with pairs: 8 ms of delay with 0.2 lb in of friction,
a 30 deg slew fitted and a position-loop test held out, both made by the second
simulator (``beamnlp.sim.ivp``, data the diagnosis did not make). Prints the median
wall time of the diagnosis, the number of simulations, and the ratio against a baseline run
in the same process: the median time of one nominal simulation of both experiments.
The target is a diagnosis under 60 s on the project's 2-core machine.
"""
import argparse
import statistics
import time
from pathlib import Path

from beamnlp.diagnosis.core import Options, diagnose
from beamnlp.experiment import load_experiment
from beamnlp.sim import simulate_experiment

EX = Path(__file__).resolve().parents[2] / "shared" / "examples" / "friction"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--fit", default=str(EX / "p45.yaml"))
    ap.add_argument("--holdout", default=str(EX / "slew30.yaml"))
    ap.add_argument("--no-delay-case", action="store_true")
    a = ap.parse_args(argv)
    cases = [("friction example", load_experiment(a.fit), load_experiment(a.holdout))]
    if a.fit == str(EX / "p45.yaml") and not a.no_delay_case:
        cases.append(("ivp delay 8 ms + friction 0.2", *delay_case()))
    worst = 0.0
    for label, fit, hold in cases:
        worst = max(worst, bench(label, fit, hold, a.repeat))
    print(f"all under 60 s: {'yes' if worst < 60 else 'NO'} (slowest median {worst:.1f} s)")


def delay_case():
    """A fit + holdout pair made by the ivp simulator: delay 8 ms and friction 0.2 lb in."""
    import numpy as np

    from beamnlp.diagnosis.blind import SLEW_GAINS
    from beamnlp.experiment import Experiment
    from beamnlp.plant.model import CHANNELS, preset
    from beamnlp.sim.ivp import simulate_experiment_ivp

    plant = preset("experimental")
    t = np.round(0.005 * np.arange(1601), 9)
    eff = {"time_delay": {"seconds": 0.008}, "coulomb_friction": {"torque_lb_in": 0.2}}
    out = []
    for j, (name, gains, th0, ref) in enumerate((("slew", dict(SLEW_GAINS), 0.0, 30.0),
                                                 ("p", {"G_sys": 1.0, "G_th": 1.8}, 35.0, 0.0))):
        e = Experiment(name=name, plant=plant, plant_spec="experimental", gains=gains, g2=10.0,
                       t=t.copy(), channels={}, initial={"theta_deg": th0} if th0 else {},
                       reference_deg=ref)
        r = simulate_experiment_ivp(e, eff, seed=j, noise=True, recording_noise=0.002)
        e.channels = {c: np.asarray(r.channels[c]) for c in ("Va",) + CHANNELS}
        out.append(e)
    return out


def bench(label, fit, hold, repeat):
    print(f"--- {label}")
    base = []
    for _ in range(5):
        t0 = time.perf_counter()
        simulate_experiment(fit, None, noise=False)
        simulate_experiment(hold, None, noise=False)
        base.append(time.perf_counter() - t0)
    b = statistics.median(base)
    times, res = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        res = diagnose([fit], [hold], options=Options()).result()
        times.append(time.perf_counter() - t0)
    m = statistics.median(times)
    print(f"baseline: nominal simulation of both experiments, median of 5: {b:.3f} s")
    print(f"diagnosis (all {len(res['ranking'])} candidates, {len(res['pairs'])} pairs, "
          f"{res['simulations']} simulations): median of {repeat}: {m:.1f} s  "
          f"= {m / b:.0f} x baseline")
    print(f"verdict {res['verdict']} {res['verdict_parameters']} explained {res['explained']}")
    print(f"under 60 s: {'yes' if m < 60 else 'NO'}")
    return m


if __name__ == "__main__":
    main()
