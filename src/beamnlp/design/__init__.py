"""Gain design (layer 4): the design problem, its solvers and results (docs/nlp.md).

Names are imported on first use (the IPOPT solver loads CasADi only then).

Classes
-------
DesignProblem
    Plants, structure, constraints, objective, solver and gain bounds of one design.
DesignResult
    Status, gains, eigenvalues, max Re(lambda), PI, gain norm, iterations and wall time;
    ``to_json()`` is the design JSON (docs/formats.md, section 1).

Functions
---------
problem_from_config(path, solver_override=None)
    A ``DesignProblem`` from a design config (docs/formats.md, section 2).
solve(problem, solver=None, **options)
    Solve with ``"ipopt"`` (CasADi + IPOPT), ``"reference"`` (the thesis's Junkins-Bodden
    iterator) or ``"scipy"`` (SLSQP baseline).

Constants
---------
SOLVERS, OBJECTIVES
    The accepted ``solver`` and ``objective`` names.
"""
from .._lazy import lazy

_EXPORTS = {"DesignProblem": ".problem", "DesignResult": ".problem", "problem_from_config": ".problem",
            "SOLVERS": ".problem", "OBJECTIVES": ".problem", "solve": ".solvers"}
__getattr__, __dir__ = lazy(__name__, _EXPORTS)
__all__ = list(_EXPORTS)
