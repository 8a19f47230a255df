"""Generate a blind case set: python benchmarks/blind/generate.py configs/blind/dev.yaml [--root DIR]

Writes ROOT/<name>/cases/case_XX/ (experiment files + case.yaml, no answers) and the answers
to ROOT/<name>/answers.json, outside the cases directory. ROOT defaults to results/diagnosis/blind.
"""
import argparse
import sys
from pathlib import Path

from beamnlp.diagnosis.blind import generate, load_config


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config")
    ap.add_argument("--root", default="results/diagnosis/blind")
    a = ap.parse_args(argv)
    cfg = load_config(a.config)
    root = Path(a.root) / cfg["name"]
    names = generate(cfg, root / "cases", root / "answers.json")
    print(f"{len(names)} cases -> {root / 'cases'}; answers -> {root / 'answers.json'}", file=sys.stderr)


if __name__ == "__main__":
    main()
