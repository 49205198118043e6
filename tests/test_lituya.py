"""Lituya Bay 1958 (Fritz 2001 Gilbert Inlet section): scenes ``lituya``, ``lituya-open``,
``lituya-flat`` (issue 5).

Numbers measured on the 2-core CI machine are quoted in CHANGELOG.md ("Lituya").
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from parsph.run import resolve
from parsph.simulation import Simulation

from conftest import simulate

HALF = {"params.soil_spacing": 4, "params.water_spacing": 8}


def test_geometry_is_the_documented_section():
    r = resolve("lituya")
    sim = Simulation(r.scene)
    z = sim.elevation(np.array([[-100.0], [0.0], [122.0], [600.0], [1350.0], [1350.0 + 100.0]]))
    expected = [100.0, 0.0, -122.0, -122.0, 0.0, 100 * math.tan(math.radians(40))]
    assert np.ravel(z) == pytest.approx(expected, abs=1e-9)
    soil = sim.soil
    # 30.6e6 m^3 over 823 m: 37 180 m^2 per metre of width, launched at 110 m/s down 45 deg
    assert float(np.sum(soil.V)) == pytest.approx(30.6e6 / 823.0, rel=1e-3)
    assert float(soil.x[:, 0].max()) <= 0.0
    assert np.allclose(soil.v[:, 0] / math.cos(math.radians(45)), 110.0)
    assert sim.r == pytest.approx(1000.0 / 1610.0)
    assert sim.water.x[:, 0].min() >= 0.0


def test_bad_parameters_are_refused():
    from parsph.scene import SceneError

    with pytest.raises(SceneError, match="params.release"):
        resolve("lituya", {"params.release": "drop"})
    with pytest.raises(SceneError, match="params.width"):
        resolve("lituya", {"params.width": "200"})


def test_generation_phase_is_stable_and_conservative_at_half_resolution():
    """First 12 s after impact (the wave at its highest): finite, positive, exact volume,
    energy never above its running minimum."""
    sim, m, _ = simulate("lituya", **HALF, **{"params.t_end": 12})
    for lay in sim.layers.values():
        assert np.isfinite(lay.x).all() and np.isfinite(lay.v).all()
        assert (lay.h > 0).all()
    assert m["mass_rel_change"]["water"] <= 1e-12 and m["mass_rel_change"]["soil"] <= 1e-12
    assert m["energy_growth_rel"] == 0.0
    assert m["max_wave_height_m"] > 200.0


@pytest.fixture(scope="module")
def default_run():
    """``lituya`` at the default resolution to 40 s after impact (34 s on the CI
    machine): impact, the generated wave, the gauge at 885 m and the primary run-up
    (33 s) are all over by then.  Shared by the slow tests."""
    return simulate("lituya", **{"params.t_end": 40})[1]


@pytest.mark.slow
def test_whole_run_at_half_resolution_is_stable_and_comes_to_rest():
    """240 s (the basin back near rest): finite, positive depths, exact volumes."""
    sim, m, _ = simulate("lituya", **HALF)
    for lay in sim.layers.values():
        assert np.isfinite(lay.x).all() and np.isfinite(lay.v).all()
        assert (lay.h > 0).all()
    assert m["mass_rel_change"]["water"] <= 1e-12 and m["mass_rel_change"]["soil"] <= 1e-12
    assert m["kinetic_energy_end_rel"] < 0.05


@pytest.mark.slow
def test_impact_velocity_within_15_percent_of_the_experiment(default_run):
    m = default_run
    assert abs(m["impact_velocity_mps"] - 110.0) <= 0.15 * 110.0
    assert m["max_wave_height_m"] > 200.0
    assert m["mass_rel_change"]["water"] <= 1e-12 and m["mass_rel_change"]["soil"] <= 1e-12


@pytest.mark.slow
@pytest.mark.xfail(
    strict=True,
    reason="measured 282 m (-46 %) against 524 m (Fritz 2001) since the soil feels the "
    "water's full buoyancy on slopes (455 m before, with the soil under water driven too "
    "hard); see CHANGELOG 'Known gaps'",
)
def test_runup_within_15_percent_of_the_experiment(default_run):
    m = default_run
    assert abs(m["runup_m"] - 524.0) <= 0.15 * 524.0


@pytest.mark.slow
@pytest.mark.xfail(
    strict=True,
    reason="measured 175.5 m at x = 885 m (+15.5 %) against 152 m (seed Table 2); "
    "see CHANGELOG 'Known gaps'",
)
def test_wave_height_at_885m_within_15_percent(default_run):
    m = default_run
    assert abs(m["wave_height_885m_m"] - 152.0) <= 0.15 * 152.0


@pytest.mark.slow
@pytest.mark.xfail(
    strict=True,
    reason="the total energy rises by 0.93 % of the energy released (from 10 s: the "
    "soil climbing the headland toe); see CHANGELOG 'Known gaps'",
)
def test_energy_never_grows(default_run):
    m = default_run
    assert m["energy_growth_rel"] <= 1e-3


@pytest.mark.slow
def test_cases_a_and_b_gauges_agree_within_5_percent():
    """Seed Figs. 9 and 11: the absorbing end (A) against a 12 km flat floor (B), gauge at
    885 m, compared up to the end of the run, before any reflection from B's wall
    (measured: 1.24 % of the peak over the 60 s run)."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parents[1] / "benchmarks"))
    from lituya_cases import compare

    c = compare({})
    assert c["t_stop"] == pytest.approx(60.0) and c["t_return"] > c["t_stop"]
    assert c["rms_rel"] <= 0.05
