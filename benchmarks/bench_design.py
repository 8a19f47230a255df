"""Benchmarks of the IPOPT design (not tests: nothing here asserts on time).

1. The experimental min-PI design at b = 2.5 (configs/experimental.yaml): IPOPT against the
   reference iterator in the same process, median of repeated runs, and the ratio.
   Targets of issue 4: IPOPT < 0.5 s median, >= 20x faster than the reference.
2. One IPOPT design (min PI, b = 2.5, full structure, experimental motor) as the exact-integral
   model grows from 3 to 20 modes: state dimension, time per design, status, and the fitted
   growth exponent of time against state dimension (log-log least squares).

Usage: python benchmarks/bench_design.py [--repeats 5] [--modes 3,4,6,8,10,14,20]
       [--skip-modes] [--formulations] [--pi-hessian-starts 9]
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from beamnlp.design.problem import problem_from_config
from beamnlp.design.solvers import solve
from beamnlp.loop.closedloop import ClosedLoop
from beamnlp.plant.model import preset

ROOT = Path(__file__).resolve().parents[1]


def _median_time(problem, solver, repeats):
    """Median wall time; every solver under single-threaded BLAS (what nlp.solve uses itself)."""
    from beamnlp.design.nlp_threads import single_thread_blas
    times, res = [], None
    for _ in range(repeats):
        with single_thread_blas():
            t0 = time.perf_counter()
            res = solve(problem, solver)
            times.append(time.perf_counter() - t0)
    return statistics.median(times), res


def bench_thesis(repeats: int):
    p = problem_from_config(ROOT / "configs" / "experimental.yaml")
    t_ip, r_ip = _median_time(p, "ipopt", repeats)
    print(f"experimental min-PI, b = 2.5, median of {repeats}:")
    print(f"  ipopt     {t_ip:8.3f} s  status {r_ip.status:9s} PI {r_ip.pi:9.4g}  max Re {r_ip.max_real:.5g}")
    ex = r_ip.extra
    print(f"            (last run: {ex['total_iterations']} IPOPT iterations; inside IPOPT "
          f"{ex['time_ipopt_runs_s']:.3f} s = function evaluations {ex['time_function_evaluations_s']:.3f} s "
          f"+ IPOPT and CasADi themselves {ex['time_ipopt_itself_s']:.3f} s)")
    try:
        t_ref, r_ref = _median_time(p, "reference", repeats)
    except ImportError:
        print("  reference not available")
        return
    print(f"  reference {t_ref:8.3f} s  status {r_ref.status:9s} PI {r_ref.pi:9.4g}  max Re {r_ref.max_real:.5g}")
    print(f"  ratio reference / ipopt = {t_ref / t_ip:.2f}x   (target >= 20x; ipopt target < 0.5 s)")
    print(f"  a 20x ratio allows {1e3 * t_ref / 20:.1f} ms per IPOPT design; IPOPT and CasADi alone, without any "
          f"function evaluation, took {1e3 * ex['time_ipopt_itself_s']:.1f} ms")


def bench_modes(modes, repeats: int):
    base = problem_from_config(ROOT / "configs" / "experimental.yaml")
    st = base.loop.structure
    rows = []
    print("IPOPT min-PI design, exact integrals, b = 2.5:")
    print("  modes  states  time/design (s)  status     PI        iterations  ms/iteration")
    for n in modes:
        plant = preset("experimental", integrals="exact", count=n)
        p = replace(base, loops=[ClosedLoop(plant, st)])
        t, r = _median_time(p, "ipopt", repeats)
        N = p.loop.n_states
        per = t / max(1, r.iterations)
        rows.append((N, t, per))
        print(f"  {n:5d}  {N:6d}  {t:15.3f}  {r.status:9s} {r.pi:9.4g}  {r.iterations:10d}  {1e3 * per:11.2f}",
              flush=True)
    N, t, per = np.array(rows).T
    k = np.polyfit(np.log(N), np.log(t), 1)[0]
    k1 = np.polyfit(np.log(N), np.log(per), 1)[0]
    print(f"  fitted growth: time per design ~ N^{k:.2f}, time per iteration ~ N^{k1:.2f} "
          f"(N = closed-loop state dimension)")


VARIANTS = [
    ("eig rows, tracked, exact Hessians, log PI (default)", {}),
    ("as default, Gauss-Newton PI Hessian (no d3 lambda)", {"pi_hessian": "gauss-newton"}),
    ("eig rows, tracked, limited-memory Hessians", {"hessian": "limited-memory"}),
    ("eig rows sorted by real part (no tracking)", {"tracking": False}),
    ("PI instead of log PI", {"log_pi": False}),
    ("no phase 1 (IPOPT from the start directly)", {"phase1": False}),
    ("Lyapunov formulation (P = L L^T)", {"formulation": "lyapunov"}),
]


def bench_formulations():
    """The formulation choices of docs/nlp.md, measured on both thesis cases (one run each)."""
    from beamnlp.design import nlp
    print("formulations, min PI at b = 2.5 (one run each; PI of the returned gains):")
    for cfg in ("experimental", "example"):
        p = problem_from_config(ROOT / "configs" / f"{cfg}.yaml")
        for label, opts in VARIANTS:
            t0 = time.perf_counter()
            r = nlp.solve(p, **opts)
            t = time.perf_counter() - t0
            print(f"  {cfg:12s} {label:52s} {r.status:9s} PI {r.pi:10.4g}  max Re {r.max_real:9.4g}  "
                  f"{r.iterations:4d} it  {t:6.2f} s", flush=True)


def bench_pi_hessian(count: int, seed: int = 7):
    """Exact (third eigenvalue derivatives; with and without the Gauss-Newton fallback of
    ``nlp.solve``) vs Gauss-Newton PI Hessian over the default start
    and ``count`` seeded random starts per thesis case: certified optima, PI spread, time."""
    from dataclasses import replace as _replace

    from beamnlp.design import nlp
    print(f"PI Hessian, min PI at b = 2.5, default start + {count} random starts (seed {seed}):")
    for cfg in ("experimental", "example"):
        p = problem_from_config(ROOT / "configs" / f"{cfg}.yaml")
        starts = [p.start_vector()] + nlp.random_starts(p, count, seed)
        for label, opts in (("GN 100 it, exact polish (default)", {}),
                            ("exact + GN fallback", {"strategy": "exact-first"}),
                            ("exact only", {"strategy": "exact-first", "fallback": False}),
                            ("gauss-newton only", {"pi_hessian": "gauss-newton"})):
            pis, ts, opt, its = [], [], 0, []
            for G0 in starts:
                q = _replace(p, start=p.loop.gains_dict(G0))
                t0 = time.perf_counter()
                r = nlp.solve(q, **opts)
                ts.append(time.perf_counter() - t0)
                pis.append(r.pi if r.status in ("optimal", "feasible") else np.inf)
                opt += r.status == "optimal"
                its.append(r.iterations)
            pis = np.array(pis)
            print(f"  {cfg:12s} {label:33s} optimal {opt:2d}/{len(starts)}  PI median {np.median(pis):8.4g} "
                  f"min {pis.min():8.4g} max {pis.max():9.4g}  time median {statistics.median(ts):.3f} s "
                  f"total {sum(ts):6.2f} s  iterations median {statistics.median(its):.0f}", flush=True)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--modes", default="3,4,6,8,10,14,20")
    ap.add_argument("--skip-modes", action="store_true")
    ap.add_argument("--formulations", action="store_true", help="also compare the formulation variants")
    ap.add_argument("--pi-hessian-starts", type=int, default=0, metavar="N",
                    help="also compare exact vs Gauss-Newton PI Hessians over N random starts")
    a = ap.parse_args(argv)
    bench_thesis(a.repeats)
    if a.formulations:
        bench_formulations()
    if a.pi_hessian_starts:
        bench_pi_hessian(a.pi_hessian_starts)
    if not a.skip_modes:
        bench_modes([int(m) for m in a.modes.split(",")], max(1, a.repeats // 2))


if __name__ == "__main__":
    sys.exit(main())
