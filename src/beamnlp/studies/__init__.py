"""The studies: each runs its computations and returns a typed result (a dataclass).

Layer: design / sim / diagnosis -> **studies** -> reports -> commands. A study never writes
Markdown; ``beamnlp.reports.<name>.write(result, out_dir)`` renders its result, and
``beamnlp.commands.<name>`` parses arguments, runs the study and its report and picks the exit
code from the result (``result.passed``).

Each study module has ``run(config_path, *, executor=None, progress=True) -> <Name>Result``:
``thesis``, ``responses``, ``robust``, ``ist`` (and ``compare``).
"""
from __future__ import annotations

from dataclasses import dataclass

__all__ = ["ExecutorSettings"]


@dataclass(frozen=True)
class ExecutorSettings:
    """Where a study's batches run (``beamnlp.executor.run_batch``): ``workers`` processes
    (1 = serial) or the Dask ``scheduler``; None = the environment, then the default."""

    workers: int | None = None
    scheduler: str | None = None

    @classmethod
    def of(cls, executor) -> "ExecutorSettings":
        """``executor`` as settings (None: the defaults)."""
        return executor if isinstance(executor, cls) else cls()


def executor_from_config(path, data: dict) -> ExecutorSettings:
    """The ``executor: {workers, scheduler}`` block of a study config (``data``, read from
    ``path``), validated by ``beamnlp.executor``'s checks: a bad value is a ConfigError naming
    the file and key (exit 2). No block: the defaults."""
    from ..config import Ctx, check_keys
    from ..errors import ConfigError
    from ..executor import ExecutorError, check_scheduler, check_workers

    block = data.get("executor")
    if block is None:
        return ExecutorSettings()
    ex = check_keys(block, {"workers", "scheduler"}, Ctx(path).sub("executor"))
    try:
        return ExecutorSettings(check_workers(ex.get("workers"), "executor.workers"),
                                check_scheduler(ex.get("scheduler"), "executor.scheduler"))
    except ExecutorError as exc:
        raise ConfigError(str(exc), file=str(path), key=exc.key) from None
