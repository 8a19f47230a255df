"""The closed loop (layer 2): the thesis's output feedback with rate estimators, and its extensions.

``V_a = G_sys (r - sum_j GP_j m_j - sum_j GV_j w_j)`` with rate estimators
``w_j' = g0_j (m_j' - g2 w_j)`` (docs/presets.md); optional integral action on the angle and
first-order low-passed measurements. The closed-loop matrix ``A(G)`` is polynomial in the
gains, so its gain derivatives are exact.

Classes
-------
ClosedLoop(plant, structure)
    ``A(G)``, ``b_ref(G)``, ``dA(G)``, ``d2A_pairs()``; ``gains_vector(mapping)`` and
    ``gains_dict(G)`` between named gains and the vector ordered as ``names``;
    ``to_statespace(G)`` (python-control, optional).
Structure
    Which channels get a position gain, a rate estimator, a low-pass; ``Structure.named``
    gives the thesis's ``"full"`` (11 gains), ``"partial"`` (7) and ``"position"`` (2).
GainNameError
    An unknown gain or structure name (a ``KeyError`` and ``ValueError``); the message lists
    the valid names.

Functions
---------
all_gain_names()
    Every gain name the law knows (experiment files).
thesis_law_equivalent(structure, G)
    Rewrite a low-pass law as the thesis's law (position gains + rate estimators).
shaped_reference(t, theta0, theta_target, omega), peak_acceleration(...)
    The third-order reference shaper ``omega^3 / (s + omega)^3``.

Constants
---------
STRUCTURES
    ``("full", "partial", "position")``.
"""
from .closedloop import STRUCTURES, ClosedLoop, GainNameError, Structure, all_gain_names, thesis_law_equivalent
from .prefilter import peak_acceleration, shaped_reference

__all__ = ["ClosedLoop", "Structure", "GainNameError", "all_gain_names", "thesis_law_equivalent",
           "shaped_reference", "peak_acceleration", "STRUCTURES"]
