"""beamnlp: gain design, simulation and sim-to-real diagnosis for a flexible beam on a DC servo motor.

The layers, each a subpackage that imports only those before it:
``plant`` -> ``loop`` -> ``spectral`` -> ``design`` -> ``sim`` -> ``diagnosis`` -> studies,
reports and the command line. The names below are the public API; the layers' own
``__all__`` list more. Units are the thesis's: lb, in, s, rad, V (docs/presets.md).

Functions
---------
configs_path
    Path of a default config shipped with the package (``configs_path("experimental.yaml")``).
default_config
    A command's default config: ``configs/<name>`` in a checkout's root, else the packaged path.
preset
    The pinned plants ``"experimental"`` and ``"example"`` (``beamnlp.plant.preset``).
analyse
    Spectrum, eigenvalue derivatives and normalised sensitivity PI of a closed loop
    (``beamnlp.spectral.analyse``).
problem_from_config
    A ``DesignProblem`` from a design config (``beamnlp.design``).
solve
    Solve a design problem with IPOPT, the reference iterator or scipy (``beamnlp.design``).
simulate_experiment
    Simulate an ``Experiment`` with optional unmodelled effects (``beamnlp.sim``).
load_experiment
    Read an experiment file (YAML + CSV, docs/formats.md section 3).
diagnose
    Sim-to-real gap diagnosis of experiments (``beamnlp.diagnosis``).

Classes
-------
ClosedLoop
    A(G), b(G) and their exact gain derivatives for one plant and one structure.
Structure
    Which measurements get position gains, rate estimators, low-pass filters, integral action.
InputError, ConfigError, DataError
    Bad input; the command line turns them into one line and exit code 2.

Constants
---------
CONFIGS_DIR
    The folder of the default configs (``configs_path("")``).

Examples
--------
>>> import beamnlp
>>> loop = beamnlp.ClosedLoop(beamnlp.preset("experimental"), beamnlp.Structure.named("position"))
>>> spec, der, sens = beamnlp.analyse(loop, loop.gains_vector({"G_th": 1.8}))
>>> bool(spec.max_real < 0)
True
"""
from __future__ import annotations

from pathlib import Path

from ._lazy import lazy
from .errors import ConfigError, DataError, InputError

__version__ = "0.1.0"

#: the default configs: ``src/beamnlp/configs`` (a link to the repository's ``configs/`` in a
#: checkout, real files in an installed wheel)
CONFIGS_DIR = (Path(__file__).parent / "configs").resolve()
if not CONFIGS_DIR.is_dir():         # a checkout without symlinks (git core.symlinks=false): src/../configs
    CONFIGS_DIR = (Path(__file__).parent / ".." / ".." / "configs").resolve()


def configs_path(name: str = "") -> Path:
    """Absolute path of a default config that ships with the package.

    Parameters
    ----------
    name : str, optional
        A path relative to the configs folder, e.g. ``"experimental.yaml"``,
        ``"thesis"`` or ``"ist/rig.yaml"``; empty for the folder itself.

    Returns
    -------
    pathlib.Path
        An absolute path, valid from any working directory (it need not exist: the commands
        report a missing file with its path).

    Raises
    ------
    ValueError
        For an absolute ``name`` or one that leaves the configs folder.

    Examples
    --------
    >>> configs_path("experimental.yaml").name
    'experimental.yaml'
    >>> configs_path("ist/rig.yaml").is_absolute()
    True
    """
    rel = Path(name)
    if rel.is_absolute() or ".." in rel.parts:
        raise ValueError(f"configs_path: {name!r} must be a path inside the configs folder")
    return CONFIGS_DIR / rel


def default_config(name: str) -> str:
    """A command's default config: ``configs/<name>``, from any working directory.

    Parameters
    ----------
    name : str
        A path inside the configs folder, e.g. ``"ist/rig.yaml"``.

    Returns
    -------
    str
        The relative ``configs/<name>`` when the working directory's ``configs/`` is the
        packaged one (a checkout's root, so reports name the config as they always did),
        otherwise the absolute ``configs_path(name)``.
    """
    packaged = configs_path(name)
    local = Path("configs") / name
    try:
        if local.exists() and packaged.exists() and local.samefile(packaged):
            return str(local)
    except OSError:
        pass
    return str(packaged)


_EXPORTS = {
    "preset": ".plant", "ClosedLoop": ".loop", "Structure": ".loop", "analyse": ".spectral",
    "problem_from_config": ".design", "solve": ".design",
    "simulate_experiment": ".sim", "load_experiment": ".experiment", "diagnose": ".diagnosis",
}
__getattr__, __dir__ = lazy(__name__, _EXPORTS)

__all__ = ["__version__", "configs_path", "default_config", "CONFIGS_DIR", "InputError", "ConfigError", "DataError",
           *_EXPORTS]
