"""``beamnlp diagnose`` through the command line: the shared examples with the project's
simulator (slow tests, one diagnosis each), bad experiment files (docs/formats.md section 3 -> exit 2),
and the input files left untouched."""
from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import pytest

from beamnlp.cli import main

EXAMPLES = Path(__file__).resolve().parents[2] / "shared" / "examples"


def _hashes(folder):
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(Path(folder).iterdir()) if p.is_file()}


@pytest.fixture(scope="module")
def friction_run(tmp_path_factory):
    """friction: p45 fitted, slew30 held out, copied so that the report can sit beside them."""
    work = tmp_path_factory.mktemp("friction")
    for p in (EXAMPLES / "friction").iterdir():
        if p.suffix in (".yaml", ".csv"):
            shutil.copy(p, work / p.name)
    before = _hashes(work)
    rc = main(["diagnose", str(work / "p45.yaml"), "--holdout", str(work / "slew30.yaml"),
               "--out", str(work), "--json", str(work / "out.json"), "--quiet"])
    return rc, work, before


def test_friction_example_is_coulomb_friction_near_0_15(friction_run):
    rc, work, _ = friction_run
    assert rc == 0
    r = json.loads((work / "out.json").read_text())
    assert r["verdict"] == ["coulomb_friction"]
    tq = r["verdict_parameters"]["coulomb_friction"]["torque_lb_in"]
    assert abs(tq - 0.15) <= 0.2 * 0.15          # answer.json: 0.15 lb in
    assert r["gap"]["holdout_after"] <= 0.5 * r["gap"]["holdout_before"]
    assert r["ranking"][0]["effect"] == "coulomb_friction"
    assert (work / "report.md").is_file() and (work / "diagnosis.json").is_file()


def test_diagnosis_does_not_alter_its_inputs(friction_run):
    _, work, before = friction_run
    after = _hashes(work)
    assert {k: after[k] for k in before} == before


def test_nominal_example_gets_an_empty_verdict(tmp_path):
    rc = main(["diagnose", str(EXAMPLES / "nominal" / "pd30.yaml"), "--holdout",
               str(EXAMPLES / "nominal" / "p45.yaml"), "--out", str(tmp_path / "o"),
               "--json", str(tmp_path / "n.json"), "--quiet"])
    assert rc == 0
    r = json.loads((tmp_path / "n.json").read_text())
    assert r["verdict"] == []
    assert r["gap"]["fit_after"] == r["gap"]["fit_before"]


def test_refuses_to_write_its_json_over_an_input(tmp_path, capsys):
    shutil.copy(EXAMPLES / "nominal" / "p45.yaml", tmp_path / "p45.yaml")
    shutil.copy(EXAMPLES / "nominal" / "p45.csv", tmp_path / "p45.csv")
    before = _hashes(tmp_path)
    rc = main(["diagnose", str(tmp_path / "p45.yaml"), "--out", str(tmp_path / "o"),
               "--json", str(tmp_path / "p45.csv"), "--quiet"])
    assert rc == 2
    assert "refusing to overwrite" in capsys.readouterr().err
    assert _hashes(tmp_path) == before


# ---------------------------------------------------------------- bad experiment files
GOOD_YAML = (EXAMPLES / "nominal" / "p45.yaml").read_text()
GOOD_CSV = (EXAMPLES / "nominal" / "p45.csv").read_text().splitlines()


def _case(tmp_path, yaml_text=GOOD_YAML, csv_lines=GOOD_CSV, csv=True):
    (tmp_path / "p45.yaml").write_text(yaml_text)
    if csv:
        (tmp_path / "p45.csv").write_text("\n".join(csv_lines) + "\n")
    return tmp_path / "p45.yaml"


def _row(k, fn):
    lines = list(GOOD_CSV)
    lines[k] = fn(lines[k])
    return lines


BAD = {
    "missing t column": (dict(csv_lines=[",".join(l.split(",")[1:]) for l in GOOD_CSV]), ("missing column 't'", "row 1")),
    "non-monotonic t": (dict(csv_lines=_row(5, lambda l: "0.0" + l[l.index(","):])), ("not increasing", "row 6")),
    "NaN cell": (dict(csv_lines=_row(10, lambda l: l.rsplit(",", 1)[0] + ",nan")), ("NaN", "row 11")),
    "non-numeric cell": (dict(csv_lines=_row(12, lambda l: l.rsplit(",", 1)[0] + ",abc")), ("non-numeric", "row 13")),
    "unknown channel": (dict(csv_lines=[GOOD_CSV[0].replace("ST3", "ST9")] + GOOD_CSV[1:]), ("unknown channel 'ST9'", "row 1")),
    "missing CSV": (dict(csv=False), ("data file not found", "p45.csv")),
    "unknown preset": (dict(yaml_text=GOOD_YAML.replace("plant: experimental", "plant: lab_rig_2")), ("unknown preset", "key 'plant'")),
    "unknown gain": (dict(yaml_text=GOOD_YAML.replace("G_th: 1.8", "G_th: 1.8\n    G_bogus: 2.0")), ("unknown gain name", "G_bogus")),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_experiment_file_exits_2_naming_file_and_place(tmp_path, capsys, case):
    kw, expect = BAD[case]
    (tmp_path / "in").mkdir()
    path = _case(tmp_path / "in", **kw)
    rc = main(["diagnose", str(path), "--out", str(tmp_path / "o"), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert "p45" in err
    for s in expect:
        assert s in err, err
    assert not (tmp_path / "o" / "report.md").exists()


def test_bad_holdout_file_exits_2(tmp_path, capsys):
    path = _case(tmp_path, csv_lines=_row(5, lambda l: "0.0" + l[l.index(","):]))
    rc = main(["diagnose", str(EXAMPLES / "nominal" / "p45.yaml"), "--holdout", str(path),
               "--out", str(tmp_path / "o"), "--quiet"])
    assert rc == 2 and "not increasing" in capsys.readouterr().err


def test_unknown_effect_option_exits_2(tmp_path, capsys):
    rc = main(["diagnose", str(EXAMPLES / "nominal" / "p45.yaml"), "--out", str(tmp_path / "o"),
               "--effects", "gremlins", "--quiet"])
    assert rc == 2 and "gremlins" in capsys.readouterr().err


def test_bad_min_holdout_reduction_exits_2_and_writes_nothing(tmp_path, capsys):
    rc = main(["diagnose", str(EXAMPLES / "nominal" / "p45.yaml"), "--out", str(tmp_path / "o"),
               "--min-holdout-reduction", "1.5", "--calibrate", "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and "--min-holdout-reduction" in err and "Traceback" not in err
    assert not (tmp_path / "o").exists()


def test_a_failed_nominal_simulation_exits_1(tmp_path, capsys, monkeypatch):
    import beamnlp.sim

    def broken(exp, effects=None, **kw):
        raise FloatingPointError("diverged")

    monkeypatch.setattr(beamnlp.sim, "simulate_experiment", broken)
    rc = main(["diagnose", str(EXAMPLES / "nominal" / "p45.yaml"), "--out", str(tmp_path / "o"), "--quiet"])
    assert rc == 1
    assert "nominal simulation failed" in capsys.readouterr().err


def test_without_holdout_the_fit_set_decides(tmp_path):
    rc = main(["diagnose", str(EXAMPLES / "friction" / "slew30.yaml"), "--out", str(tmp_path / "o"),
               "--json", str(tmp_path / "f.json"), "--quiet", "--no-pairs"])
    r = json.loads((tmp_path / "f.json").read_text())
    assert rc == 0 and r["verdict"] == ["coulomb_friction"]
    assert r["gap"]["holdout_before"] is None


def test_stiction_above_the_kinetic_torque_is_fitted():
    """Synthetic record from the project's simulator: 0.2 lb in kinetic, 0.32 breakaway."""
    import copy

    import numpy as np

    from beamnlp.diagnosis.core import Options, diagnose
    from beamnlp.experiment import load_experiment
    from beamnlp.sim import simulate_experiment

    eff = {"coulomb_friction": {"torque_lb_in": 0.2, "stiction_lb_in": 0.32}}
    exps = []
    for k, name in enumerate(("p45", "slew30")):
        e = load_experiment(EXAMPLES / "friction" / f"{name}.yaml")
        r = simulate_experiment(e, eff, seed=k + 1, recording_noise=0.002)
        x = copy.copy(e)
        x.channels = {c: np.asarray(v) for c, v in r.channels.items()}
        exps.append(x)
    r = diagnose(exps[:1], exps[1:], options=Options(include=("coulomb_friction", "hub_damping"))).result()
    p = r["verdict_parameters"]["coulomb_friction"]
    assert r["verdict"] == ["coulomb_friction"]
    assert p["torque_lb_in"] == pytest.approx(0.2, rel=0.05)
    assert p["stiction_lb_in"] == pytest.approx(0.32, rel=0.05)
