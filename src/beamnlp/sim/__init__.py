"""Time-domain simulation: the thesis's manoeuvres, the unmodelled effects, experiment files.

``simulate_experiment(exp, effects=None, *, seed=0, noise=True)`` simulates an
``Experiment`` on its own sample times; ``simulate_config(path)`` builds the experiment
from a simulation config (SPEC.md section 5) and simulates it.
``simulate_experiment_ivp`` is the second simulator (``ivp.py``: solve_ivp with events),
same arguments and result.
"""
from .effects import EFFECT_NAMES, Effects, effects_to_config, parse_effects
from .engine import SimResult, fit_percent, simulate_experiment

__all__ = ["simulate_experiment", "SimResult", "Effects", "parse_effects", "effects_to_config",
           "EFFECT_NAMES", "fit_percent", "simulate_config", "simulate_experiment_ivp"]


def simulate_config(path, **kw):
    """(SimSetup, SimResult) for a simulation config file; see ``beamnlp.sim.config``."""
    from .config import simulate_config as _sc

    return _sc(path, **kw)


def simulate_experiment_ivp(exp, effects=None, **kw):
    """The second simulator; see ``beamnlp.sim.ivp.simulate_experiment_ivp``."""
    from .ivp import simulate_experiment_ivp as _ivp

    return _ivp(exp, effects, **kw)
