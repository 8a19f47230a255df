"""Time-domain simulation: the thesis's manoeuvres, the unmodelled effects, experiment files.

``simulate_experiment(exp, effects=None, *, seed=0, noise=True)`` simulates an
``Experiment`` on its own sample times; ``simulate_config(path)`` builds the experiment
from a simulation config (SPEC.md section 5) and simulates it.
"""
from .effects import EFFECT_NAMES, Effects, effects_to_config, parse_effects
from .engine import SimResult, fit_percent, simulate_experiment

__all__ = ["simulate_experiment", "SimResult", "Effects", "parse_effects", "effects_to_config",
           "EFFECT_NAMES", "fit_percent", "simulate_config"]


def simulate_config(path, **kw):
    """(SimSetup, SimResult) for a simulation config file; see ``beamnlp.sim.config``."""
    from .config import simulate_config as _sc

    return _sc(path, **kw)
