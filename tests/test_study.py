"""The main job's driver: each part runs its own documented command line."""
from beamnlp.cli import main
from beamnlp.commands.study import _argv


def test_study_model_part(tmp_path):
    assert main(["study", "--only", "model", "--out", str(tmp_path)]) == 0
    rep = (tmp_path / "model" / "report.md").read_text()
    assert "13.81, 37.74, 68.9" in rep            # Table 5.1, undamped experimental
    assert (tmp_path / "model" / "rootlocus_example.png").stat().st_size > 1000


def test_study_parts_use_the_documented_commands(tmp_path):
    from beamnlp.commands.study import MAIN_JOB_COMPARE_STARTS
    assert _argv("compare", tmp_path, False) == ["configs/experimental.yaml", "--out", str(tmp_path / "compare"),
                                                 "--starts", str(MAIN_JOB_COMPARE_STARTS)]
    assert _argv("compare", tmp_path, True)[-1] == "--quick"
    assert _argv("thesis", tmp_path, True)[-1] == "--quick"


def test_study_ends_with_a_summary_table(tmp_path, capsys):
    assert main(["study", "--only", "model", "--out", str(tmp_path)]) == 0
    table = (tmp_path / "summary.md").read_text()
    assert "| part | goal | figure | result | time (s) |" in table
    assert "| model | Table 5.1" in table and "| pass |" in table
    assert "every part met its goal" in capsys.readouterr().out        # the job's result, on stdout


def test_a_failing_part_makes_exit_1_and_the_table_names_it(tmp_path, monkeypatch):
    import beamnlp.commands.study as study
    monkeypatch.setattr(study, "_model", lambda out, quick: 1)
    assert main(["study", "--only", "model", "--out", str(tmp_path)]) == 1
    table = (tmp_path / "summary.md").read_text()
    assert "**FAIL**" in table and "failed: model" in table


def test_a_part_that_raises_is_a_fail_row(tmp_path, monkeypatch):
    """An exception in a part is that part's failure (exit 1, FAIL row naming it), not a
    traceback that loses the summary table."""
    import beamnlp.commands.study as study

    def boom(out, quick):
        raise RuntimeError("model exploded")

    monkeypatch.setattr(study, "_model", boom)
    assert main(["study", "--only", "model", "--out", str(tmp_path)]) == 1
    table = (tmp_path / "summary.md").read_text()
    assert "**FAIL**" in table and "model exploded" in table and "failed: model" in table


def test_the_figure_is_read_from_this_runs_files(tmp_path):
    """The model part's figure comes from the model.json it wrote; a file left from an earlier
    run is not read as this run's figure."""
    import time
    from beamnlp.commands.study import _figure
    assert main(["study", "--only", "model", "--out", str(tmp_path)]) == 0
    fig = _figure("model", tmp_path, 0)
    assert fig.startswith("largest deviation from Table 5.1 ") and fig.endswith(" %")
    assert "%" in (tmp_path / "summary.md").read_text().split("| model |")[1].split("|")[1]
    stale = _figure("model", tmp_path, 1, since=time.time() + 10)
    assert "deviation" not in stale and "not written by this run" in stale
