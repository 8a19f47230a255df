"""Malformed configs: exit code 2, one message naming the file and key, no traceback."""
import subprocess
import sys

import pytest

from beamnlp.cli import main

CASES = {
    "unknown_key": ("plant: experimental\nbogus: 1\n", "bogus"),
    "unknown_plant_key": ("plant:\n  preset: experimental\n  colour: red\n", "plant.colour"),
    "wrong_type": ("plant:\n  preset: experimental\n  modes: {integrals: exact, count: six}\n", "plant.modes.count"),
    "unknown_preset": ("plant: lab_rig\n", "plant"),
    "unknown_preset_mapping": ("plant:\n  preset: lab_rig\n", "plant.preset"),
    "negative_modes": ("plant:\n  preset: experimental\n  modes: {integrals: exact, count: -3}\n", "plant.modes.count"),
    "bad_damping": ("plant:\n  preset: experimental\n  damping: lots\n", "plant.damping"),
    "bad_yaml": ("plant: [experimental\n", None),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_model_config_errors(tmp_path, capsys, case):
    text, key = CASES[case]
    f = tmp_path / f"{case}.yaml"
    f.write_text(text)
    before = f.read_bytes()
    rc = main(["model", str(f)])
    err = capsys.readouterr().err
    assert rc == 2
    assert str(f) in err
    if key:
        assert f"key '{key}'" in err
    assert "Traceback" not in err
    assert len(err.strip().splitlines()) == 1
    assert f.read_bytes() == before


def test_missing_file(tmp_path, capsys):
    f = tmp_path / "nope.yaml"
    assert main(["model", str(f)]) == 2
    err = capsys.readouterr().err
    assert "nope.yaml" in err and "not found" in err


DESIGN_CASES = {
    "unknown_constraint": ("plant: experimental\nconstraints: {max_real: -2.5, min_real: -9}\n", "constraints.min_real"),
    "bad_objective": ("plant: experimental\nobjective: speed\n", "objective"),
    "bad_structure": ("plant: experimental\ncontroller: {structure: half}\n", "controller.structure"),
    "unknown_gain": ("plant: experimental\ngains: {fixed: {G_foo: 1}}\n", "gains.fixed.G_foo"),
    "max_real_type": ("plant: experimental\nconstraints: {max_real: fast}\n", "constraints.max_real"),
    "window_order": ("plant: experimental\nconstraints: {estimator_window: [-35, -55]}\n", "constraints.estimator_window"),
    "min_imag_zero": ("plant: experimental\nconstraints: {min_imag_lowest: 0}\n", "constraints.min_imag_lowest"),
    "min_imag_negative": ("plant: experimental\nconstraints: {min_imag_lowest: -1.5}\n", "constraints.min_imag_lowest"),
    "min_imag_text": ("plant: experimental\nconstraints: {min_imag_lowest: high}\n", "constraints.min_imag_lowest"),
}


@pytest.mark.parametrize("case", sorted(DESIGN_CASES))
def test_design_config_errors(tmp_path, capsys, case):
    text, key = DESIGN_CASES[case]
    f = tmp_path / f"{case}.yaml"
    f.write_text(text)
    rc = main(["design", str(f)])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert f"key '{key}'" in err and str(f) in err
    assert len(err.strip().splitlines()) == 1


def test_cli_subprocess_no_traceback(tmp_path):
    f = tmp_path / "bad.yaml"
    f.write_text("plant:\n  preset: experimental\n  modes: {integrals: exact, count: 0}\n")
    r = subprocess.run([sys.executable, "-m", "beamnlp.cli", "model", str(f)], capture_output=True, text=True)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr and "plant.modes.count" in r.stderr


def test_model_json(tmp_path):
    f = tmp_path / "m.yaml"
    f.write_text("plant: {preset: experimental, damping: none}\n")
    out = tmp_path / "m.json"
    assert main(["model", str(f), "--json", str(out), "--rootlocus", str(tmp_path / "rl.png")]) == 0
    import json

    d = json.loads(out.read_text())
    assert [round(x, 2) for x in d["frequencies_rad_s"]] == [13.81, 37.74, 68.9]
    assert len(d["eigenvalues"]) == 8
    assert (tmp_path / "rl.png").stat().st_size > 1000


def test_plant_config_round_trip():
    from beamnlp.config import Ctx
    from beamnlp.plant.config import plant_from_config, plant_to_config
    import numpy as np

    for spec in ({"preset": "example", "damping": "none", "modes": {"integrals": "thesis"}},
                 {"preset": "experimental", "damping": "thesis", "modes": {"integrals": "exact", "count": 7}}):
        p = plant_from_config(spec, Ctx("x"))
        assert plant_to_config(p) == spec
        q = plant_from_config(plant_to_config(p), Ctx("x"))
        np.testing.assert_array_equal(p.M, q.M)
        np.testing.assert_array_equal(p.T, q.T)
