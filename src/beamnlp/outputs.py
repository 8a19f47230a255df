"""Safe output handling for every command (docs/input_safety.md).

* Outputs are checked before any work: a ``--out`` folder must not be a file or sit under
  one, a file output (``--json``, a figure) must not be a folder, a device (``/dev/full``) or
  sit under a file, and its nearest existing folder must be writable. Nothing is created by
  the check.
* No output may be one of the run's inputs (the files the loaders of ``beamnlp.config`` read
  in this process), so ``design cfg.yaml --json cfg.yaml`` is refused.
* A folder result is written into a temporary folder beside the target (``staged_dir``) and
  moved into place only when the run ends without an exception; a run that fails leaves no
  partial report, and the target folder's other files are left alone.
* File results are written to a temporary file and renamed (``write_text_atomic``).
* Names that become file names (``--experiment NAME``) are plain names.
"""
from __future__ import annotations

import argparse
import math
import os
import re
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path

from .config import inputs_read
from .errors import InputError

#: file types matplotlib writes (``--rootlocus FIG`` and other figure outputs)
FIGURE_TYPES = ("png", "pdf", "svg", "svgz", "eps", "ps", "jpg", "jpeg", "tif", "tiff", "webp",
                "pgf")
_PLAIN = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]{0,127}$")


def _existing_ancestor(p: Path) -> Path:
    q = p
    while not q.exists() and not q.is_symlink():
        if q.parent == q:
            break
        q = q.parent
    return q


def _check_parent(p: Path, key: str) -> None:
    anc = _existing_ancestor(p.parent if str(p.parent) else Path("."))
    if not anc.is_dir():
        raise InputError(f"{str(p)!r} sits under {str(anc)!r}, which is a file, not a folder", key=key)
    if not os.access(anc, os.W_OK | os.X_OK):
        raise InputError(f"cannot write in {str(anc)!r} (permission denied)", key=key)


def _not_an_input(p: Path, key: str, inputs=None) -> None:
    ins = inputs_read() if inputs is None else {Path(x).resolve() for x in inputs}
    try:
        r = p.resolve()
    except (OSError, RuntimeError):
        return
    if r in ins:
        raise InputError(f"refusing to overwrite the input file {str(p)!r}", key=key)


def check_output_file(path, key: str, inputs=None, *, suffixes=None) -> Path:
    """Checks a file output before any work (see the module docstring); returns it as a Path."""
    p = Path(path)
    if not str(path) or str(path).endswith(os.sep):
        raise InputError(f"{str(path)!r} is not a file name", key=key)
    if suffixes is not None:
        ext = p.suffix.lower().lstrip(".")
        if ext not in suffixes:
            raise InputError(f"unsupported file type {p.suffix or '(none)'!r} of {str(path)!r} "
                             f"(one of: {', '.join(suffixes)})", key=key)
    if p.exists():
        if p.is_dir():
            raise InputError(f"{str(path)!r} is a folder; give a file name", key=key)
        if not p.is_file():
            raise InputError(f"{str(path)!r} is not a regular file (a device or pipe)", key=key)
        if not os.access(p, os.W_OK):
            raise InputError(f"cannot write {str(path)!r} (permission denied)", key=key)
    _check_parent(p, key)
    _not_an_input(p, key, inputs)
    return p


def check_output_dir(path, key: str = "--out") -> Path:
    """Checks an output folder before any work: not a file, not under a file, writable."""
    p = Path(path)
    if not str(path):
        raise InputError("empty folder name", key=key)
    if p.exists():
        if not p.is_dir():
            raise InputError(f"{str(path)!r} is a file, not a folder", key=key)
        if not os.access(p, os.W_OK | os.X_OK):
            raise InputError(f"cannot write in {str(path)!r} (permission denied)", key=key)
    else:
        _check_parent(p, key)
    _not_an_input(p, key)
    return p


def check_file_vs_dir(file, folder, key: str = "--json") -> None:
    """A file output may not be the output folder itself nor one of its ancestors."""
    f, d = Path(file).absolute(), Path(folder).absolute()
    if d == f or f in d.parents:
        raise InputError(f"{str(file)!r} is the --out folder (or holds it); give another file", key=key)


def check_outputs_in(folder, names, key: str = "--out") -> None:
    """None of ``folder/name`` may be an input or an existing folder."""
    for n in names:
        q = Path(folder) / n
        if q.is_dir():
            raise InputError(f"{str(q)!r} is a folder; the run writes a file there", key=key)
        _not_an_input(q, key)


def plain_name(name: str, key: str) -> str:
    """A name that becomes a file name: letters, digits, ``_ . -``; no ``/``, no ``..``."""
    if not isinstance(name, str) or not _PLAIN.match(name) or ".." in name:
        raise InputError(f"must be a plain name (letters, digits, _ . -; no '/' or '..'), got "
                         f"{name!r}", key=key)
    return name


def _commit(tmp: Path, target: Path, key: str) -> None:
    files = sorted(q for q in tmp.rglob("*") if q.is_file() or q.is_symlink())
    pairs = [(q, target / q.relative_to(tmp)) for q in files]
    if not pairs:                             # the run wrote nothing: create nothing
        return
    for _, dest in pairs:                     # everything checked before anything moves
        if dest.is_dir():
            raise InputError(f"{str(dest)!r} is a folder; the run wrote a file of that name", key=key)
        for par in dest.relative_to(target).parents:
            d = target / par
            if d.exists() and not d.is_dir():
                raise InputError(f"{str(d)!r} is a file; the run wrote a folder of that name", key=key)
        _not_an_input(dest, key)
    target.mkdir(parents=True, exist_ok=True)
    for src, dest in pairs:
        dest.parent.mkdir(parents=True, exist_ok=True)
        try:
            os.replace(src, dest)
        except OSError:
            shutil.move(str(src), str(dest))


@contextmanager
def staged_dir(target, key: str = "--out"):
    """Yield a temporary folder beside ``target``; on a normal exit move its files into
    ``target`` (created then), on an exception delete it: no partial report is left."""
    target = Path(target)
    check_output_dir(target, key)
    anchor = _existing_ancestor(target.parent if str(target.parent) else Path("."))
    try:
        tmp = Path(tempfile.mkdtemp(prefix=f".{target.name or 'out'}.partial-", dir=anchor))
    except OSError as exc:                    # e.g. a pseudo file system (/proc) that root may "write"
        raise InputError(f"cannot create {str(target)!r} ({exc.strerror or exc})", key=key) from None
    try:
        yield tmp
        _commit(tmp, target, key)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def write_text_atomic(path, text: str) -> Path:
    """Write ``text`` to a temporary file beside ``path`` and rename it over ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    return path


@contextmanager
def staged_file(path):
    """Yield a temporary file name beside ``path`` (same suffix); renamed to ``path`` on a
    normal exit, deleted on an exception."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


# ------------------------------------------------------------------ argparse types
def seed_arg(s: str) -> int:
    """``--seed``: an integer in [0, 2**63 - 1]."""
    try:
        v = int(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer >= 0, got {s!r}")
    if not 0 <= v <= 2**63 - 1:
        raise argparse.ArgumentTypeError(f"must be an integer in [0, 2**63 - 1], got {s}")
    return v


def count_arg(cap: int):
    """A count in [0, cap] (the cap is documented in docs/input_safety.md)."""
    def parse(s: str) -> int:
        try:
            v = int(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an integer, got {s!r}")
        if not 0 <= v <= cap:
            raise argparse.ArgumentTypeError(f"must be in [0, {cap}], got {v}")
        return v
    parse.__name__ = "count"
    return parse


def nonneg_float_arg(s: str) -> float:
    """A finite number >= 0 (``nan`` and ``inf`` refused)."""
    try:
        v = float(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {s!r}")
    if not math.isfinite(v) or v < 0:
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {s!r}")
    return v
