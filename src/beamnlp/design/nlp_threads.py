"""Re-export of the one BLAS thread control, ``beamnlp.blas`` (kept for existing imports).

It honours ``BEAMNLP_BLAS_THREADS=keep`` for the design as for the simulator.
"""
from ..blas import ENV_BLAS_THREADS, single_thread_blas

__all__ = ["single_thread_blas", "ENV_BLAS_THREADS"]
