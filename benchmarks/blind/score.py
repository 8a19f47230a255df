"""Diagnose every case of a blind set, then score against the answers:

    python benchmarks/blind/score.py configs/blind/eval.yaml [--root DIR] [--rescore]

The diagnosis runs on ROOT/<name>/cases only (the answers are read afterwards). Per-case
results -> ROOT/<name>/results/, summary -> ROOT/<name>/score.txt and score.json.
``--rescore`` re-scores the stored results without re-running the diagnosis.
"""
import argparse
import json
import sys
import time
from pathlib import Path

from beamnlp.diagnosis.blind import diagnose_all, format_score, load_config, score
from beamnlp.jsonio import write_json


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config")
    ap.add_argument("--root", default="results/diagnosis/blind")
    ap.add_argument("--rescore", action="store_true")
    ap.add_argument("--only", help="comma-separated case names (dev iteration; not for the eval score)")
    a = ap.parse_args(argv)
    cfg = load_config(a.config)
    root = Path(a.root) / cfg["name"]
    t0 = time.perf_counter()
    if a.rescore:
        results = {p.stem: json.loads(p.read_text()) for p in sorted((root / "results").glob("case_*.json"))}
    else:
        results = diagnose_all(root / "cases", root / "results",
                               progress=lambda m: print(m, file=sys.stderr, flush=True),
                               only=a.only.split(",") if a.only else None)
    s = score(results, root / "answers.json")
    txt = format_score(s)
    if not a.rescore:
        txt += f"\n\nwall time {time.perf_counter() - t0:.0f} s for {len(results)} cases"
    print(txt)
    (root / "score.txt").write_text(f"blind set '{cfg['name']}' (seed {cfg['seed']})\n" + txt + "\n")
    write_json(root / "score.json", s)


if __name__ == "__main__":
    main()
