"""Run the design with single-threaded BLAS (a context manager, no-op where unsupported).

The NLP does thousands of small dense operations (eigen-decompositions and products of
11 ... 45-square matrices). Multi-threaded OpenBLAS only adds synchronisation to those, and on
a loaded machine it thrashes: one 20-mode IPOPT design took 152 s with the default threads and
8 s with one thread (same machine, same result). ``threadpoolctl`` is not a dependency, so the
OpenBLAS libraries numpy and scipy loaded are found in /proc/self/maps and their
``*_set_num_threads`` entry points called through ctypes; the previous count is restored.
"""
from __future__ import annotations

import ctypes
from contextlib import contextmanager

_SYMBOLS = (("scipy_openblas_get_num_threads64_", "scipy_openblas_set_num_threads64_"),
            ("scipy_openblas_get_num_threads", "scipy_openblas_set_num_threads"),
            ("openblas_get_num_threads64_", "openblas_set_num_threads64_"),
            ("openblas_get_num_threads", "openblas_set_num_threads"))


def _openblas_handles():
    out = []
    try:
        with open("/proc/self/maps") as fh:
            paths = {ln.split()[-1] for ln in fh if "openblas" in ln.lower() and ln.split()[-1].startswith("/")}
    except OSError:
        return out
    for p in sorted(paths):
        try:
            lib = ctypes.CDLL(p)
        except OSError:
            continue
        for g, s in _SYMBOLS:
            get, set_ = getattr(lib, g, None), getattr(lib, s, None)
            if get is not None and set_ is not None:
                get.restype = ctypes.c_int
                set_.argtypes = [ctypes.c_int]
                out.append((get, set_))
                break
    return out


@contextmanager
def single_thread_blas():
    handles = []
    try:
        for get, set_ in _openblas_handles():
            n = int(get())
            set_(1)
            handles.append((set_, n))
    except Exception:            # never let thread tuning break a design
        pass
    try:
        yield
    finally:
        for set_, n in handles:
            try:
                set_(n)
            except Exception:
                pass
