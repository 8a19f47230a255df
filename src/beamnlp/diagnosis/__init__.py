"""Sim-to-real diagnosis (layer 6): where the gap lies, which effect explains it (docs/diagnosis.md).

Names are imported on first use.

Classes
-------
Diagnosis
    The result of ``diagnose``: gaps before/after, ranking, verdict, where the rest lies.
Options
    Settings of a diagnosis (pairs of effects, recording noise, seed, calibration, ...).
DiagnosisError
    A diagnosis that cannot be made from the given experiments.

Functions
---------
diagnose(fit_exps, holdout_exps=(), simulate=None, options=None)
    Compare experiments with the nominal model, fit candidate effects, pick the verdict.

Constants
---------
EFFECTS
    The effect names the diagnosis tries (docs/formats.md, section 4).
"""
from .._lazy import lazy

_EXPORTS = {"diagnose": ".core", "Diagnosis": ".core", "Options": ".core", "DiagnosisError": ".core",
            "EFFECTS": ".candidates"}
__getattr__, __dir__ = lazy(__name__, _EXPORTS)
__all__ = list(_EXPORTS)
