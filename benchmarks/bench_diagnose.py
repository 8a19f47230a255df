"""Benchmark: one fit + one held-out experiment, all candidate effects (and pairs if triggered).

    python benchmarks/bench_diagnose.py [--repeat N] [--fit EXP.yaml --holdout EXP.yaml]

Default case: the shared friction example, p45 fitted, slew30 held out. Prints the median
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
    a = ap.parse_args(argv)
    fit, hold = load_experiment(a.fit), load_experiment(a.holdout)
    base = []
    for _ in range(5):
        t0 = time.perf_counter()
        simulate_experiment(fit, None, noise=False)
        simulate_experiment(hold, None, noise=False)
        base.append(time.perf_counter() - t0)
    b = statistics.median(base)
    times, res = [], None
    for _ in range(a.repeat):
        t0 = time.perf_counter()
        res = diagnose([fit], [hold], options=Options()).result()
        times.append(time.perf_counter() - t0)
    m = statistics.median(times)
    print(f"baseline: nominal simulation of both experiments, median of 5: {b:.3f} s")
    print(f"diagnosis (all {len(res['ranking'])} candidates, {len(res['pairs'])} pairs, "
          f"{res['simulations']} simulations): median of {a.repeat}: {m:.1f} s  "
          f"= {m / b:.0f} x baseline")
    print(f"verdict {res['verdict']} {res['verdict_parameters']}")
    print(f"under 60 s: {'yes' if m < 60 else 'NO'}")


if __name__ == "__main__":
    main()
