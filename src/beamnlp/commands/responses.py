"""The thesis's manoeuvres (impulse, 45 deg slew) for its min-norm and min-sensitivity designs, into --out DIR.

Designs both presets at b = 2.5 with the reference iterator (configs/thesis/), simulates the
open-loop and closed-loop tip impulse and the 45 deg slew on the linear model, and writes
report.md (peak and RMS torque), results.json and the figures (Figs. 7.3-7.22 analogues).
Exit 1 when a design failed (it is not simulated; report and results.json name it).
"""
from __future__ import annotations

from pathlib import Path

from .. import default_config


def add_arguments(p):
    p.add_argument("--out", default="results/responses")
    p.add_argument("--configs", default=default_config("thesis"), help="folder of the thesis design configs")
    p.add_argument("--quick", action="store_true", help="(same run; accepted for the study driver)")


def run(args) -> int:
    from ..design.problem import problem_from_config
    from ..errors import ConfigError
    from ..outputs import staged_dir
    from ..reports import responses as report
    from ..studies import responses as study

    configs = Path(args.configs)
    if not configs.is_dir():
        raise ConfigError("folder not found", file=str(configs), key="--configs")
    for path in study.config_paths(configs):     # bad configs: exit 2 before --out is touched
        problem_from_config(path)
    result = study.run(configs)
    with staged_dir(args.out) as tmp:   # the report appears only when the study ends
        report.write(result, tmp)
    return 0 if result.passed else 1
