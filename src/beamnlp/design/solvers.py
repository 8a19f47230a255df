"""One entry point for every solver: ``solve(problem) -> DesignResult``.

Each solver module exposes ``solve(problem, **options) -> DesignResult`` and never raises
for a failed solve: a failure is a result with status ``failed`` or ``infeasible``.
"""
from __future__ import annotations

import importlib

from .problem import DesignProblem, DesignResult

MODULES = {"ipopt": "beamnlp.design.nlp", "reference": "beamnlp.design.reference",
           "scipy": "beamnlp.design.scipy_solver"}


def solve(problem: DesignProblem, solver: str | None = None, **options) -> DesignResult:
    """Solve ``problem`` with ``solver`` (default: the problem's own)."""
    name = solver or problem.solver
    mod = importlib.import_module(MODULES[name])
    return mod.solve(problem, **options)
