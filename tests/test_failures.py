"""A run that goes wrong stops at once, says what happened and keeps a diagnostic snapshot."""

import json
import math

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


def test_an_overflowing_speed_fails_instead_of_stalling(tmp_path, monkeypatch):
    """A speed of 1e200 m/s overflows the CFL limit to a zero step: the run fails at
    once (before, the collapse check, relative to the first step, never fired and the
    run stepped by 0 s forever).  Validation refuses such an initial speed
    (scene_io.MAX_STEPS); lifted here to reach the run's own guard."""
    monkeypatch.setattr("parsph.scene_io.MAX_STEPS", math.inf)
    out = tmp_path / "run"
    sets = ["water.spacing=0.1", "water.regions[0].velocity=[1e200]", "scene.t_end=0.1"]
    code = main(
        ["run", "dam-break-dry", "--out", str(out), "--quiet"]
        + [a for s in sets for a in ("--set", s)]
    )
    assert code == 1
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "failed" and s["steps"] == 0
    assert "time step is 0 s" in s["message"]
    assert (out / "failure.h5").exists()
