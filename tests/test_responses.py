"""The thesis's manoeuvres report: designs, impulse and slew responses, torque table."""
import json

from beamnlp.cli import main


def test_responses_report(tmp_path):
    assert main(["responses", "--out", str(tmp_path)]) == 0
    d = json.loads((tmp_path / "results.json").read_text())
    for p in ("example", "experimental"):
        des = d["presets"][p]["designs"]
        assert set(des) == {"min gain norm", "min sensitivity"}
        for v in des.values():
            assert abs(v["slew"]["theta_end_deg"] - 45.0) < 0.5        # the slew arrives
            assert abs(v["impulse"]["theta_end_deg"]) < 0.5             # the impulse is rejected
            assert v["slew"]["peak_torque_lb_in"] > 0
        assert (tmp_path / f"{p}_impulse_open.png").exists() and (tmp_path / f"{p}_slew.png").exists()
    assert d["slew_peak_torque_ratio_example_over_experimental"] > 1    # back EMF costs torque


def test_a_failed_design_makes_the_part_fail(tmp_path, monkeypatch):
    """The part's goal is that every thesis design is found and simulated: a failed design is
    exit 1 and named in the report (it used to be skipped silently with exit 0)."""
    import beamnlp.studies.responses as R
    from beamnlp.design.problem import make_result

    real = R.solve

    def solve(problem, solver):
        if problem.objective == "sensitivity" and "experimental" in str(problem.source):
            return make_result(problem, problem.start_vector(), solver=solver, status_hint="failed",
                               wall=0.0, iterations=0, message="forced failure")
        return real(problem, solver)

    monkeypatch.setattr(R, "solve", solve)
    assert main(["responses", "--out", str(tmp_path)]) == 1
    d = json.loads((tmp_path / "results.json").read_text())
    assert len(d["failed_designs"]) == 1 and "forced failure" in d["failed_designs"][0]
    assert "Not simulated" in (tmp_path / "report.md").read_text()
