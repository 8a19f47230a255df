"""Time response of a simulation config (docs/formats.md, section 5) into --out DIR.

Writes DIR/response.csv (t, Va, Thm, ST1, ST2, ST3, theta_deg, torque_lb_in, friction_lb_in,
stuck), DIR/response.png (angle, strain outputs, motor torque, like the seed's Figs.
7.5-7.22), DIR/strains.png (one panel per gauge, like Figs. 7.3, 7.4, 7.14), DIR/summary.json; with ``--experiment NAME`` also NAME.yaml + NAME.csv in the
experiment format (docs/formats.md, section 3). When the config names a ``data`` file the recorded
channels are drawn too and the fit% of every channel is reported (docs/formats.md, section 4).
Exit code 1 if the response diverged (non-finite or beyond 1e6).
"""
from __future__ import annotations

import csv
import logging
from pathlib import Path

import numpy as np

from ..experiment import write_experiment
from ..jsonio import write_json
from ..outputs import check_file_vs_dir, check_output_file, check_outputs_in, plain_name, seed_arg, staged_dir
from ..plant.model import CHANNELS
from ..errors import ConfigError
from ..sim.config import INTEGRATORS, load_sim_config, result_experiment
from ..sim.effects import effects_to_config
from ..sim.engine import fit_percent

log = logging.getLogger(__name__)


def add_arguments(p):
    p.add_argument("config", help="simulation config (docs/formats.md, section 5) or an experiment YAML")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--experiment", metavar="NAME", help="also write NAME.yaml + NAME.csv (docs/formats.md, section 3)")
    p.add_argument("--json", help="write the summary JSON here too")
    p.add_argument("--seed", type=seed_arg, help="override the config's seed (an integer >= 0)")
    p.add_argument("--allow-outside-data", action="store_true",
                   help="let the config's data: name a file outside its folder")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    p.add_argument("--integrator", choices=INTEGRATORS,
                   help="override the config's integrator: engine (exact discretization, the "
                        "default) | ivp (the second simulator: solve_ivp with events; it also "
                        "runs the truth-only effects)")


def summary(setup, res) -> dict:
    exp = setup.experiment
    th = np.degrees(res.theta)
    out = {"format": "beamnlp-simulation/1", "name": exp.name, "manoeuvre": setup.manoeuvre,
           "source": str(setup.source) if setup.source else None,
           "effects": effects_to_config(setup.effects), "seed": setup.seed,
           "integrator": setup.integrator,
           "gains": exp.gains, "reference_deg": exp.reference_deg,
           "duration_s": float(res.t[-1] - res.t[0]), "samples": int(len(res.t)),
           "peak_torque_lb_in": res.peak_torque, "rms_torque_lb_in": res.rms_torque,
           "peak_Va": float(np.max(np.abs(res.channels["Va"]))),
           "final_theta_deg": float(th[-1]),
           "final_error_deg": float(th[-1] - exp.reference_deg),
           "stuck_at_end": bool(res.stuck[-1]) if len(res.stuck) else False,
           "info": res.info}
    if setup.recorded:
        fits = {}
        for c in ("Va",) + CHANNELS:
            if c in exp.channels:
                m = exp.channel_mask(c)        # excluded samples (e.g. clipped) do not count
                fits[c] = fit_percent(exp.channels[c][m], np.asarray(res.channels[c])[m])
        out["fit_percent"] = fits
    return out


def write_csv(path: Path, res):
    cols = ["t", "Va"] + list(CHANNELS)
    data = [res.t, res.channels["Va"]] + [res.channels[c] for c in CHANNELS]
    data += [np.degrees(res.theta), res.torque, res.friction, res.stuck.astype(int)]
    cols += ["theta_deg", "torque_lb_in", "friction_lb_in", "stuck"]
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for row in zip(*data):
            w.writerow([f"{v:.10g}" for v in row])


def plot_response(path: Path, setup, res):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    exp = setup.experiment
    fig, ax = plt.subplots(3, 1, figsize=(7.5, 8), sharex=True)
    ax[0].plot(res.t, np.degrees(res.theta), label="theta (sim)")
    if setup.recorded and "Thm" in exp.channels:
        ax[0].plot(exp.t, np.degrees(exp.channels["Thm"] / exp.plant.T[0, 0]), "k:", lw=1,
                   label="theta from recorded Thm")
    if exp.reference_deg:
        ax[0].axhline(exp.reference_deg, color="grey", lw=0.8, ls="--", label="reference")
    ax[0].set_ylabel("hub angle (deg)")
    ax[0].legend(loc="best", fontsize=8)
    for c in ("ST1", "ST2", "ST3"):
        line, = ax[1].plot(res.t, res.channels[c], lw=1, label=c)
        if setup.recorded and c in exp.channels:
            ax[1].plot(exp.t, exp.channels[c], ":", color=line.get_color(), lw=1)
    ax[1].set_ylabel("strain outputs (V)")
    ax[1].legend(loc="best", fontsize=8)
    ax[2].plot(res.t, res.torque, label="motor torque")
    if np.any(res.friction):
        ax[2].plot(res.t, res.friction, lw=0.8, label="hub friction")
    ax[2].set_ylabel("torque (lb in)")
    ax[2].set_xlabel("time (s)")
    ax[2].legend(loc="best", fontsize=8)
    ax[0].set_title(f"{exp.name}: {setup.manoeuvre}, peak torque {res.peak_torque:.3g} lb in, "
                    f"rms {res.rms_torque:.3g} lb in", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_strains(path: Path, setup, res):
    """The three strain outputs one above the other, as the seed's Figs. 7.3, 7.4, 7.14."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    exp = setup.experiment
    fig, ax = plt.subplots(3, 1, figsize=(7.5, 7), sharex=True)
    for a, c in zip(ax, ("ST1", "ST2", "ST3")):
        a.plot(res.t, res.channels[c], lw=1, label="sim")
        if setup.recorded and c in exp.channels:
            a.plot(exp.t, exp.channels[c], "k:", lw=1, label="recorded")
            a.legend(loc="best", fontsize=8)
        a.set_ylabel(f"{c} (V)")
    ax[-1].set_xlabel("time (s)")
    ax[0].set_title(f"{exp.name}: strain gauge outputs", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run(args) -> int:
    if args.experiment:
        plain_name(args.experiment, "--experiment")
    setup = load_sim_config(args.config, seed=args.seed,
                            allow_outside_data=getattr(args, "allow_outside_data", False))
    if getattr(args, "integrator", None):
        if args.integrator != "ivp" and setup.effects.truth_only:
            raise ConfigError(f"{setup.effects.truth_only[0]} is a truth-only effect: only "
                              "--integrator ivp runs it", file=str(args.config),
                              key=f"effects.{setup.effects.truth_only[0]}")
        setup.integrator = args.integrator
    final = Path(args.out)
    names = ["response.csv", "summary.json", "response.png", "strains.png"]
    if args.experiment:
        names += [f"{args.experiment}.yaml", f"{args.experiment}.csv"]
    check_outputs_in(final, names)
    if args.json:
        check_output_file(args.json, "--json")
        check_file_vs_dir(args.json, args.out)
    with staged_dir(final) as out:
        rc, s = _run(args, setup, out, final)
    if args.json:                  # after the folder is in place
        write_json(args.json, s)
    return rc


def _run(args, setup, out: Path, final: Path) -> int:
    log.info("simulating %s (%s, %d samples)", setup.experiment.name, setup.manoeuvre,
             len(setup.experiment.t))
    res = setup.run()
    finite = all(np.all(np.isfinite(v)) for v in res.channels.values()) and np.all(np.isfinite(res.states))
    diverged = (not finite) or float(np.max(np.abs(res.states))) > 1e6
    s = summary(setup, res)
    s["diverged"] = bool(diverged)
    write_csv(out / "response.csv", res)
    if not args.no_figures and finite:
        plot_response(out / "response.png", setup, res)
        plot_strains(out / "strains.png", setup, res)
    if args.experiment:
        exp = result_experiment(setup, res)
        spec = exp.plant_spec
        if isinstance(spec, str) and spec.endswith((".yaml", ".yml")) and setup.source is not None:
            exp.plant_spec = str((setup.source.parent / spec).resolve())
        # 17 significant digits: the file reloads to the same floats, so re-simulating it
        # with the same config reproduces it exactly
        ypath = final / write_experiment(exp, out, args.experiment, digits=17).name
        s["experiment"] = str(ypath)
        log.info("experiment -> %s", ypath)
    write_json(out / "summary.json", s)
    print(f"peak torque {res.peak_torque:.4g} lb in, rms torque {res.rms_torque:.4g} lb in, "
          f"final theta {s['final_theta_deg']:.4g} deg (reference {setup.experiment.reference_deg:g})")
    if "fit_percent" in s:
        print("fit %: " + ", ".join(f"{c} {v:.2f}" for c, v in s["fit_percent"].items()))
    if diverged:
        log.warning("the response diverged")
        return 1, s
    return 0, s
