"""Eigen-analysis (layer 3): eigenpairs, exact eigenvalue derivatives, the sensitivity PI.

Classes
-------
Spectrum
    Eigenvalues (ordered by real part), right and left eigenvectors, repeated pairs.
Derivatives
    First and second eigenvalue derivatives with respect to the gains.
Sensitivity
    The normalised sensitivity matrix ``S[i, j] = (G_i / Re lambda_j) d Re lambda_j / dG_i``,
    ``pi = sum S^2``, its gradient and exact Hessian, and ``reason`` when PI is not finite.
NonFinitePIWarning
    Warned by ``analyse`` when PI is nan or inf, naming the cause.

Functions
---------
analyse(loop, G, second=True, warn=True)
    (Spectrum, Derivatives, Sensitivity) of a ``ClosedLoop`` at gains ``G``.
eigen(A), derivatives(spec, dA, d2A_pairs), third_derivatives(...), sensitivity(G, spec, der)
    The steps of ``analyse``, for callers that reuse them (the NLP, the reference iterator).
nonfinite_reason(G, spec)
    Why a PI is not finite, in one sentence.

Constants
---------
REPEAT_TOL
    Relative separation below which two eigenvalues count as repeated.
"""
from .eigen import (REPEAT_TOL, Derivatives, NonFinitePIWarning, Sensitivity, Spectrum, analyse, derivatives,
                    eigen, nonfinite_reason, sensitivity, third_derivatives)

__all__ = ["Spectrum", "Derivatives", "Sensitivity", "NonFinitePIWarning", "analyse", "eigen",
           "derivatives", "third_derivatives", "sensitivity", "nonfinite_reason", "REPEAT_TOL"]
