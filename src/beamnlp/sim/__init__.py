"""Time-domain simulation (layer 5): the thesis's manoeuvres, the unmodelled effects, experiment files.

Names are imported on first use. Effects and their keys: docs/simulation.md and
docs/formats.md, section 5.

Classes
-------
SimResult
    Sample times, the channels, V_a, angle, torque, friction state; ``diverged``.
Effects
    The unmodelled effects of one simulation (friction, delay, saturation, noise, modes, ...).

Functions
---------
simulate_experiment(exp, effects=None, *, seed=0, noise=True)
    Simulate an ``Experiment`` on its own sample times (exact discretisation).
simulate_experiment_ivp(exp, effects=None, **kw)
    The second simulator (``solve_ivp`` with event-located stick-slip), same arguments and result.
simulate_config(path, **kw)
    (SimSetup, SimResult) for a simulation config file.
parse_effects(spec, ctx), effects_to_config(effects)
    Between the ``effects:`` mapping of a config and ``Effects``.
fit_percent
    fit% of simulated against recorded channels.

Constants
---------
EFFECT_NAMES
    The effect keys a simulation config accepts.
"""
from .._lazy import lazy

_EXPORTS = {"SimResult": ".engine", "simulate_experiment": ".engine", "fit_percent": ".engine",
            "Effects": ".effects", "parse_effects": ".effects", "effects_to_config": ".effects",
            "EFFECT_NAMES": ".effects"}
__getattr__, __dir__ = lazy(__name__, _EXPORTS)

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
