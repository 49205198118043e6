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


def test_drag_is_the_front_form_drag_of_the_documented_formula():
    """m_f = C_D s (h_s + r h_w) / (2 L_s h_w h_s) with C_D = 1, s = h_s = 92 m,
    L_s = 37 180 m^2 / 92 m = 404 m, h_w = 122 m and r = 1000/1610: 0.00170 1/m,
    in both cases' scenes (0.0016 until 2026-12-25, a slip in evaluating it)."""
    s, h_w, r = 92.0, 122.0, 1000.0 / 1610.0
    length = 30.6e6 / 823.0 / s
    m_f = s * (s + r * h_w) / (2.0 * length * h_w * s)
    assert m_f == pytest.approx(0.0017014, rel=1e-4)
    for name in ("lituya", "lituya-open", "lituya-flat"):
        assert Simulation(resolve(name).scene).drag == pytest.approx(m_f, rel=1e-12)


def test_bad_parameters_are_refused():
    from parsph.scene import SceneError

    with pytest.raises(SceneError, match="params.release"):
        resolve("lituya", {"params.release": "drop"})
    with pytest.raises(SceneError, match="params.width"):
        resolve("lituya", {"params.width": "200"})


def test_a_run_ended_before_the_impact_or_the_run_up_writes_its_summary(tmp_path):
    """A metric the run has not measured yet is null in ``summary.json``: a run
    ending before the impact lost its summary (``float(None)``), and one ending
    before the run-up gave it a time of 0 s."""
    import json

    from parsph.cli import main

    for t_end, impact in (("0.005", False), ("0.5", True)):
        out = tmp_path / t_end
        sets = ["--set", f"params.t_end={t_end}", "--set", "params.soil_spacing=8"]
        assert main(["run", "lituya", "--out", str(out), "--quiet", *sets]) == 0
        m = json.loads((out / "summary.json").read_text())["metrics"]
        assert (m["impact_velocity_mps"] is not None) == impact
        assert (m["t_max_wave_s"] is not None) == impact
        assert m["runup_m"] is None and m["t_runup_s"] is None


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


def backwash(t_end: float, **numerics) -> tuple[float, float]:
    """Water alone in ``lituya``'s basin, its headland replaced by a wall at 1350 m: a
    hump 150 m high over x = 900 m runs up the 45 deg slide slope and its backwash
    plunges into the 122 m deep water at the slope's foot (near 32 s).  Returns the
    largest rise of the energy sum rho V (v^2/2 + g z_c) above its running minimum,
    each step, and the energy released (E(0) - E_min), both J per metre."""
    from parsph.scene_io import scene_from_dict
    from parsph.scenes import particle_energies

    bed = "max(-x, -122.0)"
    sim = Simulation(
        scene_from_dict(
            {
                "scene": {"name": "backwash", "dim": 1, "t_end": t_end},
                "terrain": {"extent": [[-313.77, 1350.0]], "expr": bed},
                "water": {
                    "spacing": 4.0,
                    "regions": [
                        {
                            "kind": "box",
                            "lo": [0.0],
                            "hi": [1350.0],
                            "depth": f"max(0.0, 150*exp(-((x-900)/120)**2) - {bed})",
                        }
                    ],
                },
                "walls": [{"points": [[-313.77]]}, {"points": [[1350.0]]}],
                "numerics": {"beta": 2.0, "water_relax": 1.0, **numerics},
            }
        )
    )
    e0 = e_min = float(particle_energies(sim, "water")[0].sum())
    rise = 0.0
    while sim.t < t_end:
        sim.step(t_end)
        e = float(particle_energies(sim, "water")[0].sum())
        e_min = min(e_min, e)
        rise = max(rise, e - e_min)
    return rise, e0 - e_min


def test_a_backwash_gains_no_energy_with_its_depths_kept_to_its_spacing():
    """With ``numerics.water_relax_inside`` and ``stretch_cap = 4`` (``lituya``'s
    settings) the energy never rises above its running minimum by more than 1e-3 of
    the energy released through the first backwash (40 s; measured 4.0e-4 at 31.9 s).
    Over 120 s it reaches 1.3e-3 (at 51 s, the reflected waves; CHANGELOG)."""
    rise, released = backwash(40.0, water_relax_inside=True, stretch_cap=4.0)
    assert released > 0.0
    assert rise <= 1e-3 * released


@pytest.mark.xfail(
    strict=True,
    reason="without them the backwash at the slope's foot compresses its continuity "
    "depths to twice their summation depths, the free-edge term pushes on those "
    "thinned kernels, and the energy rises by 2.07 times the energy released by 40 s "
    "(CHANGELOG)",
)
def test_a_backwash_gains_energy_with_the_generic_safeguards_only():
    rise, released = backwash(40.0)
    assert rise <= 1e-3 * released


@pytest.fixture(scope="module")
def default_run():
    """``lituya`` at the default resolution to 40 s after impact (34 s on the CI
    machine): impact, the generated wave, the gauge at 885 m and the primary run-up
    (33 s) are all over by then.  Shared by the slow tests."""
    return simulate("lituya", **{"params.t_end": 40})[1]


@pytest.mark.slow
def test_whole_run_at_half_resolution_is_stable_and_comes_to_rest():
    """240 s (the basin back near rest): finite, positive depths, exact volumes, the
    energy never more than 1e-3 of the energy released above its running minimum
    (measured 2.5e-5; kinetic energy at the end 0.73 % of its maximum; 1.7e-4 and
    0.72 % with the drag of 0.0016, 3.6e-5 and 0.68 % before the submerged soil's
    pore water pressed with kappa)."""
    sim, m, _ = simulate("lituya", **HALF)
    for lay in sim.layers.values():
        assert np.isfinite(lay.x).all() and np.isfinite(lay.v).all()
        assert (lay.h > 0).all()
    assert m["mass_rel_change"]["water"] <= 1e-12 and m["mass_rel_change"]["soil"] <= 1e-12
    assert m["kinetic_energy_end_rel"] < 0.05
    assert m["energy_growth_rel"] <= 1e-3


@pytest.mark.slow
def test_impact_velocity_is_the_launch_within_15_percent_of_the_experiment(default_run):
    """The issue's impact speed, 110 m/s within 15 %.  The experiment's pneumatic
    generator set it, and the scene launches the slide at it from the shoreline, so this
    checks the launch and the front's measurement, not a prediction of the model
    (released from rest, ``params.release=rest``, the front arrives at 80.3 m/s, -27 %;
    the sensitivity table).  The wave above 200 m and exact volumes are the model's."""
    m = default_run
    assert abs(m["impact_velocity_mps"] - 110.0) <= 0.15 * 110.0
    # the front measured 0.01 s after its launch at 110 m/s (111.06 m/s)
    assert abs(m["impact_velocity_mps"] - 110.0) <= 0.02 * 110.0
    assert m["max_wave_height_m"] > 200.0
    assert m["mass_rel_change"]["water"] <= 1e-12 and m["mass_rel_change"]["soil"] <= 1e-12


@pytest.mark.slow
@pytest.mark.xfail(
    strict=True,
    reason="measured 423.9 m (-19.1 %) against 524 m with the front form drag of "
    "0.00170 1/m (411.7 m with 0.0016; 493 m, -5.9 %, before the submerged soil's "
    "pore water pressed with kappa); see CHANGELOG 'Known gaps'",
)
def test_runup_within_15_percent_of_the_experiment(default_run):
    """Before the buoyancy correction 493 m (-5.9 %) with the scene's
    ``soil.follow_bed``, 229 m (-56 %) without it (the sensitivity table)."""
    m = default_run
    assert abs(m["runup_m"] - 524.0) <= 0.15 * 524.0


@pytest.mark.slow
def test_wave_height_at_885m_within_15_percent(default_run):
    """Measured 169.3 m (+11.4 %) against 152 m (seed Table 2); 172.4 m with the drag
    of 0.0016 and 178.9 m (+17.7 %) before the submerged soil's pore water pressed
    with kappa (CHANGELOG)."""
    m = default_run
    assert abs(m["wave_height_885m_m"] - 152.0) <= 0.15 * 152.0


@pytest.mark.slow
def test_energy_never_grows(default_run):
    """Never above its running minimum by more than 1e-3 of the energy released:
    measured 0 over the 40 s (0.93 % without the scene's three energy settings,
    the soil gaining kinetic energy where it climbs the headland toe)."""
    m = default_run
    assert m["energy_growth_rel"] <= 1e-3


@pytest.mark.slow
def test_cases_a_and_b_gauges_agree_within_5_percent():
    """Seed Figs. 9 and 11: the absorbing end (A) against a 12 km flat floor (B), gauge at
    885 m, compared up to the end of the run, before any reflection from B's wall
    (measured 3.43 % of the peak over the 60 s run, 2026-12-25; 3.48 % with the drag of
    0.0016 (until 2026-12-25), 4.15 % before absorbing
    lines let water in, 4.12 % before the foot fit's velocity was limited, 4.13 % before
    that relaxation
    acted in the lines' active zone too, 3.94 % before the bulk's depth
    relaxation acted on flat beds without the bulk, 3.78 % before particles far from an
    open line stopped taking its boundary state, 3.15 % before the submerged soil's
    pore water pressed with kappa, 3.75 % before the soil flowed on
    across open lines, 1.24 % before the scene's three energy settings: A's surface
    falls up to 16 m below B's after 27 s, at 31.5 s)."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parents[1] / "benchmarks"))
    from lituya_cases import compare

    c = compare({})
    assert c["t_stop"] == pytest.approx(60.0) and c["t_return"] > c["t_stop"]
    assert c["rms_rel"] <= 0.05
