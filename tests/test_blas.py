"""The one BLAS thread control (beamnlp.blas), re-exported by design.nlp_threads and sim.blas."""
import numpy as np
import scipy.linalg  # noqa: F401  (loads scipy's OpenBLAS too)

from beamnlp import blas
from beamnlp.design import nlp_threads
from beamnlp.sim import blas as sim_blas


def _counts():
    return [int(g()) for g, _ in blas._libraries()]


def test_one_implementation_behind_both_names():
    assert nlp_threads.single_thread_blas is blas.single_thread_blas
    assert sim_blas.single_thread_blas is blas.single_thread_blas


def test_single_thread_inside_and_restored_after(monkeypatch):
    monkeypatch.delenv(blas.ENV_BLAS_THREADS, raising=False)
    np.linalg.eigvals(np.eye(3))
    before = _counts()
    if not before:
        return                       # no OpenBLAS in this process: the control is a no-op
    with nlp_threads.single_thread_blas():
        assert _counts() == [1] * len(before)
    assert _counts() == before


def test_keep_leaves_the_counts_alone_for_the_design_too(monkeypatch):
    before = _counts()
    if not before or max(before) == 1:
        return                       # nothing to observe with one thread
    monkeypatch.setenv(blas.ENV_BLAS_THREADS, "keep")
    for ctl in (nlp_threads.single_thread_blas, sim_blas.single_thread_blas):
        with ctl():
            assert _counts() == before
