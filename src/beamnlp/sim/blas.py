"""Run small-matrix work with single-threaded OpenBLAS, then restore the thread counts.

The simulator's matrices are 10..40 wide. OpenBLAS's threads only add synchronisation there,
and on a loaded machine they add a lot: a 19x19 expm took 24 ms with 2 threads against 0.04
ms with 1, and a matvec took 5 us against 1.4 us. ``single_thread_blas()`` finds the OpenBLAS
libraries already loaded in the process (numpy's and scipy's copies) and sets them to one
thread for the duration, as threadpoolctl would. It is a no-op where that is not possible
(no /proc, another BLAS) and when BEAMNLP_BLAS_THREADS=keep.
"""
from __future__ import annotations

import ctypes
import os
from contextlib import contextmanager

_PAIRS = (("scipy_openblas_get_num_threads64_", "scipy_openblas_set_num_threads64_"),
          ("scipy_openblas_get_num_threads", "scipy_openblas_set_num_threads"),
          ("openblas_get_num_threads64_", "openblas_set_num_threads64_"),
          ("openblas_get_num_threads", "openblas_set_num_threads"))
_LIBS = None


def _libraries():
    global _LIBS
    if _LIBS is not None:
        return _LIBS
    found = []
    try:
        with open("/proc/self/maps") as fh:
            paths = sorted({ln.split()[-1] for ln in fh if "openblas" in ln.lower()
                            and ln.split()[-1].startswith("/")})
    except OSError:
        paths = []
    for p in paths:
        try:
            lib = ctypes.CDLL(p)
        except OSError:
            continue
        for get, set_ in _PAIRS:
            if hasattr(lib, get) and hasattr(lib, set_):
                g, s = getattr(lib, get), getattr(lib, set_)
                g.restype = ctypes.c_int
                s.argtypes = [ctypes.c_int]
                found.append((g, s))
                break
    _LIBS = found
    return found


@contextmanager
def single_thread_blas():
    """Context manager: OpenBLAS at one thread inside, the previous counts restored after."""
    if os.environ.get("BEAMNLP_BLAS_THREADS", "") == "keep":
        yield
        return
    libs = _libraries()
    before = []
    for g, s in libs:
        try:
            n = int(g())
            before.append((s, n))
            if n != 1:
                s(1)
        except Exception:  # pragma: no cover - a foreign library with these names
            continue
    try:
        yield
    finally:
        for s, n in before:
            if n != 1:
                s(n)
