"""The soil layer: rheologies, exact solutions on a slope, coupling, and what a step runs."""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest

from parsph.cli import main
from parsph.physics import coupling, soil
from parsph.scene import Rheology, SceneError
from parsph.scene_io import scene_from_dict, scene_to_toml

from conftest import simulate


# ---------------------------------------------------------------- rheology units
@pytest.mark.parametrize("xi", [1e-8, 1e-3, 0.1, 1.0, 10.0, 1e3, 1e6])
def test_bingham_root_is_exact_to_round_off(xi):
    s = soil.bingham_ratio_exact(xi)
    assert 0.0 < s <= 1.0
    assert abs(s**3 - (3.0 + xi) * s + 2.0) <= 1e-12 * (3.0 + xi)
    # back in physical terms: v = tau_b h / (6 mu) (1 - s)^2 (2 + s) with tau_b = tau_y / s
    tau_y, h, mu = 1000.0, 0.5, 50.0
    v = xi * tau_y * h / (6.0 * mu)
    tau_b = soil.bingham_stress(v, h, tau_y, mu, False)
    r = tau_y / tau_b
    assert tau_b * h / (6.0 * mu) * (1 - r) ** 2 * (2 + r) == pytest.approx(v, rel=1e-10, abs=1e-14)


def test_chebyshev_bingham_is_within_five_percent_of_the_exact_root():
    xi = np.logspace(-6, 6, 200)
    ex = np.array([soil.bingham_ratio_exact(x) for x in xi])
    ch = np.array([soil.bingham_ratio_chebyshev(x) for x in xi])
    rel = np.abs(ch - ex) / ex
    assert rel.max() < 0.05  # measured max 0.049 at xi -> 0, 0.016 for xi > 1


def _update(rh, v, h=0.05, dt=1e-3, slope=0.0, submerged=0.0, r=0.5):
    v = np.array([[v]], float)
    cos2 = np.array([1.0 / (1.0 + slope**2)])
    soil.apply_rheology(
        rh, v, np.array([h]), cos2, np.array([submerged > 0]), dt, r, 2000.0, 9.81, 1e-6
    )
    return v[0, 0]


@pytest.mark.parametrize(
    "rh",
    [
        Rheology("coulomb", delta=30.0),
        Rheology("quadratic", delta=20.0, mu_cf=0.5),
        Rheology("voellmy", mu=0.2, xi=500.0),
        Rheology("newtonian", mu=50.0),
        Rheology("bingham", tau_y=1000.0, mu=50.0),
        Rheology("bingham", tau_y=1000.0, mu=50.0, bingham="chebyshev"),
    ],
)
def test_friction_never_reverses_and_stiff_laws_stop_cleanly(rh):
    for v0 in (-3.0, -1e-3, 1e-3, 0.5, 3.0):
        for dt in (1e-5, 1e-3, 1.0):  # up to far beyond the viscous time scale
            v1 = _update(rh, v0, dt=dt)
            assert v1 * v0 >= 0.0 and abs(v1) <= abs(v0)
    assert _update(rh, 0.0) == 0.0


def _implicit(t0: float, t2: float, w0: float = 3.0, m: float = 100.0, dt: float = 1e-3):
    """The positive root of w + (dt/m)(t0 + t2 w^2) = w0: one implicit step of a basal
    stress t0 + t2 w^2 on a column of mass m = rho h per unit area."""
    a, c = dt / m * t2, dt / m * t0 - w0
    return (-1.0 + math.sqrt(1.0 - 4.0 * a * c)) / (2.0 * a) if a else -c


@pytest.mark.parametrize(
    "rh, exact",
    [
        # sigma' = rho g h = 2000 x 9.81 x 0.05 = 981 Pa on the flat, dry; m = rho h = 100
        (Rheology("coulomb", delta=30.0), _implicit(981.0 * math.tan(math.radians(30.0)), 0.0)),
        (
            Rheology("quadratic", delta=20.0, mu_cf=0.5),  # + (25/4) mu_cf w^2 / h^2
            _implicit(981.0 * math.tan(math.radians(20.0)), 6.25 * 0.5 / 0.05**2),
        ),
        (Rheology("voellmy", mu=0.2, xi=500.0), _implicit(981.0 * 0.2, 2000.0 * 9.81 / 500.0)),
        (Rheology("newtonian", mu=50.0), 3.0 / (1.0 + 1e-3 * 3.0 * 50.0 / 0.05 / 100.0)),
    ],
)
def test_each_law_takes_its_exact_implicit_step(rh, exact):
    """One semi-implicit step (h = 0.05 m, dt = 1 ms, 3 m/s, flat and dry, 2000 kg/m^3)
    lands on the closed-form root of w + dt tau_b(w) / (rho h) = w*, for each law's
    tau_b (DESIGN.md section 2): the sign checks above would pass an update that did
    nothing.  Where friction or the yield takes more than the speed in a step, the
    column stops exactly."""
    assert _update(rh, 3.0) == pytest.approx(exact, rel=1e-12)
    assert _update(rh, -3.0) == pytest.approx(-exact, rel=1e-12)
    for stops in (
        Rheology("coulomb", delta=30.0),  # g tan(30 deg) = 5.7 m/s^2 against 3 m/s in 1 s
        Rheology("quadratic", delta=20.0, mu_cf=0.5),
        Rheology("bingham", tau_y=1000.0, mu=50.0),  # tau_y / (rho h) = 10 m/s^2
        Rheology("bingham", tau_y=1000.0, mu=50.0, bingham="chebyshev"),
    ):
        assert _update(stops, 3.0, dt=1.0) == 0.0


def test_yield_holds_a_mass_exactly_at_rest():
    # Bingham 50 Pa s, 1 kPa, 3 cm thick (issue 3's stiff case): a small push is stopped exactly
    rh = Rheology("bingham", tau_y=1000.0, mu=50.0)
    dt = 1e-3
    kick = 0.9 * dt * 1000.0 / (2000.0 * 0.03)  # less than the yield can remove in dt
    assert _update(rh, kick, h=0.03, dt=dt) == 0.0
    assert _update(Rheology("coulomb", delta=30.0), 9.81 * 0.5 * dt, dt=dt) == 0.0


def test_submerged_coulomb_friction_is_buoyancy_reduced():
    rh, dt, v0 = Rheology("coulomb", delta=30.0), 1e-3, 1.0
    dry = v0 - _update(rh, v0, dt=dt)
    wet = v0 - _update(rh, v0, dt=dt, submerged=1.0, r=0.4)
    assert dry == pytest.approx(9.81 * math.tan(math.radians(30.0)) * dt, rel=1e-12)
    assert wet == pytest.approx(0.6 * dry, rel=1e-12)


# ---------------------------------------------------------------- exact solutions
def test_sliding_layer_accelerates_exactly():
    _, m, _ = simulate("sliding-layer")
    # the issue asks 0.01; a uniform layer on a uniform slope is exact to round-off
    # (measured 1.2e-15): a gravity term 0.3 % off passed the 0.01
    assert m["acceleration_rel_error"] <= 1e-10
    assert m["mass_rel_change"]["soil"] <= 1e-12


def test_sliding_layer_above_its_friction_stays_at_rest():
    _, m, _ = simulate("sliding-layer", **{"params.delta": 35.0})
    assert m["max_speed"] <= 1e-10  # measured 0.0 over 10 s
    assert m["max_displacement_m"] == 0.0


def test_granular_dam_break_mangeney():
    _, m, _ = simulate("granular-dam-break")
    assert m["l1_depth_error_rel"] <= 0.05  # the bound; measured 0.0050 at 0.02 m
    # and what the scheme reaches: with g 15 % off the error was 0.025, within the 0.05
    assert m["l1_depth_error_rel"] <= 0.007
    assert m["mass_rel_change"]["soil"] <= 1e-12


@pytest.mark.slow
def test_granular_dam_break_converges():
    errs = [simulate("granular-dam-break", **{"soil.spacing": dx})[1]["l1_depth_error_rel"]
            for dx in (0.04, 0.02, 0.01)]  # fmt: skip
    order = np.polyfit(np.log([0.04, 0.02, 0.01]), np.log(errs), 1)[0]
    assert order >= 0.7, (errs, order)  # measured 0.009, 0.0053, 0.0028: order 0.85


# ---------------------------------------------------------------- coupling
def _two_layer_still(drag=0.0, soil_v=0.0):
    return {
        "scene": {"name": "still", "dim": 1, "t_end": 1.0},
        "terrain": {"extent": [[0.0, 4.0]], "expr": "0.1*x"},
        "soil": {
            "spacing": 0.01,
            "density": 2000.0,
            "drag": drag,
            "rheology": {"law": "coulomb", "delta": 30.0},
            "regions": [
                {"kind": "box", "lo": [0.5], "hi": [1.5], "depth": 0.05, "velocity": [soil_v]}
            ],
        },
        "water": {"spacing": 0.02, "regions": [{"kind": "all", "level": 0.6}]},
        "walls": [{"points": [[0.0]]}, {"points": [[4.0]]}],
    }


def test_a_gauge_on_a_deposit_above_the_water_reads_dry():
    """The water's ground at a gauge is the soil's top: a gauge on a deposit standing
    above the still water, within a kernel of the water's edge, read the water's
    surface (bouchut-lake: eta 0.428 m and h 0.006 m over a soil top at 0.438 m)."""
    from parsph.simulation import Simulation

    d = _two_layer_still()
    d["soil"]["regions"] = [{"kind": "box", "lo": [1.5], "hi": [2.5], "depth": 0.3}]
    d["water"]["regions"] = [{"kind": "all", "level": 0.2}]
    sim = Simulation(scene_from_dict(d))
    assert sim.water.x.max() < 1.5  # the deposit's top (0.45 m) is above the level
    out = sim.sample(np.array([[1.0], [1.5], [1.52]]))
    assert out[0, :2] == pytest.approx([0.2, 0.1], abs=1e-12)  # open water
    assert np.isnan(out[1:]).all()


def _inflow_over(lo: float) -> dict:
    """0.3 m of still water over a 0.2 m soil block from ``lo`` to 3 m, fed at x = 0."""
    d = {
        "scene": {"name": "inflow-soil", "dim": 1, "t_end": 1.0},
        "terrain": {"extent": [[0.0, 10.0]], "expr": "0"},
        "water": {"spacing": 0.05, "regions": [{"kind": "all", "level": 0.5}]},
        "soil": {
            "spacing": 0.05,
            "rheology": {"law": "coulomb", "delta": 30.0},
            "regions": [{"kind": "box", "lo": [lo], "hi": [3.0], "depth": 0.2}],
        },
        "inflow": [{"points": [[0.0]], "discharge": 0.05}],
        "open": [{"points": [[10.0]], "level": 0.5}],
    }
    return d


def test_an_inflow_over_soil_is_refused_and_soil_reaching_one_fails():
    """An inflow measures its water column from the terrain: over soil it counted the
    soil as water (0.2 m of soil under 0.3 m of water fed at 0.05 m^2/s: the water 1.9 m
    deep and at 3.1 m/s within 12 s, and the run completed).  Refused at the start;
    soil that slumps onto the line later stops the run, naming it."""
    from parsph.simulation import Simulation, SimulationError

    with pytest.raises(SceneError, match=r"inflow\[0\].points.*soil lies under inflow\[0\]"):
        Simulation(scene_from_dict(_inflow_over(0.05)))
    sim = Simulation(scene_from_dict(_inflow_over(0.15)))  # a kernel's rim only at first
    with pytest.raises(SimulationError, match=r"soil lies under inflow\[0\]"):
        while sim.t < 1.0:
            sim.step(1.0)
    assert 0.05 < sim.t < 0.5


def _run_to(d: dict, t_end: float) -> dict:
    from parsph.simulation import Simulation

    sim = Simulation(scene_from_dict(d))
    while sim.t < t_end:
        sim.step(t_end)
    return {name: lay.sort_by_gid() for name, lay in sim.layers.items()}


@pytest.mark.parametrize("layer", ["soil", "water"])
def test_a_flow_leaving_an_expression_terrain_extent_flows_on(layer):
    """An expression terrain has no edge: a layer running past the extent flows on as
    if the extent were larger (bitwise).  The edge terms took the bed there at the
    extent's edge, as a floor: a Coulomb layer on 30 deg (pore pressure 0.5) piled up
    from 0.115 m to 14 m deep at x = 20 m, and water on a 0.2 slope lagged."""
    if layer == "soil":
        d = {
            "scene": {"name": "off-extent", "dim": 1, "t_end": 3.0},
            "terrain": {"extent": [[0.0, 20.0]], "expr": "-0.5773502691896257*x"},
            "soil": {
                "spacing": 0.05,
                "rheology": {"law": "coulomb", "delta": 35.0, "pore_pressure": 0.5},
                "regions": [
                    {
                        "kind": "box",
                        "lo": [4.0],
                        "hi": [14.0],
                        "depth": "0.11547*max(0, min(1, (x - 4)/1.732, (14 - x)/1.732))",
                    }
                ],
            },
        }
    else:
        d = {
            "scene": {"name": "off-extent", "dim": 1, "t_end": 3.0},
            "terrain": {"extent": [[0.0, 10.0]], "expr": "-0.2*x"},
            "water": {
                "spacing": 0.05,
                "regions": [{"kind": "box", "lo": [0.0], "hi": [3.0], "depth": 0.3}],
            },
            "walls": [{"points": [[0.0]]}],
        }
    narrow = _run_to(d, 3.0)
    assert narrow[layer]["x"].max() > d["terrain"]["extent"][0][1]  # it left the extent
    d["terrain"]["extent"] = [[0.0, 40.0]]
    wide = _run_to(d, 3.0)
    for k in ("x", "v", "h"):
        assert np.array_equal(narrow[layer][k], wide[layer][k]), k


def test_drag_conserves_the_momentum_of_both_layers():
    from parsph.simulation import Simulation

    sim = Simulation(scene_from_dict(_two_layer_still(drag=0.5, soil_v=1.0)))
    state = {k: (lay.x, lay.v, lay.h) for k, lay in sim.layers.items()}
    wk = {k: sim.sources(k, *state[k]) for k in sim.layers}
    out = {k: [np.zeros_like(lay.v), None] for k, lay in sim.layers.items()}
    sim._add_drag(wk["water"], wk["soil"], out)
    pw = 1000.0 * np.sum(sim.water.V[:, None] * out["water"][0])
    ps = 2000.0 * np.sum(sim.soil.V[:, None] * out["soil"][0])
    assert ps < 0.0 < pw  # the moving soil drags the water along and is slowed
    assert abs(pw + ps) <= 1e-12 * abs(pw)


def test_soil_sees_water_and_water_sees_soil():
    from parsph.simulation import Simulation

    sim = Simulation(scene_from_dict(_two_layer_still()))
    # water filled "to a level" stands on the soil: its surface is level above the soil too
    assert "coupling.soil_depth_at_water" in sim.operators
    top = sim.surface("water")
    over = (sim.water.x[:, 0] > 0.7) & (sim.water.x[:, 0] < 1.3)
    assert over.sum() > 20 and np.allclose(top, 0.6, atol=1e-12)
    assert np.all(sim.water.h[over] < 0.6 - 0.1 * sim.water.x[over, 0] - 0.04)
    ws = sim.sources("water", sim.water.x, sim.water.v, sim.water.h)
    ws.eta = top[ws.src]
    eta, cover = sim.water_surface_at(sim.soil.x, ws)
    assert (cover == 1.0).all() and np.allclose(eta, 0.6, atol=1e-12)


def test_the_waters_load_on_the_soil_fades_continuously_at_the_waters_edge():
    """The soil's base takes the water's load r h_w weighted by the water's cover
    min(1, S / 0.5), S the Shepard weight sum: 1 inside the water, falling
    continuously to 0 across the rim of the edge particle's kernel over dry ground.
    With a cover of 1 wherever any kernel reached, the base jumped there by r times
    the water's depth and kicked a soil particle of ``lituya`` from 42 to 151 m/s in
    one step (CHANGELOG)."""
    from conftest import still_beach

    sim = still_beach()
    w = sim.water
    ws = sim.sources("water", w.x, w.v, w.h)
    ws.eta = sim.surface("water")[ws.src]
    inside = np.sort(w.x[:, 0])[:-3, None]
    assert (sim.water_surface_at(inside, ws)[1] == 1.0).all()
    edge = w.x[np.argmax(w.x[:, 0]), 0]
    rim = edge + 2.0 * float(sim.smoothing_length(w.V, w.h).max())
    xs = np.linspace(edge, rim + 0.01, 20001)[:, None]
    cover = sim.water_surface_at(xs, ws)[1]
    assert cover[-1] == 0.0 and cover.max() == 1.0
    assert np.abs(np.diff(cover)).max() < 1e-3  # no jump: continuous to 0


def test_two_layer_speeds_are_complex_exactly_in_the_kelvin_helmholtz_band():
    """Without shear the four speeds are real: the external pair near u +- sqrt(g(h_w+h_s))
    and the internal pair; complex from a shear just above sqrt((1-r) g (h_w+h_s))
    (Schijf & Schoenfeld, exact as r -> 1) and real again far beyond it."""
    from parsph.physics.coupling import two_layer_speeds

    g, r, hw, hs = 9.81, 0.5, 1.0, 0.5
    c1 = math.sqrt((1 - r) * g * (hw + hs))
    du = np.array([0.0, 0.9 * c1, 1.3 * c1, 10.0 * c1])
    lam = two_layer_speeds(np.full(4, hw), du, np.full(4, hs), np.zeros(4), r, g)
    imag = np.abs(lam.imag).max(axis=1)
    assert imag[0] == 0.0 and imag[1] == 0.0 and imag[2] > 0.1 and imag[3] == 0.0
    # at rest: lambda^2 = g/2 (hw + hs +- sqrt((hw - hs)^2 + 4 r hw hs)), by hand
    disc = math.sqrt((hw - hs) ** 2 + 4 * r * hw * hs)
    fast, slow = math.sqrt(g / 2 * (hw + hs + disc)), math.sqrt(g / 2 * (hw + hs - disc))
    by_hand = [-fast, -slow, slow, fast]
    assert sorted(lam[0].real) == pytest.approx(by_hand, rel=1e-12)


def test_interface_growth_measures_the_local_two_layer_state():
    from parsph.physics.coupling import two_layer_speeds
    from parsph.simulation import Simulation

    sim = Simulation(scene_from_dict(_two_layer_still(soil_v=1.0)))
    s = sim.soil.x[:, 0]
    inner = (s > 0.7) & (s < 1.3)
    h_w = 0.6 - 0.1 * s - 0.05  # water above the 5 cm layer on the 0.1 slope
    for u_w in (-0.5, -1.0):  # below and inside the band (h_w + h_s ~ 0.5 m, r = 0.5)
        sim.water.v[:, 0] = u_w
        lam = two_layer_speeds(h_w, np.full(len(s), u_w), np.full(len(s), 0.05),
                               np.ones(len(s)), 0.5, 9.81)  # fmt: skip
        expected = np.abs(lam.imag).max(axis=1)
        growth = sim.interface_growth()
        assert inner.sum() > 50
        assert growth[inner] == pytest.approx(expected[inner], rel=1e-2, abs=1e-9)
    assert (growth[inner] > 0.0).all()
    dry = Simulation(scene_from_dict({k: v for k, v in _two_layer_still().items() if k != "water"}))
    assert len(dry.interface_growth()) == 0


def test_interface_growth_solves_for_the_speeds_only_where_water_reaches(monkeypatch):
    """The diagnostic's eigenvalues (LAPACK, per particle) are taken at the soil that
    water reaches, and nowhere else: a slide mostly above the shoreline solves for few."""
    from parsph.physics import coupling
    from parsph.simulation import Simulation

    d = _two_layer_still(soil_v=1.0)
    d["water"]["regions"] = [{"kind": "all", "level": 0.1}]  # over the soil below x = 0.5
    sim = Simulation(scene_from_dict(d))
    s = sim.soil
    den = sim._water_over_soil(np.ascontiguousarray(s.x), sim.water.x, sim.water.v, sim.water.h)[2]
    wet = den > 0.0
    assert 0 < wet.sum() < 0.2 * s.n
    rows = []
    solve = coupling.two_layer_speeds

    def counted(h_w, *args):
        rows.append(len(h_w))
        return solve(h_w, *args)

    monkeypatch.setattr(coupling, "two_layer_speeds", counted)
    growth = sim.interface_growth()
    assert rows == [wet.sum()]
    assert len(growth) == s.n and not growth[~wet].any()


def test_summation_depth_integrates_to_the_volume():
    x = np.linspace(0, 1, 101)[:, None]
    V = np.full(101, 0.01 * 0.2)
    l = np.full(101, 0.013)
    pts = np.linspace(-0.5, 1.5, 20001)[:, None]
    from parsph.neighbours import build_cells, neighbour_list

    cells = build_cells(x, np.arange(101), np.array([-1.0]), 0.026)
    start, nbr = neighbour_list(pts, np.full(len(pts), 0.013), x, l, cells, exclude_self=False)
    hs = coupling.summation_depth(pts, x, V, l, start, nbr)
    assert np.sum(hs) * (pts[1, 0] - pts[0, 0]) == pytest.approx(V.sum(), rel=1e-6)


# ---------------------------------------------------------------- scene and operators
def test_soil_scene_round_trips_and_validates():
    d = _two_layer_still(drag=0.1)
    s = scene_from_dict(d)
    assert scene_from_dict(__import__("tomllib").loads(scene_to_toml(s))) == s
    bad = json.loads(json.dumps(d))
    bad["soil"]["rheology"] = {"law": "bingham", "tau_y": 10.0}
    with pytest.raises(SceneError, match=r"soil\.rheology\.mu"):
        scene_from_dict(bad)
    bad["soil"]["rheology"] = {"law": "coulomb", "delta": 20.0, "tau_y": 1.0}
    with pytest.raises(SceneError, match="not used by the 'coulomb'"):
        scene_from_dict(bad)
    bad["soil"]["rheology"] = {"law": "colomb"}
    with pytest.raises(SceneError, match="did you mean 'coulomb'"):
        scene_from_dict(bad)
    # the pore pressure reduces the normal stress of the frictional laws only: set for
    # a viscous law it did nothing (a bingham scene's scene.toml round-trips without it)
    for law, params in (("newtonian", {"mu": 5.0}), ("bingham", {"tau_y": 1e3, "mu": 50.0})):
        bad["soil"]["rheology"] = {"law": law, **params, "pore_pressure": 0.3}
        with pytest.raises(SceneError, match=rf"pore_pressure.*not used by the '{law}'"):
            scene_from_dict(bad)
        bad["soil"]["rheology"]["pore_pressure"] = 0.0  # what older scene.toml files hold
        ok = scene_from_dict(bad)
        assert scene_from_dict(__import__("tomllib").loads(scene_to_toml(ok))) == ok
        assert "pore_pressure" not in scene_to_toml(ok)
    bad["soil"]["rheology"] = {"law": "voellmy", "mu": 0.2, "xi": 500.0, "pore_pressure": 0.3}
    assert scene_from_dict(bad).soil.rheology.pore_pressure == 0.3
    bad["soil"]["rheology"] = {}
    bad["soil"]["density"] = 900.0
    with pytest.raises(SceneError, match=r"soil\.density"):
        scene_from_dict(bad)
    del bad["soil"], bad["water"]
    with pytest.raises(SceneError, match="needs a \\[water\\] or a \\[soil\\]"):
        scene_from_dict(bad)


def _traced_step(sim, monkeypatch) -> list[str]:
    """The operators the second stage of one step runs (their kernels' calls, first
    time each, in order), with the energy watch's step due."""
    from parsph.boundaries import Walls
    from parsph.open_boundaries import OpenBoundaries
    from parsph.physics import water
    from parsph.simulation import Simulation

    seen, where, stage = [], {}, [0]

    def note(label):
        if stage[0] == 2 and label not in seen:
            seen.append(label)

    def tap(owner, attr, label, before=None):
        f = getattr(owner, attr)

        def g(*a, **k):
            if before is not None:
                before(*a, **k)
            if label is not None:
                note(label(*a, **k) if callable(label) else label)
            return f(*a, **k)

        monkeypatch.setattr(owner, attr, g)

    def count(*a, **k):
        stage[0] += 1

    def layer_of(ob):
        return next(n for n, o in sim.open.items() if o is ob)

    tap(Simulation, "rates", None, before=count)
    tap(Simulation, "sources", None, before=lambda self, name, *a, **k: where.update(src=name))
    tap(Simulation, "_layer_rates", None, before=lambda self, name, *a, **k: where.update(lay=name))
    tap(OpenBoundaries, "with_ghosts", lambda self, *a, **k: f"{layer_of(self)}.open.ghosts")
    tap(Walls, "ghosts", lambda *a, **k: f"{where['src']}.walls.ghosts")
    tap(Simulation, "soil_depth_at", "coupling.soil_depth_at_water")
    tap(Simulation, "_neighbours", lambda self, name, *a: f"{name}.neighbours")
    tap(water, "water_rates", lambda *a: f"{where['lay']}.rates")
    tap(water, "edge_drop", lambda *a, **k: f"{where['lay']}.edge_drop")
    tap(water, "bulk_rates", "water.bulk")
    tap(Simulation, "_relax_flat", "water.bulk_depth")
    tap(Simulation, "water_surface_at", "coupling.water_surface_at_soil")
    tap(Simulation, "_add_drag", "coupling.drag")
    tap(soil, "apply_rheology", "soil.basal_friction")
    tap(soil, "follow_bed", "soil.follow_bed")
    tap(Walls, "reflect", "walls.reflect")
    tap(water, "manning_implicit", "water.manning")
    tap(OpenBoundaries, "after_step", lambda self, *a, **k: f"{layer_of(self)}.open.remove_create")
    tap(Simulation, "_watch_energy", "energy.watch")
    sim.steps = 9  # the watch runs after the 10th
    sim.step()
    return seen


TRACED = ("ghosts", "neighbours", "coupling.", ".rates", "edge_drop", "bulk", "basal_friction",
          "follow_bed", "reflect", "manning", "remove_create", "energy.watch")  # fmt: skip


@pytest.mark.parametrize(
    "ref, sets",
    [
        ("dam-break-dry", {}),
        ("dam-break-dry", {"water.manning": "0.03", "numerics.bulk": "false"}),
        ("sliding-layer", {}),
        ("bouchut-lake", {"params.drag": "0.1"}),
        ("lituya", {}),
        ("reflection-2d", {}),
        ("river-bend", {}),
    ],
)
def test_operators_list_what_a_step_runs_in_its_order(ref, sets, monkeypatch):
    """summary.json's ``operators`` are what the step calls, in the order it calls them
    (the second stage of a step, traced); before, the bulk, its depth relaxation, the
    energy watch and the soil's sources ahead of the water's were missing or out of order."""
    from parsph.run import resolve
    from parsph.simulation import Simulation

    res = resolve(ref, sets)
    sim = Simulation(res.scene, base_dir=res.base_dir)
    listed = [op for op in sim.operators if any(t in op for t in TRACED)]
    assert _traced_step(sim, monkeypatch) == listed


def test_each_scene_runs_only_its_operators(tmp_path):
    """Water-only: no soil arrays, no coupling; a dry landslide: no water kernel."""
    from parsph.run import resolve
    from parsph.simulation import Simulation

    water_only = Simulation(resolve("dam-break-dry").scene)
    assert water_only.soil is None and "soil" not in water_only.layers
    assert not [op for op in water_only.operators if "soil" in op or "coupling" in op]
    dry = Simulation(resolve("sliding-layer").scene)
    assert dry.water is None
    assert dry.operators == [
        "soil.neighbours",
        "soil.rates",
        "soil.sparse_fill",
        "soil.edge_drop",
        "soil.basal_friction",
        "energy.watch",
    ]
    both = Simulation(resolve("bouchut-lake").scene)
    assert both.operators == [
        "soil.open.ghosts",
        "soil.walls.ghosts",
        "coupling.soil_depth_at_water",
        "water.open.ghosts",
        "water.walls.ghosts",
        "water.neighbours",
        "soil.neighbours",
        "water.rates",
        "water.sparse_fill",
        "water.relax",
        "water.edge_drop",
        "water.bulk_depth",
        "coupling.water_surface_at_soil",
        "soil.rates",
        "soil.sparse_fill",
        "soil.edge_drop",
        "soil.basal_friction",
        "walls.reflect",
        "water.open.remove_create",
        "soil.open.remove_create",
    ]
    closed = Simulation(resolve("bouchut-lake", {"params.right_end": "wall"}).scene)
    assert [op for op in closed.operators if ".open." in op] == []
    drag = Simulation(resolve("bouchut-lake", {"params.drag": "0.1"}).scene)
    assert "coupling.drag" in drag.operators
    follow = Simulation(resolve("bouchut-lake", {"soil.follow_bed": "true"}).scene)
    assert follow.operators.index("soil.follow_bed") == follow.operators.index("walls.reflect") - 1
    # on a plane (sliding-layer) it would change nothing, so it does not run
    plane = Simulation(resolve("sliding-layer", {"soil.follow_bed": "true"}).scene)
    assert plane.operators == dry.operators
    out = tmp_path / "sl"
    assert main(["run", "sliding-layer", "--quiet", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["particles"] == {"soil": summary["particles"]["soil"]}
    assert summary["operators"] == dry.operators


@pytest.mark.slow
@pytest.mark.xfail(
    strict=True,
    reason="measured (absorbing right end at 10 m) runout 4.626 m (+10.7 %) and wave height "
    "0.426 m (-2.9 %; -2.2 % at water spacing 0.0025 m, test below) against Bouchut et al. "
    "4.18 m / 0.439 m; the same equations on a grid converge to 5.27 m "
    "(benchmarks/fv_bouchut.py); see CHANGELOG 'Known gaps'",
)
def test_bouchut_lake_table_1():
    _, m, _ = simulate("bouchut-lake")
    assert m["mass_rel_change"]["soil"] <= 1e-12 and m["mass_rel_change"]["water"] <= 1e-12
    assert abs(m["runout_m"] - 4.18) <= 0.03 * 4.18
    assert abs(m["max_wave_height_3s_m"] - 0.439) <= 0.01 * 0.439


@pytest.mark.slow
@pytest.mark.study  # 127-154 s on the CI machine: outside the default run's 15 min
@pytest.mark.xfail(
    strict=True,
    reason="measured 0.4293 m (-2.2 %; the leading crest near x = 9 m); the crest near "
    "x = 7.8 m is converged at 0.4266 m, the leading one 0.4307 m at 0.00125 m; see CHANGELOG",
)
def test_bouchut_lake_wave_is_table_1s_once_the_water_is_resolved():
    """Table 1's wave height, 0.439 m within 1 %, at a water spacing of 0.0025 m (soil at
    the seed's 0.0033 m).  At 0.02 / 0.01 / 0.005 / 0.0025 / 0.00125 m the crest at
    3 s was 0.4271 / 0.4308 / 0.4331 / 0.4353 / 0.4367 m before ``numerics.sparse_fill``
    (README validation table); now (with it and with the water's load fading at its
    edge) 0.4262 / 0.4264 / 0.4270 / 0.4291 / 0.4339 m, and with the submerged soil's
    pore water pressing with kappa (README "Slopes") 0.4262 / 0.4264 / 0.4272 / 0.4293 /
    0.4357 m (the last again one particle of the shoreline pair, its partner 0.3846 m;
    the crest at x = 9.08 m 0.4307 m).  Of the two crests at 3 s the
    one near x = 7.8 m is converged (0.4266 m), the leading one near x = 9 m grows
    slowly with resolution (0.4210 m at 0.02 m to 0.4307 m at 0.00125 m), and at
    0.00125 m the highest is one particle of a pair over the deposit at the shoreline
    (0.4339 m, its partner 0.3846 m; the 0.4310 m quoted at 0.0025 m before the fade
    was a shoreline particle too; CHANGELOG).  The runout
    does not move with the water (4.62-4.63 m at 0.02, 0.0025 and 0.00125 m)."""
    _, m, _ = simulate("bouchut-lake", **{"params.water_spacing": 0.0025, "params.t_end": 3.0})
    assert m["mass_rel_change"]["water"] <= 1e-12
    assert abs(m["max_wave_height_3s_m"] - 0.439) <= 0.01 * 0.439


def _bingham_slope(bingham="exact"):
    th = math.radians(30.0)
    c, hv = math.cos(th), 0.01 / math.cos(th)
    lo, hi, taper = 5.0 * c, 25.0 * c, 2.0 * c
    return {
        "scene": {"name": "bingham-slope", "dim": 1, "t_end": 2.0},
        "terrain": {"extent": [[0.0, 40.0 * c]], "expr": f"-{math.tan(th)!r}*x"},
        "soil": {
            "spacing": 0.02,
            "density": 2000.0,
            "rheology": {"law": "bingham", "tau_y": 20.0, "mu": 50.0, "bingham": bingham},
            "regions": [
                {
                    "kind": "box",
                    "lo": [lo],
                    "hi": [hi],
                    "depth": f"{hv!r}*max(0, min(1, (x-{lo!r})/{taper!r}, ({hi!r}-x)/{taper!r}))",
                }
            ],
        },
    }


def test_stiff_bingham_layer_reaches_its_exact_uniform_flow_at_the_advective_step():
    """A 1 cm Bingham layer (50 Pa s, 20 Pa) on a 30 deg slope: viscous time scale
    rho h^2 / (3 mu) = 1.3 ms, eight times below the advective step, yet the run is
    stable and the middle of the layer flows at the exact uniform-flow speed
    w = (tau_d h / 6 mu)(1 - s)^2 (2 + s), tau_d = rho g h sin(theta), s = tau_y / tau_d."""
    from parsph.simulation import Simulation

    sim = Simulation(scene_from_dict(_bingham_slope()))
    while sim.t < 2.0:
        sim.step(2.0)
    th = math.radians(30.0)
    hn, rho, mu, tau_y = 0.01, 2000.0, 50.0, 20.0
    tau_d = rho * 9.81 * hn * math.sin(th)
    s = tau_y / tau_d
    w_exact = tau_d * hn / (6 * mu) * (1 - s) ** 2 * (2 + s)
    t_visc = rho * hn**2 / (3 * mu)
    assert sim.dt_min > 5 * t_visc
    x0 = sim.soil.x[:, 0] / math.cos(th)
    mid = (x0 > 13.0) & (x0 < 17.0)
    w = sim.soil.v[mid, 0] / math.cos(th)
    assert np.abs(w / w_exact - 1).max() <= 1e-6


def _curved(expr, dim=1, curvature=True):
    ext = [[-5.0, 5.0]] * dim
    return scene_from_dict(
        {
            "scene": {"name": "curved", "dim": dim, "t_end": 1.0},
            "terrain": {"extent": ext, "expr": expr},
            "soil": {
                "spacing": 0.5,
                "curvature": curvature,
                "regions": [{"kind": "box", "lo": [-1.0] * dim, "hi": [1.0] * dim, "depth": 0.1}],
            },
        }
    )


def test_bed_curvature_is_exact_on_quadratic_beds():
    """v^T H v of Z = (a x^2 + b y^2)/2 + c x y, and of a bowl in 1D, by the central
    differences of :meth:`Simulation.bed_vhv` (exact for quadratics); slope and cos^2
    follow the averaged bed, exact for quadratics too."""
    from parsph.simulation import Simulation

    rng = np.random.default_rng(3)
    sim = Simulation(_curved("0.5*x*x", 1))
    x = rng.uniform(-3, 3, (20, 1))
    v = rng.normal(size=(20, 1))
    assert np.allclose(sim.bed_vhv(x, v), v[:, 0] ** 2, rtol=1e-12, atol=1e-12)
    assert np.allclose(sim.bed_gradient(x)[:, 0], x[:, 0], rtol=1e-12, atol=1e-12)
    sim = Simulation(_curved("0.5*(0.3*x*x - 0.2*y*y) + 0.1*x*y", 2))
    x = rng.uniform(-3, 3, (20, 2))
    v = rng.normal(size=(20, 2))
    H = np.array([[0.3, 0.1], [0.1, -0.2]])
    assert np.allclose(sim.bed_vhv(x, v), np.einsum("ia,ab,ib->i", v, H, v), atol=1e-12)
    k2 = 1.0 / (1.0 + np.sum((x @ H) ** 2, axis=1))
    assert np.allclose(sim.cos2(x), k2, rtol=1e-12)
    # grad(kappa) against central differences of cos2 itself
    eps = 1e-5
    fd = np.stack(
        [(sim.cos2(x + eps * e) - sim.cos2(x - eps * e)) / (2 * eps) for e in np.eye(2)], axis=1
    )
    assert np.allclose(sim.cos2_gradient(x), fd, rtol=1e-7, atol=1e-9)


def test_bed_curvature_off_by_default_and_listed_when_on():
    from parsph.simulation import Simulation

    assert not Simulation(_curved("0.5*x*x", 1, curvature=False)).curvature
    sim = Simulation(_curved("0.5*x*x", 1))
    assert "soil.bed_curvature" in sim.operators
    assert soil.effective_gravity(9.81, np.array([-20.0, -9.81, 0.0, 5.0])).tolist() == [
        0.0,
        0.0,
        9.81,
        14.81,
    ]


def test_curvature_adds_the_centripetal_push_and_its_friction():
    """A thin Coulomb layer moving at v through the bottom of a bowl Z = x^2 / (2R):
    the bed carries g + v^2 / R, so friction decelerates it by tan(delta) (g + v^2/R)
    instead of tan(delta) g (one implicit update at x = 0, where the slope is 0)."""
    rh = Rheology("coulomb", delta=20.0)
    R, v0, dt = 2.0, 3.0, 1e-3
    g_n = soil.effective_gravity(9.81, np.array([v0**2 / R]))
    v = np.array([[v0]])
    soil.apply_rheology(rh, v, np.array([0.05]), np.ones(1), np.zeros(1, bool), dt, 0.5,
                        2000.0, 9.81, 1e-6, g_n)  # fmt: skip
    tan_d = math.tan(math.radians(20.0))
    assert v[0, 0] == pytest.approx(v0 - dt * tan_d * (9.81 + v0**2 / R), rel=1e-12)


def _valley_dict(depth: float, **soil) -> dict:
    """A Coulomb layer (10 deg) on a 45 deg slope, a 2 m floor, a 40 deg rise (1D)."""
    t40 = math.tan(math.radians(40.0))
    return {
        "scene": {"name": "valley", "dim": 1, "t_end": 4.0},
        "terrain": {"extent": [[-6.0, 8.0]], "expr": f"max(-x, 0.0, (x - 2.0)*{t40!r})"},
        "soil": {
            "spacing": 0.02,
            **soil,
            "rheology": {"law": "coulomb", "delta": 10.0},
            "regions": [{"kind": "box", "lo": [-3.0], "hi": [-2.0], "depth": depth}],
        },
        "walls": [{"points": [[-6.0]]}, {"points": [[8.0]]}],
    }


def _valley(depth):
    return scene_from_dict(_valley_dict(depth, curvature=True))


def test_thick_slide_through_a_valley_never_gains_energy():
    """A 0.3 m Coulomb layer (delta 10 deg) from a 45 deg slope over a 2 m floor and
    up a 40 deg one and back, 4 s, the bed's kinks bends of radius about 2.6 cm
    (``soil.curvature``): the energy of the model, :math:`\\sum V (|w|^2/2 + g Z +
    g \\kappa h / 2)` (Savage-Hutter: the layer's columns are normal to the bed,
    their centre :math:`\\kappa h/2` above it), and the same with the vertical
    column's centre h/2, never rise by more than 1e-3 of the energy released.  The
    pressure term :math:`-g\\kappa h\\nabla\\kappa` where the slope changes under
    the layer is what holds it: without it 2.8 % (2.2 % with h/2)."""
    from parsph.simulation import Simulation

    sim = Simulation(_valley(0.3))

    def energies():
        s = sim.soil
        k = sim.cos2(s.x)
        base = 0.5 * np.sum(s.v**2, axis=1) / k + sim.g * (sim.surface("soil") - s.h)
        return np.array(
            [np.sum(s.V * (base + 0.5 * sim.g * k * s.h)), np.sum(s.V * (base + 0.5 * sim.g * s.h))]
        )

    e0 = e_min = energies()
    growth = np.zeros(2)
    reach = -math.inf
    while sim.t < sim.scene.t_end:
        sim.step(sim.scene.t_end)
        e = energies()
        growth = np.maximum(growth, e - e_min)
        e_min = np.minimum(e_min, e)
        reach = max(reach, float(sim.soil.x[:, 0].max()))
    assert reach > 2.5  # over the floor and up the far slope
    released = e0 - e_min
    assert np.all(growth / released <= 1e-3), growth / released


def _submerged_layer(theta, delta, r=0.5, lo=3.0, hi=7.0, depth=0.2):
    """Soil on a uniform slope under still water (level 0), ``depth`` on [lo, hi]."""
    t = math.tan(math.radians(theta))
    return scene_from_dict(
        {
            "scene": {"name": "submerged", "dim": 1, "t_end": 1.0},
            "terrain": {"extent": [[0.0, 10.0]], "expr": f"-{t!r}*x"},
            "soil": {
                "spacing": 0.02,
                "density": 1000.0 / r,
                "rheology": {"law": "coulomb", "delta": delta},
                "regions": [{"kind": "box", "lo": [lo], "hi": [hi], "depth": depth}],
            },
            "water": {"spacing": 0.05, "regions": [{"kind": "all", "level": 0.0}]},
            "walls": [{"points": [[0.0]]}, {"points": [[10.0]]}],
        }
    )


@pytest.mark.parametrize("theta", [30.0, 45.0])
def test_submerged_layer_on_a_steep_slope_feels_the_full_buoyancy(theta):
    """A uniform soil layer under still water on a uniform slope accelerates along it
    at (1 - r) g (sin theta - cos theta tan delta) (buoyancy reduces driving and
    friction alike); horizontally that times cos theta.  The water's pressure
    r g grad(h_w) takes kappa = cos^2 theta, not kappa^2: with kappa^2 the layer
    ran 79 % fast at 45 deg."""
    from parsph.simulation import Simulation

    sim = Simulation(_submerged_layer(theta, 20.0))
    dt = sim.step()
    s = sim.soil
    mid = (s.x[:, 0] > 4.5) & (s.x[:, 0] < 5.5)
    th, de = math.radians(theta), math.radians(20.0)
    exact = 9.81 * 0.5 * (math.sin(th) - math.cos(th) * math.tan(de)) * math.cos(th)
    assert s.v[mid, 0] / dt == pytest.approx(exact, rel=1e-12)


def test_submerged_layer_below_its_friction_stays_at_rest():
    """delta > theta under water: the body of the layer stays exactly at rest (its
    two ends spread under their own pressure, as a heap's edges do)."""
    from parsph.simulation import Simulation

    sim = Simulation(_submerged_layer(30.0, 32.0))
    for _ in range(20):
        sim.step()
    s = sim.soil
    mid = (s.x[:, 0] > 4.0) & (s.x[:, 0] < 6.0)
    assert np.abs(s.v[mid]).max() == 0.0


def _submerged_flat_top(theta, delta, r=0.5):
    """A wedge of soil on a uniform slope, its surface horizontal, under still water."""
    t = math.tan(math.radians(theta))
    top = -4.0 * t + 0.05  # 5 cm deep at x = 4, 1.25 m at x = 6 (31 deg)
    return _submerged_layer(theta, delta, r, lo=4.0, hi=6.0, depth=f"{top!r} + {t!r}*x")


def test_a_submerged_flat_topped_mass_is_the_dry_one_under_reduced_gravity():
    """Archimedes: in still water a submerged mass moves as the dry one does under
    (1 - r) g.  A flat-topped wedge on a 31 deg slope: its slope-aligned thickness
    grows by sin(theta) cos(theta) along the bed, so the dry layer accelerates along
    the bed at g (sin^3(theta) - cos(theta) tan(delta)); under water, (1 - r) times
    that.  Before the pore water's share of the soil's pressure took kappa, the
    wedge under water was pushed downslope by r g kappa (1 - kappa) tan(theta) more
    (0.57 m/s^2 here, as much again as the whole driving)."""
    from parsph.simulation import Simulation

    theta, r = 31.0, 0.5
    th = math.radians(theta)
    # delta = 5 deg: it slides, at the exact acceleration
    sim = Simulation(_submerged_flat_top(theta, 5.0, r))
    dt = sim.step()
    s = sim.soil
    mid = (s.x[:, 0] > 4.8) & (s.x[:, 0] < 5.2)
    along = (1 - r) * 9.81 * (math.sin(th) ** 3 - math.cos(th) * math.tan(math.radians(5.0)))
    assert s.v[mid, 0] / dt == pytest.approx(along * math.cos(th), rel=1e-9)
    # delta = 13 deg: the dry mass under (1 - r) g holds (sin^3 < cos tan delta), and
    # so does the submerged one, exactly, away from its two ends
    sim = Simulation(_submerged_flat_top(theta, 13.0, r))
    for _ in range(10):
        sim.step()
    s = sim.soil
    mid = (s.x[:, 0] > 4.8) & (s.x[:, 0] < 5.2)
    assert np.abs(s.v[mid]).max() == 0.0


def test_the_grid_cross_check_solves_the_corrected_submerged_pressure():
    """The finite-volume solver of ``benchmarks/fv_two_layer.py`` (nothing shared with
    parsph but the equations) has the same pore-water correction: the submerged
    flat-topped wedge of the test above moves at the exact (1 - r) g acceleration on
    its grid (second order: 5e-6 of it measured), stays at rest at 13 deg, and
    without the correction is pushed as parsph's was (0.834 against 0.259 m/s^2)."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parents[1] / "benchmarks"))
    from fv_bouchut import submerged_wedge

    th = math.radians(31.0)
    a, exact = submerged_wedge(th, 5.0, 0.5)
    assert exact == pytest.approx(0.2591123, rel=1e-6)
    assert a == pytest.approx(exact, rel=1e-4)
    assert submerged_wedge(th, 13.0, 0.5) == (0.0, 0.0)
    old, _ = submerged_wedge(th, 5.0, 0.5, pore=False)
    kappa = math.cos(th) ** 2
    push = 0.5 * 9.81 * kappa * (1 - kappa) * math.tan(th)  # r g kappa (1 - kappa) tan
    assert old == pytest.approx(exact + push, rel=1e-3)


def test_follow_bed_turns_the_velocity_onto_the_new_bed():
    """1D cases by hand (README "Curved beds"): concave kinks lose the normal part of
    the along-bed velocity, convex ones keep the speed, a plane changes nothing."""
    from parsph.physics.soil import follow_bed

    t40 = math.tan(math.radians(40.0))

    def turned(v, g0, g1):
        out = np.array([[v]])
        follow_bed(out, np.array([[g0]]), np.array([[g1]]))
        return float(out[0, 0])

    assert turned(10.0, 0.0, t40) == pytest.approx(10.0 * math.cos(math.radians(40)) ** 2)
    assert turned(-10.0, 0.0, -t40) == pytest.approx(-10.0 * math.cos(math.radians(40)) ** 2)
    assert turned(10.0, -1.0, 0.0) == 10.0  # down onto the floor: the horizontal speed
    assert turned(10.0, 0.0, -1.0) == pytest.approx(10.0 / math.sqrt(2.0))  # same speed
    assert turned(0.1 + 0.2, 0.7, 0.7) == 0.1 + 0.2  # a plane: to the bit
    assert turned(10.0, -2.0, 2.0) == 0.0  # a notch sharper than 90 deg stops it


def test_follow_bed_in_2d_never_gains_speed_and_stays_on_the_bed(rng):
    from parsph.physics.soil import follow_bed

    v = rng.normal(size=(2000, 2)) * 10.0
    g0, g1 = rng.normal(size=(2000, 2)), rng.normal(size=(2000, 2))
    out = v.copy()
    follow_bed(out, g0, g1)

    def speed2(u, g):
        return np.sum(u * u, axis=1) + np.sum(u * g, axis=1) ** 2

    assert np.all(speed2(out, g1) <= speed2(v, g0) * (1.0 + 1e-12))
    into = np.sum(v * (g0 - g1), axis=1) < 0.0
    kept = np.sum(out * v, axis=1) > 1e-6 * np.sum(v * v, axis=1)  # not stopped in a notch
    assert into.sum() > 500 and (~into).sum() > 500
    # a concave turn removes only the part along the new bed's normal (-g1, 1)
    u0 = np.column_stack([v, np.sum(v * g0, axis=1)])
    u1 = np.column_stack([out, np.sum(out * g1, axis=1)])
    n1 = np.column_stack([-g1, np.ones(len(g1))])
    lost = (u0 - u1)[into & kept]
    cross = np.cross(lost, n1[into & kept])
    assert np.abs(cross).max() <= 1e-9 * np.abs(u0).max() * np.abs(n1).max()
    # a convex one keeps the speed
    away = ~into & kept
    assert speed2(out[away], g1[away]) == pytest.approx(speed2(v[away], g0[away]), rel=1e-12)


@pytest.mark.parametrize(("follow", "depth"), [(True, 0.05), (True, 0.3), (False, 0.05)])
def test_a_slide_through_a_v_valley_gains_no_energy_when_it_follows_the_bed(follow, depth):
    """A dry Coulomb slide (10 deg) down 45 deg, over a 2 m floor, up 40 deg and back
    (``benchmarks/curvature_valley.py``): the energy sum V (|w|^2/2 + g (Z + h/2)), w the
    along-bed speed, never rises above its running minimum by more than 1e-3 of the
    energy released.  Keeping the horizontal velocity over the kinks (``follow_bed =
    false``) gains 10.6 % (5 cm deep) at the foot of the 40 deg rise."""
    from parsph.scene_io import scene_from_dict
    from parsph.simulation import Simulation

    sim = Simulation(scene_from_dict(_valley_dict(depth, follow_bed=follow)))
    assert ("soil.follow_bed" in sim.operators) == follow

    def energy():
        s = sim.soil
        w2 = np.sum(s.v**2, axis=1) / sim.cos2(s.x)
        return float(np.sum(s.V * (0.5 * w2 + sim.g * (sim.surface("soil") - 0.5 * s.h))))

    e0 = e_min = energy()
    growth = 0.0
    while sim.t < 4.0:
        sim.step(4.0)
        e = energy()
        e_min = min(e_min, e)
        growth = max(growth, e - e_min)
    rel = growth / (e0 - e_min)
    if follow:
        assert rel <= 1e-3
    else:
        assert rel > 0.05


def _runout(**numerics) -> dict:
    """A 0.1 m Coulomb layer (delta 20 deg) sliding down a 30 deg slope onto a flat floor
    between walls, where it comes to rest and piles up (found by a stiff-case hunt)."""
    return {
        "scene": {"name": "runout", "dim": 1, "t_end": 6.0},
        "terrain": {"extent": [[-3.0, 6.0]], "expr": "max(-0.57735*x, 0.0)"},
        "soil": {
            "spacing": 0.01,
            "rheology": {"law": "coulomb", "delta": 20.0},
            "regions": [{"kind": "box", "lo": [-2.0], "hi": [-1.0], "depth": 0.1}],
        },
        "walls": [{"points": [[-3.0]]}, {"points": [[6.0]]}],
        "numerics": numerics,
    }


def test_a_run_that_squeezes_its_soil_says_so_when_no_check_fails(tmp_path):
    """A run can squeeze its soil without any check failing (a 5 cm layer with a thin
    front onto a floor reached 8.2 m and completed): the summary and stderr now warn
    when the soil was more than 10 times its seeded depth with numerics.soil_relax off.
    ``_runout`` to 2.3 s, before it fails: 2.1 m of a 0.1 m layer (measured)."""
    import dataclasses

    from parsph.run import Resolved, run
    from parsph.scenes import BuiltinScene

    scene = dataclasses.replace(scene_from_dict(_runout()), t_end=2.3)
    s = run(Resolved(scene, BuiltinScene()), tmp_path / "piled", progress=False)
    assert s["status"] == "completed"
    (warning,) = s["warnings"]
    assert re.search(r"squeezed to 2\.\d+ m deep, 2\d\.?\d* times .*soil_relax", warning)
    relaxed = scene_from_dict(_runout(soil_relax=1.0))
    s = run(Resolved(relaxed, BuiltinScene()), tmp_path / "relaxed", progress=False)
    assert s["status"] == "completed" and "warnings" not in s


def test_a_2d_slide_running_away_on_its_floor_fails_instead_of_completing():
    """A dry 2D Coulomb slide down 30 deg onto a floor 5.8 m below, depth safeguard off:
    where it stops the soil is squeezed (0.3 m to 40 m deep by 4.3 s) and runs away,
    112 m/s by 5 s off a drop that gives at most about 11 m/s, while the step never
    collapses: the run completed.  Now it fails once a particle runs faster than the
    scene's energy allows (:meth:`Simulation.speed_bound`, 19.5 m/s here), naming the
    safeguard (which stops the slide cleanly: measured, and
    ``test_a_dry_slide_piling_up_on_a_flat_floor_needs_the_soil_safeguard`` in 1D)."""
    from parsph.simulation import Simulation, SimulationError

    d = {
        "scene": {"name": "floor-2d", "dim": 2, "t_end": 6.0},
        "terrain": {
            "extent": [[0.0, 30.0], [0.0, 10.0]],
            "expr": "max(-0.5773502691896257*x, -0.5773502691896257*10)",
        },
        "soil": {
            "spacing": 0.25,
            "rheology": {"law": "coulomb", "delta": 20.0},
            "regions": [
                {
                    "kind": "box",
                    "lo": [2.0, 3.0],
                    "hi": [8.0, 7.0],
                    "depth": "0.3*max(0, min(1, (x-2)/1, (8-x)/1, (y-3)/1, (7-y)/1))",
                }
            ],
        },
    }
    sim = Simulation(scene_from_dict(d))
    top = float(sim.elevation(sim.soil.x).max() + sim.soil.h.max())  # at rest: no v0
    assert sim.speed_bound() == pytest.approx(2.0 * np.sqrt(2.0 * 9.81 * (top + 10 / np.sqrt(3))))
    named = r"soil particle gid=\d+ at \(.+, .+\) runs at .* times what the scene's energy"
    with pytest.raises(SimulationError, match=named + ".*soil_relax"):
        while sim.t < 6.0:
            sim.step(6.0)
    assert 3.5 < sim.t < 5.0


def test_a_layer_sliding_on_beyond_the_extent_keeps_within_the_speed_bound():
    """``sliding-layer`` at its exact state after 25 s: 490 m beyond the extent of its
    expression terrain, faster (39.2 m/s) than the fall to the extent's lowest ground
    allows (37.2 m/s).  The bound counts the ground under the particles now, so the
    step runs (it failed when the bound took the extent's lowest ground only)."""
    import math

    from parsph.run import resolve
    from parsph.simulation import Simulation

    sim = Simulation(
        resolve("sliding-layer", {"params.t_end": "30", "params.spacing": "0.1"}).scene
    )
    th, t = math.radians(30.0), 25.0
    a = 9.81 * (math.sin(th) - math.cos(th) * math.tan(math.radians(20.0)))
    assert sim.speed_bound() < a * t * math.cos(th)
    sim.soil.x[:, 0] += 0.5 * a * t**2 * math.cos(th)
    sim.soil.v[:, 0] = a * t * math.cos(th)
    sim.t = t
    sim.step(30.0)
    assert np.abs(sim.soil.v).max() < sim.speed_bound(float(sim.elevation(sim.soil.x).min()))


def test_a_dry_slide_piling_up_on_a_flat_floor_needs_the_soil_safeguard():
    """With the depth safeguard off (the default) the soil squeezed where the slide
    stops on the floor runs away (a 0.1 m layer 674 m deep at 66 m/s, the step
    collapsing, at 2.37 s): the failure says what to set.  With numerics.soil_relax = 1
    the mass comes to rest and stays there (README "Known limits")."""
    from parsph.simulation import Simulation, SimulationError

    sim = Simulation(scene_from_dict(_runout()))
    with pytest.raises(SimulationError, match=r"soil is piled .* numerics.soil_relax = 1"):
        while sim.t < 6.0:
            sim.step(6.0)
    sim = Simulation(scene_from_dict(_runout(soil_relax=1.0)))
    x0, top = sim.soil.x[:, 0].min(), 0.0
    while sim.t < 6.0:
        sim.step(6.0)
        if sim.t >= 5.0:
            top = max(top, float(np.abs(sim.soil.v).max()))
    assert top == 0.0  # at rest from about 4 s (measured), exactly
    assert sim.soil.h.max() < 1.0 and sim.soil.x[:, 0].min() > x0


def _bowl(**soil) -> dict:
    """A 5 cm Coulomb layer (delta 2 deg) sliding to and fro in a parabolic bowl
    between walls (a review of the energy watch, 2026-12-25)."""
    return {
        "scene": {"name": "bowl", "dim": 1, "t_end": 4.0},
        "terrain": {"extent": [[-2.0, 2.0]], "expr": "0.3*x*x"},
        "soil": {
            "spacing": 0.01,
            "rheology": {"law": "coulomb", "delta": 2.0},
            "regions": [{"kind": "box", "lo": [-1.6], "hi": [-1.2], "depth": 0.05}],
            **soil,
        },
        "walls": [{"points": [[-2.0]]}, {"points": [[2.0]]}],
    }


def test_soil_gaining_energy_on_a_curved_bed_is_warned_of_with_its_cure():
    """Without ``soil.curvature`` (or ``follow_bed``) the soil gains along-bed kinetic
    energy where the bed's slope changes ("Curved beds": 11 % at 5 cm): in the bowl
    the energy rises by 13 % of the energy in play, nothing squeezed (at most 0.054 m
    of 0.05 m), and the warning names the curvature; with it the energy never rises."""
    from parsph.simulation import Simulation

    sim = Simulation(scene_from_dict(_bowl()))
    while sim.t < 4.0:
        sim.step(4.0)
    warning = sim.energy_rose()
    assert warning is not None and "soil.curvature or soil.follow_bed" in warning
    sim = Simulation(scene_from_dict(_bowl(curvature=True)))
    while sim.t < 4.0:
        sim.step(4.0)
    assert sim.energy_rose() is None and sim.energy_watch["rise"] == 0.0
