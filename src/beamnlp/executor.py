"""One executor for every batch of independent runs: in-process, a local process pool, or Dask.

``run_batch(fn, tasks)`` calls ``fn(task)`` for every task and returns the results **in task
order**, wherever they ran:

* ``workers=1``: in this process, one after another (no pool, no pickling);
* ``workers=N`` (default: the cores this process may use): a local
  ``concurrent.futures.ProcessPoolExecutor`` of N processes, one BLAS thread each, started by
  ``fork`` on Linux when this process runs no other Python thread (the workers then inherit
  the imported modules and the loaded compiled kernels: no second import of numpy, scipy,
  casadi and numba per worker), else by ``spawn`` (``$BEAMNLP_POOL_START`` = ``fork`` |
  ``spawn`` | ``forkserver`` chooses; ``pool_start_method()``);
* ``scheduler=ADDRESS`` (or ``$BEAMNLP_DASK_SCHEDULER``): the same batch on a
  ``dask.distributed.Client(ADDRESS)``; ``scheduler="local:N"`` starts a ``LocalCluster`` of N
  single-threaded worker processes for the batch (tests, benchmarks). Dask is the optional
  extra ``pip install 'beamnlp[dask]'`` and is imported only here, only then.

Rules every batch follows (docs/batches.md):

* **Seeds come from the task's identity**, never from the order of execution: a task that
  needs randomness carries its own seed, e.g. ``task_seed(base_seed, key)``.
* **Faults**: a task that raises does not stop the batch; its slot in the result list holds a
  ``TaskError`` (key, inputs, error, traceback) and a warning names it. A Dask worker that dies
  has its tasks re-run by the scheduler. Ctrl-C (KeyboardInterrupt) cancels what is pending,
  stops the pool's processes and re-raises.
* **Progress**: a ``tqdm`` bar (done/total, rate, ETA) on stderr when it is a terminal and the
  batch lasts more than ``PROGRESS_DELAY_S``; otherwise one summary line per batch through
  ``logging`` (logger ``beamnlp.executor``).
* A task run inside a worker sees ``BEAMNLP_WORKERS=1``, so a batch nested in a task runs
  serially instead of oversubscribing the machine.

This module imports nothing from beamnlp but ``beamnlp.blas`` (the BLAS thread control, infrastructure
too): it sits beside the layers as infrastructure.
"""
from __future__ import annotations

import atexit
import hashlib
import logging
import os
import sys
import time
import traceback
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field

#: the largest --workers / executor.workers accepted
MAX_WORKERS = 1024
ENV_SCHEDULER = "BEAMNLP_DASK_SCHEDULER"
ENV_WORKERS = "BEAMNLP_WORKERS"
#: how the local pool starts its processes: ``auto`` (default: ``fork`` where that is safe,
#: else ``spawn``), ``fork``, ``spawn`` or ``forkserver``
ENV_POOL_START = "BEAMNLP_POOL_START"
POOL_START_METHODS = ("auto", "fork", "spawn", "forkserver")
PROGRESS_DELAY_S = 2.0
_BLAS_ENV = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")

log = logging.getLogger("beamnlp.executor")


class ExecutorError(ValueError):
    """Bad executor settings; ``key`` names the setting (``--workers``, ``executor.workers`` ...)."""

    def __init__(self, message: str, key: str):
        super().__init__(message)
        self.key = key


@dataclass
class TaskError:
    """The result slot of a task that raised: which task, with what inputs, and why."""

    index: int
    key: str
    inputs: str
    error: str
    traceback: str = ""
    exception: BaseException | None = field(default=None, repr=False, compare=False)

    def to_json(self) -> dict:
        return {"task_error": True, "index": self.index, "key": self.key, "inputs": self.inputs,
                "error": self.error}

    def __str__(self) -> str:
        return f"task {self.key} failed: {self.error} (inputs: {self.inputs})"


def task_seed(base_seed: int, *key) -> int:
    """A 32-bit seed from a base seed and a stable task key (strings, ints, floats, tuples).

    The same (base_seed, key) gives the same seed in every process and on every machine;
    nothing depends on when or where the task runs.
    """
    import numpy as np

    h = hashlib.sha256(repr(key).encode()).digest()
    words = [int.from_bytes(h[i:i + 4], "little") for i in range(0, 16, 4)]
    return int(np.random.SeedSequence(int(base_seed), spawn_key=words).generate_state(1)[0])


# ----------------------------------------------------------------------------- settings
def check_workers(value, key: str = "--workers"):
    """None or a positive int <= MAX_WORKERS (bools and floats rejected); ExecutorError otherwise."""
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, str)):
        raise ExecutorError(f"must be a positive integer <= {MAX_WORKERS}, got {value!r}", key)
    try:
        n = int(value)
    except ValueError:
        raise ExecutorError(f"must be a positive integer <= {MAX_WORKERS}, got {value!r}", key) from None
    if not 1 <= n <= MAX_WORKERS:
        raise ExecutorError(f"must be a positive integer <= {MAX_WORKERS}, got {value!r}", key)
    return n


def check_scheduler(value, key: str = "--scheduler"):
    """None or a non-empty address string ('tcp://host:8786', 'local:N')."""
    if value is None:
        return None
    if not isinstance(value, str) or not value.strip():
        raise ExecutorError("must be a Dask scheduler address such as tcp://host:8786 or local:N", key)
    value = value.strip()
    if value.startswith("local:"):
        check_workers(value[6:], key)
    return value


def default_workers() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


_DEFAULTS = {"workers": None, "scheduler": None}


def set_defaults(workers=None, scheduler=None):
    """The process's default backend, for batches that are not given one (a command sets it
    from --workers / --scheduler / its config, so that batches deep inside a study, e.g. the
    diagnosis's, follow the command line). ``None`` leaves the environment and the cores to
    decide. Inside a batch's task ``BEAMNLP_WORKERS=1`` still wins (nested batches are serial)."""
    _DEFAULTS["workers"] = check_workers(workers)
    _DEFAULTS["scheduler"] = check_scheduler(scheduler)


def get_defaults() -> tuple:
    """(workers, scheduler) that ``set_defaults`` set (None, None: not set)."""
    return _DEFAULTS["workers"], _DEFAULTS["scheduler"]


def resolve(workers=None, scheduler=None) -> tuple:
    """(workers, scheduler) after the precedence argument > nested task > set_defaults >
    environment > default."""
    workers = check_workers(workers)
    scheduler = check_scheduler(scheduler)
    if workers is None and scheduler is None and os.environ.get(ENV_WORKERS) == "1" and _in_task():
        return 1, None
    if workers is None and scheduler is None:
        workers, scheduler = _DEFAULTS["workers"], _DEFAULTS["scheduler"]
    if scheduler is None:
        scheduler = check_scheduler(os.environ.get(ENV_SCHEDULER) or None, ENV_SCHEDULER)
    if workers is None:
        workers = check_workers(os.environ.get(ENV_WORKERS) or None, ENV_WORKERS)
    if workers is None:
        workers = default_workers()
    return workers, scheduler


_TASK_DEPTH = [0]


def _in_task() -> bool:
    """True inside a task that ``_call`` runs (in a worker, or in this process when serial)."""
    return _TASK_DEPTH[0] > 0


def dask_available() -> bool:
    try:
        import dask.distributed  # noqa: F401
    except ImportError:
        return False
    return True


# ----------------------------------------------------------------------------- the workers
def _init_worker():
    """Process-pool initializer: one BLAS thread, nested batches serial, Ctrl-C left to the parent.

    A forked worker also drops what it inherited that belongs to the parent: the kept pool's
    handle, and the logging and warning display a command set up (a spawned worker starts
    without them: its warnings go to stderr through logging's last resort, its info lines
    nowhere), so both kinds of worker print the same."""
    import signal

    global _POOL
    for k in _BLAS_ENV:
        os.environ[k] = "1"
    os.environ[ENV_WORKERS] = "1"
    os.environ.pop(ENV_SCHEDULER, None)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    from .blas import one_blas_thread

    one_blas_thread()                # the env above is too late for the OpenBLAS loaded already
    if _POOL is not None:            # forked: the parent's pool is not this process's to use
        _POOL = None
        _fresh_logging()


def _fresh_logging():
    """Logging and warnings as in a new interpreter (a forked worker's)."""
    import warnings

    for lg in [logging.getLogger()] + [v for v in logging.Logger.manager.loggerDict.values()
                                       if isinstance(v, logging.Logger)]:
        for h in list(lg.handlers):
            lg.removeHandler(h)
        lg.setLevel(logging.WARNING if lg is logging.getLogger() else logging.NOTSET)
        lg.propagate = True
        lg.disabled = False
    warnings.showwarning = getattr(warnings, "_showwarning_orig", warnings.showwarning)


def _describe(task, limit=300) -> str:
    """A task's inputs for its fault report: its repr on one line (a numpy array's repr spans
    several, and a warning is one line), cut at ``limit`` characters."""
    try:
        s = " ".join(repr(task).split())
    # a task's own __repr__ may raise anything; the fault report must still be written
    except Exception:  # noqa: BLE001  # pragma: no cover
        s = f"<{type(task).__name__}>"
    return s if len(s) <= limit else s[:limit] + "..."


def _call(fn, task, index, key):
    """Run one task; an exception becomes a TaskError (inputs and traceback kept)."""
    nested = os.environ.get(ENV_WORKERS)
    os.environ[ENV_WORKERS] = "1"
    _TASK_DEPTH[0] += 1
    try:
        return fn(task)
    # THE place a task's failure is caught: whatever the task raised (an Exception, not
    # KeyboardInterrupt/SystemExit) becomes its TaskError, so that one task cannot kill the batch
    except Exception as exc:  # noqa: BLE001
        import pickle

        try:
            pickle.dumps(exc)             # kept for the caller only if it can cross processes
            keep = exc
        except (pickle.PicklingError, TypeError, AttributeError, RecursionError):
            keep = None
        return TaskError(index=index, key=key, inputs=_describe(task), error=f"{type(exc).__name__}: {exc}",
                         traceback=traceback.format_exc(), exception=keep)
    finally:
        _TASK_DEPTH[0] -= 1
        if nested is None:
            os.environ.pop(ENV_WORKERS, None)
        else:
            os.environ[ENV_WORKERS] = nested


# ----------------------------------------------------------------------------- progress
class _Progress:
    def __init__(self, total, desc, enabled):
        self.total, self.desc, self.done = total, desc, 0
        self.t0 = time.perf_counter()
        self.bar = None
        if enabled and total > 0 and _stderr_is_tty() and _info_shown():
            try:
                from tqdm import tqdm

                self.bar = tqdm(total=total, desc=desc, delay=PROGRESS_DELAY_S, file=sys.stderr,
                                unit="task", dynamic_ncols=True, leave=False)
            except ImportError:  # pragma: no cover - tqdm is a dependency
                self.bar = None

    def update(self):
        self.done += 1
        if self.bar is not None:
            self.bar.update(1)

    def close(self, backend, failed, enabled, interrupted=False):
        if self.bar is not None:
            self.bar.close()
        dt = time.perf_counter() - self.t0
        rate = self.done / dt if dt > 0 else float("inf")
        msg = (f"{self.desc}: {self.done}/{self.total} tasks in {dt:.1f} s ({rate:.3g}/s) on {backend}"
               + (f", {failed} failed" if failed else "") + (", interrupted" if interrupted else ""))
        _emit(logging.INFO if enabled else logging.DEBUG, msg)


def _stderr_is_tty() -> bool:
    try:
        return sys.stderr.isatty()
    except (AttributeError, ValueError, OSError):   # no stderr, a closed one, a replaced one
        return False


def _info_shown() -> bool:
    """Info lines (and so progress bars) show: nobody configured logging, or it lets INFO through
    (``beamnlp --quiet`` sets the 'beamnlp' loggers to WARNING)."""
    return not log.hasHandlers() or log.isEnabledFor(logging.INFO)


def _emit(level, msg):
    """Log through 'beamnlp.executor'; if nobody configured logging, one plain line on stderr."""
    if not log.hasHandlers():
        if level >= logging.INFO:
            print(msg, file=sys.stderr, flush=True)
        return
    log.log(level, msg)


# ----------------------------------------------------------------------------- the batch
def run_batch(fn, tasks, *, workers=None, scheduler=None, desc="batch", keys=None, progress=True,
              on_result=None) -> list:
    """``[fn(t) for t in tasks]``, run on the chosen backend; results (or TaskError) in task order.

    ``fn`` must be a top-level (picklable) function for the pool and Dask backends. ``keys``
    (default: the task's index) name the tasks in fault reports. ``on_result(index, result)``
    is called in this process as each result arrives (in completion order). ``progress=False``
    silences the bar and the summary line.
    """
    tasks = list(tasks)
    keys = _keys(keys, len(tasks), "run_batch")
    workers, scheduler = resolve(workers, scheduler)
    return _run(fn, tasks, keys, list(range(len(tasks))), on_result, workers=workers, scheduler=scheduler,
                desc=desc, progress=progress, grows=False)


def run_dynamic(fn, tasks, *, more, priorities=None, workers=None, scheduler=None, desc="batch", keys=None,
                progress=True) -> list:
    """A batch that grows as it runs: ``fn(t)`` for every task, where ``more(index, result)``,
    called in this process as each result arrives, returns new tasks ``[(task, key, priority),
    ...]`` that join the batch (a task whose inputs are earlier results: the steps of a sweep's
    continuation marches, ``design.sweep``). Returns every result (or TaskError) in the order
    the tasks were added.

    Ready tasks start lowest ``priority`` first (ties: the order they were added; initial
    tasks take ``priorities``, default their index), and no more tasks are in flight than
    there are workers, so a task added late with a low priority runs before those still
    waiting. On Dask the ready tasks go to the scheduler at once, with those priorities. The
    rules of ``run_batch`` hold (faults, progress, Ctrl-C, nested batches serial). The tasks
    ``more`` adds, and so their places in the list, may follow the order results arrive in;
    each task's result does not depend on the backend as long as it depends only on its inputs."""
    tasks = list(tasks)
    keys = _keys(keys, len(tasks), "run_dynamic")
    prio = list(priorities) if priorities is not None else list(range(len(tasks)))
    workers, scheduler = resolve(workers, scheduler)
    return _run(fn, tasks, keys, prio, more, workers=workers, scheduler=scheduler, desc=desc, progress=progress,
                grows=True)


def _keys(keys, n, name) -> list:
    keys = [str(k) for k in keys] if keys is not None else [str(i) for i in range(n)]
    if len(keys) != n:
        raise ValueError(f"{name}: one key per task")
    return keys


def _run(fn, tasks, keys, prio, more, *, workers, scheduler, desc, progress, grows) -> list:
    """The batch of ``run_batch`` (``grows`` False: ``more`` is its ``on_result``, adding nothing)
    and ``run_dynamic`` (``more`` may add tasks): the backend, the progress, the results in the
    order the tasks were added."""
    import heapq

    results = [None] * len(tasks)
    if not tasks:
        return results
    ready = [(prio[i], i) for i in range(len(tasks))]
    heapq.heapify(ready)
    # a batch that cannot grow needs no more workers than tasks, and one task runs here
    n_pool = workers if grows else min(workers, len(tasks))
    if scheduler is not None:
        backend, runner = f"dask {scheduler}", _dynamic_dask
    elif workers == 1 or (n_pool == 1 and not grows):
        backend, runner = "1 process (serial)", _dynamic_serial
    else:
        backend, runner = f"{n_pool} local processes", _dynamic_pool
        _get_pool(n_pool)      # before the progress bar, whose monitor thread would make it spawn
    prog = _Progress(len(tasks), desc, progress)

    def got(i, r):
        results[i] = r
        prog.update()
        if isinstance(r, TaskError):
            _emit(logging.WARNING, f"{desc}: {r}")
        added = more(i, r) if more is not None else None
        for task, key, pr in (added or ()) if grows else ():
            tasks.append(task)
            keys.append(str(key))
            results.append(None)
            prog.total += 1
            if prog.bar is not None:
                prog.bar.total = prog.total
                prog.bar.refresh()
            heapq.heappush(ready, (pr, len(tasks) - 1))

    interrupted = False
    try:
        runner(fn, tasks, keys, ready, got, workers=n_pool, scheduler=scheduler)
    except KeyboardInterrupt:
        interrupted = True
        raise
    finally:
        prog.close(backend, sum(isinstance(r, TaskError) for r in results), progress, interrupted)
    return results


def _lost(i, tasks, keys, error) -> TaskError:
    """The TaskError of task i that failed outside ``_call`` (its worker, the pool, the cluster)."""
    return TaskError(index=i, key=keys[i], inputs=_describe(tasks[i]), error=error, exception=None)


def _dynamic_serial(fn, tasks, keys, ready, got, **_):
    import heapq

    while ready:
        _, i = heapq.heappop(ready)
        got(i, _call(fn, tasks[i], i, keys[i]))


def _dynamic_pool(fn, tasks, keys, ready, got, *, workers, **_):
    import heapq

    pool = _get_pool(workers)
    futs, broken = {}, False
    try:
        while ready or futs:
            while ready and len(futs) < workers:
                _, i = heapq.heappop(ready)
                if broken:                   # the pool is gone: so is every task still waiting
                    got(i, _lost(i, tasks, keys, "BrokenProcessPool: a worker of the pool died"))
                    continue
                try:
                    futs[pool.submit(_call, fn, tasks[i], i, keys[i])] = i
                # the pool broke between a result and this submit (a task added by ``more``)
                except (RuntimeError, OSError) as exc:           # BrokenProcessPool is a RuntimeError
                    broken = True
                    got(i, _lost(i, tasks, keys, f"{type(exc).__name__}: {exc}"))
            if not futs:
                continue
            done, _ = wait(set(futs), return_when=FIRST_COMPLETED)
            for f in sorted(done, key=futs.get):
                i = futs.pop(f)
                try:
                    r = f.result()
                # the task's failure outside _call: its worker died (BrokenProcessPool) or its
                # result could not be sent back (pickling); reported as its TaskError
                except Exception as exc:  # noqa: BLE001
                    broken = True
                    r = _lost(i, tasks, keys, f"{type(exc).__name__}: {exc}")
                got(i, r)
    except BaseException:
        for f in futs:
            f.cancel()
        shutdown_pool(terminate=True)
        raise
    if broken:
        shutdown_pool(terminate=True)


def _dynamic_dask(fn, tasks, keys, ready, got, *, scheduler, **_):
    import heapq

    from dask.distributed import as_completed

    client, cluster = _dask_client(scheduler)
    index, futs = {}, []

    def submit_ready(ac=None):
        while ready:
            pr, i = heapq.heappop(ready)
            f = client.submit(_call, fn, tasks[i], i, keys[i], pure=False, priority=-pr)
            index[f.key] = i
            futs.append(f)
            if ac is not None:
                ac.add(f)

    try:
        submit_ready()
        ac = as_completed(list(futs))
        for f in ac:
            i = index[f.key]
            try:
                r = f.result()
            # the task's failure outside _call on the cluster (e.g. KilledWorker after too many
            # worker deaths, a result that cannot be deserialised): reported as its TaskError
            except Exception as exc:  # noqa: BLE001
                r = _lost(i, tasks, keys, f"{type(exc).__name__}: {exc}")
            got(i, r)
            submit_ready(ac)
    except BaseException:
        try:
            client.cancel(futs)
        except (OSError, RuntimeError, ValueError):  # pragma: no cover - the client is already closing
            pass
        raise
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


_POOL = None          # (workers, ProcessPoolExecutor): kept warm between the batches of one process


def pool_start_method() -> str:
    """How the local pool starts its processes (``$BEAMNLP_POOL_START``, default ``auto``).

    ``auto`` is ``fork`` on Linux when this process runs no Python thread but the main one, else
    ``spawn``. A forked worker starts in milliseconds with everything this process imported
    (numpy, scipy, casadi, numba and the compiled kernels it loaded), where a spawned one
    imports them again: about a second per worker, which is most of a fresh ``beamnlp design``
    (docs/batches.md "Start-up cost"). The only other threads then are OpenBLAS's idle ones,
    whose fork handler (``pthread_atfork``) stops them before the fork; a process with Python
    threads (a Dask client, a progress bar's monitor, a caller's own) could hold a lock that
    the child would wait on forever, so it spawns. macOS and Windows always spawn."""
    import multiprocessing as mp
    import threading

    want = os.environ.get(ENV_POOL_START, "").strip().lower() or "auto"
    if want not in POOL_START_METHODS:
        raise ExecutorError(f"must be one of {', '.join(POOL_START_METHODS)}, got {want!r}", ENV_POOL_START)
    if want != "auto":
        if want not in mp.get_all_start_methods():
            raise ExecutorError(f"{want!r} is not available on this platform", ENV_POOL_START)
        return want
    # (before 3.10.5 a fork pool started its workers on demand, with its own threads running:
    # CPython gh-90622)
    if sys.platform.startswith("linux") and sys.version_info >= (3, 10, 5) \
            and "fork" in mp.get_all_start_methods() and threading.active_count() == 1:
        return "fork"
    return "spawn"


def _get_pool(workers):
    """A process pool of at least ``workers`` processes, reused by later batches of this process.

    Starting the processes costs a second or more when they are spawned (each imports numpy,
    scipy and casadi), milliseconds when forked (``pool_start_method``), so the pool outlives
    the batch (shut down at exit, after a failure or Ctrl-C, or by ``shutdown_pool()``).
    Workers hold no state between tasks that changes a result."""
    global _POOL
    import multiprocessing as mp

    if _POOL is not None:
        w, pool = _POOL
        # a larger pool serves too: the runners keep at most ``workers`` tasks in flight
        if w >= workers and not getattr(pool, "_broken", False):
            return pool
        shutdown_pool()
    method = pool_start_method()
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context(method),
                               initializer=_init_worker)
    _POOL = (workers, pool)
    log.debug("local pool of %d processes (%s)", workers, method)
    if method == "fork":
        # A fork pool starts all its processes at its first submit: do it now, while this
        # process still has no thread of its own (the pool's manager thread starts right after
        # the forks; a progress bar's monitor thread would start before the first task).
        # * Python >= 3.12 warns on any fork of a process with OS threads, and OpenBLAS's idle
        #   ones (see pool_start_method) are the only ones here: that warning is filtered by
        #   its message, not its category, since the workers keep the filters of the fork.
        # (One BLAS thread per worker: _init_worker, for forked and spawned ones alike.)
        import warnings

        try:
            with warnings.catch_warnings():
                warnings.filterwarnings("ignore", message=r"This process .* is multi-threaded, use of fork",
                                        category=DeprecationWarning)
                pool.submit(os.getpid).result()
        # a worker that could not start: the pool is broken, and the batch's runner reports
        # each of its tasks as a TaskError (BrokenProcessPool), as for a worker lost later
        except Exception as exc:  # noqa: BLE001
            log.warning("the local pool's workers did not start (%s: %s)", type(exc).__name__, exc)
    return pool


def _preload(modules):
    import importlib

    for m in modules:
        importlib.import_module(m)
    return os.getpid()


def warm_pool(workers=None, preload=()) -> bool:
    """Start the kept pool's processes now, without waiting for them (returns at once).

    Spawning a worker and importing numpy, scipy and casadi in it is the one real cost of a
    local batch (measured: docs/batches.md); once the pool is up, a batch costs milliseconds.
    A command that will run a batch soon calls this first, so that the workers start and
    import ``preload`` (module names, e.g. ``("beamnlp.design.nlp",)``) while this process does
    its own set-up. True if a pool was started or is already up (False: serial or Dask)."""
    workers, scheduler = resolve(workers)
    if scheduler is not None or workers == 1:
        return False
    pool = _get_pool(workers)
    for _ in range(workers):
        pool.submit(_preload, tuple(preload))
    return True


def shutdown_pool(terminate=False):
    """Stop the kept pool (``terminate``: kill its processes instead of letting them finish)."""
    global _POOL
    if _POOL is None:
        return
    _, pool = _POOL
    _POOL = None
    procs = list((getattr(pool, "_processes", None) or {}).values())
    if terminate:
        for p in procs:                        # running tasks are abandoned, not awaited
            try:
                p.terminate()
            except (OSError, AttributeError):  # pragma: no cover - already gone
                pass
    pool.shutdown(wait=True, cancel_futures=True)
    for p in procs:
        p.join(timeout=5)


atexit.register(shutdown_pool)


def _dask_client(scheduler):
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError:
        raise ExecutorError("needs Dask: pip install 'beamnlp[dask]' (dask[distributed])", "--scheduler") from None
    if scheduler.startswith("local:"):
        n = check_workers(scheduler[6:], "--scheduler")
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None,
                               env={k: "1" for k in _BLAS_ENV + (ENV_WORKERS,)})
        return Client(cluster), cluster
    return Client(scheduler), None
