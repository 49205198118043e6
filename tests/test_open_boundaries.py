"""Open boundaries (issue 4): Riemann state, MLS star fit, scene format, budget, scenes."""

import math
from pathlib import Path

import numpy as np
import pytest

from parsph.neighbours import build_cells, neighbour_list
from parsph.open_boundaries import (
    ABSORB_GID_BASE,
    ABSORB_GID_SPAN,
    INFLOW_GID_BASE,
    OpenBoundaries,
    limit_to_neighbours,
    mls_linear,
    riemann_state,
    series_value,
)
from parsph.run import resolve
from parsph.scene import Inflow, OpenLine, SceneError
from parsph.scene_io import load_scene, scene_from_dict, scene_to_toml
from parsph.simulation import Simulation

from conftest import simulate

G = 9.81


# ---------------------------------------------------------------------------
# Unit: boundary state and star fit
# ---------------------------------------------------------------------------


def test_riemann_state_design_example():
    """The Riemann-invariant boundary state by hand: h* = 1.2 m, |v*| = 1 m/s, h_inf = 1 m."""
    h, u = riemann_state([1.2, 1.2], [1.0, -1.0], [1.0, 1.0], G)
    assert h[0] == pytest.approx(1.271, abs=5e-4) and u[0] == pytest.approx(0.799, abs=5e-4)
    assert h[1] == pytest.approx(0.937, abs=5e-4) and u[1] == pytest.approx(-0.201, abs=5e-4)
    # the invariants: outgoing u + 2c kept, incoming u - 2c = -2 c_inf imposed
    c, cs, ci = np.sqrt(G * h), math.sqrt(G * 1.2), math.sqrt(G)
    assert u + 2 * c == pytest.approx(np.array([1.0, -1.0]) + 2 * cs, rel=1e-14)
    assert u - 2 * c == pytest.approx(-2 * ci, rel=1e-14)


def test_riemann_state_supercritical_and_still():
    h, u = riemann_state([0.1], [3.0], [1.0], G)  # u* > c*: star kept
    assert h[0] == 0.1 and u[0] == 3.0
    h, u = riemann_state([0.7], [0.0], [0.7], G)  # still water at its level
    assert h[0] == pytest.approx(0.7, rel=1e-15) and abs(u[0]) < 1e-15
    h, u = riemann_state([0.5], [0.2], [0.3], G, absorbing=False)
    assert (h[0], u[0]) == (0.5, 0.2)


@pytest.mark.parametrize("dim", [1, 2])
def test_mls_linear_exact_at_a_truncated_kernel(dim, rng):
    """The star fit is exact for a linear field, evaluated outside the particle cloud."""
    n = 400 if dim == 2 else 60
    x = rng.uniform(0.0, 1.0, (n, dim))
    coef = np.array([0.3, -0.7][:dim])
    f = np.column_stack([1.0 + x @ coef, 2.0 - x @ coef])
    l = np.full(n, 0.15)
    A = np.full(n, 1.0 / n)
    centre = np.full((1, dim), 0.85)
    at = np.full((1, dim), 1.0)  # on the cloud's edge
    lt = np.full(1, 0.12)
    cells = build_cells(x, np.arange(n), np.zeros(dim), 0.3)
    start, nbr = neighbour_list(centre, lt, x, l, cells, exclude_self=False)
    out, grad, ok = mls_linear(centre, lt, x, A, l, f, start, nbr, at)
    assert ok[0]
    assert out[0] == pytest.approx([1.0 + at[0] @ coef, 2.0 - at[0] @ coef], abs=1e-12)
    assert grad[0, :, 0] == pytest.approx(coef, abs=1e-11)


def test_limit_to_neighbours_clips_in_the_frame_of_the_line():
    """Normal and tangential components are clipped to the neighbours' ranges, the
    same in any frame: rotating the data rotates the result."""
    vj = np.array([[-1.0, 0.5], [-2.0, 1.5], [-1.5, 1.0]])
    start, nbr = np.array([0, 3, 6, 6]), np.array([0, 1, 2, 0, 1, 2])
    v = np.array([[-3.0, 0.0], [-1.2, 1.1], [5.0, 5.0]])  # outside, inside, no neighbour
    n = np.array([[1.0, 0.0], [1.0, 0.0], [1.0, 0.0]])
    every = np.ones(3, bool)
    out = limit_to_neighbours(v, n, vj, start, nbr, every)
    assert np.array_equal(out, [[-2.0, 0.5], [-1.2, 1.1], [5.0, 5.0]])
    c, s = math.cos(0.7), math.sin(0.7)
    rot = np.array([[c, -s], [s, c]])
    turned = limit_to_neighbours(v @ rot.T, n @ rot.T, vj @ rot.T, start, nbr, every)
    assert turned == pytest.approx(out @ rot.T, abs=1e-14)
    one = limit_to_neighbours(v[:, :1], n[:, :1], vj[:, :1], start, nbr, every)  # 1D
    assert np.array_equal(one[:, 0], [-2.0, -1.2, 5.0])
    first = limit_to_neighbours(v, n, vj, start, nbr, np.array([True, False, False]))
    assert np.array_equal(first, [[-2.0, 0.5], [-1.2, 1.1], [5.0, 5.0]])
    assert np.array_equal(limit_to_neighbours(v, n, vj, start, nbr, ~every), v)


def test_the_foot_fit_stays_within_its_particles_velocities():
    """A velocity jump inside the foot fit: the linear fit evaluated at the line, the
    edge of its one-sided cloud, overshoots the particles' velocities by a part of the
    jump (normal and tangential); limited, it stays within them.  Unlimited, such a
    boundary state fed a particle next to a line at Froude 3 until it was 100 m deep
    (test_a_froude_3_outflow_through_two_open_lines_stays_sound)."""
    line = OpenLine(points=((0.0, 1.0), (0.0, 0.0)), level=0.2)  # fluid on the left: x > 0
    ob = OpenBoundaries(
        [line], [], 2, ((0.0, 1.0), (0.0, 1.0)), lambda p: 0.0 * p[:, 0], G, 0.05, 1.3
    )
    g1 = np.arange(0.025, 1.0, 0.05)
    x = np.stack(np.meshgrid(g1, g1, indexing="ij"), -1).reshape(-1, 2)
    v = np.where(x[:, :1] < 0.15, [[-1.0, 0.5]], [[-4.0, 2.0]])  # the jump 0.15 m inside
    fields = {"x": x, "gid": np.arange(len(x)), "l": np.full(len(x), 0.065), "v": v}
    fields |= {"eta": np.full(len(x), 0.2), "h": np.full(len(x), 0.2)}
    fields["V"] = 0.2 * 0.05**2 * np.ones(len(x))
    foot = np.array([[0.0, 0.5]])
    inward = np.array([[1.0, 0.0]])
    free = ob.star(fields, foot, 0.5, inward, 0.0)[1][0]
    held = ob.star(fields, foot, 0.5, inward, 0.0, np.array([True]))[1][0]
    assert free[0] > -1.0 + 0.1 and free[1] < 0.5 - 0.05  # beyond the near particles
    assert -4.0 <= held[0] <= -1.0 and 0.5 <= held[1] <= 2.0
    assert held[0] == -1.0 and held[1] == 0.5


def test_series_value():
    assert series_value(1.5, 3.0) == 1.5
    s = ((0.0, 1.0), (10.0, 2.0))
    assert series_value(s, 5.0) == 1.5 and series_value(s, 20.0) == 2.0


def test_still_water_ghosts_at_level_and_ids_unique():
    """Ghosts of still water carry the line's level exactly; their ids are distinct."""
    line = OpenLine(points=((0.0, 2.0), (0.0, 0.0)), level=0.5)  # fluid on the left: x > 0
    wall = OpenLine(points=((2.0, 0.0), (2.0, 2.0)), level=0.5)
    ob = OpenBoundaries(
        [line, wall], [], 2, ((0.0, 2.0), (0.0, 2.0)), lambda p: 0.1 * p[:, 1], G, 0.1, 1.3
    )
    g1 = np.arange(0.05, 2.0, 0.1)
    x = np.stack(np.meshgrid(g1, g1, indexing="ij"), -1).reshape(-1, 2)
    z = 0.1 * x[:, 1]
    h = 0.5 - z
    own = {
        "gid": np.arange(len(x), dtype=np.int64),
        "x": x,
        "v": np.zeros_like(x),
        "h": h,
        "V": h * 0.01,
        "l": np.full(len(x), 0.13),
        "eta": z + h,
    }
    allf, _ = ob.with_ghosts(own, 0.26, 0.0)
    ghost = slice(len(x), None)
    assert len(allf["x"]) > len(x)
    assert np.abs(allf["eta"][ghost] - 0.5).max() <= 1e-14
    assert np.abs(allf["v"][ghost]).max() <= 1e-14
    assert len(np.unique(allf["gid"])) == len(allf["gid"])
    assert ob.active.sum() == 2 * 3 * 20  # three particle columns within reach per line


def test_only_particles_whose_kernel_reaches_a_line_carry_its_state():
    """The missing part of a kernel lies beyond a line only if the kernel reaches it: a
    particle is active within its own pair reach with a buffer particle, not within the
    layer's reach.  One stretched particle (l = 1 m, reach 2 m) made every particle
    within 2 m of a line active, and their free edges inside the domain took the line's
    boundary state (test_water_retreating_from_an_open_line_is_no_worse_than_at_a_wall)."""
    line = OpenLine(points=((0.0, 2.0), (0.0, 0.0)), level=0.5)  # fluid on the left: x > 0
    ob = OpenBoundaries(
        [line], [], 2, ((0.0, 2.0), (0.0, 2.0)), lambda p: 0.0 * p[:, 0], G, 0.1, 1.3
    )
    g1 = np.arange(0.05, 2.0, 0.1)
    x = np.stack(np.meshgrid(g1, g1, indexing="ij"), -1).reshape(-1, 2)
    l = np.full(len(x), 0.13)
    far = np.argmin(np.hypot(x[:, 0] - 1.05, x[:, 1] - 1.05))
    l[far] = 1.0  # reaches the line (1.05 < 2 (1.0 + 0.13) / 2); its reach is the layer's
    own = {
        "gid": np.arange(len(x), dtype=np.int64),
        "x": x,
        "v": np.zeros_like(x),
        "h": np.full(len(x), 0.5),
        "V": np.full(len(x), 0.005),
        "l": l,
        "eta": np.full(len(x), 0.5),
    }
    ob.with_ghosts(own, 2.0, 0.0)
    near = x[:, 0] < 0.26  # three columns, as with a reach of 0.26
    near[far] = True
    assert np.array_equal(ob.active, near)


def test_water_retreating_from_an_open_line_is_no_worse_than_at_a_wall(tmp_path):
    """Water running away from an open line at 2 m/s and into a side wall at 2 m/s
    (Froude 1.4): its edge leaves the line behind, and the top row piles up against the
    wall.  The same run with a wall in place of the line is the reference.  Before, the
    free edge next to the wall took the line's boundary state (it was within the
    layer's reach of the line, set by a stretched edge particle) and the corner
    collapsed: depth 6.4 m against 1.0 m, smallest step 0.12 of the wall run's."""
    from parsph.run import run

    body = (
        '[scene]\nname = "retreat"\ndim = 2\nt_end = 0.1\n'
        '[terrain]\nextent = [[0.0, 2.0], [0.0, 1.0]]\nexpr = "0"\n'
        "[water]\nspacing = 0.05\n"
        '[[water.regions]]\nkind = "all"\nlevel = 0.2\nvelocity = [2.0, 2.0]\n'
        "[[walls]]\npoints = [[0.0, 0.0], [2.0, 0.0], [2.0, 1.0], [0.0, 1.0]]\n"
    )
    left = {"open": "[[open]]\npoints = [[0.0, 1.0], [0.0, 0.0]]\nlevel = 0.2\n"}
    left["wall"] = "[[walls]]\npoints = [[0.0, 1.0], [0.0, 0.0]]\n"
    s, deepest = {}, {}
    for end, text in left.items():
        (tmp_path / f"{end}.toml").write_text(body + text)
        s[end] = run(resolve(str(tmp_path / f"{end}.toml")), tmp_path / end, progress=False)
        assert s[end]["status"] == "completed", s[end]["message"]
        deepest[end] = _final_state(tmp_path / end)[0]["water/h"].max()
    assert s["open"]["dt_min"] >= 0.5 * s["wall"]["dt_min"]
    assert deepest["open"] <= 2.0 * deepest["wall"]


def _smallest_step_and_deepest(tmp_path, body, ends, t_end, max_steps):
    """Step ``body`` + each of ``ends`` (name -> TOML text) to ``t_end``: the smallest
    step (the last one, cut short to end at ``t_end``, left out) and the deepest water
    of every step, per end; a collapsed run stops after ``max_steps``."""
    dt_min, deepest = {}, {}
    for end, text in ends.items():
        (tmp_path / f"{end}.toml").write_text(body + text)
        sim = Simulation(resolve(str(tmp_path / f"{end}.toml")).scene)
        deepest[end] = 0.0
        while sim.t < t_end and sim.steps < max_steps:
            sim.step(t_end)
            deepest[end] = max(deepest[end], float(sim.layers["water"].h.max()))
        dt_min[end] = sim.dt_min
    return dt_min, deepest


def test_without_the_bulk_a_bore_through_thin_draining_water_stays_sound(tmp_path):
    """0.2 m of water running at 2 m/s away from a wall and at 2 m/s into a side wall
    (Froude 1.4): the bore reflected off the side wall runs through the thin flow
    draining from the back wall.  (Until 2026-12-24 a box region 0.5 m deep listed
    after the water's ``kind = "all"`` region stood here: it seeded nothing, since the
    first region containing a point takes it, and is now refused.)  The reference is the closed
    channel with the conservative bulk.  Without the bulk (an open right end, or
    ``numerics.bulk = false``) the continuity depths ran away from the particles'
    spacing before ``numerics.bulk_depth``: 31 m deep and the step 0.024 of the
    reference's with the open end; 134 m deep, the step 0.006 of it and 2000 steps
    to 0.34 s with the wall.  With both ends open, where the bore meets the right
    line the water next to it is in the lines' active zone (its kernel reaches the
    buffer) but its kernel is full and holds no buffer particle: the relaxation left
    it out until 2026-12-24, and a particle there ran onto the thin outflow ahead
    of it (h 0.13-0.17 m, kernels five times wider): depths to 43 m, the step
    2.8e-5 s (0.021 of the reference's); now, over 1 s, 0.86 m and 0.90 of it."""
    body = (
        '[scene]\nname = "drain"\ndim = 2\nt_end = 0.8\n'
        '[terrain]\nextent = [[0.0, 3.0], [0.0, 1.0]]\nexpr = "0"\n'
        "[water]\nspacing = 0.05\n"
        '[[water.regions]]\nkind = "all"\nlevel = 0.2\nvelocity = [2.0, 2.0]\n'
    )
    back = "[[walls]]\npoints = [[3.0, 1.0], [0.0, 1.0], [0.0, 0.0], [3.0, 0.0]]\n"
    right_wall = "[[walls]]\npoints = [[3.0, 0.0], [3.0, 1.0]]\n"
    right_open = "[[open]]\npoints = [[3.0, 0.0], [3.0, 1.0]]\nlevel = 0.2\n"
    sides = "[[walls]]\npoints = [[3.0, 1.0], [0.0, 1.0]]\n"
    sides += "[[walls]]\npoints = [[0.0, 0.0], [3.0, 0.0]]\n"
    left_open = "[[open]]\npoints = [[0.0, 1.0], [0.0, 0.0]]\nlevel = 0.2\n"
    ends = {
        "closed": back + right_wall,
        "open": back + right_open,
        "no-bulk": back + right_wall + "[numerics]\nbulk = false\n",
        "both-open": sides + left_open + right_open,
    }
    dt_min, deepest = _smallest_step_and_deepest(tmp_path, body, ends, 0.8, 2000)
    for end in ("open", "no-bulk", "both-open"):
        assert dt_min[end] >= 0.5 * dt_min["closed"], (end, dt_min)
        assert deepest[end] <= 2.0 * deepest["closed"], (end, deepest)


def test_a_froude_3_outflow_through_two_open_lines_stays_sound(tmp_path):
    """A 0.5 m deep block in 0.2 m of water, all at [4, 4] m/s (Froude 2.6 and 4.0; 1.8
    and 2.9 across the lines), into a side wall, out through open lines at both ends;
    the reference is the closed channel.  Where the bore off the side wall meets the
    right line the jump lies inside the foot fits of the boundary state, whose
    velocities (normal and tangential) overshot the particles' (to 15 m/s against
    4-5 m/s) and fed the particles next to the line: until 2026-12-24 depths to 243 m
    and the step 4.5e-6 s (0.014 of the reference's) within 0.3 s.  Now the foot fit's
    velocity is limited to its particles' range: 3.42 m against 3.33 m, the step 1.02
    of the reference's."""
    body = (
        '[scene]\nname = "froude3"\ndim = 2\nt_end = 0.3\n'
        '[terrain]\nextent = [[0.0, 3.0], [0.0, 1.0]]\nexpr = "0"\n'
        "[water]\nspacing = 0.05\n"
        '[[water.regions]]\nkind = "box"\nlo = [1.0, 0.0]\nhi = [2.0, 1.0]\nlevel = 0.5\n'
        "velocity = [4.0, 4.0]\n"
        '[[water.regions]]\nkind = "all"\nlevel = 0.2\nvelocity = [4.0, 4.0]\n'
        "[[walls]]\npoints = [[3.0, 1.0], [0.0, 1.0]]\n"
        "[[walls]]\npoints = [[0.0, 0.0], [3.0, 0.0]]\n"
    )
    ends = {
        "closed": "[[walls]]\npoints = [[0.0, 1.0], [0.0, 0.0]]\n"
        "[[walls]]\npoints = [[3.0, 0.0], [3.0, 1.0]]\n",
        "open": "[[open]]\npoints = [[0.0, 1.0], [0.0, 0.0]]\nlevel = 0.2\n"
        "[[open]]\npoints = [[3.0, 0.0], [3.0, 1.0]]\nlevel = 0.2\n",
    }
    dt_min, deepest = _smallest_step_and_deepest(tmp_path, body, ends, 0.3, 1500)
    assert dt_min["open"] >= 0.5 * dt_min["closed"], dt_min
    assert deepest["open"] <= 2.0 * deepest["closed"], deepest


# ---------------------------------------------------------------------------
# Scene format
# ---------------------------------------------------------------------------

TOML = """
[scene]
name = "channel"
dim = 1
t_end = 1.0

[terrain]
extent = [[0.0, 10.0]]
expr = "0.01*(10 - x)"

[water]
spacing = 0.1
regions = [{kind = "all", depth = 0.0}]

[[open]]
points = [[10.0]]
level = [[0.0, 0.1], [5.0, 0.2]]
treatment = "outflow"

[[inflow]]
points = [[0.0]]
discharge = 0.05
"""


def test_scene_open_and_inflow_round_trip():
    s = load_scene(TOML)
    level = ((0.0, 0.1), (5.0, 0.2))
    assert s.open == (OpenLine(points=((10.0,),), level=level, treatment="outflow"),)
    assert s.inflow == (Inflow(points=((0.0,),), discharge=0.05),)
    again = load_scene(scene_to_toml(s))
    assert again.open == s.open and again.inflow == s.inflow


def _err(d, field, words):
    with pytest.raises(SceneError) as exc:
        scene_from_dict(d)
    assert exc.value.field == field
    assert words in str(exc.value)


def test_buffer_lattice_beyond_open_lines_and_corner():
    """Buffer points: the seeding lattice continued beyond the lines, within the band,
    the exterior wedge of a corner where two open lines meet included, none past an
    end that meets no other open line; outside/inside as the fluid side says."""
    a = OpenLine(points=((0.0, 2.0), (0.0, 0.0)), level=0.5)  # x = 0, fluid x > 0
    b = OpenLine(points=((0.0, 0.0), (2.0, 0.0)), level=0.5)  # y = 0, fluid y > 0: corner
    ob = OpenBoundaries([a, b], [], 2, ((0.0, 2.0), (0.0, 2.0)), lambda p: 0 * p[:, 0], G, 0.1, 1.3)
    buf = ob.net.buffer(0.26)
    x = buf["x"]
    k = np.rint(x / 0.1 - 0.5)
    assert np.abs(x - (k + 0.5) * 0.1).max() < 1e-12  # on the lattice
    beyond_a = (x[:, 0] < 0) & (x[:, 1] > 0)
    beyond_b = (x[:, 1] < 0) & (x[:, 0] > 0)
    wedge = (x[:, 0] < 0) & (x[:, 1] < 0)
    assert beyond_a.sum() == beyond_b.sum() == 3 * 20  # three columns along 2 m
    c = np.array([0.05, 0.15, 0.25])
    assert wedge.sum() == (np.hypot(*np.meshgrid(c, c)) < 0.26).sum() == 6  # within 0.26 m of 0
    assert len(x) == beyond_a.sum() + beyond_b.sum() + wedge.sum()
    assert len(np.unique(buf["gid"])) == len(x)
    _, _, _, _, inward, out = ob.net.locate(np.array([[-0.05, 1.0], [0.05, 1.0], [-0.1, -0.1],
                                                      [0.1, 0.1], [-0.05, 2.5]]))  # fmt: skip
    assert out.tolist() == [True, False, True, False, False]  # past a's free end: not outside
    assert inward[2] == pytest.approx([math.sqrt(0.5), math.sqrt(0.5)])


def test_missing_kernel_keeps_still_water_still():
    """Particles next to the buffer carry the boundary state of their foot points; for
    still water at the line's level it is the level itself, so the gap terms vanish."""
    sim = Simulation(resolve("reflection-2d", {"params.case": "still"}).scene)
    sim.step()
    ob = sim.open["water"]
    act = ob.active[: sim.water.n]
    assert act.sum() > 0
    assert np.abs(ob.eta_b[: sim.water.n][act] - 0.5).max() <= 1e-13
    assert np.abs(sim.water.v).max() <= 1e-13


def _base():
    import tomllib

    return tomllib.loads(TOML)


@pytest.mark.parametrize(
    "key, value, field, words",
    [
        ("open", [{"points": [[10.0]]}], "open[0].level", "missing"),
        ("open", [{"points": [[12.0]], "level": 1.0}], "open[0].points[0]", "outside"),
        ("open", [{"points": [[1.0], [2.0]], "level": 1.0}], "open[0].points", "one point"),
        ("open", [{"points": [[1.0]], "level": 1.0, "kind": "x"}], "open[0].kind", "unknown"),
        ("open", [{"points": [[1.0]], "level": 1.0, "treatment": "x"}], "open[0].treatment",
         "unknown treatment"),
        ("open", [{"points": [[1.0]], "level": [[1.0, 1.0], [0.5, 1.0]]}], "open[0].level[1][0]",
         "increase"),
        ("inflow", [{"points": [[0.0]]}], "inflow[0]", "at least one"),
        ("inflow", [{"points": [[0.0]], "discharge": -1.0}], "inflow[0].discharge", ">= 0"),
        ("inflow", [{"points": [[0.0]], "depth": "a"}], "inflow[0].depth", "expected a number"),
    ],
)  # fmt: skip
def test_scene_open_errors(key, value, field, words):
    d = _base()
    d[key] = value
    _err(d, field, words)


# ---------------------------------------------------------------------------
# Runs
# ---------------------------------------------------------------------------

PULSE_COARSE = {"params.spacing": 0.1, "params.compare": False}


def test_pulse_budget_and_removal():
    """Particles leave through the open end; the volume budget closes to round-off."""
    sim, m, refs = simulate("reflection-1d", **PULSE_COARSE)
    assert m["volume_out"] > 0.2  # the pulse's excess volume (0.27 m^2) has left
    assert m["volume_budget_error_rel"] <= refs["volume_budget_error_rel"]["max"] == 1e-12


def test_open_run_independent_of_particle_order():
    sets = {"params.spacing": "0.1", "params.compare": "false", "scene.t_end": "11"}

    def final(perm):
        r = resolve("reflection-1d", sets)
        sim = Simulation(r.scene)
        if perm:
            sim.water.take(np.random.default_rng(3).permutation(sim.water.n))
        while sim.t < r.scene.t_end:
            sim.step(r.scene.t_end)
        return sim.water.sort_by_gid(), sim.open["water"].volume_out

    (a, va), (b, vb) = final(False), final(True)
    assert va == vb > 0
    for k in a:
        assert np.array_equal(a[k], b[k]), k


def test_inflow_ids_deterministic():
    sets = {"params.spacing": "0.05", "scene.t_end": "2", "params.length": "5", "params.gauge": "2"}
    r = resolve("inflow-channel", sets)
    sim = Simulation(r.scene)
    while sim.t < r.scene.t_end:
        sim.step(r.scene.t_end)
    gid = np.sort(sim.water.gid)
    assert sim.water.n > 20
    assert np.array_equal(gid, INFLOW_GID_BASE + np.arange(len(gid)))  # nothing left yet
    assert sim.open["water"].volume_in == pytest.approx(math.fsum(sim.water.V), rel=1e-15)


def test_inflow_into_a_closed_channel():
    """An inflow needs no open line: a sloping channel with a wall at its foot and an
    inflow at its head fills, and its volume is what came in."""
    scene = scene_from_dict(
        {
            "scene": {"name": "fill", "dim": 1, "t_end": 0.5},
            "terrain": {"extent": [[0.0, 10.0]], "expr": "0.05*x"},
            "water": {"spacing": 0.1, "regions": [{"kind": "all", "level": 0.3}]},
            "walls": [{"points": [[0.0]]}],
            "inflow": [{"points": [[10.0]], "discharge": 0.1}],
        }
    )
    sim = Simulation(scene)
    v0 = sim.volume("water")
    while sim.t < scene.t_end:
        sim.step(scene.t_end)
    v_out, v_in = sim.open_volumes("water")
    assert v_out == 0.0 and v_in > 0.0
    assert sim.volume("water") == pytest.approx(v0 + v_in, rel=1e-12)


def test_an_inflow_brings_in_its_hydrograph():
    """The rows of a discharge inflow into still water bring in what the hydrograph
    gives, to round-off: each row takes the volume its column let in since the last
    one (the first also the half row its buffer held at the start).  A row's volume
    was its column's depth when it crossed the line, which swings with the rows: 3.35
    against 3.50 m^2 in 20 s (-4.4 %), and the depth at the line fell below the still
    level (0.87 to 0.96 m), where the discharge raises it."""
    scene = scene_from_dict(
        {
            "scene": {"name": "hydrograph", "dim": 1, "t_end": 12.0},
            "terrain": {"extent": [[0.0, 20.0]], "expr": "0"},
            "water": {"spacing": 0.1, "regions": [{"kind": "all", "level": 1.0}]},
            "inflow": [{"points": [[0.0]], "discharge": [[0.0, 0.0], [5.0, 0.2]]}],
            "open": [{"points": [[20.0]], "level": 1.0}],
        }
    )
    sim = Simulation(scene)
    inf = sim.open["water"].inflows[0]
    let_in, half_row, depths = 0.0, None, []
    while sim.t < scene.t_end:
        t = sim.t
        dt = sim.step(scene.t_end)
        let_in += inf.h_in * inf.u_in * dt
        assert inf.h_in * inf.u_in == pytest.approx(min(0.2 * t / 5.0, 0.2), rel=1e-12)
        if half_row is None and inf.rows_made:
            half_row = 0.5 * inf.h_col[0] * inf.dx
        if sim.t > 8.0:
            depths.append(inf.h_in)
    created = sum(sim.open["water"].created()) + float(inf.due.sum())
    assert created == pytest.approx(let_in + half_row, rel=1e-12)
    assert min(depths) > 1.0  # the discharge stands above the still level


def test_an_inflow_hydrograph_from_zero_discharge():
    """A discharge ramp from 0 (no flow, then 0.1 m^2/s after 1 s): nothing comes in
    while the discharge is 0, then the inflow feeds the channel (before: a division
    by the zero depth at the first step)."""
    scene = scene_from_dict(
        {
            "scene": {"name": "ramp", "dim": 1, "t_end": 2.0},
            "terrain": {"extent": [[0.0, 10.0]], "expr": "0.05*x"},
            "water": {"spacing": 0.1, "regions": [{"kind": "all", "level": 0.3}]},
            "walls": [{"points": [[0.0]]}],
            "inflow": [{"points": [[10.0]], "discharge": [[0.0, 0.0], [1.0, 0.0], [1.5, 0.1]]}],
        }
    )
    sim = Simulation(scene)
    v0 = sim.volume("water")
    while sim.t < 1.0:
        sim.step(1.0)
    assert sim.open_volumes("water")[1] == 0.0
    while sim.t < scene.t_end:
        sim.step(scene.t_end)
    v_in = sim.open_volumes("water")[1]
    assert v_in > 0.0
    assert sim.volume("water") == pytest.approx(v0 + v_in, rel=1e-12)


@pytest.mark.slow
def test_reflection_1d_pulse():
    _, m, _ = simulate("reflection-1d")
    assert m["reflection_coefficient"] <= 0.03
    assert m["reflection_coefficient"] <= 0.01  # what it reaches: measured 0.0038
    assert m["wall_reflection_coefficient"] >= 0.9
    assert m["volume_budget_error_rel"] <= 1e-12


@pytest.mark.slow
def test_a_trough_leaves_through_an_open_line():
    """The pulse's trough (amplitude -5 % of the depth, u = 2 (c - c0) < 0): the water
    runs away from the line while it leaves, so water comes in through the line.
    Before, no particle was made there and the line reflected the trough as a wall
    does: 0.958 (the wall 0.944).  Measured 2026-12-24: 0.0595 / 0.0331 / 0.0244 at
    spacings 0.1 / 0.05 / 0.025 m (the crest 0.0038 at 0.05 m); the pulse's 0.03 is
    asserted at 0.025 m (CHANGELOG: what is left at the scene's 0.05 m)."""
    sets = {"params.amplitude": -0.05, "params.spacing": 0.025, "params.compare": False}
    _, m, _ = simulate("reflection-1d", **sets)
    assert m["incident_amplitude"] > 0.045
    assert m["reflection_coefficient"] <= 0.03
    assert m["volume_in"] > 0.2  # the trough's deficit, 0.27 m^2, came in through the line
    assert m["volume_budget_error_rel"] <= 1e-12


def test_an_open_line_above_the_water_fills_the_channel_to_its_level(tmp_path):
    """Still water 1 m deep between two open lines whose still level is 1.05 m: a wave
    comes in from each end, they cross, leave, and the channel stands at rest at the
    lines' level, within one particle's volume per line (2 h dx / L = 5.3 mm).  Before,
    an absorbing line made no particles and the level stayed at 1 m."""
    L, dx, level = 20.0, 0.05, 1.05
    body = (
        f'[scene]\nname = "fill"\ndim = 1\nt_end = 15.0\n[terrain]\nextent = [[0.0, {L}]]\n'
        f'expr = "0"\n[water]\nspacing = {dx}\n[[water.regions]]\nkind = "all"\nlevel = 1.0\n'
        f"[[open]]\npoints = [[0.0]]\nlevel = {level}\n"
        f"[[open]]\npoints = [[{L}]]\nlevel = {level}\n"
    )
    (tmp_path / "fill.toml").write_text(body)
    sim = Simulation(resolve(str(tmp_path / "fill.toml")).scene)
    while sim.t < 15.0:
        sim.step(15.0)
    lay = sim.layers["water"]
    v_out, v_in = sim.open_volumes("water")
    assert v_in > 0.9 * (level - 1.0) * L  # the 1 m^2 that had to come in
    assert sim.volume("water") == pytest.approx(L + v_in - v_out, rel=1e-12)
    assert abs(sim.volume("water") / L - level) <= 2 * level * dx / L
    assert float(np.abs(lay.h - level).max()) <= 2 * level * dx / L
    assert float(np.abs(lay.v).max()) <= 1e-3
    made = lay.gid[lay.gid >= ABSORB_GID_BASE]
    assert len(made) > 0 and len(np.unique(made)) == len(made)
    assert set((made - ABSORB_GID_BASE) // ABSORB_GID_SPAN) == {0, 1}  # one point per line


@pytest.mark.parametrize(
    "points",
    [
        [[16.0, 4.0], [4.0, 16.0]],  # 45 deg to the lattice
        [[10.0, 0.0], [10.0, 10.0]],  # along it
        [[16.0, 3.0], [10.0, 10.0], [4.0, 16.0]],  # a corner
    ],
)
def test_emitters_share_out_the_line(points):
    """The first buffer row beyond an absorbing line, where inflow enters: each point
    within one spacing of the line, its foot on it, and the lengths of line they stand
    for add up to the line's, so that the discharge per unit width is h_b u_b whatever
    the line's angle to the lattice (at 45 deg the row holds 0.71 points per spacing
    of line, along the lattice one)."""
    dx = 0.2
    length = float(np.linalg.norm(np.diff(np.array(points), axis=0), axis=1).sum())
    spec = OpenLine(points=tuple(map(tuple, points)), level=1.0)
    ob = OpenBoundaries([spec], [], 2, ((0.0, 20.0), (0.0, 20.0)), lambda x: np.zeros(len(x)),
                        G, dx, 1.3)  # fmt: skip
    em = ob.emit
    assert np.all((em.d > 0.0) & (em.d < dx))
    assert np.allclose(em.x + em.d[:, None] * em.inward, em.foot, atol=1e-12)
    assert em.share.sum() == pytest.approx(length, rel=1e-12)
    assert np.allclose(em.spacing * em.share, dx * dx, rtol=1e-14)
    if points[0][0] == points[1][0]:  # along the lattice: one point per spacing
        assert len(em) == round(length / dx) and np.allclose(em.share, dx)
    assert len(np.unique(em.gid0)) == len(em)


@pytest.mark.slow
def test_reflection_1d_wall_case():
    _, m, _ = simulate("reflection-1d", **{"params.end": "wall", "params.compare": False})
    assert m["reflection_coefficient"] >= 0.9


@pytest.mark.slow
def test_supercritical_bore_leaves():
    """Measured: 0.0031 (2026-12-24; 0.024 when this test was written)."""
    _, m, _ = simulate("reflection-1d", **{"params.case": "bore"})
    assert m["reflection_coefficient"] <= 0.03
    assert m["reflection_coefficient"] <= 0.01  # what it reaches: measured 0.0031
    assert m["volume_budget_error_rel"] <= 1e-12


def test_a_bore_run_shortened_before_the_front_arrives_reports_nan():
    """The metrics of a run that ends before the bore reaches the gauges are NaN
    (they raised on an empty array after the whole run, and no summary was written)."""
    for t_end in (0.2, 1.0):  # at 1 s a round-off rise (1e-15 m) passed for the front
        _, m, _ = simulate("reflection-1d", **{"params.case": "bore", "scene.t_end": str(t_end)})
        assert math.isnan(m["reflection_coefficient"])
        assert math.isnan(m["deviation_G1"]) and math.isnan(m["deviation_G2"])


def test_inflow_channel_averages_over_the_end_it_ran_to():
    """The gauge's mean is over the last fifth of the run as it ran: with --set
    scene.t_end it was over a fifth of params.t_end (30 s), 6 s of a 15 s run, before
    the flow was steady (discharge 6.1 % off against 1.5 % with params.t_end = 15)."""
    coarse = {"params.spacing": 0.08}
    _, a, _ = simulate("inflow-channel", **coarse, **{"scene.t_end": 10})
    _, b, _ = simulate("inflow-channel", **coarse, **{"params.t_end": 10})
    assert a == b
    _, c, _ = simulate("inflow-channel", **coarse, **{"scene.t_end": 0.5})  # not there yet
    assert math.isnan(c["depth_gauge"]) and math.isnan(c["discharge_gauge"])


@pytest.mark.parametrize("scene", ["reflection-1d", "reflection-2d"])
def test_a_reflection_run_longer_than_its_comparison_allows_is_refused(scene):
    """Their end times are chosen so that nothing from the comparison run's own ends
    reaches the gauge: a later scene.t_end compared an echo, silently."""
    own = resolve(scene).scene.t_end
    with pytest.raises(SceneError, match="echo of its comparison run"):
        resolve(scene, {"scene.t_end": str(1.5 * own)})
    assert resolve(scene, {"scene.t_end": str(0.5 * own)}).scene.t_end == 0.5 * own
    alone = "params.compare" if scene == "reflection-1d" else "params.end"
    value = "false" if scene == "reflection-1d" else "reference"
    assert resolve(scene, {"scene.t_end": str(1.5 * own), alone: value})


@pytest.mark.slow
def test_still_water_1d_open_ends():
    _, m, _ = simulate("reflection-1d", **{"params.case": "still"})
    assert m["level_change_max"] <= 1e-3
    assert m["volume_change_rel"] <= 1e-4
    # the exact solution is rest: still to round-off (measured 3.5e-11 m in 1D, 2.2e-16 m
    # in 2D, no volume change), where every open level raised 3e-5 m passed the bounds above
    assert m["level_change_max"] <= 1e-9 and m["volume_change_rel"] <= 1e-12
    assert m["volume_budget_error_rel"] <= 1e-12


@pytest.mark.slow
@pytest.mark.parametrize("case", ["line45", "curved"])
def test_reflection_2d(case):
    """At the scene's spacing 0.1 m (measured 2026-12-24: 0.029 line45, 0.046 curved).
    The reflected signal is this run minus a reference run whose walls are too far to be
    felt."""
    _, m, _ = simulate("reflection-2d", **{"params.case": case, "params.wall_case": False})
    assert m["incident_amplitude"] > 0.005
    assert m["reflection_coefficient"] <= 0.05
    assert m["volume_budget_error_rel"] <= 1e-12


@pytest.mark.slow
def test_reflection_2d_wall_case():
    """The 45 deg line as a wall (the other sides too: their echoes come after the end),
    stepped beside the open run at dx = 0.2 m: stable, and it sends back a wave of the size
    the method of images predicts from the reference (the reference at the gauge's mirror
    image), where the open line sends back less than 5 % (measured: wall 0.66, images
    0.55, open line 0.023; the wall run also carries the start-up waves of its oblique
    wall and 135 deg corners, 1.2 mm of a 7 mm crest at the gauge)."""
    _, m, _ = simulate("reflection-2d", **{"params.case": "line45", "params.spacing": 0.2})
    wall, images = m["wall_reflection_coefficient"], m["wall_reflection_images"]  # NaN fails
    assert images >= 0.5
    assert 0.8 * images <= wall <= 1.25 * images
    assert m["reflection_coefficient"] <= 0.1 * wall


def _banked_channel(t_end: float = 20.0) -> dict:
    """A 200 m channel with banks rising at 0.4 from |y| = 10 m, still water to 4 m
    (20 m wide at the surface), open lines across it at both ends, over the banks."""
    return {
        "scene": {"name": "banks", "dim": 2, "t_end": t_end},
        "terrain": {"extent": [[0.0, 200.0], [-40.0, 40.0]], "expr": "0.4*max(abs(y) - 10, 0)"},
        "water": {"spacing": 2.0, "regions": [{"kind": "all", "level": 4.0}]},
        "open": [
            {"points": [[0.0, 40.0], [0.0, -40.0]], "level": 4.0},
            {"points": [[200.0, -40.0], [200.0, 40.0]], "level": 4.0},
        ],
    }


def test_still_water_stays_still_where_open_lines_cross_its_banks():
    """Open lines drawn across a river and its banks (as across a valley): the water
    stays at rest.  Buffer points beyond the lines on the banks above the water carried
    the boundary state's surface below their ground, a phantom slope: the level moved
    1.14 m in 20 s (speeds up to 2.7 m/s); now 1.3e-15 m."""
    sim = Simulation(scene_from_dict(_banked_channel()))
    dev = 0.0
    while sim.t < 20.0:
        sim.step(20.0)
        w = sim.water
        dev = max(dev, float(np.abs(w.h + sim.elevation(w.x) - 4.0).max()))
    assert dev <= 1e-9
    assert np.abs(sim.water.v).max() <= 1e-9


def test_still_water_over_soil_stays_still_at_an_open_line():
    """Still water 2 m deep over 2 m of soil at rest, closed by walls and one open line:
    both stay at rest, and the surface the outputs report is the model's.  The water
    was seeded, and its surface reported, on the soil without the soil's buffer across
    the line (2.25 m deep next to it, over 1.75 m of soil, where the rates see 2 m):
    still water moved at up to 0.076 m/s in 5 s and its surface was 0.07 m off (20 m x 8 m)."""
    d = {
        "scene": {"name": "soil-open", "dim": 2, "t_end": 1.0},
        "terrain": {"extent": [[0.0, 8.0], [0.0, 4.0]], "expr": "0*x"},
        "soil": {
            "spacing": 0.25,
            "rheology": {"law": "coulomb", "delta": 30.0},
            "regions": [{"kind": "all", "depth": 2.0}],
        },
        "water": {"spacing": 0.4, "regions": [{"kind": "all", "level": 4.0}]},
        "walls": [
            {"points": [[0.0, 0.0], [8.0, 0.0]]},
            {"points": [[8.0, 4.0], [0.0, 4.0], [0.0, 0.0]]},
        ],
        "open": [{"points": [[8.0, 0.0], [8.0, 4.0]], "level": 4.0}],
    }
    sim = Simulation(scene_from_dict(d))
    assert np.abs(sim.surface("water") - 4.0).max() <= 1e-9
    while sim.t < 1.0:
        sim.step(1.0)
    assert np.abs(sim.water.v).max() <= 1e-9 and np.abs(sim.soil.v).max() <= 1e-9
    assert np.abs(sim.surface("water") - 4.0).max() <= 1e-9
    gauges = sim.sample(np.array([[7.8, 2.2], [4.2, 2.2]]), "water")[:, 0]
    assert np.abs(gauges - 4.0).max() <= 1e-9


def test_an_inflow_across_banks_keeps_one_level_along_its_line():
    """An inflow line across the banked channel, its depth the still water's at the
    middle (4 m) and no discharge forced: the water stays at rest.  One depth all along
    the line stood the buffer's surface up to 3.6 m above the banks: the level moved
    1.8 m in 10 s at up to 2 m/s.  Each column's depth is now the line's level less its
    bed (0 on a bank above it)."""
    d = _banked_channel(10.0)
    d["inflow"] = [{"points": d["open"][0]["points"], "depth": 4.0}]
    del d["open"][0]
    sim = Simulation(scene_from_dict(d))
    (inf,) = sim.open["water"].inflows
    dev = 0.0
    while sim.t < 10.0:
        sim.step(10.0)
        w = sim.water
        dev = max(dev, float(np.abs(w.h + sim.elevation(w.x) - 4.0).max()))
    assert dev <= 1e-9 and np.abs(sim.water.v).max() <= 1e-9
    level = sim.elevation(inf.col_foot) + inf.h_col
    wet = inf.h_col > 0.0
    assert np.allclose(level[wet], 4.0, rtol=0, atol=1e-12) and np.any(~wet)


def test_an_inflow_into_still_water_between_walls_sends_the_long_wave_of_its_discharge():
    """0.4 m^2/s into a 40 m wide channel of still water 4 m deep, side walls ending on
    the inflow line: the wave it sends has the linear long-wave height q / sqrt(g h) =
    0.0639 m (measured 0.0645 m).  With the walls' ends taken for free ends (no images
    beyond them into the inflow's buffer) the corners grew 1.9 m disturbances in 10 s."""
    d = {
        "scene": {"name": "flat", "dim": 2, "t_end": 10.0},
        "terrain": {"extent": [[0.0, 200.0], [-20.0, 20.0]], "expr": "0"},
        "water": {"spacing": 2.0, "regions": [{"kind": "all", "level": 4.0}]},
        "walls": [
            {"points": [[0.0, -20.0], [200.0, -20.0]]},
            {"points": [[200.0, 20.0], [0.0, 20.0]]},
        ],
        "inflow": [{"points": [[0.0, 20.0], [0.0, -20.0]], "discharge": 0.4}],
        "open": [{"points": [[200.0, -20.0], [200.0, 20.0]], "level": 4.0}],
    }
    sim = Simulation(scene_from_dict(d))
    assert all(seg.joint0 and seg.joint1 for seg in sim.walls.segments)  # on the lines
    rise = 0.0
    while sim.t < 10.0:
        sim.step(10.0)
        w = sim.water
        rise = max(rise, float(np.abs(w.h + sim.elevation(w.x) - 4.0).max()))
    assert rise == pytest.approx(0.4 / math.sqrt(9.81 * 4.0), rel=0.05)


def test_an_open_line_drawn_the_wrong_way_round_is_refused():
    """An open line has the fluid on its left, as a wall: drawn the other way round it
    drained a reservoir (2000 particles to 972 in 5 s) with a volume budget that still
    closed; refused like a reversed wall, naming it."""
    d = _banked_channel(1.0)
    d["open"][0]["points"] = d["open"][0]["points"][::-1]
    with pytest.raises(SceneError, match=r"open line are all on its right") as err:
        Simulation(scene_from_dict(d))
    assert err.value.field == "open[0].points"


@pytest.mark.slow
def test_still_basin_two_open_lines():
    """At the scene's spacing 0.2 m, 100 s (measured: 2.2e-16 m, volume change 0)."""
    _, m, _ = simulate("reflection-2d", **{"params.case": "still"})
    assert m["level_change_max"] <= 1e-3
    assert m["volume_change_rel"] <= 1e-4
    # the exact solution is rest: still to round-off (measured 3.5e-11 m in 1D, 2.2e-16 m
    # in 2D, no volume change), where every open level raised 3e-5 m passed the bounds above
    assert m["level_change_max"] <= 1e-9 and m["volume_change_rel"] <= 1e-12
    assert m["volume_budget_error_rel"] <= 1e-12


@pytest.mark.slow
def test_still_basin_open_lines_damp_a_perturbation():
    """The same basin with random velocities of 1 mm/s at t = 0: the open lines neither
    drain nor fill it and the disturbance dies out (measured with the 2D default
    numerics.edge_noise = 0.001: level within 0.36 mm, largest speed 3.3e-3 -> 2.3e-6 m/s
    over 100 s, volume change 0; with edge_noise = 0 the basin blows up after 80 s)."""
    sim = Simulation(resolve("reflection-2d", {"params.case": "still"}).scene)
    w = sim.water
    w.v += 1e-3 * np.random.default_rng(1).standard_normal(w.v.shape)
    v_start = np.abs(w.v).max()
    dev = 0.0
    while sim.t < 100.0:
        sim.step(100.0)
        dev = max(dev, float(np.abs(sim.water.h + sim.elevation(sim.water.x) - 0.5).max()))
    assert dev <= 1e-3
    assert np.abs(sim.water.v).max() <= 1e-2 * v_start
    v0 = sim.volume0["water"]
    assert abs(sim.volume() + sim.open["water"].volume_out - v0) <= 1e-12 * v0
    assert abs(sim.volume() - v0) <= 1e-4 * v0


@pytest.mark.slow
def test_a_hydrograph_rising_from_zero_fills_an_empty_channel_with_its_volume():
    """Nothing in the channel and nothing flowing at t = 0 (the discharge ramps from 0
    to 0.2 m^2/s in 1 s, then down to 0.05): the run completes and what came in is the
    hydrograph's volume, 0.275 m^2 by t = 3 s.  Before, the first step was dt_max = 1 s
    long (no particle, no flow at its start): none of the rise came in (0.174 m^2), and
    the next step, against the first's infinite CFL step, failed as a collapse."""
    scene = scene_from_dict(
        {
            "scene": {"name": "empty", "dim": 1, "t_end": 3.0},
            "terrain": {"extent": [[0.0, 20.0]], "expr": "-0.05*x"},
            "water": {"spacing": 0.1, "regions": [{"kind": "all", "depth": 0.0}]},
            "inflow": [{"points": [[0.0]], "discharge": [[0.0, 0.0], [1.0, 0.2], [2.0, 0.05]]}],
            "open": [{"points": [[20.0]], "level": -2.0, "treatment": "outflow"}],
        }
    )
    sim = Simulation(scene)
    assert sim.water.n == 0
    while sim.t < scene.t_end:
        sim.step(scene.t_end)
    v_out, v_in = sim.open_volumes("water")
    assert v_out == 0.0
    assert sim.volume("water") == pytest.approx(v_in, rel=1e-12)
    assert v_in == pytest.approx(0.275, rel=0.02)  # measured: 0.2771 (+0.75 %)


def test_inflow_normal_flow():
    _, m, _ = simulate("inflow-channel")
    assert m["depth_error_rel"] <= 0.02
    assert m["discharge_error_rel"] <= 0.02
    assert m["volume_budget_error_rel"] <= 1e-12


def test_soil_leaves_through_an_open_line():
    """A Coulomb layer sliding down a 30 deg slope (sliding-layer) past an open line at
    x = 24 m: the soil front leaves (removed as it crosses, its outflow buffers beyond
    the line), nothing is left beyond the line and the soil volume budget is exact."""
    from parsph.scene_io import scene_from_dict
    from parsph.scenes import registry

    b = registry()["sliding-layer"]
    d = b.scene_dict(b.params({"t_end": 3.0, "spacing": 0.05}))
    d["open"] = [{"points": [[24.0]], "level": -100.0}]  # far below: no water, soil only
    sim = Simulation(scene_from_dict(d))
    v0 = sim.volume0["soil"]
    while sim.t < 3.0:
        sim.step(3.0)
    out, inn = sim.open_volumes("soil")
    assert inn == 0.0 and out > 0.05 * v0
    assert np.all(sim.soil.x[:, 0] <= 24.0) and np.all(np.isfinite(sim.soil.v))
    assert abs(sim.volume("soil") + out - v0) <= 1e-12 * v0


def _sliding_layer_cut_by_an_open_line() -> Simulation:
    """sliding-layer (30 deg, Coulomb 28 deg: 0.38 m/s^2, subcritical for 2.6 s) with
    its terrain and layer cut at x = 15 m by an open line: a layer that goes on."""
    from parsph.scene_io import scene_from_dict
    from parsph.scenes import registry

    b = registry()["sliding-layer"]
    d = b.scene_dict(b.params({"t_end": 2.0, "spacing": 0.05, "delta": 28.0}))
    d["terrain"]["extent"] = [[0.0, 15.0]]
    d["soil"]["regions"][0]["hi"] = [15.0]
    d["open"] = [{"points": [[15.0]], "level": -100.0}]  # far below: no water, soil only
    return Simulation(scene_from_dict(d))


def test_a_soil_layer_flows_on_across_an_open_line():
    """A uniform Coulomb layer accelerating down a slope (exact: uniform depth, speed
    a t along the slope) cut by an open line keeps close to the exact solution up to
    the line: the soil's outflow buffers keep its star state.  Measured over the last
    eight particles (0.4 m) at 0.5 / 1 / 1.5 / 2 s: depth within 2.5 / 1.5 / 3.8 /
    6.4 % of the layer's, speed within 12 / 5 / 6 / 7 % of the exact.  With removal
    alone (before) the edge at the line was a free front: depth off by 45-57 %,
    speed by 72-386 %."""
    sim = _sliding_layer_cut_by_an_open_line()
    assert "soil.open.ghosts" in sim.operators
    h0 = float(np.median(sim.soil.h))
    th, de = math.radians(30.0), math.radians(28.0)
    a = 9.81 * (math.sin(th) - math.cos(th) * math.tan(de))
    v0 = sim.volume0["soil"]
    worst_h = worst_v = 0.0
    for t in (0.5, 1.0, 1.5, 2.0):
        while sim.t < t:
            sim.step(t)
        x, h, u = sim.soil.x[:, 0], sim.soil.h, sim.soil.v[:, 0] / math.cos(th)
        near = x > 14.6
        assert near.sum() >= 6
        worst_h = max(worst_h, float(np.abs(h[near] / h0 - 1.0).max()))
        worst_v = max(worst_v, float(np.abs(u[near] / (a * t) - 1.0).max()))
    assert worst_h <= 0.08
    assert worst_v <= 0.15
    out, _ = sim.open_volumes("soil")
    assert out > 0.0
    assert abs(sim.volume("soil") + out - v0) <= 1e-12 * v0


def test_reflection_run_ended_before_the_reflected_window_reports_nan():
    """A run shorter than the incident window has nothing reflected to measure: it
    completes and its window coefficient is NaN (it raised a ValueError before)."""
    sets = {"params.case": "line45", "params.wall_case": False, "scene.t_end": 0.2}
    _, m, _ = simulate("reflection-2d", **sets)
    assert math.isnan(m["window_coefficient"])


def _basin(*open_points):
    """A 4 m x 2 m basin, wall along y = 0, with open lines through ``open_points``."""
    return {
        "scene": {"name": "b2", "dim": 2, "t_end": 0.05},
        "terrain": {"extent": [[0.0, 4.0], [0.0, 2.0]], "expr": "0"},
        "water": {"spacing": 0.1, "regions": [{"kind": "all", "depth": 0.2}]},
        "walls": [{"points": [[0.0, 0.0], [4.0, 0.0]]}],
        "open": [{"points": p, "level": 0.2} for p in open_points],
    }


@pytest.mark.parametrize(
    ("lines", "field", "match"),
    [
        ([[[4, 0], [4, 2], [4, 1]]], "open[0].points", "the line turns back on itself"),
        ([[[1, 0.5], [3, 1.5], [3, 0.5], [1, 1.5]]], "open[0].points", "the line crosses itself"),
        ([[[3, 0], [3, 1], [4, 1]]], "open[0].points[1]", "turns right by 90 deg at (3, 1)"),
        (  # a closed loop with the fluid outside: reflex corners only
            [[[1, 0.5], [1, 1.5], [3, 1.5], [3, 0.5], [1, 0.5]]],
            "open[0].points[1]",
            "a closed loop run clockwise",
        ),
        ([[[4, 0], [4, 2], [3.5, 0.5]]], "open[0].points[1]", "at most 90 deg"),
        (  # a convex line joined to another at a reflex corner
            [[[3.5, 0], [3.5, 1]], [[3.5, 1], [3.6, 2]]],
            "open[1].points[0]",
            "reflex corner",
        ),
        (  # left turns of 90 deg, winding round past its start (a spiral)
            [[[1, 0.2], [3, 0.2], [3, 1.8], [1, 1.8], [1, 0.5], [2.5, 0.5], [2.5, 1.5]]],
            "open[0].points[0]",
            "winds round past itself",
        ),
        ([[[4, 2], [4, 0.5]], [[4, 2], [0, 2]]], "open[1].points", "both start at (4, 2)"),
        ([[[2, 0.5], [2, 1.5]], [[1, 1], [3, 1]]], "open[1].points", "crosses or touches"),
    ],
)
def test_open_polylines_the_network_does_not_handle_are_refused(lines, field, match):
    """OpenNetwork handles convex corners turning left by at most 90 deg (see
    test_open_network_corner_rule); every other shape ran without a word."""
    with pytest.raises(SceneError) as info:
        scene_from_dict(_basin(*lines))
    assert info.value.field == field and match in str(info.value), str(info.value)


@pytest.mark.parametrize(
    "lines",
    [
        [[[4, 0], [4, 1], [4, 2]]],  # straight on
        [[[4, 0], [4, 2]], [[4, 2], [0, 2]]],  # two lines, a 90 deg left corner
        [[[4, 0], [4, 2], [0, 2]]],  # the same corner in one line
        [[[1, 0.5], [3, 0.5], [3, 1.5], [1, 1.5], [1, 0.5]]],  # a convex closed loop
        [[[4, 0], [4, 2]], [[0, 2], [0, 0]]],  # two lines that do not meet
    ],
)
def test_convex_open_polylines_are_kept(lines):
    assert len(scene_from_dict(_basin(*lines)).open) == len(lines)


def test_open_network_corner_rule():
    """Why corners must turn left by at most 90 deg: on a grid round the corner of a
    two-segment line, OpenNetwork.locate takes every point on the right side for
    turns of 30-90 deg; beyond 90 deg it takes some exterior points for fluid, and at
    any right turn it gives fluid points nearest the corner an outward normal."""
    from types import SimpleNamespace

    from parsph.open_boundaries import OpenLine as Line
    from parsph.open_boundaries import OpenNetwork

    ext = ((-5.0, 5.0), (-5.0, 5.0))
    g = np.linspace(-1.0, 1.0, 101)
    x = np.column_stack([a.ravel() for a in np.meshgrid(g, g)])

    def errors(turn):
        a = math.radians(turn)
        pts = [[-2.0, 0.0], [0.0, 0.0], [2.0 * math.cos(a), 2.0 * math.sin(a)]]
        net = OpenNetwork([Line(SimpleNamespace(points=pts, level=0.0), 2, ext, 0)], 2, ext, 0.1)
        _, _, dist, foot, inward, out = net.locate(x)
        d_a, d_b = x[:, 1], x @ np.array([-math.sin(a), math.cos(a)])
        fluid = (d_a > 0) & (d_b > 0) if turn > 0 else (d_a > 0) | (d_b > 0)
        clear = (np.abs(d_a) > 1e-6) & (np.abs(d_b) > 1e-6)
        wrong_side = int(((out == fluid) & clear).sum())
        outward = int((fluid & (dist > 1e-9) & (np.sum(inward * (x - foot), axis=1) < -1e-9)).sum())
        return wrong_side, outward

    for turn in (30.0, 60.0, 90.0):
        assert errors(turn) == (0, 0)
    assert errors(120.0)[0] > 0
    assert errors(-10.0)[1] > 0 and errors(-90.0)[1] > 0


# ---------------------------------------------------------------------------
# Open lines on the edge of a DEM
# ---------------------------------------------------------------------------

EDGE_SCENE = """
[scene]
name = "open-dem-edge"
dim = 2
t_end = 0.5
[terrain]
dem = "channel.asc"
[water]
spacing = 0.05
[[water.regions]]
kind = "all"
level = 0.2
velocity = [0.5, 0.0]
[[walls]]
points = [[3.05, 1.05], [0.05, 1.05]]
[[walls]]
points = [[0.05, 0.05], [3.05, 0.05]]
[[open]]
points = [[0.05, 1.05], [0.05, 0.05]]
level = 0.2
[[open]]
points = [[3.05, 0.05], [3.05, 1.05]]
level = 0.2
"""


def _edge_scene(folder):
    """A flat 3 m x 1 m DEM channel, walls along its sides and open lines on its two
    ends, which are the grid's own edges: water flows out at 0.5 m/s."""
    from parsph.terrain import write_esri_ascii

    write_esri_ascii(folder / "channel.asc", 0.05, 0.05, 0.1, np.zeros((11, 31)))
    (folder / "edge.toml").write_text(EDGE_SCENE)
    return folder / "edge.toml"


def _final_state(out):
    import h5py

    with h5py.File(out / "snapshots" / "snap_00000.h5", "r") as f:
        return {f"{n}/{k}": f[n][k][()] for n in f for k in f[n]}, float(f.attrs["t"])


def test_water_leaves_through_an_open_line_on_the_edge_of_a_dem(tmp_path):
    """The particles crossing an open line that lies on the DEM's edge are past the grid
    in the middle of the step that removes them: they see the edge's elevation and
    leave.  Before, the first one to cross ended the run (a particle left the terrain).
    Water comes in through the upstream line, also on the grid's edge."""
    from parsph.run import run

    s = run(resolve(str(_edge_scene(tmp_path))), tmp_path / "run", progress=False)
    assert s["status"] == "completed", s["message"]
    state, t = _final_state(tmp_path / "run")
    gid = state["water/gid"]
    assert t == 0.5 and s["particles"]["water"] == len(gid)
    assert (gid < ABSORB_GID_BASE).sum() < 1200  # seeded particles left downstream
    assert (gid >= ABSORB_GID_BASE).sum() > 0  # and water came in upstream
    assert s["metrics"]["mass_rel_change"]["water"] == 0.0  # the volume that left counted


def test_a_move_through_the_corner_of_an_open_line_and_a_wall_leaves():
    """A particle that crosses an open line on the line but ends the step past the line's
    end, where a wall meets it, is beyond both: the line's nearest-point test takes it
    for fluid (past an end no other open line shares) and the wall's reflection does
    not see it (it crossed the wall's line beyond the wall's end).  It leaves through the
    line: before, it stayed, and on the edge of a DEM ended the run (a particle left
    the terrain: at (3.05238, 0.0485888), t = 0.596 s, in a diagonal outflow)."""
    from parsph.boundaries import Walls
    from parsph.scene import Wall

    ext = ((0.05, 3.05), (0.05, 1.05))
    line = OpenLine(points=((3.05, 0.05), (3.05, 1.05)), level=0.2)  # fluid x < 3.05
    ob = OpenBoundaries([line], [], 2, ext, lambda p: 0 * p[:, 0], G, 0.05, 1.3)
    walls = Walls([Wall(points=((0.05, 0.05), (3.05, 0.05)))], 2, ext)  # fluid y > 0.05
    x_old = np.array([[3.045, 0.06], [3.045, 0.052], [3.0, 0.5], [3.045, 0.5], [3.0, 1.04]])
    x_new = np.array([[3.0524, 0.0486], [3.0524, 0.0486], [3.01, 0.5], [3.06, 0.5], [3.01, 1.06]])
    x = x_new.copy()
    v = np.zeros_like(x)
    walls.reflect(x_old, x, v)
    # 0: crossed the line at y = 0.0523, the wall's line at x = 3.0515: neither sees it
    # 1: crossed the wall's line at x = 3.0494 first: reflected to y = 0.0514, then
    #    outside the line; 2: inside; 3: through the line; 4: past the line's free end,
    #    never across it (no wall there: this test's top is open ground)
    assert x[0].tolist() == x_new[0].tolist() and x[1, 1] == pytest.approx(0.0514)
    assert ob.leaving(x).tolist() == [False, True, False, True, False]
    assert ob.leaving(x, x_old).tolist() == [True, True, False, True, False]


def test_crossed_out_is_the_wall_crossing_test_over_every_segment():
    """``crossed_out`` skips the pairs that fail the crossing test's own first check
    before calling it (a 2D disc of 96 segments spent 70 % of its step there): the same
    answer as calling :func:`parsph.boundaries.crossing_depth` on every pair, for moves
    across, along, onto, from and beside a curved line, and through its vertices."""
    from parsph.boundaries import crossing_depth
    from parsph.open_boundaries import Polyline, crossed_out

    a = np.linspace(0.0, 1.5 * np.pi, 25)
    geom = Polyline.from_points(np.column_stack([np.cos(a), np.sin(a)]), 2, ((-2, 2), (-2, 2)))
    rng = np.random.default_rng(3)
    start = rng.uniform(-1.3, 1.3, (4000, 2))
    end = start + rng.normal(0.0, 0.2, (4000, 2))
    vertices = np.column_stack([np.cos(a), np.sin(a)])
    start[:300] = vertices[rng.integers(0, 25, 300)]  # from a vertex, on the line
    end[300:600] = vertices[rng.integers(0, 25, 300)]  # onto one
    end[600:700] = start[600:700]  # no move
    k = rng.integers(0, 24, 300)  # through a vertex, from either side
    end[700:1000] = 2 * vertices[k] - start[700:1000]
    brute = [
        any(
            crossing_depth(s, e, geom.p0[k], geom.n[k], geom.t[k], geom.length[k]) > 0.0
            for k in range(len(geom.p0))
        )
        for s, e in zip(start, end)
    ]
    got = crossed_out(start, end, geom.p0, geom.t, geom.n, geom.length)
    assert 300 < sum(brute) < 3700  # both answers well represented
    assert got.tolist() == brute


@pytest.mark.mpi(min_size=2)
def test_mpi_open_line_on_the_edge_of_a_dem_gives_the_serial_run(tmp_path):
    """The same channel under ``mpiexec -n 2``: the serial end state bit for bit."""
    from mpi4py import MPI

    from parsph.cli import main
    from parsph.parallel import SerialSeam
    from parsph.run import run

    comm = MPI.COMM_WORLD
    root = Path(comm.bcast(str(tmp_path) if comm.rank == 0 else None))
    if comm.rank == 0:
        _edge_scene(root)
    comm.Barrier()
    assert main(["run", str(root / "edge.toml"), "--out", str(root / "mpi"), "--quiet"]) == 0
    comm.Barrier()
    same = None
    if comm.rank == 0:
        run(resolve(str(root / "edge.toml")), root / "one", seam=SerialSeam(), progress=False)
        (a, ta), (b, tb) = _final_state(root / "mpi"), _final_state(root / "one")
        same = ta == tb and sorted(a) == sorted(b) and all(np.array_equal(a[k], b[k]) for k in b)
        gid = b["water/gid"]  # seeded particles left downstream, water came in upstream
        same = same and (gid < ABSORB_GID_BASE).sum() < 1200 and (gid >= ABSORB_GID_BASE).any()
    assert comm.bcast(same)


def test_a_dem_beyond_the_scene_extent_is_looked_up_where_it_has_data(tmp_path):
    """A DEM grid reaching past the scene's ``terrain.extent``: particles past the extent
    but on the grid see the grid's own elevation in the step (the clamp is to the grid,
    not to the extent; a first version clamped to the extent and the water no longer
    accelerated down the slope there: 2.62 against 3.56 m/s)."""
    from parsph.terrain import write_esri_ascii

    x = np.arange(41) * 0.1
    write_esri_ascii(tmp_path / "slope.asc", 0.0, 0.0, 0.1, np.tile(-0.5 * x, (21, 1)))
    scene = scene_from_dict(
        {
            "scene": {"name": "sub", "dim": 2, "t_end": 0.1},
            "terrain": {"dem": str(tmp_path / "slope.asc"), "extent": [[0.0, 2.0], [0.0, 2.0]]},
            "water": {"spacing": 0.1, "regions": [{"kind": "all", "depth": 0.2}]},
        }
    )
    sim = Simulation(scene)
    p = np.array([[3.0, 1.0], [3.95, 0.5], [1.0, 1.0]])
    assert np.array_equal(sim.elevation_past_edge(p), sim.elevation(p))
    assert np.allclose(sim.elevation(p), -0.5 * p[:, 0])
    assert sim.elevation_past_edge(np.array([[4.5, 1.0]]))[0] == sim.elevation([[4.0, 1.0]])[0]


def test_a_scene_with_an_inflow_has_a_speed_bound_of_what_it_brought_in():
    """An inflow switched the speed bound off: a 2D bore squeezed on a bank grew a
    particle 92 m deep running at 30 m/s in a 0.4 m channel, and the run completed.
    The bound now counts the inflow's highest level and fastest speed so far."""
    from parsph.simulation import SimulationError

    sim = Simulation(resolve("inflow-channel", {"params.spacing": "0.08"}).scene)
    for _ in range(20):
        sim.step()
    (inf,) = sim.open["water"].inflows
    z_top, z_low, v0 = sim._speed
    assert math.isfinite(inf.level_max) and inf.speed_max > 0.0
    top, start = max(z_top, inf.level_max), max(v0, inf.speed_max)
    bound = 2.0 * math.sqrt(2.0 * sim.g * (top - z_low)) + start
    assert sim.speed_bound() == pytest.approx(bound, rel=1e-12)
    assert bound < 20.0  # 10.3 m/s: a fall from the inflow's level, 1.11 m, and 0.99 m/s in
    sim.water.v[len(sim.water.v) // 2, 0] = 1.5 * bound
    with pytest.raises(SimulationError, match="times what the scene's energy allows"):
        sim.step()
    # a checkpoint written before the bound counted inflows: no bound, as its run had
    state = sim.checkpoint_state()["open_water"]
    for st in state["inflows"]:
        del st["level_max"], st["speed_max"]
    sim.open["water"].restore_state(state, sim.seam)
    assert sim.speed_bound() == math.inf
