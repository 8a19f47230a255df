"""Logging from the command line: one handler set in cli.main, -q/--quiet and -v/--verbose."""
import logging
import os
import subprocess
import sys
from pathlib import Path

import pytest

from beamnlp import cli, executor

ROOT = Path(__file__).resolve().parents[1]
CFG = str(ROOT / "configs" / "experimental.yaml")


def _model(tmp_path, *flags, before=()):
    png = tmp_path / "rl.png"
    return [*before, "model", CFG, "--rootlocus", str(png), *flags]


@pytest.mark.parametrize("argv_kind", ["before", "after"])
def test_quiet_silences_info_lines_before_or_after_the_subcommand(tmp_path, capsys, argv_kind):
    argv = _model(tmp_path, before=["--quiet"]) if argv_kind == "before" else _model(tmp_path, "--quiet")
    assert cli.main(argv) == 0
    out, err = capsys.readouterr()
    assert "frequencies (rad/s)" in out          # results on stdout are not affected
    assert "root locus ->" not in err and err == ""


def test_default_shows_info_and_verbose_adds_logger_names(tmp_path, capsys):
    assert cli.main(_model(tmp_path)) == 0
    err = capsys.readouterr().err
    assert err.strip() == f"root locus -> {tmp_path / 'rl.png'}"
    (tmp_path / "rl.png").unlink()
    assert cli.main(_model(tmp_path, before=["-v"])) == 0
    assert "INFO beamnlp.commands.model: root locus ->" in capsys.readouterr().err


def test_quiet_and_verbose_together_is_bad_input(capsys):
    assert cli.main(["-q", "model", CFG, "--verbose"]) == 2
    assert capsys.readouterr().err.strip() == "beamnlp: error: choose one of --quiet and --verbose"


def test_the_handler_is_removed_after_main(tmp_path, capsys):
    cli.main(_model(tmp_path, "--quiet"))
    pkg = logging.getLogger("beamnlp")
    assert cli._HANDLER is None and not any(isinstance(h, cli._StderrHandler) for h in pkg.handlers)


def test_exit_2_message_reaches_stderr_as_one_line_even_quiet():
    r = subprocess.run([sys.executable, "-m", "beamnlp", "-q", "model", "no/such.yaml"],
                       capture_output=True, text=True, env={**os.environ, "PYTHONPATH": str(ROOT / "src")})
    assert r.returncode == 2
    assert r.stderr.strip() == "beamnlp model: no/such.yaml: config file not found"
    assert r.stdout == ""


def test_an_internal_bug_surfaces_as_a_bug(monkeypatch, capsys):
    from beamnlp.commands import model

    def broken(args):
        raise ZeroDivisionError("a simulated bug")

    monkeypatch.setattr(model, "run", broken)
    with pytest.raises(ZeroDivisionError):
        cli.main(["-q", "model", CFG])
    err = capsys.readouterr().err
    assert "internal error (ZeroDivisionError: a simulated bug)" in err and "please report" in err


def test_quiet_turns_off_the_executor_progress_and_its_summary_line(capsys):
    saved = cli._setup_logging(logging.WARNING)
    try:
        assert not executor._info_shown()
        assert executor.run_batch(abs, [-1, -2], workers=1, desc="quiet batch") == [1, 2]
    finally:
        cli._restore_logging(saved)
    assert "quiet batch" not in capsys.readouterr().err
    saved = cli._setup_logging(logging.INFO)
    try:
        assert executor._info_shown()
        executor.run_batch(abs, [-1, -2], workers=1, desc="loud batch")
    finally:
        cli._restore_logging(saved)
    assert "loud batch: 2/2 tasks" in capsys.readouterr().err


@pytest.mark.parametrize("level, bar", [(logging.INFO, True), (logging.DEBUG, True), (logging.WARNING, False)])
def test_the_progress_bar_follows_the_level_on_a_terminal(monkeypatch, level, bar):
    monkeypatch.setattr(executor, "_stderr_is_tty", lambda: True)
    saved = cli._setup_logging(level)
    try:
        p = executor._Progress(3, "bar test", enabled=True)
        assert (p.bar is not None) is bar
        if p.bar is not None:
            p.bar.close()
    finally:
        cli._restore_logging(saved)


def test_python_warnings_are_one_line_through_the_handler(monkeypatch, capsys):
    from beamnlp.commands import model

    def warns(args):
        import warnings
        warnings.warn("something to know", RuntimeWarning)
        return 0

    monkeypatch.setattr(model, "run", warns)
    assert cli.main(["-q", "model", CFG]) == 0
    assert capsys.readouterr().err == "warning: something to know (RuntimeWarning)\n"


def test_the_executable_exits_quickly_with_everything_written_and_no_worker_left(tmp_path):
    """``python -m beamnlp`` (cli.console) ends with os._exit after the exit handlers: the
    stdout it printed, the JSON it wrote, its exit code and the pool's shutdown all hold."""
    import json
    import signal
    import time

    out = tmp_path / "d.json"
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    env.pop("BEAMNLP_POOL_START", None)
    so, se = tmp_path / "stdout", tmp_path / "stderr"
    with open(so, "w") as fo, open(se, "w") as fe:   # files, not pipes: a leaked worker must not hold them
        proc = subprocess.Popen([sys.executable, "-m", "beamnlp", "design", CFG, "--workers", "2", "--quiet",
                                 "--json", str(out)], stdout=fo, stderr=fe, start_new_session=True, env=env)
        try:
            proc.wait(timeout=300)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            raise
    stdout, stderr = so.read_text(), se.read_text()
    assert proc.returncode == 0, stderr
    lines = stdout.splitlines()
    assert lines[0].startswith("status: optimal") and lines[-1].startswith("  G_est_ST3"), stdout
    res = json.loads(out.read_text())
    assert res["status"] == "optimal" and res["extra"]["multistart"]["n_starts"] == 3
    left = True
    for _ in range(100):          # the kept pool's workers were stopped by the exit handlers
        try:
            os.killpg(proc.pid, 0)
        except ProcessLookupError:
            left = False
            break
        time.sleep(0.1)
    if left:
        os.killpg(proc.pid, signal.SIGKILL)
    assert not left


@pytest.mark.parametrize("argv, command", [(["design", "c.yaml"], "design"), (["-q", "model", "c.yaml"], "model"),
                                           (["--help"], None), (["desgn", "c.yaml"], None), ([], None)])
def test_only_the_command_that_runs_is_imported(argv, command):
    """A fresh ``beamnlp design`` imports the design's layers only; help and typos see every command."""
    import json

    code = ("import json, sys; from beamnlp import cli; c = cli._command_in(sys.argv[1:]); "
            "parser, mods = cli.build_parser(c); print(json.dumps([c, sorted(mods), 'beamnlp.sim' in sys.modules, "
            "parser.format_usage().split()[-2]]))")
    r = subprocess.run([sys.executable, "-c", code, *argv], capture_output=True, text=True,
                       env={**os.environ, "PYTHONPATH": str(ROOT / "src")})
    assert r.returncode == 0, r.stderr
    c, mods, sim, choices = json.loads(r.stdout)
    assert c == command
    if command is not None:
        assert mods == [command] and sim is False
    else:
        assert "simulate" in mods and "design" in mods and sim is True
    # the usage line lists every command either way
    assert choices == "{study,model,design,compare,simulate,diagnose,thesis,ist,responses,robust}", r.stdout


class _Stream:
    def __init__(self, exc=None):
        self.exc, self.text = exc, ""

    def write(self, t):
        self.text += t

    def flush(self):
        if self.exc is not None:
            raise self.exc


@pytest.mark.parametrize("exc, code, said", [(None, 0, ""), (BrokenPipeError(), 141, ""),
                                             (OSError(28, "No space left on device"), 2, "could not write")])
def test_the_quick_exit_says_when_stdout_could_not_be_written(monkeypatch, exc, code, said):
    """What Python's own exit would report when the last flush fails, the quick exit reports too."""
    err = _Stream()
    monkeypatch.setattr(sys, "stdout", _Stream(exc))
    monkeypatch.setattr(sys, "stderr", err)
    assert cli._flush_streams(0) == code
    assert cli._flush_streams(1) == 1                  # a run that failed keeps its own code
    assert (said in err.text) if said else err.text == ""
