"""Is the default design the best known? (issue 14, "Best known, by default").

For each config: the default ``beamnlp design`` answer (design/multistart.py), then N seeded
random starts (``nlp.random_starts``, seed 1000, disjoint from the design's own seed 0) of
every solver of the project, one solve per start. Prints, per config, the default's PI and
status, the best successful PI of each solver's random starts, the best known (the lowest
of all, the default included) and the gap of the default to it. Target: gap <= 2 %.

    PYTHONPATH=src python benchmarks/bench_best_known.py [--starts 100] [--solvers ipopt,reference,scipy]
        [--workers N] [CONFIG ...]

Default configs: configs/experimental.yaml, configs/example.yaml, configs/partial_min_pi.yaml.
Wall times are the machine's at the time (say whether it was shared).
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = [ROOT / "configs" / n for n in ("experimental.yaml", "example.yaml", "partial_min_pi.yaml")]


#: the solver options that make a bench run plain (see ``main``)
PLAIN = {"ipopt": {"stall_iterations": None, "stall_valid_iterations": None}}


def main(argv=None):
    from beamnlp.design.multistart import Start, multistart, objective_value, run_starts
    from beamnlp.design.nlp import random_starts
    from beamnlp.design.problem import problem_from_config

    ap = argparse.ArgumentParser()
    ap.add_argument("configs", nargs="*", default=[str(c) for c in CONFIGS])
    ap.add_argument("--starts", type=int, default=100)
    ap.add_argument("--seed", type=int, default=1000)
    ap.add_argument("--solvers", default="ipopt,reference,scipy")
    ap.add_argument("--solver-starts", default="",
                    help="per-solver start counts overriding --starts, e.g. scipy=20 (scipy is the slow one)")
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    rows = []
    for cfg in a.configs:
        p = problem_from_config(cfg)
        t0 = time.perf_counter()
        d = multistart(p, executor=a.workers)
        t_default = time.perf_counter() - t0
        row = {"config": cfg, "default": {"status": d.status, "pi": d.pi, "wall_s": t_default,
                                          "starts": d.extra["multistart"]["n_starts"]}, "solvers": {}}
        best = objective_value(d) if d.success else np.inf
        starts = [Start("random", G, f"bench random {k}") for k, G in enumerate(random_starts(p, a.starts, a.seed))]
        per = {k: int(v) for k, v in (kv.split("=") for kv in a.solver_starts.split(",") if kv)}
        for s in a.solvers.split(","):
            t0 = time.perf_counter()
            # plain runs: no iteration cap and no stall stop (a multistart's random starts get the
            # stop's second rule by default, multistart.RANDOM_START_STALL_VALID)
            res = run_starts(p, starts[:per.get(s, a.starts)], solver=s, executor=a.workers, desc=f"bench {s}",
                             options=PLAIN.get(s))
            ok = [r for r in res if r.success and np.isfinite(r.pi)]
            pis = sorted(r.pi for r in ok)
            row["solvers"][s] = {"n": len(res), "successes": len(ok), "optimal": sum(r.status == "optimal" for r in res),
                                 "pi_min": pis[0] if pis else None,
                                 "pi_median": float(np.median(pis)) if pis else None,
                                 "wall_s": time.perf_counter() - t0}
            if pis:
                best = min(best, pis[0])
        row["best_known"] = best
        row["gap_percent"] = 100.0 * (d.pi - best) / best if d.success and np.isfinite(best) else None
        rows.append(row)
        print(f"{Path(cfg).name}: default {d.status} PI {d.pi:.5g} ({row['default']['starts']} starts, "
              f"{t_default:.1f} s); " + "; ".join(
                  f"{s}: {v['successes']}/{v['n']} ok, {v['optimal']} optimal, best {v['pi_min'] if v['pi_min'] is None else round(v['pi_min'], 4)}, "
                  f"{v['wall_s']:.0f} s" for s, v in row["solvers"].items())
              + f"; best known {best:.5g}; default gap {row['gap_percent'] if row['gap_percent'] is None else round(row['gap_percent'], 2)} %",
              flush=True)
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=1, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
