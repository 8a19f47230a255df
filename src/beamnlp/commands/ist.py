"""Calibrate and diagnose the IST flexible-joint rig: everything in results/ist/ (docs/ist.md).

Reads configs/ist/rig.yaml (the data folder, start-up trim, clipping rule, plant, calibration
and diagnosis runs, and optionally ``executor:``), writes OUT/experiments/*.yaml + CSV,
OUT/plant_calibrated.yaml, OUT/calibration.json, OUT/diagnosis.json (the rig diagnosis),
OUT/diagnosis/ (``beamnlp diagnose``), OUT/report.md and figures, all written in a staging folder
and moved into OUT at the end (a failed run leaves no partial report; the recorded paths are
those under OUT). Exit 0 when the calibration converged, 1 when it did not (or the diagnosis failed).
"""
from __future__ import annotations

from pathlib import Path

from .. import default_config
from ..errors import InputError
from ..jsonio import write_json

DEFAULT_CONFIG = "configs/ist/rig.yaml"


def add_arguments(p):
    p.add_argument("--config", default=default_config("ist/rig.yaml"), help=f"study config (default {DEFAULT_CONFIG})")
    p.add_argument("--out", default="results/ist", help="output folder (default results/ist)")
    p.add_argument("--json", help="also write the summary JSON here")
    p.add_argument("--no-diagnosis", action="store_true", help="calibrate and validate only")
    from . import _executor
    _executor.add_arguments(p)


def _print_summary(R) -> None:
    cal = R.calibration.foh
    print(f"calibration ({R.config.calib_run}): {cal.status}")
    for k in cal.free:
        print(f"  {k:14s} {cal.values[k]:.6g} +- {cal.std[k]:.2g}")
    for n, row in R.validation.items():
        fp = row.fit_percent
        am = row.authors_metric
        print(f"  {n:7s} ({row.role}): fit% Thm {fp.get('Thm') if fp.get('Thm') is None else round(fp['Thm'], 1)}, "
              f"ST1 {fp.get('ST1') if fp.get('ST1') is None else round(fp['ST1'], 1)}; "
              f"tip RMSE {am['rmse_deg'] if am['rmse_deg'] is None else round(am['rmse_deg'], 2)} deg, "
              f"theta RMSE {am['theta_rmse_deg']:.2f} deg")
    ie = R.input_effects
    print(f"rig diagnosis (input effects refitted with the linear model): verdict {ie.verdict} "
          f"-> {ie.effects}")
    for m, r in ie.models.items():
        print(f"  {m:20s} fit gap {r.fit_gap:.3f}, held-out gap {r.holdout_gap:.3f}, "
              f"half-width {r.half_width_v:.3f} V")
    d = R.diagnosis
    if d is not None and d.status == "ran":
        print(f"diagnosis (as beamnlp diagnose --calibrate): verdict {d.result.get('verdict')}, "
              f"explained {d.result.get('explained')}")
    else:
        print(f"beamnlp diagnose: {d.status if d else 'skipped'}")


def run(args) -> int:
    from ..outputs import check_output_dir, check_output_file, staged_dir
    from ..reports import ist as report
    from ..studies import ExecutorSettings
    from ..studies import ist as study
    from . import _executor

    cfg = study.load_config(args.config)      # bad config (executor: too): exit 2 before --out is touched
    workers, scheduler = _executor.settings(args, cfg.path)   # --workers/--scheduler, executor:, environment
    if not cfg.data_dir.is_dir():
        raise InputError("folder not found", file=str(cfg.path), key="data_dir")
    if not cfg.plant_path.is_file():
        raise InputError(f"plant file not found: {cfg.plant_path}", file=str(cfg.path), key="model.plant")
    check_output_dir(args.out)
    if args.json:
        check_output_file(args.json, "--json")
    # staged: the study runs in a temporary folder beside --out, moved into place only when it
    # ends without an exception; the paths it records are the final ones (``final``)
    with staged_dir(args.out) as tmp:
        R = study.run(cfg, out=tmp, diagnose=not args.no_diagnosis, final=Path(args.out),
                      executor=ExecutorSettings(workers, scheduler))
        report.write(R, tmp)
    _print_summary(R)
    print(f"report -> {Path(args.out) / 'report.md'}")
    if args.json:
        write_json(args.json, R.calibration_json())
    return 0 if R.passed else 1
