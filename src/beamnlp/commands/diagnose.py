"""Sim-to-real gap diagnosis of experiment files (docs/formats.md, sections 1 and 4).

``beamnlp diagnose EXP.yaml... [--holdout EXP.yaml...] --out DIR [--json F]``: simulates each
experiment with its nominal model, locates the residual (channel, band, window), fits every
candidate unmodelled effect on the fit experiments, scores it on the held-out ones, and
writes DIR/report.md, DIR/diagnosis.json and figures. The input files are only read.
Exit 0 when the diagnosis ran (whatever the verdict), 1 when it could not (the nominal
simulation failed), 2 for bad input.
"""
from __future__ import annotations

import logging

from ..errors import InputError
from ..outputs import check_file_vs_dir, check_output_file, nonneg_float_arg, seed_arg, staged_dir

log = logging.getLogger(__name__)


#: the largest --recording-noise rms (V); the channels are volts (a +-10 V amplifier)
MAX_RECORDING_NOISE_V = 100.0


def add_arguments(p):
    p.add_argument("experiments", nargs="+", metavar="EXP.yaml", help="fit experiments")
    p.add_argument("--holdout", nargs="+", default=[], metavar="EXP.yaml",
                   help="held-out experiments (scored, never fitted)")
    p.add_argument("--out", required=True, help="report directory")
    p.add_argument("--json", help="also write the result JSON here")
    p.add_argument("--effects", help="comma-separated candidate effects (default: all)")
    p.add_argument("--no-pairs", action="store_true", help="do not try pairs of effects")
    p.add_argument("--recording-noise", type=nonneg_float_arg, default=None, metavar="V",
                   help="recording-noise rms (V) instead of estimating it from the data")
    p.add_argument("--seed", type=seed_arg, default=0, help="seed of the sensor-noise Monte Carlo")
    p.add_argument("--allow-outside-data", action="store_true",
                   help="let an experiment's data: name a file outside its folder")
    p.add_argument("--calibrate", action="store_true",
                   help="refit the nominal model's input gain, back EMF and per-run input offsets "
                        "with every model (docs/diagnosis.md)")
    p.add_argument("--min-holdout-reduction", type=float, default=None, metavar="R",
                   help="share of the held-out excess gap an effect must remove (default 0.3)")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")


def run(args) -> int:
    from ..diagnosis.candidates import EFFECTS
    from ..diagnosis.core import DiagnosisError, Options, diagnose
    from ..experiment import load_experiment
    from ..reports.diagnosis import check_outputs, input_files, write_report

    allow = getattr(args, "allow_outside_data", False)
    _check_distinct(args.experiments, args.holdout)
    fit = [load_experiment(p, allow_outside_data=allow) for p in args.experiments]
    hold = [load_experiment(p, allow_outside_data=allow) for p in args.holdout]
    _check_experiments(fit + hold)
    include = None
    if args.effects:
        include = tuple(s.strip() for s in args.effects.split(",") if s.strip())
        bad = [s for s in include if s not in EFFECTS]
        if bad:
            raise InputError(f"unknown effect {bad[0]!r} (known: {', '.join(EFFECTS)})", key="--effects")
    if args.recording_noise is not None and args.recording_noise < 0:
        raise InputError("must be >= 0", key="--recording-noise")
    if args.recording_noise is not None and args.recording_noise > MAX_RECORDING_NOISE_V:
        # 1e300 overflowed the noise model (OverflowError traceback)
        raise InputError(f"must be <= {MAX_RECORDING_NOISE_V:g} V (an rms on volt-range channels)",
                         key="--recording-noise")
    if args.min_holdout_reduction is not None and not 0.0 <= args.min_holdout_reduction < 1.0:
        raise InputError("must be in [0, 1)", key="--min-holdout-reduction")
    from pathlib import Path

    outs = [Path(args.out) / "report.md", Path(args.out) / "diagnosis.json"]
    if args.json:
        outs.append(Path(args.json))
    check_outputs(outs, input_files(fit + hold))
    if args.json:
        check_output_file(args.json, "--json")
        check_file_vs_dir(args.json, args.out)
    opts = Options(pairs=not args.no_pairs, recording_noise=args.recording_noise, include=include,
                   seed=args.seed, calibrate=args.calibrate,
                   **({} if args.min_holdout_reduction is None
                      else {"min_holdout_reduction": args.min_holdout_reduction}),
                   progress=None if args.quiet else log.info)
    with staged_dir(args.out) as tmp:     # the folder is checked now and written at the end
        try:
            d = diagnose(fit, hold, options=opts)
        except DiagnosisError as exc:
            log.error("beamnlp diagnose: %s", exc)
            return 1                      # nothing staged: nothing is written
        res = write_report(d, tmp, None)
    if args.json:
        from ..jsonio import write_json
        write_json(args.json, res)
    g = res["gap"]
    print(f"verdict: {res['verdict']}  ({res['reason']})")
    for eff, p in res["verdict_parameters"].items():
        print(f"  {eff}: " + ", ".join(f"{k}={v}" for k, v in p.items()))
    print(f"gap fit {g['fit_before']:.4f} -> {g['fit_after']:.4f}"
          + (f", holdout {g['holdout_before']:.4f} -> {g['holdout_after']:.4f}" if g["holdout_before"] is not None else ""))
    print(f"where: channel {res['where']['channel']}, band {res['where']['band']}, window {res['where']['window']}")
    u = res.get("unexplained") or {}
    print(f"explained: {str(res['explained']).lower()} ({res['explained_rule']['rule']})"
          + ("" if res["explained"] else
             f"; the rest lies in channel {u.get('channel')}, band {u.get('band')}, window {u.get('window')}"))
    print(f"report -> {Path(args.out) / 'report.md'}")
    return 0


def _check_distinct(fit_paths, hold_paths) -> None:
    """Each experiment file once: a held-out experiment that is also a fit one (or a file given
    twice) would make the held-out gap a copy of the fit gap."""
    import os

    seen = {}
    for key, paths in (("EXP.yaml", fit_paths), ("--holdout", hold_paths)):
        for p in paths:
            r = os.path.realpath(p)
            if r in seen:
                raise InputError(f"{str(p)!r} is given twice (also as {seen[r]}); each experiment "
                                 "is either fitted or held out, once", key=key)
            seen[r] = key


def _check_experiments(exps) -> None:
    """Exit 2 before any work: an experiment without a recorded output channel, or one whose
    simulation would exceed the memory budget (beamnlp.sim.config.check_sim_budget)."""
    import numpy as np

    from ..config import Ctx
    from ..sim.config import check_sim_budget
    from ..sim.engine import DEFAULT_STEP_S

    for e in exps:
        if not e.outputs:
            raise InputError("no recorded output channel (Thm, ST1, ST2, ST3) to compare with",
                             file=str(e.source), key="data")
        for c in e.outputs:
            y = np.asarray(e.channels[c])[e.channel_mask(c)]
            if y.size and float(np.ptp(y)) == 0.0:
                # the gap is normalised by each channel's variation: a flat channel made every
                # gap inf, and the verdict then named effects "explaining" inf -> inf
                raise InputError(f"column {c!r} of the data file is constant over its kept samples "
                                 "(the gap is normalised by its variation); drop the column or check "
                                 "the recording", file=str(e.source), key="data")
        check_sim_budget(e, DEFAULT_STEP_S, None, Ctx(e.source), "data")
