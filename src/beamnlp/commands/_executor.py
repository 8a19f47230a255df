"""``--workers`` / ``--scheduler`` and the configs' ``executor:`` block, for the commands that run batches.

Precedence: the command line, then the config's ``executor: {workers: N, scheduler: ADDRESS}``,
then the environment (``BEAMNLP_WORKERS``, ``BEAMNLP_DASK_SCHEDULER``), then the default (a
local process pool of the machine's cores). Bad values are a ConfigError naming the file and
key (exit 2). See docs/batches.md.
"""
from __future__ import annotations

from ..config import load_yaml
from ..errors import ConfigError
from ..executor import MAX_WORKERS, ExecutorError, check_scheduler, check_workers, dask_available, set_defaults
from ..studies import executor_from_config


def add_arguments(p):
    p.add_argument("--workers", default=None,
                   help=f"processes for the batches of independent runs (1 = serial, in this process; "
                        f"at most {MAX_WORKERS}; default: config executor.workers, $BEAMNLP_WORKERS, "
                        f"else the machine's cores)")
    p.add_argument("--scheduler", default=None,
                   help="run the batches on this Dask scheduler (tcp://host:8786; local:N starts a "
                        "LocalCluster of N workers); needs pip install 'beamnlp[dask]'; "
                        "default: config executor.scheduler, $BEAMNLP_DASK_SCHEDULER")


def from_config(path) -> tuple:
    """(workers, scheduler) of a config's executor block, (None, None) without one (validated by
    ``studies.executor_from_config``, the one reading of the block)."""
    if path is None:
        return None, None
    ex = executor_from_config(path, load_yaml(path))
    return ex.workers, ex.scheduler


def settings(args, config=None) -> tuple:
    """(workers, scheduler) for run_batch: CLI > config > (run_batch: env > default)."""
    try:
        w = check_workers(getattr(args, "workers", None), "--workers")
        s = check_scheduler(getattr(args, "scheduler", None), "--scheduler")
    except ExecutorError as exc:
        raise ConfigError(str(exc), key=exc.key) from None
    cw, cs = from_config(config)
    w = w if w is not None else cw
    s_key = "--scheduler" if s is not None else "executor.scheduler"
    s = s if s is not None else cs
    if s is not None and not dask_available():
        raise ConfigError("needs Dask, which is not installed: pip install 'beamnlp[dask]'",
                          file=None if s_key.startswith("--") else str(config), key=s_key)
    set_defaults(w, s)     # the batches the command runs without being told (e.g. the diagnosis's)
    return w, s


def argv(args) -> list:
    """The --workers/--scheduler options of ``args`` again, for a command that runs others (study)."""
    out = []
    if getattr(args, "workers", None) is not None:
        out += ["--workers", str(args.workers)]
    if getattr(args, "scheduler", None) is not None:
        out += ["--scheduler", str(args.scheduler)]
    return out
