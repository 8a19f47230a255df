"""The ``beamnlp`` command line (SPEC.md section 1).

Exit codes: 0 success; 1 the run completed but failed its goal; 2 bad input (one message on
stderr naming the file and key or row, no traceback). Each subcommand lives in its own module
``beamnlp.commands.<name>`` exposing ``add_arguments(parser)`` and ``run(args) -> int``.
"""
from __future__ import annotations

import argparse
import importlib
import sys

from .errors import InputError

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
        self.print_usage(sys.stderr)
        print(f"beamnlp: error: {message}", file=sys.stderr)
        raise SystemExit(2)


def build_parser():
    parser = _Parser(prog="beamnlp", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", parser_class=_Parser)
    sub.required = True
    mods = {}
    for name, help_ in COMMANDS.items():
        try:
            mod = importlib.import_module(f"beamnlp.commands.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"beamnlp.commands.{name}":
                continue             # command not built yet
            raise
        p = sub.add_parser(name, help=help_, description=(mod.__doc__ or help_).strip().splitlines()[0])
        mod.add_arguments(p)
        mods[name] = mod
    return parser, mods


def main(argv=None) -> int:
    from .config import reset_inputs

    parser, mods = build_parser()
    args = parser.parse_args(argv)
    reset_inputs()               # the files this run reads (outputs may never be one of them)
    try:
        for name in ("out", "json", "rootlocus", "config", "configs", "experiment"):
            if getattr(args, name, None) == "":       # "" would mean the current folder
                raise InputError("must not be empty", key=f"--{name}")
        return int(mods[args.command].run(args) or 0)
    except InputError as exc:
        print(f"beamnlp {args.command}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("beamnlp: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:      # output piped into e.g. `head`: stop quietly
        import os

        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 141               # the shell's code for SIGPIPE: the run's own outcome is unknown
    except OSError as exc:       # e.g. a disk filling up while writing: one line, no traceback
        where = f"{exc.filename}: " if getattr(exc, "filename", None) else ""
        print(f"beamnlp {args.command}: {where}{exc.strerror or exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
