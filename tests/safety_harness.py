"""Shared harness of the input-safety tests (tests/test_input_safety.py, tests/test_fuzz_*.py).

``run_cli`` runs ``beamnlp.cli.main`` in-process under a time limit and checks the contract
of docs/formats.md section 1 / docs/input_safety.md: exit 0, 1 or 2; no traceback; every file that
existed before is byte-identical after (hashed); on exit 2 nothing new exists; no staging
folder is left behind.
"""
from __future__ import annotations

import contextlib
import hashlib
import io
import signal
from dataclasses import dataclass
from pathlib import Path

from beamnlp.cli import main

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"


class TimeLimit(Exception):
    pass


@contextlib.contextmanager
def time_limit(seconds: float):
    def handler(signum, frame):
        raise TimeLimit(f"the command ran longer than {seconds} s")
    old = signal.signal(signal.SIGALRM, handler)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def snapshot(folder: Path) -> dict:
    """{relative path: sha256} of every file under ``folder`` (folders listed with None)."""
    out = {}
    for p in sorted(Path(folder).rglob("*")):
        rel = str(p.relative_to(folder))
        if p.is_dir():
            out[rel + "/"] = None
        elif p.is_file():
            with open(p, "rb") as fh:
                out[rel] = hashlib.sha256(fh.read()).hexdigest()
    return out


@dataclass
class Outcome:
    rc: int
    out: str
    err: str


def run_cli(argv, watch: Path, *, limit: float = 60.0, check: bool = True, outputs=()) -> Outcome:
    """Run ``beamnlp ARGV`` in-process; with ``check``, assert the input-safety contract.

    ``outputs``: existing files under ``watch`` that the run was asked to write (a previous
    result), which may change unless the exit is 2."""
    before = snapshot(watch)
    so, se = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(so), contextlib.redirect_stderr(se), time_limit(limit):
        try:
            rc = main([str(a) for a in argv])
        except SystemExit as exc:          # argparse's own errors
            rc = exc.code if isinstance(exc.code, int) else 2
    res = Outcome(rc, so.getvalue(), se.getvalue())
    if check:
        rel = {str(Path(o).relative_to(watch)) for o in outputs}
        check_contract(res, before, snapshot(watch), argv, rel)
    return res


def check_contract(res: Outcome, before: dict, after: dict, argv, outputs=frozenset()) -> None:
    ctx = f"argv={argv!r}\nrc={res.rc}\nstderr:\n{res.err[-3000:]}"
    assert res.rc in (0, 1, 2), ctx
    assert "Traceback" not in res.err and "Traceback" not in res.out, ctx
    for k, h in before.items():
        assert k in after, f"input {k} was removed\n{ctx}"
        if res.rc == 2 or k not in outputs:
            assert after[k] == h, f"input {k} was altered\n{ctx}"
    assert not any(".partial-" in k for k in after), f"staging folder left behind\n{ctx}"
    if res.rc == 2:
        new = sorted(set(after) - set(before))
        assert not new, f"exit 2 but wrote {new}\n{ctx}"
        lines = [ln for ln in res.err.strip().splitlines() if ln.startswith("beamnlp")]
        assert lines, f"exit 2 without a message\n{ctx}"
