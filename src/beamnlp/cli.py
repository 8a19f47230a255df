"""The ``beamnlp`` command line (docs/formats.md, section 1).

Exit codes: 0 success; 1 the run completed but failed its goal; 2 bad input (one message on
stderr naming the file and key or row, no traceback). Each subcommand lives in its own module
``beamnlp.commands.<name>`` exposing ``add_arguments(parser)`` and ``run(args) -> int``.

Logging: ``main`` sets the one handler (stderr) for the ``beamnlp`` loggers. By default info
lines and progress show; ``-q/--quiet`` shows only warnings and errors (no progress bars);
``-v/--verbose`` adds debug lines with the logger's name. Both are global flags, accepted
before or after the subcommand (``beamnlp -q design C`` or ``beamnlp design C --quiet``).
Results printed on stdout are not affected.
"""
from __future__ import annotations

import argparse
import importlib
import logging
import sys
import warnings

from .errors import InputError

log = logging.getLogger("beamnlp.cli")

COMMANDS = {
    "study": "the main job: every report on the default configs into results/",
    "model": "open-loop analysis of the plant in CONFIG",
    "design": "gain design (--solver ipopt | reference | scipy)",
    "compare": "solver comparison report into --out DIR",
    "simulate": "time response into --out DIR (and --experiment NAME files)",
    "diagnose": "sim-to-real gap diagnosis of experiment files",
    "thesis": "reproduce the thesis design study into results/thesis/",
    "ist": "calibrate and diagnose the IST flexible-joint rig into results/ist/",
    "responses": "the thesis's manoeuvres for its designs into results/responses/",
    "robust": "the deadband- and noise-robust design study into results/robust/",
    "rootlocus": "root locus of the open-loop eigenvalues against the back-EMF term",
}


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # argparse's own errors: exit 2 with one line
        self.print_usage(sys.stderr)     # before logging is set up: argparse's own channel
        sys.stderr.write(f"beamnlp: error: {message}\n")
        raise SystemExit(2)


def _add_verbosity(p, top: bool):
    """-q/--quiet and -v/--verbose; on a subcommand only the long forms it lacks (some commands
    had their own --quiet already: it keeps its meaning and also quiets the logging)."""
    have = p._option_string_actions
    q = ["-q", "--quiet"] if top else ["--quiet"]
    v = ["-v", "--verbose"] if top else ["--verbose"]
    if "--quiet" not in have:
        p.add_argument(*q, dest="global_quiet" if top else "quiet", action="store_true",
                       default=False if top else argparse.SUPPRESS,
                       help="only warnings and errors on stderr (no info lines, no progress)")
    if "--verbose" not in have:
        p.add_argument(*v, dest="global_verbose" if top else "verbose", action="store_true",
                       default=False if top else argparse.SUPPRESS,
                       help="also debug lines on stderr, with the logger's name")


def build_parser(only: str | None = None):
    """The parser and the command modules it imported. ``only``: the command this run will run
    (``main`` reads it off the command line); the other commands keep their entry in the usage
    line and the top-level help, but their modules are not imported (a fresh ``beamnlp design``
    does not pay the import of the simulator, the diagnosis and the studies: about 0.08 s of
    its 2)."""
    import importlib.util

    parser = _Parser(prog="beamnlp", description="Gain design, simulation and sim-to-real diagnosis "
                     "of a flexible beam on a DC servo motor. Exit codes: 0 success, 1 the run failed "
                     "its goal, 2 bad input.",
                     epilog="Formats, configs and presets: docs/formats.md and docs/presets.md; "
                            "the default configs ship with the package (beamnlp.configs_path).")
    _add_verbosity(parser, top=True)
    sub = parser.add_subparsers(dest="command", parser_class=_Parser)
    sub.required = True
    mods = {}
    for name, help_ in COMMANDS.items():
        if importlib.util.find_spec(f"beamnlp.commands.{name}") is None:
            continue                 # command not built yet
        if only is not None and name != only:
            sub.add_parser(name, help=help_)
            continue
        mod = importlib.import_module(f"beamnlp.commands.{name}")
        p = sub.add_parser(name, help=help_, description=(mod.__doc__ or help_).strip().splitlines()[0])
        mod.add_arguments(p)
        _add_verbosity(p, top=False)
        mods[name] = mod
    return parser, mods


def _command_in(argv) -> str | None:
    """The subcommand of ``argv``: its first word that is not an option (the global options
    take no value), when it names a command; else None (help, a typo: the full parser)."""
    for a in argv:
        if not a.startswith("-"):
            return a if a in COMMANDS else None
    return None


class _StderrHandler(logging.StreamHandler):
    """A handler on whatever ``sys.stderr`` is when a record is emitted (tests swap it)."""

    def __init__(self):
        super().__init__(sys.stderr)

    @property
    def stream(self):
        return sys.stderr

    @stream.setter
    def stream(self, value):  # StreamHandler.__init__ assigns it; the property always wins
        pass


_HANDLER: _StderrHandler | None = None


def _level(args) -> int:
    quiet = bool(getattr(args, "global_quiet", False) or getattr(args, "quiet", False))
    verbose = bool(getattr(args, "global_verbose", False) or getattr(args, "verbose", False))
    if quiet and verbose:
        raise InputError("choose one of --quiet and --verbose")
    args.quiet = quiet               # the commands that read args.quiet see the global flag too
    args.verbose = verbose
    return logging.WARNING if quiet else logging.DEBUG if verbose else logging.INFO


def _setup_logging(level: int):
    """Install the one stderr handler for this run; returns the state to restore (or None when
    an outer ``main`` already installed it)."""
    global _HANDLER
    if _HANDLER is not None:
        return None
    _HANDLER = _StderrHandler()
    fmt = "%(levelname)s %(name)s: %(message)s" if level <= logging.DEBUG else "%(message)s"
    _HANDLER.setFormatter(logging.Formatter(fmt))
    pkg = logging.getLogger("beamnlp")
    saved = pkg.level
    pkg.setLevel(level)
    pkg.addHandler(_HANDLER)
    saved = (saved, warnings.showwarning)
    warnings.showwarning = _warning_line
    return saved


def _warning_line(message, category, filename, lineno, file=None, line=None):
    """Python warnings as one line through the handler (shown with --quiet too)."""
    logging.getLogger("beamnlp.warnings").warning("warning: %s (%s)", message, category.__name__)


def _restore_logging(saved):
    global _HANDLER
    if saved is None:
        return
    pkg = logging.getLogger("beamnlp")
    pkg.removeHandler(_HANDLER)
    pkg.setLevel(saved[0])
    warnings.showwarning = saved[1]
    _HANDLER = None


def main(argv=None) -> int:
    parser, mods = build_parser(_command_in(sys.argv[1:] if argv is None else argv))
    args = parser.parse_args(argv)
    try:
        level = _level(args)
    except InputError as exc:
        sys.stderr.write(f"beamnlp: error: {exc}\n")
        return 2
    saved = _setup_logging(level)
    from .executor import get_defaults, set_defaults
    saved_backend = get_defaults()
    try:
        return _run(args, mods)
    finally:
        _restore_logging(saved)
        # a command sets the process's default backend from --workers / --scheduler for the
        # batches it runs; a caller of main() in the same process (a script, a test) gets its
        # own back (it used to keep the command's: BEAMNLP_WORKERS was then ignored)
        set_defaults(*saved_backend)


def console() -> None:
    """The ``beamnlp`` executable (and ``python -m beamnlp``): ``main()``, then a quick exit.

    After a design, Python's own teardown of the process costs about 0.3 s, nearly all of it
    unloading the compiled (numba/LLVM) kernels: on this 2-core machine a fresh serial
    ``beamnlp design configs/experimental.yaml`` ended at 2.14 s with it, 1.81 s without. Once
    ``main`` has returned there is nothing left to do but flush, so this runs the exit handlers
    (logging's flush, the kept pool's shutdown, ...), flushes stdout and stderr and ends the
    process with ``os._exit``. ``main`` itself, for callers in Python, returns as before."""
    code = main()
    import atexit
    import os

    run_exit_handlers = getattr(atexit, "_run_exitfuncs", None)
    if run_exit_handlers is None:         # pragma: no cover - not CPython: the normal exit
        sys.exit(code)
    try:
        run_exit_handlers()
    finally:
        code = _flush_streams(code)
        os._exit(code)


def _flush_streams(code: int) -> int:
    """Flush stdout and stderr before ``os._exit``; the exit code says when that lost output, as
    Python's own exit would: a closed pipe is 141 (``_run``'s code for it), any other write
    error (a full disk under ``> file``) one line on stderr and 2 (``_run``'s code for an
    OSError), unless the run had failed already."""
    try:
        sys.stdout.flush()
    except BrokenPipeError:
        code = code or 141
    except (OSError, ValueError) as exc:
        try:
            sys.stderr.write(f"beamnlp: error: could not write the results to stdout: {exc}\n")
        except (OSError, ValueError):
            pass
        code = code or 2
    try:
        sys.stderr.flush()
    except (OSError, ValueError):                 # nowhere left to say it
        pass
    return code


def _check_environment():
    """The environment's settings every command may use, checked before it runs (exit 2)."""
    from .executor import ExecutorError, pool_start_method

    try:
        pool_start_method()
    except ExecutorError as exc:
        raise InputError(str(exc), key=exc.key) from None


def _run(args, mods) -> int:
    from .config import reset_inputs

    reset_inputs()               # the files this run reads (outputs may never be one of them)
    try:
        _check_environment()
        for name in ("out", "json", "rootlocus", "config", "configs", "experiment"):
            if getattr(args, name, None) == "":       # "" would mean the current folder
                raise InputError("must not be empty", key=f"--{name}")
        return int(mods[args.command].run(args) or 0)
    except InputError as exc:
        log.error("beamnlp %s: %s", args.command, exc)
        return 2
    except KeyboardInterrupt:
        log.error("beamnlp: interrupted")
        return 130
    except BrokenPipeError:      # output piped into e.g. `head`: stop quietly
        import os

        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 141               # the shell's code for SIGPIPE: the run's own outcome is unknown
    except OSError as exc:       # e.g. a disk filling up while writing: one line, no traceback
        where = f"{exc.filename}: " if getattr(exc, "filename", None) else ""
        log.error("beamnlp %s: %s%s", args.command, where, exc.strerror or exc)
        return 2
    except Exception as exc:     # not bad input: a bug. Say so, then let the traceback show it.
        log.error("beamnlp %s: internal error (%s: %s); this is a bug in beamnlp, please report "
                  "it with the traceback below", args.command, type(exc).__name__, exc)
        raise


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
