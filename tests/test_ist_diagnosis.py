"""The IST rig's diagnosis: the rig pipeline calls the diagnosis library (no CLI call) and
reports what ``beamnlp diagnose --calibrate`` reports; the committed results agree.

Reduced: the first seconds of the committed experiments (the full rig run is
``beamnlp ist --out results/ist``, committed under results/ist/).
"""
from __future__ import annotations

import inspect
import json
import shutil
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from beamnlp.cli import main
from beamnlp.experiment import load_experiment, write_experiment
from beamnlp.reports import ist as ist_report
from beamnlp.studies import ist as ist_study

ROOT = Path(__file__).resolve().parents[1]
RES = ROOT / "results" / "ist"
KEEP_S = 5.0


def _short(tmp_path):
    shutil.copy(RES / "plant_calibrated.yaml", tmp_path / "plant_calibrated.yaml")
    paths = {}
    for n, src in (("prbs", RES / "experiments" / "prbs.yaml"),
                   ("saw", RES / "experiments" / "diagnosis" / "saw.yaml"),
                   ("square", RES / "experiments" / "square.yaml")):
        e = load_experiment(src)
        k = e.t <= KEEP_S
        e = replace(e, t=e.t[k], channels={c: v[k] for c, v in e.channels.items()},
                    mask={c: m[k] for c, m in e.mask.items()}, plant_spec="../plant_calibrated.yaml")
        paths[n] = write_experiment(e, tmp_path / "experiments", n)
    return paths


def test_rig_pipeline_calls_the_library_not_the_cli():
    for mod in (ist_study, ist_report):
        src = inspect.getsource(mod)
        assert "cli_main" not in src and "from ..cli" not in src and "from ..commands" not in src
    assert "from ..reports" not in inspect.getsource(ist_study)        # no import runs back up
    assert "diagnose(fit, hold" in inspect.getsource(ist_study.run_diagnosis)


@pytest.mark.slow
def test_rig_pipeline_and_command_report_the_same_diagnosis(tmp_path):
    paths = _short(tmp_path)
    cfg = SimpleNamespace(diag_fit=["prbs", "saw"], diag_holdout=["square"])
    out = tmp_path / "rig"
    # reduced candidate set (same path, same options on both sides); the full run is results/ist
    d = ist_study.run_diagnosis(cfg, out, paths, include=("coulomb_friction", "hub_damping"), pairs=False)
    assert d.status == "ran"
    rig = d.result
    argv = d.argv[1:]                        # the printed command, without "beamnlp"
    assert "--calibrate" in argv and "--effects" in argv and "--no-pairs" in argv
    cli_out, cli_json = tmp_path / "cli", tmp_path / "cli.json"
    i = argv.index("--out")
    argv = argv[:i] + ["--out", str(cli_out), "--json", str(cli_json), "--quiet"]
    assert main(argv) == 0
    cmd = json.loads(cli_json.read_text())
    assert cmd["verdict"] == rig["verdict"]
    assert cmd["verdict_parameters"] == rig["verdict_parameters"]
    assert cmd["explained"] == rig["explained"]
    for k, v in rig["gap"].items():
        assert cmd["gap"][k] == pytest.approx(v, rel=1e-12, abs=1e-15)
    assert cmd["calibration"] == rig["calibration"]
    assert [r["effect"] for r in cmd["ranking"]] == [r["effect"] for r in rig["ranking"]]


def test_committed_rig_diagnosis_is_the_commands():
    """results/ist/diagnosis.json (the rig pipeline) and diagnosis/beamnlp_diagnose.json (the
    library as the command runs it) carry the same verdict and figures; the verdict names
    the deadband and the square run's remaining gap is reported as not explained."""
    rig = json.loads((RES / "diagnosis.json").read_text())
    gen = json.loads((RES / "diagnosis" / "beamnlp_diagnose.json").read_text())
    assert rig["verdict"] == gen["verdict"]
    assert rig["gap"] == gen["gap"]
    assert rig["verdict_parameters"] == gen["verdict_parameters"]
    assert "coulomb_friction" in rig["verdict"]
    assert rig["explained"] is False and rig["unexplained"]["channel"] in ("Thm", "ST1")
    g = rig["gap"]
    assert g["holdout_after"] < g["holdout_before"] and g["fit_after"] <= 0.5 * g["fit_before"]
    assert np.isfinite(rig["explained_rule"]["noise_floor_gap"])
