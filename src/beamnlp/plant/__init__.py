"""The beam-on-motor plant (layer 1): ``M q'' + C q' + K q = B V_a``, ``m = T q``.

Units lb, in, s, rad, V; q = [theta, q_1 .. q_N]; the measurements m = [Thm, ST1, ST2, ST3]
in volts. The presets and their sources: docs/presets.md; the plant mapping of configs:
docs/formats.md, section 5.

Classes
-------
Plant
    Frozen matrices M, C, K, B, T with ``frequencies()``, ``open_loop_eigenvalues()``,
    ``with_changes(...)`` and ``to_statespace()`` (python-control, optional).
BeamParams, MotorParams, Instruments
    The beam (L, EI, mass per length), the motor (torque or voltage drive, input gain, back
    EMF) and the instrumentation (pot gain, gauge positions and bridge gains).
UnknownPresetError
    Raised by ``preset`` for a name not in ``PRESETS`` (a ``KeyError``; lists the valid ones).

Functions
---------
preset(name, **kw)
    The pinned ``"experimental"`` (torque-driven) or ``"example"`` (voltage-driven) plant.
build_plant(name, *, integrals, count, damping, ...)
    Assemble a plant: the thesis's tabulated integrals or exact ones with ``count`` modes.
plant_from_config(spec, ctx, base_dir=None)
    A plant from a config value (a preset name, a mapping, or a path to a plant file).
plant_to_config(plant)
    The mapping that rebuilds ``plant``.
root_locus(plant, values=None), plot_root_locus(plant, path, values=None)
    Open-loop eigenvalues against the back-EMF term K_T K_B / R_a (Fig. 5.2).

Constants
---------
CHANNELS
    ``("Thm", "ST1", "ST2", "ST3")``, the order of the rows of ``T``.
PRESETS
    ``("experimental", "example")``.
"""
from .config import plant_from_config, plant_to_config
from .model import (CHANNELS, PRESETS, BeamParams, Instruments, MotorParams, Plant, UnknownPresetError,
                    build_plant, preset)
from .rootlocus import plot_root_locus, root_locus

__all__ = ["Plant", "BeamParams", "MotorParams", "Instruments", "UnknownPresetError", "preset",
           "build_plant", "plant_from_config", "plant_to_config", "root_locus", "plot_root_locus",
           "CHANNELS", "PRESETS"]
