"""The one BLAS thread control: run small-matrix work with single-threaded OpenBLAS.

Both the design (eigen-decompositions and products of 11..45-square matrices, thousands per
solve) and the simulator (10..40-wide matrices) do small dense work. OpenBLAS's threads only
add synchronisation there, and on a loaded machine they add a lot: one 20-mode IPOPT design
took 152 s with the default threads and 8 s with one thread (same result); a 19x19 expm took
24 ms with 2 threads against 0.04 ms with 1, and a matvec 5 us against 1.4 us.

``single_thread_blas()`` finds the OpenBLAS libraries already loaded in the process (numpy's
and scipy's copies, found in /proc/self/maps; ``threadpoolctl`` is not a dependency) and sets
them to one thread for the duration through their ``*_set_num_threads`` entry points, then
restores the previous counts. It is a no-op where that is not possible (no /proc, another
BLAS) and when the environment variable ``BEAMNLP_BLAS_THREADS=keep`` is set (for both the
design and the simulator). ``beamnlp.design.nlp_threads`` and ``beamnlp.sim.blas`` re-export
it. Like ``beamnlp.executor``, this module imports nothing from beamnlp.
"""
from __future__ import annotations

import ctypes
import os
import sys
from contextlib import contextmanager

_PAIRS = (("scipy_openblas_get_num_threads64_", "scipy_openblas_set_num_threads64_"),
          ("scipy_openblas_get_num_threads", "scipy_openblas_set_num_threads"),
          ("openblas_get_num_threads64_", "openblas_set_num_threads64_"),
          ("openblas_get_num_threads", "openblas_set_num_threads"))
_LIBS: dict = {}
#: (len(sys.modules) at the last scan, its result)
_SCAN: list = [-1, []]
#: set to "keep" to leave the BLAS thread counts alone
ENV_BLAS_THREADS = "BEAMNLP_BLAS_THREADS"

__all__ = ["single_thread_blas", "one_blas_thread", "ENV_BLAS_THREADS"]


def _libraries():
    """(get, set) entry points of every OpenBLAS loaded now (scanned again whenever a module was
    imported since the last scan: scipy's copy may load after numpy's; the handles are cached
    per library path)."""
    n_mod = len(sys.modules)
    if _SCAN[0] == n_mod:
        return _SCAN[1]
    try:
        with open("/proc/self/maps") as fh:
            paths = sorted({ln.split()[-1] for ln in fh if "openblas" in ln.lower()
                            and ln.split()[-1].startswith("/")})
    except OSError:
        paths = []
    found = []
    for p in paths:
        if p not in _LIBS:
            _LIBS[p] = _entry_points(p)
        if _LIBS[p] is not None:
            found.append(_LIBS[p])
    _SCAN[:] = [n_mod, found]
    return found


def _entry_points(path):
    try:
        lib = ctypes.CDLL(path)
    except OSError:
        return None
    for get, set_ in _PAIRS:
        if hasattr(lib, get) and hasattr(lib, set_):
            g, s = getattr(lib, get), getattr(lib, set_)
            g.restype = ctypes.c_int
            s.argtypes = [ctypes.c_int]
            return g, s
    return None


@contextmanager
def single_thread_blas():
    """Context manager: OpenBLAS at one thread inside, the previous counts restored after.

    Examples
    --------
    >>> from beamnlp.blas import single_thread_blas
    >>> with single_thread_blas():
    ...     pass                      # small dense work here
    """
    if os.environ.get(ENV_BLAS_THREADS, "") == "keep":
        yield
        return
    before = _to_one_thread()
    try:
        yield
    finally:
        for s, n in before:
            if n != 1:
                s(n)


def _to_one_thread() -> list:
    """Every OpenBLAS loaded now at one thread; returns [(set, count before), ...]."""
    before = []
    for g, s in _libraries():
        try:
            n = int(g())
            before.append((s, n))
            if n != 1:
                s(1)
        except (OSError, ValueError, TypeError, ctypes.ArgumentError):  # pragma: no cover
            continue            # a foreign library exporting these names: leave it alone
    return before


def one_blas_thread() -> None:
    """Set every OpenBLAS loaded now to one thread for the rest of the process (a pool worker's:
    ``beamnlp.executor``'s initializer). ``OPENBLAS_NUM_THREADS=1`` set in a worker acts only on
    a library loaded after it, and a spawned worker has loaded numpy's by the time its
    initializer runs (measured: 2 threads in each worker of a spawned pool of 2 on 2 cores).
    A no-op with ``BEAMNLP_BLAS_THREADS=keep``."""
    if os.environ.get(ENV_BLAS_THREADS, "") != "keep":
        _to_one_thread()
