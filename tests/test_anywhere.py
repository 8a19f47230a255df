"""Every command runs from any working directory: the default configs ship with the package."""
import fnmatch
import tomllib
from pathlib import Path

import pytest

import beamnlp
from beamnlp import cli

ROOT = Path(__file__).resolve().parents[1]


def test_the_packaged_configs_are_the_repository_configs():
    assert beamnlp.CONFIGS_DIR == (ROOT / "configs").resolve()


def test_the_wheel_globs_ship_every_config_file():
    globs = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]["beamnlp"]
    files = [p.relative_to(ROOT).as_posix() for p in (ROOT / "configs").rglob("*") if p.is_file()]
    assert files
    missed = [f for f in files if not any(fnmatch.fnmatch(f, g) for g in globs)]
    assert not missed, f"not shipped in the wheel: {missed}"


@pytest.mark.parametrize("command, dest, name", [("responses", "configs", "thesis"),
                                                 ("ist", "config", "ist/rig.yaml"),
                                                 ("robust", "config", "robust.yaml")])
def test_defaults_resolve_outside_the_repository(tmp_path, monkeypatch, command, dest, name):
    monkeypatch.chdir(tmp_path)
    parser, _ = cli.build_parser()
    args = parser.parse_args([command, "--out", str(tmp_path / "o")])
    assert Path(getattr(args, dest)) == beamnlp.configs_path(name) and Path(getattr(args, dest)).exists()


def test_defaults_keep_their_relative_names_at_the_repository_root(monkeypatch):
    monkeypatch.chdir(ROOT)      # reports name the config as they always did (byte-identical results)
    assert beamnlp.default_config("ist/rig.yaml") == "configs/ist/rig.yaml"


def test_responses_runs_from_a_temporary_working_directory(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert cli.main(["-q", "responses", "--out", "resp"]) == 0
    assert (tmp_path / "resp" / "report.md").is_file()
    assert "file not found" not in capsys.readouterr().err
