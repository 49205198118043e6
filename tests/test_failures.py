"""A run that goes wrong stops at once, says what happened and keeps a diagnostic snapshot."""

import json

import numpy as np

from parsph import simulation
from parsph.cli import main


def test_nan_is_detected_and_reported(tmp_path, monkeypatch):
    real = simulation.water.water_rates
    calls = {"n": 0}

    def poisoned(*args):
        out = real(*args)  # accel first
        calls["n"] += 1
        if calls["n"] == 7:
            out[0][3, 0] = np.nan
        return out

    monkeypatch.setattr(simulation.water, "water_rates", poisoned)
    out = tmp_path / "run"
    code = main(
        ["run", "dam-break-dry", "--out", str(out), "--quiet", "--set", "water.spacing=0.1"]
    )
    assert code == 1
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "failed"
    assert "non-finite" in s["message"] and "gid=" in s["message"]
    assert "water momentum" in s["message"]
    assert (out / "failure.h5").exists()
