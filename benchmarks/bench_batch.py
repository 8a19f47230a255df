"""Benchmark: the batches of independent runs on 1 worker, 2 workers and a Dask LocalCluster(2).

    PYTHONPATH=src python benchmarks/bench_batch.py [--repeat N] [--starts N] [--seeds N] [--no-blind]
        [--blind-cases DIR] [--blind-n N] [--blind-repeat N] [--only compare,robust,blind,trivial]
    PYTHONPATH=src python benchmarks/bench_batch.py --main-job    # beamnlp study, 1 worker vs 2

In one run, for each backend (``workers=1`` in-process, ``workers=2`` local spawn pool, a
``LocalCluster(n_workers=2)`` started here):

* ``compare``: ``run_comparison`` with ``quick=True`` (the experimental preset's thesis case,
  one sweep point and ``--starts`` random starts, x 3 solvers), the batch ``beamnlp compare
  --quick`` runs;
* ``robust``: the robust verification batch (``studies.robust._sim_task``): the committed
  robust design (results/robust/design.json) and Table 8.1 x 2 manoeuvres x ``--seeds`` noise
  seeds, nonlinear simulations on the rig;
* ``blind``: ``diagnose_all`` on the first ``--blind-n`` cases (default all 32) of a generated
  blind set (``--blind-cases``, default results/diagnosis/blind/eval/cases, made by ``python
  benchmarks/blind/generate.py configs/blind/eval.yaml``; when that folder is missing the eval set
  is generated into a temporary folder first, bit for bit the same cases), one diagnosis per
  task, timed ``--blind-repeat`` times (default 1); the per-case results go to a temporary folder;
* ``trivial``: 200 tasks that return at once, for the per-task overhead of each backend.

The pool and the cluster are started once before the timed batches (both stay warm between
batches, as in one ``beamnlp study``); their start-up times are printed separately.

Prints the load average before and after (the machine's other jobs: a load above the core
count means the timings are contended), median wall times over ``--repeat`` runs, ratios
against 1 worker, a check that the results are the same on every backend (wall-time fields
stripped), and the projection for
1000 blind cases on a 64-core Dask cluster: (measured cost of one blind case on 1 worker, from
the ``blind`` batch; with ``--no-blind``, the shared friction example standing in) x 1000 / 64 + 1000 x (per-task overhead on the
LocalCluster) / 64 + the fixed per-batch overhead on the LocalCluster.
"""
import argparse
import json
import shutil
import statistics
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _strip(x):
    if isinstance(x, dict):
        return {k: _strip(v) for k, v in x.items()
                if not (k in ("wall_time_s", "median_time_s", "wall_s") or k.endswith("_wall_s")
                        or (k.startswith("time_") and k.endswith("_s")))}
    if isinstance(x, list):
        return [_strip(v) for v in x]
    return x


def trivial(x):
    return x


def main_job(out_root: Path) -> int:
    """``beamnlp study`` (the main job) with 1 worker and with 2, each in a fresh process:
    wall times, and whether every JSON the two runs wrote is the same (wall-time fields and
    file paths stripped). Prints a table; 0 if the results agree."""
    import os
    import subprocess
    load0 = os.getloadavg()[0]
    walls, files = {}, {}
    for w in (1, 2):
        out = out_root / f"workers{w}"
        t0 = time.perf_counter()
        rc = subprocess.run([sys.executable, "-m", "beamnlp", "-q", "study", "--out", str(out), "--workers", str(w)],
                            stdout=subprocess.DEVNULL).returncode
        walls[w] = (time.perf_counter() - t0, rc)
        files[w] = {str(f.relative_to(out)): f for f in sorted(out.rglob("*.json"))}
        print(f"main job, {w} worker(s): exit {rc}, {walls[w][0]:.1f} s", file=sys.stderr, flush=True)

    def norm(path, root):
        text = path.read_text().replace(str(root), "OUT")
        return json.dumps(_strip(json.loads(text)), sort_keys=False)

    names = sorted(set(files[1]) | set(files[2]))
    differ = [n for n in names if n not in files[1] or n not in files[2]
              or norm(files[1][n], out_root / "workers1") != norm(files[2][n], out_root / "workers2")]
    print(f"bench_batch --main-job: load average (1 min) {load0:.2f} at the start, on {os.cpu_count()} cores")
    print("| main job (`beamnlp study`) | 1 worker | 2 workers | ratio 2 / 1 | same results |")
    print("|---|---|---|---|---|")
    print(f"| wall time | {walls[1][0]:.1f} s (exit {walls[1][1]}) | {walls[2][0]:.1f} s (exit {walls[2][1]}) | "
          f"{walls[2][0] / walls[1][0]:.2f} | {'yes' if not differ else 'NO'} ({len(names)} JSON files) |")
    for n in differ:
        print(f"  differs: {n}")
    return 0 if not differ else 1


def _robust_tasks(n_seeds):
    from beamnlp.design.problem import problem_from_config
    from beamnlp.loop.closedloop import Structure
    from beamnlp.studies.robust import MANOEUVRES, Candidate
    from beamnlp.studies.thesis_published import THESIS

    pr = problem_from_config(ROOT / "configs" / "robust.yaml")
    d = json.loads((ROOT / "results" / "robust" / "design.json").read_text())
    cands = [Candidate("robust", pr.loop.structure, d["gains"], shaper=pr.prefilter["omega_rad_s"]),
             Candidate("Table 8.1", Structure.named("full"), dict(THESIS["table_8_1"]))]
    return [(c, init, ref, s, None, False) for c in cands for _, init, ref in MANOEUVRES
            for s in range(1, n_seeds + 1)]


def _robust_metrics(out):
    return [m for _, m in out]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--starts", type=int, default=4)
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--no-blind", action="store_true", help="skip the blind batch (the projection then times "
                    "the shared friction example)")
    ap.add_argument("--blind-cases", default=str(ROOT / "results" / "diagnosis" / "blind" / "eval" / "cases"),
                    help="a generated blind set's cases folder (read only)")
    ap.add_argument("--blind-n", type=int, default=32, help="cases of the blind set in the batch")
    ap.add_argument("--blind-repeat", type=int, default=1, help="timed runs of the blind batch per backend")
    ap.add_argument("--only", default=None, help="comma-separated batches to time (default: all)")
    ap.add_argument("--main-job", action="store_true",
                    help="instead: the whole main job (beamnlp study) with 1 worker and with 2, and whether "
                         "their JSON results agree (several minutes)")
    a = ap.parse_args(argv)
    if a.main_job:
        with tempfile.TemporaryDirectory() as d:
            return main_job(Path(d))

    from dask.distributed import LocalCluster

    from beamnlp.design.problem import problem_from_config
    from beamnlp.diagnosis.blind import diagnose_all
    from beamnlp.executor import run_batch
    from beamnlp.studies.compare import run_comparison
    from beamnlp.studies.robust import _sim_task

    import os

    load0 = os.getloadavg()
    base = problem_from_config(ROOT / "configs" / "experimental.yaml")
    rtasks = _robust_tasks(a.seeds)
    t0 = time.perf_counter()
    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                           env={"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "BEAMNLP_WORKERS": "1"})
    cluster_start = time.perf_counter() - t0
    t0 = time.perf_counter()
    run_batch(_sim_task, rtasks[:2], workers=2, progress=False)      # spawns the kept pool, imports in it
    pool_start = time.perf_counter() - t0
    addr = cluster.scheduler_address
    import cloudpickle
    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    backends = (("1 worker", {"workers": 1}), ("2 workers", {"workers": 2}),
                ("LocalCluster(2)", {"scheduler": addr}))
    batches = {
        "compare": (lambda kw: run_comparison(base, quick=True, n_starts=a.starts, progress=False, **kw),
                    lambda out: out.to_json(), 3 * (2 + a.starts)),
        "robust": (lambda kw: run_batch(_sim_task, rtasks, progress=False, **kw), _robust_metrics, len(rtasks)),
        "trivial": (lambda kw: run_batch(trivial, range(200), progress=False, **kw), lambda out: out, 200),
    }
    tmp = None
    if not a.no_blind:
        src = Path(a.blind_cases)
        if not src.is_dir():
            from beamnlp.diagnosis.blind import generate, load_config

            tmp = Path(tempfile.mkdtemp(prefix="bench_blind_"))
            src = tmp / "eval" / "cases"
            t0 = time.perf_counter()
            generate(load_config(ROOT / "configs" / "blind" / "eval.yaml"), src, tmp / "eval" / "answers.json")
            print(f"bench_batch: {a.blind_cases} missing; generated configs/blind/eval.yaml into {src} "
                  f"({time.perf_counter() - t0:.0f} s)", file=sys.stderr, flush=True)
        names = sorted(p.name for p in src.iterdir() if (p / "case.yaml").is_file())[:a.blind_n]
        if not names:
            raise SystemExit(f"bench_batch: no blind cases in {src} (python benchmarks/blind/generate.py "
                             "configs/blind/eval.yaml)")
        tmp = tmp or Path(tempfile.mkdtemp(prefix="bench_blind_"))
        batches["blind"] = (lambda kw: diagnose_all(src, tmp / "results", progress=None, only=names, **kw),
                            lambda out: out, len(names))
    if a.only:
        batches = {b: v for b, v in batches.items() if b in a.only.split(",") or b == "trivial"}
    times = {b: {n: [] for n, _ in backends} for b in batches}
    same = {}
    for r in range(max(a.repeat, a.blind_repeat)):
        for b, (run, key, _) in batches.items():
            if r >= (a.blind_repeat if b == "blind" else a.repeat):
                continue
            ref = None
            for name, kw in backends:
                t0 = time.perf_counter()
                out = run(kw)
                times[b][name].append(time.perf_counter() - t0)
                j = json.dumps(_strip(key(out)))
                ref = j if ref is None else ref
                same.setdefault(b, True)
                same[b] = same[b] and j == ref
            print(f"repeat {r + 1}/{a.repeat}: {b} done", file=sys.stderr, flush=True)
    # fixed per-batch overhead on the cluster: one trivial task (connect, submit, gather)
    one = []
    for _ in range(5):
        t0 = time.perf_counter()
        run_batch(trivial, [0], scheduler=addr, progress=False)
        one.append(time.perf_counter() - t0)
    cluster.close()
    if tmp is not None:
        shutil.rmtree(tmp, ignore_errors=True)

    load1 = os.getloadavg()
    ncpu = os.cpu_count() or 1
    busy = load0[0] > 0.5 * ncpu
    print(f"bench_batch: medians over {a.repeat} runs (blind: {a.blind_repeat}); load average (1 min) "
          f"{load0[0]:.2f} before, {load1[0]:.2f} after (the bench's own included), on {ncpu} cores: "
          + ("other jobs were running before the start (timings contended)" if busy else "quiet at the start"))
    print(f"start-up, once per process and not in the batch times: LocalCluster(2) {cluster_start:.2f} s; "
          f"2-process pool incl. imports and 2 warm-up tasks {pool_start:.2f} s")
    print("| batch | tasks | " + " | ".join(n for n, _ in backends) + " | ratio 2 workers / 1 | ratio LocalCluster / 1 | same results |")
    print("|---|---|" + "---|" * (len(backends) + 3))
    med = {b: {n: statistics.median(v) for n, v in times[b].items()} for b in times}
    for b, (_, _, n) in batches.items():
        m = med[b]
        print(f"| {b} | {n} | " + " | ".join(f"{m[name]:.2f} s" for name, _ in backends)
              + f" | {m['2 workers'] / m['1 worker']:.2f} | {m['LocalCluster(2)'] / m['1 worker']:.2f} | "
              + ("yes" if same[b] else "NO") + " |")
    fixed = statistics.median(one)
    per_task = max(0.0, (med["trivial"]["LocalCluster(2)"] - fixed) / 199)
    print(f"LocalCluster per-task overhead: {per_task * 1e3:.2f} ms (200 trivial tasks {med['trivial']['LocalCluster(2)']:.2f} s, "
          f"fixed per batch {fixed:.2f} s)")
    if "robust" in med:
        rob = med["robust"]["1 worker"] / len(rtasks)
        print(f"robust verification: {rob:.3f} s per simulation task on 1 worker")
    n, cores = 1000, 64
    if "blind" in med:
        nb = batches["blind"][2]
        case = med["blind"]["1 worker"] / nb
        proj = case * n / cores + per_task * n / cores + fixed
        print(f"one blind case: {case:.1f} s on 1 worker (median batch of {nb} cases / {nb}); "
              f"on 2 workers {med['blind']['2 workers'] / nb:.1f} s per case, LocalCluster(2) "
              f"{med['blind']['LocalCluster(2)'] / nb:.1f} s per case")
        print(f"projection, {n} blind cases on a {cores}-core cluster: {case:.1f} s x {n} / {cores} + "
              f"{per_task * 1e3:.2f} ms x {n} / {cores} + {fixed:.2f} s = {proj:.0f} s ({proj / 60:.1f} min)")
    else:
        from beamnlp.diagnosis.core import Options, diagnose
        from beamnlp.experiment import load_experiment

        ex = ROOT.parent / "shared" / "examples" / "friction"
        fit, hold = load_experiment(ex / "p45.yaml"), load_experiment(ex / "slew30.yaml")
        t0 = time.perf_counter()
        diagnose([fit], [hold], options=Options()).result()
        case = time.perf_counter() - t0
        proj = case * n / cores + per_task * n / cores + fixed
        print(f"one diagnosis case (shared friction example, p45 fit, slew30 held out, stand-in for a blind case): {case:.1f} s")
        print(f"projection, {n} blind cases on a {cores}-core cluster: {case:.1f} s x {n} / {cores} + "
              f"{per_task * 1e3:.2f} ms x {n} / {cores} + {fixed:.2f} s = {proj:.0f} s ({proj / 60:.1f} min)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
