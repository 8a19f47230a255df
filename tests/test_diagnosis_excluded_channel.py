"""A channel whose samples are all excluded (the IST sawtooth's clipped gauge) is skipped, not a crash."""
import shutil
from pathlib import Path

import numpy as np

from beamnlp.diagnosis import metrics, residuals
from beamnlp.experiment import load_experiment
from beamnlp.sim import simulate_experiment

EX = Path(__file__).resolve().parents[2] / "shared" / "examples" / "nominal"


def test_fully_excluded_channel_is_skipped(tmp_path):
    src = EX if EX.is_dir() else Path("../shared/examples/nominal")
    shutil.copy(src / "p45.csv", tmp_path / "p45.csv")
    text = (src / "p45.yaml").read_text()
    n = sum(1 for _ in open(tmp_path / "p45.csv")) - 1
    (tmp_path / "p45.yaml").write_text(text + f"excluded:\n  ST1: [[0, {n}]]\n")
    exp = load_experiment(tmp_path / "p45.yaml")
    assert not exp.channel_mask("ST1").any()
    sim = simulate_experiment(exp).channels
    out = residuals.analyse_experiment(exp, sim)
    assert out["skipped_channels"] == ["ST1"]
    assert "ST1" not in out["channels"] and "Thm" in out["channels"]
    assert metrics.channel_energy(exp, "ST1") == 0.0
    nr = metrics.nrmse(exp, sim)
    assert np.isnan(nr["ST1"]) and np.isfinite(metrics.gap(nr))
