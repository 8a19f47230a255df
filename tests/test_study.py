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


def test_study_ends_with_a_summary_table(tmp_path, capsys):
    assert main(["study", "--only", "model", "--out", str(tmp_path)]) == 0
    table = (tmp_path / "summary.md").read_text()
    assert "| part | goal | figure | result | time (s) |" in table
    assert "| model | Table 5.1" in table and "| pass |" in table
    assert "every part met its goal" in capsys.readouterr().err


def test_a_failing_part_makes_exit_1_and_the_table_names_it(tmp_path, monkeypatch):
    import beamnlp.commands.study as study
    monkeypatch.setattr(study, "_model", lambda out, quick: 1)
    assert main(["study", "--only", "model", "--out", str(tmp_path)]) == 1
    table = (tmp_path / "summary.md").read_text()
    assert "**FAIL**" in table and "failed: model" in table
