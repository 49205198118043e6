"""Water layer against exact solutions (thresholds of issue #2, at default resolution)."""

import numpy as np
import pytest

from conftest import simulate


@pytest.mark.parametrize("dim", [1, 2])
@pytest.mark.parametrize("emerged", [False, True])
def test_lake_at_rest(dim, emerged):
    sim, m, _ = simulate("lake-at-rest", **{"params.dim": dim, "params.emerged": emerged})
    assert sim.t == pytest.approx(20.0)
    assert m["max_speed"] <= 1e-3
    assert m["max_surface_deviation"] <= 1e-3
    assert m["mass_rel_change"]["water"] <= 1e-12
    if emerged:  # the bump top is dry: a real wet/dry line at rest
        top = np.abs(sim.water.x[:, 0] - 10.0) < 1.0
        if dim == 2:
            top &= np.abs(sim.water.x[:, 1] - 2.5) < 1.0
        assert not top.any()


def test_dam_break_dry_ritter():
    _, m, refs = simulate("dam-break-dry")
    assert m["l1_depth_error_rel"] <= refs["l1_depth_error_rel"]["max"] == 0.03
    assert m["mass_rel_change"]["water"] <= 1e-12


def test_dam_break_wet_stoker():
    _, m, _ = simulate("dam-break-wet")
    assert m["l1_depth_error_rel"] <= 0.03
    assert m["mass_rel_change"]["water"] <= 1e-12


def observed_order(spacings, errors):
    slope = np.polyfit(np.log(spacings), np.log(errors), 1)[0]
    return slope


STOKER_GAP = (
    "known gap (issue #2): the Stoker error stalls near 0.019 (0.0192, 0.0185, 0.0182 at "
    "dx = 0.04, 0.02, 0.01): the non-conservative corrected momentum and continuity depth "
    "miss the bore's jump conditions; see CHANGELOG"
)


@pytest.mark.slow
@pytest.mark.parametrize("scene", [
    "dam-break-dry",
    pytest.param("dam-break-wet", marks=pytest.mark.xfail(reason=STOKER_GAP, strict=True)),
])
def test_dam_break_convergence(scene):
    spacings = [0.08, 0.04, 0.02]
    errors = [simulate(scene, **{"water.spacing": dx})[1]["l1_depth_error_rel"] for dx in spacings]
    order = observed_order(spacings, errors)
    print(scene, dict(zip(spacings, errors)), "order", order)
    assert order >= 0.7


@pytest.mark.slow
def test_thacker_one_period():
    _, m, _ = simulate("thacker")
    assert m["l1_surface_error_rel"] <= 0.05
    assert m["mass_rel_change"]["water"] <= 1e-12
