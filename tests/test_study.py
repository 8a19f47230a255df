"""The main job's driver: each part runs its own documented command line."""
from beamnlp.cli import main
from beamnlp.commands.study import _argv


def test_study_model_part(tmp_path):
    assert main(["study", "--only", "model", "--out", str(tmp_path)]) == 0
    rep = (tmp_path / "model" / "report.md").read_text()
    assert "13.81, 37.74, 68.9" in rep            # Table 5.1, undamped experimental
    assert (tmp_path / "model" / "rootlocus_example.png").stat().st_size > 1000


def test_study_parts_use_the_documented_commands(tmp_path):
    assert _argv("compare", tmp_path, False) == ["configs/experimental.yaml", "--out", str(tmp_path / "compare")]
    assert _argv("thesis", tmp_path, True)[-1] == "--quick"
