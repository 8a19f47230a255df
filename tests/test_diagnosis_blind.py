"""Blind benchmark plumbing: seeded generation, answers kept apart, scoring arithmetic."""
from __future__ import annotations

import hashlib
import json

import pytest
import yaml

from beamnlp.diagnosis import blind
from beamnlp.errors import InputError
from beamnlp.experiment import load_experiment


def _cfg(tmp_path, **kw):
    d = {"name": "tiny", "seed": 7, "cases": 3, "none": 1, "pairs": 1, "duration_s": 2.0,
         "sample_rate_hz": 100.0, "three_experiment_fraction": 0.0}
    d.update(kw)
    p = tmp_path / "tiny.yaml"
    p.write_text(yaml.safe_dump(d))
    return blind.load_config(p)


def _digest(folder):
    h = hashlib.sha256()
    for p in sorted(folder.rglob("*")):
        if p.is_file():
            h.update(p.name.encode() + p.read_bytes())
    return h.hexdigest()


def test_generation_is_seeded_and_keeps_the_answers_apart(tmp_path):
    cfg = _cfg(tmp_path)
    blind.generate(cfg, tmp_path / "a" / "cases", tmp_path / "a" / "answers.json")
    blind.generate(cfg, tmp_path / "b" / "cases", tmp_path / "b" / "answers.json")
    assert _digest(tmp_path / "a" / "cases") == _digest(tmp_path / "b" / "cases")
    ans = json.loads((tmp_path / "a" / "answers.json").read_text())["cases"]
    assert sorted(a["kind"] for a in ans.values()) == ["none", "pair", "single"]
    for name, a in ans.items():
        cdir = tmp_path / "a" / "cases" / name
        files = sorted(p.name for p in cdir.iterdir())
        assert "answers.json" not in files and not any("answer" in f for f in files)
        spec = yaml.safe_load((cdir / "case.yaml").read_text())
        assert set(spec) == {"fit", "holdout"} and len(spec["holdout"]) == 1
        for f in spec["fit"] + spec["holdout"]:
            e = load_experiment(cdir / f)             # valid SPEC section 3 files
            assert set(e.outputs) == {"Thm", "ST1", "ST2", "ST3"}
        assert len(a["effects"]) == {"none": 0, "single": 1, "pair": 2}[a["kind"]]
    with pytest.raises(ValueError):
        blind.generate(cfg, tmp_path / "c", tmp_path / "c" / "sub" / "answers.json")


def test_a_different_seed_gives_different_cases(tmp_path):
    blind.generate(_cfg(tmp_path), tmp_path / "a", tmp_path / "a.json")
    blind.generate(_cfg(tmp_path, seed=8), tmp_path / "b", tmp_path / "b.json")
    assert _digest(tmp_path / "a") != _digest(tmp_path / "b")


def test_config_errors_name_the_key(tmp_path):
    with pytest.raises(InputError, match="cases"):
        _cfg(tmp_path, cases=1, none=1, pairs=1)
    with pytest.raises(InputError, match="colour"):
        _cfg(tmp_path, colour="red")


def test_scoring_arithmetic(tmp_path):
    answers = {"cases": {
        "c0": {"kind": "none", "verdict": [], "effects": {}},
        "c1": {"kind": "single", "verdict": ["hub_damping"], "effects": {"hub_damping": {}}},
        "c2": {"kind": "single", "verdict": ["time_delay"], "effects": {"time_delay": {}}},
        "c3": {"kind": "pair", "verdict": ["input_offset", "modal_damping"], "effects": {}}}}
    p = tmp_path / "ans.json"
    p.write_text(json.dumps(answers))
    g = lambda b, a: {"holdout_before": b, "holdout_after": a}  # noqa: E731
    results = {"c0": {"verdict": [], "gap": g(0.01, 0.01)},
               "c1": {"verdict": ["hub_damping"], "gap": g(0.4, 0.1)},
               "c2": {"verdict": ["hub_damping"], "gap": g(0.4, 0.3)},
               "c3": {"verdict": ["modal_damping", "input_offset"], "gap": g(0.5, 0.02)}}
    s = blind.score(results, p)
    assert s["right"] == 3 and s["accuracy"] == 0.75
    assert s["by_kind"] == {"none": [1, 1], "single": [1, 2], "pair": [1, 1]}
    assert s["confusion"]["time_delay"]["hub_damping"] == 1
    assert s["confusion"]["none"]["none"] == 1
    assert s["singles_halved"] == 1 and s["single_holdout_ratio_max"] == pytest.approx(0.75)
    txt = blind.format_score(s)
    assert "3/4" in txt and "confusion matrix" in txt
