"""Diagnose every case of a blind set, then score against the answers:

    python benchmarks/blind/score.py configs/blind/eval.yaml [--root DIR] [--rescore]
                                     [--workers N] [--scheduler ADDRESS]

The diagnosis runs on ROOT/<name>/cases only (the answers are read afterwards). Per-case
results -> ROOT/<name>/results/, summary -> ROOT/<name>/score.txt and score.json.
``--rescore`` re-scores the stored results without re-running the diagnosis.
The cases are one batch of independent tasks (docs/batches.md): ``--workers 1`` serial,
``--workers N`` a local process pool (default: $BEAMNLP_WORKERS, else the machine's cores),
``--scheduler ADDRESS`` (or $BEAMNLP_DASK_SCHEDULER) a Dask cluster, ``local:N`` a LocalCluster
of N workers. The results are the same on every backend.
"""
import argparse
import json
import sys
import time
from pathlib import Path

from beamnlp.diagnosis.blind import diagnose_all, format_score, load_config, score
from beamnlp.executor import ExecutorError, check_scheduler, check_workers, dask_available
from beamnlp.jsonio import write_json


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config")
    ap.add_argument("--root", default="results/diagnosis/blind")
    ap.add_argument("--rescore", action="store_true")
    ap.add_argument("--only", help="comma-separated case names (dev iteration; not for the eval score)")
    ap.add_argument("--workers", default=None, help="processes for the cases (1 = serial; default: the cores)")
    ap.add_argument("--scheduler", default=None, help="Dask scheduler address (tcp://host:8786, local:N)")
    a = ap.parse_args(argv)
    try:
        workers = check_workers(a.workers, "--workers")
        scheduler = check_scheduler(a.scheduler, "--scheduler")
    except ExecutorError as exc:
        ap.error(f"{exc.key}: {exc}")
    if scheduler is not None and not dask_available():
        ap.error("--scheduler needs Dask, which is not installed: pip install 'beamnlp[dask]'")
    cfg = load_config(a.config)
    root = Path(a.root) / cfg["name"]
    t0 = time.perf_counter()
    if a.rescore:
        results = {p.stem: json.loads(p.read_text()) for p in sorted((root / "results").glob("case_*.json"))}
    else:
        results = diagnose_all(root / "cases", root / "results",
                               progress=lambda m: print(m, file=sys.stderr, flush=True),
                               only=a.only.split(",") if a.only else None, workers=workers, scheduler=scheduler)
    s = score(results, root / "answers.json")
    txt = format_score(s)
    if not a.rescore:
        txt += f"\n\nwall time {time.perf_counter() - t0:.0f} s for {len(results)} cases"
    print(txt)
    (root / "score.txt").write_text(f"blind set '{cfg['name']}' (seed {cfg['seed']})\n" + txt + "\n")
    write_json(root / "score.json", s)


if __name__ == "__main__":
    main()
