"""Benchmarks of the IPOPT design (not tests: nothing here asserts on time).

Issue 14's speed rows, as medians of ``--repeats`` runs in one process (every solve under
single-threaded BLAS, as ``nlp.solve`` runs itself), each through the public API so that it
measures whatever the default path is:

1. the default design of configs/experimental.yaml and configs/example.yaml:
   ``solvers.solve(problem_from_config(cfg))`` (multistart included when the default has one);
   target <= 2 s;
2. an 11-point sweep of b = 1.0 ... 3.5 on configs/experimental.yaml with continuation
   (``beamnlp.design.sweep.sweep`` when it exists; 'n/a' otherwise); target <= 5 s;
3. the exact-integral 20-mode design (experimental motor, the constraint set of
   configs/experimental.yaml; ``solve`` designs it by continuation in model order, 3 -> 10 ->
   20 modes, ``nlp.order_ladder``); target <= 3 s, ending ``optimal``; baseline: the direct
   run (``order_continuation: false``);
4. the growth table for 3, 6, 10, 15, 20 modes: time per design, status, iterations, ms per
   iteration, and the fitted time ~ N^k (N = closed-loop state dimension, log-log least
   squares); above 6 modes the design goes through coarser models (the row names them), so
   its iterations and ms per iteration are over all of its stages.

Before them, the rows a user waits for from a shell (``--skip-fresh`` skips them): each a new
process, timed from its start to its exit, median of ``--repeats``:

* ``beamnlp design CONFIG`` (``python -m beamnlp design CONFIG --quiet --json F``: imports, the
  local pool's start, the multistart, the JSON, the exit) on configs/experimental.yaml,
  configs/example.yaml and configs/partial_min_pi.yaml, target <= 2 s; beside it, in the same
  run and alternating with it, the pool's workers spawned instead of forked
  (``BEAMNLP_POOL_START=spawn``, every session before the twelfth), and their ratio;
* ``beamnlp design configs/experimental_20_modes.yaml --single`` (the 20-mode design of row 3
  in a new process), target <= 3 s, ending ``optimal``; and without ``--single`` (its
  multistart), no target;
* the 11-point sweep of row 2 in a new process (``python -c`` through the public API), target
  <= 5 s.

Every row prints IPOPT's own time (its algorithm and CasADi's glue) beside the time in the
function evaluations (the numpy callbacks), from the result's ``extra``.

Rows 1 and 2 also print a baseline measured in the same run: the same path without the stall
stop of a multistart's runs and without the chain's cap on the reference iterator's stage two
(``--no-baseline`` skips it), and the ratio baseline / default; for row 1 the default and the
baseline runs alternate, so that a drift of the machine's speed does not bias the ratio.

Usage: python benchmarks/bench_design.py [--repeats 3] [--modes 3,6,10,15,20] [--skip-modes]
       [--skip-sweep] [--skip-fresh] [--no-baseline] [--reference] [--formulations] [--pi-hessian-starts 9]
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
SWEEP_B = [1.0 + 0.25 * i for i in range(11)]


def _median_time(problem, solver, repeats, options=None):
    """Median wall time; every solver under single-threaded BLAS (what nlp.solve uses itself)."""
    from beamnlp.design.nlp_threads import single_thread_blas
    times, res = [], None
    for _ in range(repeats):
        with single_thread_blas():
            t0 = time.perf_counter()
            res = solve(problem, solver, **(options or {}))
            times.append(time.perf_counter() - t0)
    return statistics.median(times), res


def _split(res) -> str:
    ex = res.extra
    if "time_ipopt_itself_s" not in ex:
        return ""
    return (f"IPOPT itself {ex['time_ipopt_itself_s']:.3f} s, function evaluations "
            f"{ex['time_function_evaluations_s']:.3f} s, {ex.get('total_iterations', res.iterations)} "
            f"iterations, {ex.get('starts', 1)} start(s)")


def _row(label, t, res, target):
    ok = "met" if t <= target and res.success else "NOT met"
    print(f"  {label:34s} {t:8.3f} s  {res.status:9s} PI {res.pi:9.4g}  max Re {res.max_real:.5g}  "
          f"(target <= {target:g} s: {ok})")
    sp = _split(res)
    if sp:
        print(f"  {'':34s} last run: {sp}")


def _median_multistart(problem, repeats, options=None):
    """Median wall time of ``beamnlp design``'s path, the default multistart (its starts one
    batch of the local pool, which the first call below has started: a warm pool, as in a
    study; a fresh ``beamnlp design`` process adds the pool's start, printed separately)."""
    from beamnlp.design.multistart import multistart
    times, res = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        res = multistart(problem, options=options)
        times.append(time.perf_counter() - t0)
    return statistics.median(times), res


def _baseline(problem):
    """(problem, options) of the default multistart without the savings of the seventh and
    eighth sessions: no stall stop (``stall_iterations: null``, ``stall_valid_iterations: null``)
    and the chain's reference iterator with its full stage two (``reference: {max_iter_pi: 400}``,
    the iterator's default)."""
    so = dict(problem.solver_options)
    so["reference"] = {**(so.get("reference") or {}), "max_iter_pi": 400}
    return replace(problem, solver_options=so), NO_STALL


#: both rules of the stall stop off (``nlp_callbacks.StallStop``)
NO_STALL = {"stall_iterations": None, "stall_valid_iterations": None}


def _fresh(argv, env_extra=None, json_path=None):
    """(wall time from start to exit, the result JSON or None, return code) of a new process."""
    import json
    import os
    import subprocess

    env = {**os.environ, **(env_extra or {})}
    if json_path is not None and os.path.exists(json_path):
        os.remove(json_path)
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, *argv], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                       text=True)
    t = time.perf_counter() - t0
    res = None
    if json_path is not None and os.path.exists(json_path):
        with open(json_path) as fh:
            res = json.load(fh)
    if r.returncode not in (0, 1):
        print(f"    (exit {r.returncode}: {r.stderr.strip().splitlines()[-1:]})")
    return t, res, r.returncode


SWEEP_SCRIPT = """
import sys
from beamnlp.design.problem import problem_from_config
from beamnlp.design.sweep import sweep
if __name__ == "__main__":
    p = problem_from_config(sys.argv[1])
    out = sweep(p, "max_real", [-(1.0 + 0.25 * i) for i in range(11)])
    print(" ".join(f"{pt.result.pi:.4g}" for pt in out.points))
"""


def bench_fresh(repeats: int, baseline: bool = True):
    import os
    import tempfile

    tmp = tempfile.mkdtemp(prefix="bench_fresh_")
    out = os.path.join(tmp, "d.json")
    print(f"a new process, start to exit (what a user waits for from a shell), median of {repeats}:")
    for cfg in ("experimental", "example", "partial_min_pi"):
        argv = ["-m", "beamnlp", "design", str(ROOT / "configs" / f"{cfg}.yaml"), "--quiet", "--json", out]
        times, tb, last = [], [], None
        for k in range(repeats):
            order = ("default", "spawn") if k % 2 == 0 else ("spawn", "default")
            for name in order if baseline else ("default",):
                t, res, _ = _fresh(argv, {"BEAMNLP_POOL_START": "spawn"} if name == "spawn" else None, out)
                (times if name == "default" else tb).append(t)
                if name == "default":
                    last = res
        t = statistics.median(times)
        ok = "met" if t <= 2.0 and last and last["status"] in ("optimal", "feasible") else "NOT met"
        status, pi = (last["status"], last["pi"]) if last else ("no result", float("nan"))
        line = f"  beamnlp design configs/{cfg}.yaml  {t:6.3f} s  {status:9s} PI {pi:9.4g}  (target <= 2 s: {ok})"
        if baseline:
            tbm = statistics.median(tb)
            line += f";  workers spawned: {tbm:.3f} s, ratio {tbm / t:.2f}x"
        print(line, flush=True)
    cfg20 = str(ROOT / "configs" / "experimental_20_modes.yaml")

    def median_of(argv):
        """(median wall time, the last run's result JSON or None) of ``repeats`` new processes."""
        runs = [_fresh(argv, None, out) for _ in range(repeats)]
        return statistics.median(t for t, _, _ in runs), runs[-1][1]

    def shown(res):
        return f"{res['status'] if res else 'no result':9s} PI {res['pi'] if res else float('nan'):9.4g}"

    t, last = median_of(["-m", "beamnlp", "design", cfg20, "--single", "--quiet", "--json", out])
    ok = "met" if t <= 3.0 and last and last["status"] == "optimal" else "NOT met"
    print(f"  beamnlp design configs/experimental_20_modes.yaml --single  {t:6.3f} s  {shown(last)}  "
          f"(target <= 3 s, optimal: {ok})", flush=True)
    t, last = median_of(["-m", "beamnlp", "design", cfg20, "--quiet", "--json", out])
    print(f"  beamnlp design configs/experimental_20_modes.yaml (its multistart: coarse starts, refinement)  "
          f"{t:6.3f} s  {shown(last)}", flush=True)
    script = os.path.join(tmp, "sweep.py")
    with open(script, "w") as fh:
        fh.write(SWEEP_SCRIPT)
    times = [_fresh([script, str(ROOT / "configs" / "experimental.yaml")])[0] for _ in range(repeats)]
    t = statistics.median(times)
    print(f"  11-point b sweep, configs/experimental.yaml, in a new process  {t:6.3f} s  "
          f"(target <= 5 s: {'met' if t <= 5.0 else 'NOT met'})", flush=True)


def bench_default(repeats: int, reference: bool = False, baseline: bool = True):
    from beamnlp.executor import pool_start_method, run_batch
    method = pool_start_method()                        # before the pool's own thread exists
    t0 = time.perf_counter()
    run_batch(abs, [-1, -2], progress=False)            # the pool starts
    print(f"local pool start ({method}): {time.perf_counter() - t0:.3f} s")
    print(f"default design (`beamnlp design`: design.multistart.multistart on a warm pool), median of {repeats}:")
    for cfg in ("experimental", "example"):
        p = problem_from_config(ROOT / "configs" / f"{cfg}.yaml")
        if not baseline:
            t, r = _median_multistart(p, repeats)
            _row(f"{cfg} ({p.solver}, {r.extra['multistart']['n_starts']} starts)", t, r, 2.0)
        else:
            # interleaved (default, baseline, baseline, default, ...), so that a drift of the
            # machine's speed during the run does not bias the ratio
            pb, ob = _baseline(p)
            runs = {"default": (p, None), "baseline": (pb, ob)}
            times, last = {"default": [], "baseline": []}, {}
            for k in range(repeats):
                for name in (("default", "baseline") if k % 2 == 0 else ("baseline", "default")):
                    tt, last[name] = _median_multistart(runs[name][0], 1, runs[name][1])
                    times[name].append(tt)
            t, tb = statistics.median(times["default"]), statistics.median(times["baseline"])
            r, rb = last["default"], last["baseline"]
            _row(f"{cfg} ({p.solver}, {r.extra['multistart']['n_starts']} starts)", t, r, 2.0)
            print(f"  {cfg + ' (baseline: no stall stops, full chain)':34s} {tb:8.3f} s  {rb.status:9s} PI {rb.pi:9.4g}"
                  f"   ratio baseline / default = {tb / t:.2f}x (interleaved runs)")
        t1, r1 = _median_time(p, p.solver, repeats)
        print(f"  {cfg + ' (one run, small start)':34s} {t1:8.3f} s  {r1.status:9s} PI {r1.pi:9.4g}")
        if reference:
            t_ref, r_ref = _median_time(p, "reference", repeats)
            print(f"  {cfg + ' (reference)':34s} {t_ref:8.3f} s  {r_ref.status:9s} PI {r_ref.pi:9.4g}")


def bench_sweep(repeats: int, baseline: bool = True):
    try:
        from beamnlp.design.sweep import sweep
    except ImportError:
        print("11-point b sweep with continuation: n/a (beamnlp.design.sweep is not on this branch)")
        return
    p = problem_from_config(ROOT / "configs" / "experimental.yaml")

    def timed(options):
        times, out = [], None
        for _ in range(repeats):
            t0 = time.perf_counter()
            out = sweep(p, "max_real", [-b for b in SWEEP_B], options=options)
            times.append(time.perf_counter() - t0)
        return statistics.median(times), out

    t, out = timed(None)
    ok = "met" if t <= 5.0 else "NOT met"
    print(f"11-point b sweep (b = {SWEEP_B[0]} ... {SWEEP_B[-1]}) with continuation, median of {repeats}: "
          f"{t:.3f} s (target <= 5 s: {ok})")
    print("  min PI: " + ", ".join(f"b={-pt.value:g} {pt.result.pi:.4g} {pt.result.status}" for pt in out.points))
    if baseline:
        tb, outb = timed(NO_STALL)
        print(f"  baseline (no stall stops): {tb:.3f} s, ratio baseline / default = {tb / t:.2f}x")
        print("  min PI: " + ", ".join(f"b={-pt.value:g} {pt.result.pi:.4g} {pt.result.status}" for pt in outb.points))


def _modes_problem(base, n):
    plant = preset("experimental", integrals="exact", count=n)
    return replace(base, loops=[ClosedLoop(plant, base.loop.structure)])


def bench_modes(modes, repeats: int, baseline: bool = True):
    base = problem_from_config(ROOT / "configs" / "experimental.yaml")
    cons = [k for k, v in (("window", base.estimator_window), ("floor", base.min_imag_lowest)) if v is not None]
    rows = []
    print(f"IPOPT min-PI design, exact integrals, b = 2.5, constraints of configs/experimental.yaml "
          f"({', '.join(cons) or 'max_real only'}; solver_options {base.solver_options or {}}), median of {repeats}:")
    print("  modes  states  time/design (s)  status     PI          iterations  ms/iteration  "
          "IPOPT itself (s)  function evals (s)")
    res = {}
    for n in modes:
        p = _modes_problem(base, n)
        t, r = _median_time(p, "ipopt", repeats)
        N = p.loop.n_states
        it = r.extra.get("total_iterations", r.iterations)
        per = t / max(1, it)
        rows.append((N, t, per))
        res[n] = (t, r)
        oc = r.extra.get("order_continuation")
        how = "  modes " + " -> ".join(str(st["modes"]) for st in oc["stages"]) if oc else "  direct"
        print(f"  {n:5d}  {N:6d}  {t:15.3f}  {r.status:9s} {r.pi:11.4g}  {it:10d}  {1e3 * per:12.2f}  "
              f"{r.extra.get('time_ipopt_itself_s', float('nan')):16.3f}  "
              f"{r.extra.get('time_function_evaluations_s', float('nan')):18.3f}{how}", flush=True)
    if len(rows) >= 2:
        N, t, per = np.array(rows).T
        k = np.polyfit(np.log(N), np.log(t), 1)[0]
        k1 = np.polyfit(np.log(N), np.log(per), 1)[0]
        print(f"  fitted growth: time per design ~ N^{k:.2f}, time per iteration ~ N^{k1:.2f} "
              f"(N = closed-loop state dimension)")
    if 20 in res:
        t, r = res[20]
        ok = "met" if t <= 3.0 and r.status == "optimal" else "NOT met"
        print(f"exact-integral 20-mode design: {t:.3f} s, {r.status} (target <= 3 s, optimal: {ok})")
        if baseline:
            # the baseline: the same design without the continuation in model order (one run
            # on the 20-mode plant from the start), as every session before the eleventh
            tb, rb = _median_time(_modes_problem(base, 20), "ipopt", repeats, {"order_continuation": False})
            print(f"  baseline (direct, order_continuation: false): {tb:.3f} s, {rb.status} PI {rb.pi:.4g}, "
                  f"{rb.extra.get('total_iterations', rb.iterations)} iterations; ratio baseline / default = "
                  f"{tb / t:.2f}x")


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
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--modes", default="3,6,10,15,20")
    ap.add_argument("--skip-modes", action="store_true")
    ap.add_argument("--skip-sweep", action="store_true")
    ap.add_argument("--skip-fresh", action="store_true", help="skip the new-process rows")
    ap.add_argument("--no-baseline", action="store_true",
                    help="skip the baseline rows (the default without the stall stop and the chain cap)")
    ap.add_argument("--reference", action="store_true", help="also time the reference iterator")
    ap.add_argument("--formulations", action="store_true", help="also compare the formulation variants")
    ap.add_argument("--pi-hessian-starts", type=int, default=0, metavar="N",
                    help="also compare exact vs Gauss-Newton PI Hessians over N random starts")
    a = ap.parse_args(argv)
    if not a.skip_fresh:
        bench_fresh(a.repeats, not a.no_baseline)
    bench_default(a.repeats, a.reference, not a.no_baseline)
    if not a.skip_sweep:
        bench_sweep(a.repeats, not a.no_baseline)
    if a.formulations:
        bench_formulations()
    if a.pi_hessian_starts:
        bench_pi_hessian(a.pi_hessian_starts)
    if not a.skip_modes:
        bench_modes([int(m) for m in a.modes.split(",")], a.repeats, not a.no_baseline)


if __name__ == "__main__":
    sys.exit(main())
