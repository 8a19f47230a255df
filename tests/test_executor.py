"""beamnlp.executor: the same results everywhere, faults, Ctrl-C, worker loss, settings."""
import json
import os
import signal
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from beamnlp.cli import main
from beamnlp.executor import (MAX_WORKERS, ExecutorError, TaskError, check_workers, resolve, run_batch,
                              run_dynamic, task_seed)

CONFIG = os.path.join(os.path.dirname(__file__), "..", "configs", "experimental.yaml")


# --- task functions (top level: the pool and Dask pickle them) --------------------------
def seeded_task(task):
    """Random numbers from the task's own seed, and some BLAS work on them."""
    base, name, k = task
    rng = np.random.default_rng(task_seed(base, name, k))
    A = rng.standard_normal((12, 12))
    ev = np.sort_complex(np.linalg.eigvals(A))
    return {"name": name, "k": k, "x": rng.standard_normal(3).tolist(),
            "ev": [[float(z.real), float(z.imag)] for z in ev], "det": float(np.linalg.det(A))}


def flaky_task(x):
    if x == 3:
        raise ValueError(f"bad input {x}")
    return x * x


def sleepy_task(x):
    time.sleep(x[1])
    return x[0], os.getpid()


def marker_task(args):
    d, i, dt = args
    time.sleep(dt)
    open(os.path.join(d, f"done{i}"), "w").close()
    return os.getpid()


def _dask_by_value():
    cloudpickle = pytest.importorskip("cloudpickle")
    cloudpickle.register_pickle_by_value(sys.modules[__name__])


TASKS = [(7, name, k) for name in ("a", "b") for k in range(5)]


# --- results do not depend on where they ran ---------------------------------------------
def test_task_seed_is_a_function_of_the_key_only():
    assert task_seed(0, "a", 1) == task_seed(0, "a", 1)
    assert len({task_seed(0, "a", k) for k in range(50)} | {task_seed(1, "a", 0)}) == 51
    assert task_seed(0, ("x", 2.5)) != task_seed(0, ("x", 2.0))


def test_same_json_serial_pool_and_dask_local_cluster():
    serial = json.dumps(run_batch(seeded_task, TASKS, workers=1, progress=False))
    pool = json.dumps(run_batch(seeded_task, TASKS, workers=2, progress=False))
    assert serial == pool
    # reversed task list: each result follows its task, not the position it ran in
    rev = run_batch(seeded_task, TASKS[::-1], workers=2, progress=False)
    assert json.dumps(rev[::-1]) == serial
    distributed = pytest.importorskip("dask.distributed")
    _dask_by_value()
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        dask = json.dumps(run_batch(seeded_task, TASKS, scheduler=cluster.scheduler_address, progress=False))
    assert dask == serial


def chain_task(task):
    """A step of a chain: its value from the previous step's (a task built from a result)."""
    name, k, prev = task
    if (name, k) == ("c", 2):
        raise ValueError("step c2 fails")
    return {"name": name, "k": k, "v": (prev * 31 + k) % 1009, "pid": os.getpid()}


def _grow(results_seen):
    """``more`` of a batch of three chains of four steps each; chain c's step 2 fails and ends it."""
    def more(i, r):
        results_seen.append(i)
        if isinstance(r, TaskError) or r["k"] == 3:
            return []
        return [((r["name"], r["k"] + 1, r["v"]), f"{r['name']}{r['k'] + 1}", -1)]
    return more


def _dynamic(**backend):
    seen = []
    out = run_dynamic(chain_task, [("a", 0, 1), ("b", 0, 2), ("c", 0, 3)], more=_grow(seen),
                      keys=["a0", "b0", "c0"], progress=False, **backend)
    return [r.error if isinstance(r, TaskError) else (r["name"], r["k"], r["v"]) for r in out], seen


def test_a_growing_batch_gives_the_same_results_everywhere_in_the_order_the_tasks_were_added():
    serial, order = _dynamic(workers=1)
    # serial: the added steps (priority -1) go before the initial tasks still waiting
    assert order[:4] == [0, 3, 4, 5] and len(serial) == 4 + 4 + 3
    names = [r if isinstance(r, str) else r[:2] for r in serial]
    assert names[:3] == [("a", 0), ("b", 0), ("c", 0)]
    assert "ValueError: step c2 fails" in names
    v = {("a", 0): 1}
    for r in serial:                                  # each step from its predecessor's value
        if isinstance(r, tuple) and r[1] > 0 and r[0] == "a":
            assert r[2] == (v[("a", r[1] - 1)] * 31 + r[1]) % 1009
        if isinstance(r, tuple):
            v[r[:2]] = r[2]
    pool, _ = _dynamic(workers=2)
    assert sorted(map(str, pool)) == sorted(map(str, serial))
    distributed = pytest.importorskip("dask.distributed")
    _dask_by_value()
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        dask, _ = _dynamic(scheduler=cluster.scheduler_address)
    assert sorted(map(str, dask)) == sorted(map(str, serial))


# --- faults ------------------------------------------------------------------------------
@pytest.mark.parametrize("workers", [1, 2])
def test_a_failing_task_is_reported_with_its_inputs_and_the_batch_goes_on(workers, caplog):
    caplog.set_level("WARNING", logger="beamnlp.executor")
    out = run_batch(flaky_task, range(6), workers=workers, keys=[f"x={i}" for i in range(6)], desc="flaky")
    assert [r for i, r in enumerate(out) if i != 3] == [0, 1, 4, 16, 25]
    err = out[3]
    assert isinstance(err, TaskError) and err.key == "x=3" and err.inputs == "3"
    assert "ValueError: bad input 3" in err.error and "flaky_task" in err.traceback
    assert isinstance(err.exception, ValueError)
    assert "x=3" in caplog.text and "bad input 3" in caplog.text
    assert json.loads(json.dumps(err.to_json()))["key"] == "x=3"


def test_ctrl_c_cancels_pending_tasks_and_stops_the_pool(tmp_path):
    n = 12
    seen = []

    def interrupt(i, pid):
        seen.append(pid)
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_batch(marker_task, [(str(tmp_path), i, 0.4) for i in range(n)], workers=2, on_result=interrupt,
                  progress=False)
    time.sleep(1.5)          # anything still running would finish and leave its marker now
    done = len(list(tmp_path.glob("done*")))
    assert 1 <= done < n
    with pytest.raises(ProcessLookupError):
        os.kill(seen[0], 0)  # the worker that ran the first task is gone


def test_a_killed_dask_worker_has_its_tasks_rerun():
    distributed = pytest.importorskip("dask.distributed")
    _dask_by_value()
    tasks = [(i, 0.4) for i in range(10)]
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        with distributed.Client(cluster) as client:
            pids = client.run(os.getpid)
        killed = []

        def kill_other(i, r):
            if not killed:            # the first result is in: kill the other worker mid-task
                victim = next(p for p in pids.values() if p != r[1])
                os.kill(victim, signal.SIGKILL)
                killed.append(victim)

        out = run_batch(sleepy_task, tasks, scheduler=cluster.scheduler_address, on_result=kill_other,
                        progress=False)
    assert killed
    assert [r[0] for r in out] == list(range(10))          # every task's result arrived, in order
    assert not any(isinstance(r, TaskError) for r in out)


# --- settings ----------------------------------------------------------------------------
@pytest.mark.parametrize("bad", [0, -1, MAX_WORKERS + 1, "two", 1.5, True])
def test_bad_workers_are_rejected(bad):
    with pytest.raises(ExecutorError):
        check_workers(bad)


def test_precedence_argument_over_environment_over_default(monkeypatch):
    monkeypatch.setenv("BEAMNLP_WORKERS", "3")
    monkeypatch.delenv("BEAMNLP_DASK_SCHEDULER", raising=False)
    assert resolve(None, None) == (3, None)
    assert resolve(2, None) == (2, None)
    monkeypatch.setenv("BEAMNLP_DASK_SCHEDULER", "tcp://example:8786")
    assert resolve(1, None) == (1, "tcp://example:8786")
    monkeypatch.setenv("BEAMNLP_WORKERS", "zero")
    with pytest.raises(ExecutorError) as e:
        resolve(None, None)
    assert e.value.key == "BEAMNLP_WORKERS"


@pytest.mark.parametrize("argv,key", [(["--workers", "0"], "--workers"), (["--workers", "x"], "--workers"),
                                      (["--scheduler", "local:0"], "--scheduler")])
def test_cli_rejects_bad_executor_options(tmp_path, capsys, argv, key):
    for cmd in (["compare", CONFIG, "--out", str(tmp_path / "c")], ["robust", "--config", CONFIG,
                                                                        "--out", str(tmp_path / "r")]):
        assert main(cmd + argv) == 2
        err = capsys.readouterr().err
        assert key in err and "Traceback" not in err
    assert not (tmp_path / "c").exists() and not (tmp_path / "r").exists()


def test_config_executor_block_is_checked(tmp_path, capsys):
    text = open(CONFIG).read()
    cfg = tmp_path / "bad.yaml"
    cfg.write_text(text + "\nexecutor: {workers: 0}\n")
    assert main(["compare", str(cfg), "--out", str(tmp_path / "c")]) == 2
    err = capsys.readouterr().err
    assert "bad.yaml" in err and "executor.workers" in err
    cfg.write_text(text + "\nexecutor: {threads: 2}\n")
    assert main(["compare", str(cfg), "--out", str(tmp_path / "c")]) == 2
    assert "executor.threads" in capsys.readouterr().err


def test_scheduler_without_dask_is_a_clear_exit_2(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "dask.distributed", None)      # as if the extra were not installed
    assert main(["compare", CONFIG, "--out", str(tmp_path / "c"), "--scheduler", "tcp://127.0.0.1:1"]) == 2
    err = capsys.readouterr().err
    assert "--scheduler" in err and "beamnlp[dask]" in err and "Traceback" not in err


def test_compare_config_executor_block_runs_and_matches_cli(tmp_path):
    """A config's executor block is accepted; --workers overrides it; the numbers are the same."""
    cfg = tmp_path / "ex.yaml"
    cfg.write_text(open(CONFIG).read() + "\nexecutor: {workers: 2}\n")
    common = ["--quick", "--starts", "1", "--solvers", "scipy", "--quiet"]
    assert main(["compare", str(cfg), "--out", str(tmp_path / "a")] + common) == 0
    assert main(["compare", str(cfg), "--out", str(tmp_path / "b"), "--workers", "1"] + common) == 0

    def strip(x):
        if isinstance(x, dict):
            return {k: strip(v) for k, v in x.items() if k not in ("wall_time_s", "median_time_s", "source")}
        return [strip(v) for v in x] if isinstance(x, list) else x

    a, b = (json.loads((tmp_path / d / "results.json").read_text()) for d in "ab")
    assert json.dumps(strip(a)) == json.dumps(strip(b))


def test_study_checks_and_passes_down_the_executor_options(tmp_path, capsys, monkeypatch):
    import argparse

    from beamnlp.commands import _executor, study

    assert main(["study", "--only", "model", "--out", str(tmp_path / "s"), "--workers", "0"]) == 2
    assert "--workers" in capsys.readouterr().err and not (tmp_path / "s").exists()
    ns = argparse.Namespace(workers="2", scheduler="local:2")
    assert _executor.argv(ns) == ["--workers", "2", "--scheduler", "local:2"]
    seen = {}

    def fake_run(args):
        seen["workers"], seen["scheduler"] = args.workers, args.scheduler
        return 0

    from beamnlp.commands import compare
    monkeypatch.setattr(compare, "run", fake_run)
    assert main(["study", "--only", "compare", "--out", str(tmp_path / "s"), "--workers", "2"]) == 0
    assert seen == {"workers": "2", "scheduler": None}


def test_robust_verification_batch_is_the_same_serial_pool_and_local_cluster():
    """The robust study's simulation tasks (Table 8.1, both manoeuvres, two noise seeds)."""
    from beamnlp.loop.closedloop import Structure
    from beamnlp.studies.robust import MANOEUVRES, Candidate, _run_sims, simulate_candidate
    from beamnlp.studies.thesis_published import THESIS

    c = Candidate("Table 8.1", Structure.named("full"), dict(THESIS["table_8_1"]))
    tasks = [(c, init, ref, s, None, False) for _, init, ref in MANOEUVRES for s in (1, 2)]
    serial = _run_sims(tasks, 1, None)
    assert json.dumps(serial[1][1]) == json.dumps(simulate_candidate(c, *tasks[1][1:3], seed=2)[1])
    assert json.dumps(serial[0][1]) != json.dumps(serial[1][1])       # the seed is in the task
    ref = json.dumps([m for _, m in serial])
    assert json.dumps([m for _, m in _run_sims(tasks, 2, None)]) == ref
    pytest.importorskip("dask.distributed")
    assert json.dumps([m for _, m in _run_sims(tasks, None, "local:2")]) == ref


SIGINT_SCRIPT = '''
import os, signal, sys, time
from beamnlp.executor import run_batch
def f(args):
    d, i = args
    time.sleep(0.5)
    open(os.path.join(d, "done%d" % i), "w").close()
    return i
if __name__ == "__main__":
    signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        run_batch(f, [(sys.argv[1], i) for i in range(40)], workers=2, progress=False)
    except KeyboardInterrupt:
        print("interrupted", flush=True)
        sys.exit(130)
    sys.exit(0)
'''


def test_sigint_to_the_process_group_stops_the_pool_cleanly(tmp_path):
    """Ctrl-C as a terminal sends it: SIGINT to the whole group, parent and workers."""
    import subprocess

    script = tmp_path / "run.py"
    script.write_text(SIGINT_SCRIPT)
    marks = tmp_path / "marks"
    marks.mkdir()
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in sys.path if p))
    proc = subprocess.Popen([sys.executable, str(script), str(marks)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True, env=env)
    t0 = time.time()
    while not list(marks.iterdir()) and time.time() - t0 < 120 and proc.poll() is None:
        time.sleep(0.1)
    os.killpg(proc.pid, signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "interrupted" in out and "Traceback" not in err
    assert len(list(marks.iterdir())) < 40
    left = True
    for _ in range(100):                 # no worker left behind in the group (the resource tracker
        try:                             # exits on its own once the parent is gone)
            os.killpg(proc.pid, 0)
        except ProcessLookupError:
            left = False
            break
        time.sleep(0.1)
    assert not left


def test_set_defaults_sits_between_the_argument_and_the_environment(monkeypatch):
    from beamnlp.executor import set_defaults

    monkeypatch.setenv("BEAMNLP_WORKERS", "3")
    monkeypatch.delenv("BEAMNLP_DASK_SCHEDULER", raising=False)
    try:
        set_defaults(2, None)
        assert resolve(None, None) == (2, None)       # the command's choice over the environment
        assert resolve(1, None) == (1, None)          # an explicit argument over both
        set_defaults(None, None)
        assert resolve(None, None) == (3, None)
    finally:
        set_defaults(None, None)


def test_warm_pool_starts_the_kept_pool_without_waiting():
    import time as _time

    from beamnlp.executor import run_batch, shutdown_pool, warm_pool

    shutdown_pool()
    t0 = _time.perf_counter()
    assert warm_pool(2, preload=("numpy",)) is True
    assert _time.perf_counter() - t0 < 1.0            # returns before the workers are up
    assert run_batch(abs, [-1, -2, 3], workers=2, progress=False) == [1, 2, 3]
    assert warm_pool(1) is False                       # serial: no pool
    shutdown_pool()


def test_a_command_does_not_leave_its_backend_behind(monkeypatch, tmp_path):
    """``beamnlp ... --workers 1`` run in-process (cli.main) sets the default backend for its own
    batches only: afterwards the environment decides again."""
    from beamnlp.cli import main
    from beamnlp.executor import get_defaults
    before = get_defaults()
    cfg = Path(__file__).resolve().parents[1] / "configs" / "thesis" / "experimental_sensitivity.yaml"
    main(["design", str(cfg), "--single", "--workers", "1", "--quiet", "--json", str(tmp_path / "d.json")])
    assert get_defaults() == before
    monkeypatch.setenv("BEAMNLP_WORKERS", "3")
    monkeypatch.delenv("BEAMNLP_DASK_SCHEDULER", raising=False)
    assert resolve(None, None) == (3, None)


# --- how the local pool starts its processes -----------------------------------------------
START_METHOD_SCRIPT = """
import json, logging, os, sys, warnings
import numpy as np
from beamnlp import executor
from beamnlp.blas import _libraries

def seeded(task):
    base, name, k = task
    rng = np.random.default_rng(executor.task_seed(base, name, k))
    A = rng.standard_normal((12, 12))
    return [float(np.linalg.det(A)), rng.standard_normal(3).tolist()]

def view(_):
    pkg = logging.getLogger("beamnlp")
    return {"handlers": len(pkg.handlers) + len(logging.getLogger().handlers), "level": pkg.level,
            "showwarning_orig": warnings.showwarning is getattr(warnings, "_showwarning_orig", None),
            "blas_threads": sorted({get() for get, _ in _libraries()}),
            "workers_env": os.environ.get("BEAMNLP_WORKERS")}

if __name__ == "__main__":
    tasks = [(7, name, k) for name in ("a", "b") for k in range(5)]
    serial = json.dumps(executor.run_batch(seeded, tasks, workers=1, progress=False))
    pkg = logging.getLogger("beamnlp")               # what a command installs before its batches
    pkg.addHandler(logging.StreamHandler(sys.stderr))
    pkg.setLevel(logging.DEBUG)
    warnings.showwarning = lambda *a, **k: None
    pool = json.dumps(executor.run_batch(seeded, tasks, workers=2, progress=False))
    method = executor._POOL[1]._mp_context.get_start_method()
    views = executor.run_batch(view, [0, 1], workers=2, progress=False)
    print(json.dumps({"same": pool == serial, "method": method, "views": views,
                      "parent_blas": sorted({get() for get, _ in _libraries()})}))
"""


@pytest.mark.parametrize("method", ["fork", "spawn"])
def test_fork_and_spawn_pools_give_the_same_results_and_a_clean_worker(method, tmp_path):
    """The pool's start method changes how fast its workers are up, nothing they compute or
    print: a forked worker drops the command's handler and warning display it inherited, and
    every worker runs one BLAS thread while the parent keeps its own count. In a new process (forking the
    test process, with whatever threads earlier tests left, is what the auto rule avoids)."""
    import multiprocessing as mp
    import subprocess

    if method not in mp.get_all_start_methods():
        pytest.skip(f"{method} is not available here")
    script = tmp_path / "start.py"
    script.write_text(START_METHOD_SCRIPT)
    env = {**os.environ, "BEAMNLP_POOL_START": method, "PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}
    for k in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        env.pop(k, None)
    r = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["same"] and out["method"] == method
    for v in out["views"]:
        assert v["handlers"] == 0 and v["level"] == 0 and v["showwarning_orig"] and v["workers_env"] == "1", v
        if v["blas_threads"]:
            assert v["blas_threads"] == [1], v
    if method == "fork" and os.cpu_count() > 1 and out["parent_blas"]:
        assert max(out["parent_blas"]) > 1                 # the parent's own count is restored


def test_auto_start_forks_only_on_linux_without_other_python_threads(monkeypatch):
    import threading

    from beamnlp import executor

    monkeypatch.delenv(executor.ENV_POOL_START, raising=False)
    stop = threading.Event()
    t = threading.Thread(target=stop.wait, daemon=True)
    t.start()
    try:
        assert executor.pool_start_method() == "spawn"      # a thread that could hold a lock
    finally:
        stop.set()
        t.join()
    monkeypatch.setattr(threading, "active_count", lambda: 1)     # no thread but the main one
    assert executor.pool_start_method() == ("fork" if sys.platform.startswith("linux") else "spawn")
    monkeypatch.setattr(sys, "platform", "darwin")
    assert executor.pool_start_method() == "spawn"


def test_a_bad_pool_start_method_is_a_clear_exit_2(monkeypatch, capsys):
    monkeypatch.setenv("BEAMNLP_POOL_START", "threads")
    assert main(["design", CONFIG, "--single", "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["beamnlp design: key 'BEAMNLP_POOL_START': must be one of auto, fork, spawn, forkserver, "
                   "got 'threads'"], err


PROGRESS_FORK_SCRIPT = """
import sys, threading
from beamnlp import executor
executor._stderr_is_tty = lambda: True       # a terminal, and info lines shown: the bar is drawn
executor._info_shown = lambda: True
def task(x):
    return x * x
if __name__ == "__main__":
    assert threading.active_count() == 1
    out = executor.run_batch(task, [0, 1, 2, 3], workers=2, progress=True)
    print(out, executor._POOL[1]._mp_context.get_start_method(),
          any(type(t).__name__ == "TMonitor" for t in threading.enumerate()))
"""


def test_a_progress_bar_does_not_make_the_pool_spawn(tmp_path):
    """On a terminal the batch's tqdm bar starts a monitor thread; the pool is created before it,
    so it still forks (a spawn would cost a second per worker). In a new process: the test
    process's own threads (Dask's, earlier bars') would make it spawn anyway."""
    import subprocess

    if not sys.platform.startswith("linux"):
        pytest.skip("auto forks only on Linux")
    script = tmp_path / "bar.py"
    script.write_text(PROGRESS_FORK_SCRIPT)
    env = {k: v for k, v in os.environ.items() if k != "BEAMNLP_POOL_START"}
    env["PYTHONPATH"] = os.pathsep.join(p for p in sys.path if p)
    r = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, env=env, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["[0,", "1,", "4,", "9]", "fork", "True"], r.stdout


def test_a_fault_report_is_one_line_whatever_the_inputs_repr():
    from beamnlp.executor import _describe

    d = _describe((np.eye(4), "x" * 500))
    assert "\n" not in d and d.startswith("(array([[1., 0., 0., 0.], [0., 1.,") and d.endswith("...")
    assert len(d) == 303
