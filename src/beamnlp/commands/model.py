"""Open-loop analysis of the plant in CONFIG: eigenvalues, frequencies, matrices (docs/formats.md, section 1).

CONFIG is any beamnlp config with a ``plant`` key (design, simulation or experiment file),
or a plant YAML itself. ``--rootlocus FIG`` also draws the eigenvalues against the back-EMF
term K_T K_B / R_a from 0 to infinity (the seed's Fig. 5.2).
"""
from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from ..config import Ctx, check_keys, load_yaml
from ..jsonio import write_json
from ..outputs import FIGURE_TYPES, check_output_file, staged_file
from ..plant.config import PLANT_KEYS, plant_from_config

log = logging.getLogger(__name__)

#: keys a config may carry beside ``plant``; they belong to the other commands
OTHER_KEYS = {"format", "name", "plants", "controller", "constraints", "objective", "solver",
              "gains", "multistart", "solver_options", "initial", "reference", "data", "notes",
              "duration_s", "sample_rate_hz", "control_rate_hz", "effects", "manoeuvre", "seed",
              "recording_noise", "excluded", "outputs", "impulse",
              "gain_rounding", "nonlinear_beam", "integrator"}


def add_arguments(p):
    p.add_argument("config", help="YAML file with a plant key (or a plant mapping)")
    p.add_argument("--json", help="write the result JSON here")
    p.add_argument("--rootlocus", help="write the back-EMF root-locus figure here (PNG)")


def load_plant(path):
    path = Path(path)
    data = load_yaml(path)
    ctx = Ctx(path)
    if "plant" in data:
        check_keys(data, OTHER_KEYS | {"plant"}, ctx)
        return plant_from_config(data["plant"], ctx.sub("plant"), path.parent)
    check_keys(data, PLANT_KEYS, ctx)
    return plant_from_config(data, ctx, path.parent)


def run(args) -> int:
    plant = load_plant(args.config)
    if args.json:
        check_output_file(args.json, "--json")
    if args.rootlocus:
        check_output_file(args.rootlocus, "--rootlocus", suffixes=FIGURE_TYPES)
    ev = plant.open_loop_eigenvalues()
    freqs = plant.frequencies()
    A, _, _ = plant.state_matrices
    zeta = [float(-e.real / abs(e)) for e in ev if e.imag > 1e-9]
    out = {"plant": plant.name, "integrals": plant.integrals, "modes": plant.n_modes,
           "damping": plant.damping,
           "eigenvalues": [[float(e.real), float(e.imag)] for e in ev],
           "frequencies_rad_s": [float(f) for f in freqs],
           "frequencies_hz": [float(f / 2 / np.pi) for f in freqs],
           "damping_ratios": sorted(zeta, key=lambda z: z),
           "M": plant.M.tolist(), "C": plant.C.tolist(), "K": plant.K.tolist(),
           "B": plant.B.tolist(), "T": plant.T.tolist(), "channels": ["Thm", "ST1", "ST2", "ST3"]}
    print(f"plant {plant.name}: {plant.n_modes} modes ({plant.integrals} integrals), damping {plant.damping}")
    print("frequencies (rad/s): " + ", ".join(f"{f:.4g}" for f in freqs))
    if args.json:
        write_json(args.json, out)
    if args.rootlocus:
        from ..plant.rootlocus import plot_root_locus

        with staged_file(args.rootlocus) as tmp:
            plot_root_locus(plant, tmp)
        log.info("root locus -> %s", args.rootlocus)
    return 0
