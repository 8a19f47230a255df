"""Calibrate and diagnose the IST flexible-joint rig: everything in results/ist/ (docs/ist.md).

Reads configs/ist/rig.yaml (the data folder, start-up trim, clipping rule, plant, calibration
and diagnosis runs), writes OUT/experiments/*.yaml + CSV (SPEC section 3), OUT/plant_calibrated.yaml,
OUT/calibration.json, OUT/diagnosis.json (SPEC section 4, the rig diagnosis), OUT/diagnosis/ (``beamnlp diagnose``), OUT/report.md
and figures, all written in a staging folder and moved into OUT at the end (a failed run leaves
no partial report; the recorded paths are those under OUT). Exit 0 when the calibration converged, 1 when it did not (or the diagnosis failed).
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


def run(args) -> int:
    from ..reports.ist import load_config, run_study

    from ..outputs import check_output_dir, check_output_file, staged_dir

    from . import _executor

    cfg = load_config(args.config)      # bad config: exit 2 before --out is touched
    workers, scheduler = _executor.settings(args)   # --workers, --scheduler, then the environment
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
        s = run_study(cfg, tmp, diagnose=not args.no_diagnosis, final=Path(args.out),
                      workers=workers, scheduler=scheduler)
    cal = s["calibration"]
    print(f"calibration ({cfg.calib_run}): {cal['status']}")
    for k in cal["free"]:
        print(f"  {k:14s} {cal['values'][k]:.6g} +- {cal['std'][k]:.2g}")
    for n, row in s["validation"].items():
        fp = row["fit_percent"]
        am = row["authors_metric"]
        print(f"  {n:7s} ({row['role']}): fit% Thm {fp.get('Thm') if fp.get('Thm') is None else round(fp['Thm'], 1)}, "
              f"ST1 {fp.get('ST1') if fp.get('ST1') is None else round(fp['ST1'], 1)}; "
              f"tip RMSE {am['rmse_deg'] if am['rmse_deg'] is None else round(am['rmse_deg'], 2)} deg, "
              f"theta RMSE {am['theta_rmse_deg']:.2f} deg")
    ie = s["input_effects"]
    print(f"rig diagnosis (input effects refitted with the linear model): verdict {ie['verdict']} "
          f"-> {ie['effects']}")
    for m, r in ie["models"].items():
        print(f"  {m:20s} fit gap {r['fit_gap']:.3f}, held-out gap {r['holdout_gap']:.3f}, "
              f"half-width {r['thresholds_v']['deadband_width_v'] / 2:.3f} V")
    d = s.get("diagnosis") or {}
    if d.get("status") == "ran":
        print(f"diagnosis (as beamnlp diagnose --calibrate): verdict {d['result'].get('verdict')}, "
              f"explained {d['result'].get('explained')}")
    else:
        print(f"beamnlp diagnose: {d.get('status', 'skipped')}")
    print(f"report -> {Path(args.out) / 'report.md'}")
    if args.json:
        write_json(args.json, s)
    ok = cal["success"] and d.get("status") in (None, "ran", "not_run")
    return 0 if ok else 1
