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
