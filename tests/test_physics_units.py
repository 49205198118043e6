"""Unit tests of single operators: Manning friction, edge drop, wall images."""

import numpy as np
import pytest

from parsph.boundaries import Walls
from parsph.physics.water import edge_drop, manning_implicit
from parsph.scene import Wall


def test_manning_semi_implicit_formula_and_never_reverses():
    v = np.array([[2.0, 0.0], [-0.5, 0.5], [0.0, 0.0]])
    h = np.array([0.1, 0.01, 1.0])
    n, dt, g = 0.03, 0.5, 9.81
    v0 = v.copy()
    manning_implicit(v, h, n, dt, g, 1e-6)
    speed = np.sqrt((v0**2).sum(1))
    expect = v0 / (1.0 + dt * g * n * n * speed / h ** (4 / 3))[:, None]
    np.testing.assert_allclose(v, expect, rtol=1e-14)
    assert np.all(v * v0 >= 0.0)  # same signs: friction never pushes backwards
    manning_implicit(v, h, n, 1e6, g, 1e-6)  # a huge step stops, never reverses
    assert np.all(v * v0 >= 0.0) and np.abs(v).max() < 1e-3


def test_edge_drop_dam_front_shoreline_and_tilted_surface():
    # a particle at a right-hand edge (deficit points left)
    x = np.array([[0.0]])
    l = np.array([0.1])
    deficit = np.array([[-3.0]])

    def drop(eta, h, grad, bed, d=deficit):
        return edge_drop(x, l, np.array([eta]), np.array([h]), d, np.array([[grad]]), bed)[0]

    # dam face over a dry flat bed: the full depth
    assert drop(1.0, 1.0, 0.0, lambda p: 0 * p[:, 0]) == 1.0
    # a front running downhill: the full depth (never more than h)
    assert drop(1.0, 0.3, -0.5, lambda p: 0.7 - 2.0 * p[:, 0]) == 0.3
    # shoreline at rest: the bank rises above the water, no drop
    assert drop(0.5, 0.01, 0.0, lambda p: 0.49 + 5.0 * p[:, 0]) == 0.0

    # a tilted surface falling towards a rising bank (Thacker): the extended
    # surface meets the bank below its own level, no drop even though eta_i > Z_o
    def bank(p):
        return 0.40 + 0.2 * p[:, 0]  # Z_i = 0.40, Z_o = 0.44 two supports out

    assert drop(0.45, 0.05, -0.1, bank) == 0.0
    assert drop(0.45, 0.05, 0.0, bank) == pytest.approx(0.01)  # flat surface: it would see 1 cm
    # no deficit (interior particle): no drop
    assert drop(1.0, 1.0, 0.0, lambda p: 0 * p[:, 0], d=np.zeros((1, 1))) == 0.0


def test_edge_drop_reads_the_terrain_only_where_a_drop_can_count():
    """The terrain beyond the edge is read at the particles with a deficit (above the
    noise when there is one), and every other particle's drop is 0 as before."""
    x = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [3.0, 0.0]])
    l = np.full(4, 0.1)
    eta, h = np.ones(4), np.ones(4)
    deficit = np.array([[0.0, 0.0], [-3.0, 0.0], [-0.005, 0.0], [0.0, 4.0]])
    read = []

    def bed(p):
        read.append(len(p))
        return 0.0 * p[:, 0]

    drop = edge_drop(x, l, eta, h, deficit, np.zeros((4, 2)), bed, noise=0.001)
    assert read == [2]  # the two edges: |D| l = 0.3 and 0.4; 0.0005 is below the noise
    np.testing.assert_array_equal(drop, [0.0, 1.0, 0.0, 1.0])
    read.clear()
    drop = edge_drop(x, l, eta, h, deficit, np.zeros((4, 2)), bed)
    assert read == [3]  # no noise: every deficit
    np.testing.assert_array_equal(drop, [0.0, 1.0, 1.0, 1.0])
    read.clear()
    assert not edge_drop(x[:1], l[:1], eta[:1], h[:1], deficit[:1], np.zeros((1, 2)), bed).any()
    assert read == []  # nothing at the edge: the terrain is not read


def test_wall_images_box_corner_once():
    box = Wall(points=((0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0), (0.0, 0.0)))
    walls = Walls([box], 2, ((0.0, 1.0), (0.0, 1.0)))
    f = {"gid": np.array([5]), "x": np.array([[0.95, 0.9]]), "v": np.array([[1.0, 2.0]])}
    g = walls.ghosts(f, 0.2)
    pts = {tuple(np.round(p, 12)) for p in g["x"]}
    assert pts == {(1.05, 0.9), (0.95, 1.1), (1.05, 1.1)}
    assert len(g["x"]) == 3 and len(set(g["gid"])) == 3
    k = int(np.argmin(np.abs(g["x"][:, 0] - 1.05) + np.abs(g["x"][:, 1] - 1.1)))
    np.testing.assert_allclose(g["v"][k], [-1.0, -2.0])


def _images(walls, *points, reach=0.2):
    x = np.array(points, float)
    f = {"gid": np.arange(len(x)), "x": x, "v": np.zeros_like(x)}
    return {tuple(np.round(p, 12)) for p in walls.ghosts(f, reach)["x"]}


def test_a_wall_is_not_there_beyond_a_free_end_or_an_outer_corner():
    """Images across a segment's line only where the wall is: beyond a baffle's free tip
    none (before, every end reached on by a kernel support, and a baffle across half a
    channel held back the water in the other half); at a basin's corner (and a baffle's
    foot on a bank) the images of images fill it as before; round an obstacle's corner
    and past a straight joint the next segment is the wall (before: two images of a
    particle next to a straight joint, and images across the faces' lines round an
    obstacle's corner)."""
    ext = ((0.0, 10.0), (0.0, 4.0))
    bank = Wall(points=((0.0, 0.0), (10.0, 0.0)))  # fluid above
    baffle = Wall(points=((5.0, 0.0), (5.0, 2.5)))  # from the bank up; fluid at x < 5
    walls = Walls([bank, baffle], 2, ext)
    assert _images(walls, (4.9, 2.6)) == set()  # beyond the tip: no wall there
    assert _images(walls, (4.9, 2.4)) == {(5.1, 2.4)}  # beside it
    assert _images(walls, (4.9, 0.1)) == {(5.1, 0.1), (4.9, -0.1), (5.1, -0.1)}  # its foot
    straight = Walls([Wall(points=((0.0, 0.0), (4.0, 0.0), (10.0, 0.0)))], 2, ext)
    assert _images(straight, (3.9, 0.1), (4.1, 0.1)) == {(3.9, -0.1), (4.1, -0.1)}
    assert len(straight.ghosts({"gid": np.arange(1), "x": np.array([[4.0, 0.1]]),
                                "v": np.zeros((1, 2))}, 0.2)["x"]) == 1  # fmt: skip
    # a square obstacle, clockwise (fluid outside): off its corner, no image
    pier = Wall(points=((4.0, 1.0), (4.0, 2.0), (5.0, 2.0), (5.0, 1.0), (4.0, 1.0)))
    obstacle = Walls([pier], 2, ext)
    assert _images(obstacle, (5.1, 2.1)) == set()
    assert _images(obstacle, (5.1, 1.9)) == {(4.9, 1.9)}


def test_a_baffle_lets_a_dam_break_through_the_half_it_leaves_open():
    """A dam break (0.5 m on x < 3 m) in a 10 m x 4 m basin with a baffle across the
    lower 2.5 m at x = 5 m: the 1.5 m it leaves open passes about what the same strip
    passes without the baffle (whose water, reflected there, only deepens its
    upstream side).  Measured at t = 3 s: 208 particles right of the baffle (190 of
    them beside the gap), against 195 in that strip without it; 24 before its tip
    stopped reaching on by a kernel support of the stretched front."""
    from parsph.scene_io import scene_from_dict
    from parsph.simulation import Simulation

    box = {"points": [[0, 0], [10, 0], [10, 4], [0, 4], [0, 0]]}
    counts = []
    for walls in ([box, {"points": [[5.0, 0.0], [5.0, 2.5]]}], [box]):
        sim = Simulation(scene_from_dict({
            "scene": {"name": "baffle", "dim": 2, "t_end": 3.0},
            "terrain": {"extent": [[0.0, 10.0], [0.0, 4.0]], "expr": "0"},
            "water": {"spacing": 0.1, "regions": [
                {"kind": "box", "lo": [0.0, 0.0], "hi": [3.0, 4.0], "depth": 0.5}]},
            "walls": walls,
        }))  # fmt: skip
        while sim.t < 3.0:
            sim.step(3.0)
        x = sim.water.x
        counts.append(int(np.sum((x[:, 0] > 5.0) & (x[:, 1] > (0.0 if len(walls) > 1 else 2.5)))))
    through, strip = counts
    assert through >= 0.9 * strip


def test_wall_reflects_crossing_particle_1d():
    walls = Walls([Wall(points=((1.0,),))], 1, ((0.0, 1.0),))
    x_old = np.array([[0.99]])
    x = np.array([[1.02]])
    v = np.array([[3.0]])
    walls.reflect(x_old, x, v)
    assert x[0, 0] == pytest.approx(0.98) and v[0, 0] == -3.0


def test_a_move_through_a_corners_vertex_is_reflected_by_both_walls():
    """A 2D hunt (2026-12-25) found water and soil leaving closed basins at their
    corners: the segments reflected one after the other, each testing the original
    move, so a move along a box's diagonal through its corner was reflected by the
    last wall into the dry side of the first, and stayed there."""
    box = Wall(points=((0.0, 0.0), (2.0, 0.0), (2.0, 2.0), (0.0, 2.0), (0.0, 0.0)))
    walls = Walls([box], 2, ((0.0, 2.0), (0.0, 2.0)))
    x = np.array([[-0.0022, -0.0022], [-0.01, -0.005]])
    v = np.array([[-1.0, -1.0], [-2.0, -0.5]])
    walls.reflect(np.array([[0.002756, 0.002756], [0.01, 0.02]]), x, v)
    assert x == pytest.approx(np.array([[0.0022, 0.0022], [0.01, 0.005]]), abs=1e-15)
    assert v == pytest.approx(np.array([[1.0, 1.0], [2.0, 0.5]]))


def test_reflection_across_a_thin_wall_drawn_both_ways_and_past_an_obstacles_corner():
    """A review of the corner fix (2026-12-25): a baffle drawn both ways (water on both
    sides) trapped a particle on it, reflected 64 times between its two faces; a move
    passing 5e-10 m beyond an obstacle's corner was reflected by the tolerance meant
    for a basin's corners; and a 64th reflection that brought a particle back inside
    put it on the wall.  None of them does now."""
    box = ((0.0, 0.0), (2.0, 0.0), (2.0, 2.0), (0.0, 2.0), (0.0, 0.0))
    ext = ((0.0, 2.0), (0.0, 2.0))
    baffle = (Wall(points=((1.0, 0.5), (1.0, 1.5))), Wall(points=((1.0, 1.5), (1.0, 0.5))))
    walls = Walls([Wall(points=box), *baffle], 2, ext)
    x, v = np.array([[1.05, 1.0]]), np.array([[1.5, 0.0]])
    walls.reflect(np.array([[0.9, 1.0]]), x, v)
    assert x == pytest.approx(np.array([[0.95, 1.0]]), abs=1e-15) and v[0, 0] == -1.5
    pier = ((0.8, 0.8), (0.8, 1.2), (1.2, 1.2), (1.2, 0.8), (0.8, 0.8))  # clockwise
    walls = Walls([Wall(points=box), Wall(points=pier)], 2, ext)
    p = np.array([1.2 + 5e-10, 1.2])
    x, v = p + np.array([[0.05, -0.05]]), np.array([[0.5, -0.5]])
    walls.reflect(p + np.array([[-0.05, 0.05]]), x, v)
    assert x == pytest.approx(p + np.array([[0.05, -0.05]]), abs=1e-15) and v[0, 1] == -0.5
    walls = Walls([Wall(points=((0.0,),)), Wall(points=((1.0,),))], 1, ((0.0, 1.0),))
    x, v = np.array([[64.7]]), np.array([[1.0]])
    walls.reflect(np.array([[0.5]]), x, v)  # 64 reflections
    assert x[0, 0] == pytest.approx(0.7, abs=1e-9) and v[0, 0] == 1.0


@pytest.mark.parametrize(
    "corners",
    [
        ((0.0, 0.0), (2.0, 0.0), (2.0, 2.0), (0.0, 2.0)),  # right angles
        ((0.0, 0.0), (2.0, 0.0), (0.0, 1.0)),  # 26.6 and 63.4 deg
        ((0.0, 0.0), (3.0, 0.2), (0.4, 0.5)),  # a 10 deg sliver
    ],
)
def test_no_move_leaves_a_closed_convex_basin(corners):
    """Random moves of particles near each corner of a closed convex basin (counter-
    clockwise), each shorter than the basin: after the reflection every particle is
    inside (within 1e-9 of the basin's size), with its speed kept."""
    pts = np.array([*corners, corners[0]])
    walls = Walls([Wall(points=tuple(map(tuple, pts)))], 2, ((0.0, 3.0), (0.0, 2.0)))
    rng = np.random.default_rng(5)
    x_old, x = [], []
    for c in pts[:-1]:
        centre = pts[:-1].mean(axis=0)
        start = c + rng.uniform(0.0, 0.2, (2000, 1)) * (centre - c)  # inside, near c
        x_old.append(start)
        x.append(start + rng.normal(0.0, 0.05, (2000, 2)))
    x_old, x = np.concatenate(x_old), np.concatenate(x)
    v = x - x_old
    speed = np.hypot(*v.T)
    walls.reflect(x_old, x, v)
    for seg in walls.segments:
        assert ((x - seg.p0) @ seg.n >= -3e-9).all()
    assert np.hypot(*v.T) == pytest.approx(speed, rel=1e-12)


def test_crossing_depth_counts_only_outward_moves_through_the_segment():
    """The walls' reflection and the open lines' removal share one test: how far a move
    ends beyond a segment it crossed outwards through a point on it, else 0."""
    from parsph.boundaries import crossing_depth

    p0, t, n = np.array([0.0, 0.0]), np.array([1.0, 0.0]), np.array([0.0, 1.0])  # y = 0, 0..2

    def depth(a, b):
        return crossing_depth(np.array(a), np.array(b), p0, n, t, 2.0)

    assert depth([0.5, 0.1], [0.7, -0.3]) == pytest.approx(0.3)  # out through the segment
    assert depth([0.5, -0.1], [0.7, 0.3]) == 0.0  # inwards
    assert depth([0.5, 0.3], [0.7, 0.1]) == 0.0  # stays on the fluid side
    assert depth([2.5, 0.1], [2.7, -0.3]) == 0.0  # beyond the segment's end
    assert depth([1.89, 0.1], [2.29, -0.3]) == pytest.approx(0.3)  # at x = 1.99, ends beyond
    assert depth([0.5, 0.0], [0.5, -1e-3]) == pytest.approx(1e-3)  # from on the line
    # 1D: a point, the fluid on its left (n = -1), no tangent
    assert crossing_depth(
        np.array([0.99]), np.array([1.02]), np.array([1.0]), -np.ones(1), np.zeros(1), 0.0
    ) == pytest.approx(0.02)


def test_a_particle_alone_spreads_to_at_most_the_cap():
    """An isolated particle relaxes to its own summation depth, so it spreads (its
    smoothing length l grows) until it meets neighbours; alone for good (one water
    particle on a dry plain) it stops at ``SPREAD_CAP`` seeding smoothing lengths
    instead of growing until its kernel spans the domain."""
    from parsph.scene_io import scene_from_dict
    from parsph.simulation import SPREAD_CAP, Simulation

    d = {
        "scene": {"name": "alone", "dim": 1, "t_end": 60.0},
        "terrain": {"extent": [[0.0, 1000.0]], "expr": "0.0"},
        "water": {
            "spacing": 0.1,
            "regions": [{"kind": "box", "lo": [499.96], "hi": [500.05], "depth": 0.01}],
        },
    }
    sim = Simulation(scene_from_dict(d))
    w = sim.water
    assert w.n == 1
    l0 = sim.num.l_factor * 0.1
    for _ in range(3000):
        sim.step(60.0)
        if sim.t >= 60.0:
            break
    l = float(sim.smoothing_length(w.V, w.h)[0])
    assert 0.5 * SPREAD_CAP * l0 < l <= 1.05 * SPREAD_CAP * l0, (l, l0, sim.t)


@pytest.mark.parametrize("cap", [0.0, 4.0])
def test_stretch_cap_stops_a_thinning_front(cap):
    """``numerics.stretch_cap``: a particle stretched to that many seeding smoothing
    lengths stops thinning.  The Ritter front stretches its particles to 25 seeding
    l by 2 s; with a cap of 4 none passes it by more than one step's thinning (the
    midpoint step's stages straddle the cap: 4.32 measured), and the volume stays
    exact.  Off (0) by default."""
    from parsph.run import resolve
    from parsph.simulation import Simulation

    sets = {"numerics.stretch_cap": str(cap)} if cap else {}
    sim = Simulation(resolve("dam-break-dry", sets).scene)
    w = sim.water
    l0 = sim.num.l_factor * sim.scene.water.spacing
    v0 = sim.volume()
    most = 0.0
    while sim.t < sim.scene.t_end:
        sim.step(sim.scene.t_end)
        most = max(most, float(sim.smoothing_length(w.V, w.h).max()) / l0)
    if cap:
        assert cap <= most <= 1.1 * cap, most
    else:
        assert most > 20.0, most
    assert sim.volume() == v0


def test_artificial_viscosity_only_takes_energy_out():
    """``benchmarks/energy_budget.py``: the power of a term is the rates with it minus
    without it.  Monaghan's viscosity is a sum of opposite pair forces acting on
    approaching pairs only, so its total power is negative while the Stoker bore
    compresses the water (single particles may gain); the same rates twice give
    exactly zero."""
    import sys
    from pathlib import Path

    from parsph.run import resolve
    from parsph.simulation import Simulation

    sys.path.insert(0, str(Path(__file__).parents[1] / "benchmarks"))
    from energy_budget import TERMS, powers, rates_without

    sim = Simulation(resolve("dam-break-wet", {"water.spacing": "0.05"}).scene)
    while sim.t < 0.5:
        sim.step(0.5)
    state = {name: (lay.x, lay.v, lay.h) for name, lay in sim.layers.items()}
    full = sim.rates(state)
    p = powers(sim, full, rates_without(sim, TERMS["viscosity"]))["water"]
    scale = float(np.abs(p).max())
    assert scale > 0.0
    assert float(p.sum()) < -0.1 * scale
    none = powers(sim, full, rates_without(sim, {}))["water"]
    assert np.all(none == 0.0)
    # the bulk switch reaches the rates: the simulation reads it from its numerics
    # (it was fixed at set-up, and the budget's bulk power was always exactly 0)
    assert sim.bulk
    p_bulk = powers(sim, full, rates_without(sim, TERMS["bulk"]))["water"]
    assert float(np.abs(p_bulk).max()) > 1e-3 * scale
    assert sim.bulk  # switched back


def _surface_gradient(x, h, V, l, bed_slope):
    """Corrected free-surface gradient of a layer of uniform depth on the plane
    b = bed_slope . x, with and without :func:`sparse_fill`: all pairs within
    the support 2 (l_i + l_j)/2 are neighbours."""
    from parsph.physics.water import sparse_fill, water_rates

    n, dim = x.shape
    eta = x @ bed_slope + h
    nbr = [
        [j for j in range(n) if j != i and np.linalg.norm(x[i] - x[j]) < l[i] + l[j]]
        for i in range(n)
    ]
    start = np.cumsum([0] + [len(js) for js in nbr]).astype(np.int64)
    flat = np.array([j for js in nbr for j in js], dtype=np.int64)
    out = water_rates(
        x, np.zeros_like(x), h, V, l, eta, start, flat, n, 0.0, 9.81, 1e-6,
        np.empty((n, 4)), np.empty(len(flat)), 0.0, np.empty(0),
    )  # fmt: skip
    grad, short = out[3], out[5]
    filled = grad + sparse_fill(short, np.tile(bed_slope, (n, 1)))
    return grad, filled, short


@pytest.mark.parametrize(
    "case",
    ["lone", "film-pair", "line-2d", "lone-2d"],
)
def test_a_layer_parallel_to_a_planar_bed_feels_its_slope_however_sparse(case):
    """A surface parallel to a planar bed has the bed's gradient.  The corrected
    gradient gets it wherever the kernel moments can be inverted; where they cannot
    (a lone particle, a film pair as in lituya at 96 s: 3 m apart, l = 45 m and 2 m,
    a 2D line of particles) it got a fraction of it, or none, and sparse_fill makes
    it exact."""
    if case == "lone":
        x, h, V = np.array([[3.0]]), np.array([0.5]), np.array([2.0])
        slope = np.array([0.84])
    elif case == "film-pair":  # lituya at 96 s on the headland (tan 40 deg = 0.84), l 45 / 2 m
        x, h, V = np.array([[1854.3], [1857.3]]), np.array([0.56, 0.56]), np.array([19.4, 0.86])
        slope = np.array([0.84])
    elif case == "line-2d":  # three in a row along x, the bed rising along y and x
        x = np.array([[0.0, 0.0], [0.1, 0.0], [0.2, 0.0]])
        h, V = np.full(3, 0.2), np.full(3, 0.002)
        slope = np.array([0.3, -0.5])
    else:
        x, h, V = np.array([[1.0, 2.0]]), np.array([0.1]), np.array([0.001])
        slope = np.array([0.2, 0.7])
    l = 1.3 * (V / h) ** (1.0 / x.shape[1])
    grad, filled, short = _surface_gradient(x, h, V, l, slope)
    np.testing.assert_allclose(filled, np.tile(slope, (len(x), 1)), rtol=1e-12, atol=1e-12)
    assert np.all(np.any(short != 0.0, axis=1))  # every particle here is sparse
    # without the fill the slope is lost: not at all, or a small part of it
    assert np.all(np.abs(grad @ slope) <= 0.5 * slope @ slope)


def test_sparse_fill_leaves_a_full_kernel_unchanged():
    """On the seeding lattice away from its ends the moments are inverted: ``short``
    is exactly zero and the gradient is the corrected one, exact for the plane."""
    x = np.arange(20.0)[:, None] * 0.1
    h, V = np.full(20, 0.3), np.full(20, 0.03)
    l = 1.3 * V / h
    grad, filled, short = _surface_gradient(x, h, V, l, np.array([-0.25]))
    inner = slice(3, 17)
    assert np.all(short[inner] == 0.0)
    np.testing.assert_allclose(grad[inner, 0], -0.25, rtol=1e-12)
    assert np.array_equal(filled[inner], grad[inner])


def test_water_relax_fills_a_hole_inside_but_never_inflates_an_edge():
    """``numerics.water_fill_holes`` (off by default): with ``water_relax``, inside
    the water (a full kernel) a stored depth relaxes to the summation depth both
    ways, so a particle washed from a shore into deeper water (a hole in the
    surface, the reservoir example's open ends) fills in; at an edge, where the
    summation depth is short of its kernel's dry part, it only ever deflates.  The
    rate is ln(c S / h) / tau, tau = l / (c + |v|)."""
    from parsph.scene import Numerics

    from conftest import still_beach

    def dlnh(relax: float, k: int, factor: float, fill: bool = True) -> float:
        sim = still_beach(water_relax=relax, water_relax_width=1e9, water_fill_holes=fill)
        w = sim.water
        i = np.argsort(w.x[:, 0])[k]
        w.h[i] *= factor
        return float(sim.rates({"water": (w.x, w.v, w.h)})["water"][1][i])

    inside, shore = 15, -1  # x = -1.45 m (0.15 m deep) and the shoreline particle
    assert dlnh(1.0, inside, 0.5) - dlnh(0.0, inside, 0.5) > 0.0  # a hole fills in
    assert dlnh(1.0, inside, 2.0) - dlnh(0.0, inside, 2.0) < 0.0  # squeezed: deflates
    assert dlnh(1.0, shore, 0.5) == dlnh(0.0, shore, 0.5)  # an edge never inflates
    assert dlnh(1.0, inside, 0.5, False) == dlnh(0.0, inside, 0.5, False)  # off: never up
    assert Numerics().water_fill_holes is False


def test_water_relax_inside_deflates_a_wide_column_inside_but_not_at_an_edge():
    """``numerics.water_relax_inside`` (off by default; ``lituya`` sets it): inside
    the water (a full kernel) a stored depth above the summation depth falls to it
    whatever the particle's column V/h; without it ``water_relax`` acts only on
    columns narrower than ``water_relax_width`` seeding spacings (0.25).  A depth
    doubled leaves a column of half a spacing.  At an edge the width gate still
    decides, and the option never inflates."""
    from conftest import still_beach

    def dlnh(relax: float, k: int, factor: float, inside: bool = True) -> float:
        sim = still_beach(water_relax=relax, water_relax_inside=inside)
        w = sim.water
        i = np.argsort(w.x[:, 0])[k]
        w.h[i] *= factor
        return float(sim.rates({"water": (w.x, w.v, w.h)})["water"][1][i])

    inside, shore = 15, -1
    assert dlnh(1.0, inside, 2.0) - dlnh(0.0, inside, 2.0) < 0.0  # wide, inside: deflates
    assert dlnh(1.0, inside, 2.0, False) == dlnh(0.0, inside, 2.0, False)  # off: the gate
    assert dlnh(1.0, shore, 2.0) == dlnh(0.0, shore, 2.0)  # an edge: the gate
    assert dlnh(1.0, inside, 0.5) == dlnh(0.0, inside, 0.5)  # never inflates


def test_a_wall_is_judged_reversed_only_by_the_fluid_next_to_it():
    """``Walls.facing_away``: particles within ``reach`` on a wall's right and none on its
    left.  Two channels, the south one dry (fed later by an inflow), the north one wet
    1 m away: every wall is accepted.  Water right against the south channel's north
    wall, on its right, is not held by it: that wall is reported."""
    south = [Wall(points=((0.0, 0.0), (4.0, 0.0))), Wall(points=((4.0, 1.0), (0.0, 1.0)))]
    north = [Wall(points=((0.0, 2.0), (4.0, 2.0))), Wall(points=((4.0, 3.0), (0.0, 3.0)))]
    walls = Walls(south + north, 2, ((0.0, 4.0), (0.0, 3.0)))
    g = np.arange(0.05, 4.0, 0.1)
    wet_north = np.array([[x, y] for x in g for y in np.arange(2.05, 3.0, 0.1)])
    assert walls.facing_away(wet_north, reach=0.26) == []
    against = np.array([[x, 1.05] for x in g])
    assert walls.facing_away(np.concatenate([wet_north, against]), reach=0.26) == [1]
    assert walls.facing_away(against, reach=0.01) == []  # none within reach: not judged
