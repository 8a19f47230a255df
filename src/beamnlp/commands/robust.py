"""The deadband- and noise-robust design study into --out DIR (default results/robust).

Designs configs/robust.yaml with IPOPT, verifies it and the thesis-style designs in the
nonlinear simulator on the rig, maps the frontier, and writes report.md, design.json,
results.json and figures. Exit 1 when the robust design misses a criterion.
"""
from __future__ import annotations

from pathlib import Path

from .. import default_config


def add_arguments(p):
    p.add_argument("--config", default=default_config("robust.yaml"), help="robust design config")
    p.add_argument("--configs", default=None, help="folder of the thesis-style design configs "
                   "(default: the robust config's folder)")
    p.add_argument("--out", default="results/robust")
    p.add_argument("--quick", action="store_true", help="one noise seed, no frontier")
    from . import _executor
    _executor.add_arguments(p)


def run(args) -> int:
    from ..design.problem import problem_from_config
    from ..errors import ConfigError
    from ..outputs import staged_dir
    from ..reports import robust as report
    from ..studies import ExecutorSettings
    from ..studies import robust as study
    from . import _executor

    cfg = Path(getattr(args, "config", None) or default_config("robust.yaml"))
    if not cfg.is_file():
        raise ConfigError("file not found", file=str(cfg))
    cdir = Path(getattr(args, "configs", None) or cfg.parent)
    if not cdir.is_dir():
        raise ConfigError("folder not found", file=str(cdir), key="--configs")
    problem_from_config(cfg)            # bad config: exit 2 before --out is touched
    for name in ("experimental.yaml", "partial_min_pi.yaml", "partial_max_stiffness.yaml"):
        problem_from_config(cdir / name)
    workers, scheduler = _executor.settings(args, cfg)
    result = study.run(cfg, configs=cdir, quick=bool(getattr(args, "quick", False)),
                       executor=ExecutorSettings(workers, scheduler))
    with staged_dir(args.out) as tmp:   # the report appears only when the study ends
        report.write(result, tmp)
    return 0 if result.passed else 1
