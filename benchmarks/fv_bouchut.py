"""``bouchut-lake`` solved on a grid: an independent check of the SPH solution.

A second-order finite-volume solver of the same two-layer equations parsph
solves (README "Slopes"), on the same set-up
(:mod:`parsph.scenes.bouchut`), written apart from parsph so that the two
discretisations share nothing but the equations.  It answers: does parsph's
runout (4.63 m against the reference's 4.18 m, growing as the soil is refined)
come from the SPH discretisation or from the equations?

The equations and the numerics are :mod:`fv_two_layer`'s, with parsph's
slope factors (``baseline``).  The variants change one assumption each:

* ``nopore``: the submerged soil's pressure without its pore water's share,
  K_p = kappa^2 everywhere (the equations before 2026-12-22, README "Slopes");
* ``nobuoy``: the friction's normal stress without buoyancy, a_f = g kappa tan(delta)
  everywhere (against the buoyancy rule of README "Slopes", for comparison only);
* ``noic``: the initial depths without the seed's 1/cos^2 (eqs. 33-34);
* ``nocos``: no slope factors at all (K = 1).

Metrics as :mod:`parsph.scenes.bouchut` defines them: runout x_f(4 s) - 2.5 m
with x_f the largest x where h_s >= 1 mm (interpolated between cells); the wave
the highest eta over the water at x >= 3 m at t = 3 s.  Besides, the deposit's
volume quantiles (the x below which 10, 50, 90, 95, 99 % of the soil lies) at
t = 1, 2, 3, 4 s, with ``--parsph`` beside parsph's own run of ``bouchut-lake``.

``--checks`` first verifies the solver: a lake at rest over a soil layer held
at rest stays at rest, and a thin dry Coulomb layer on the slope accelerates at
g kappa (tan(theta) - tan(delta)).

Writes ``fv_bouchut.csv`` (runs) and ``fv_bouchut_deposit.csv`` (quantiles) in
``--out`` (default ``benchmarks/results``).  A case run again replaces its rows;
the rows of cases not run this time stay (a run without ``--fine`` or
``--parsph`` keeps their rows).

    python benchmarks/fv_bouchut.py [--fine] [--parsph] [--checks] [--threads N] [--out DIR]
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
from bench_args import add_out, add_threads, merge_csv, set_threads
from fv_two_layer import DRY, G, TwoLayerGrid

LENGTH = 10.0
FRONT_DEPTH = 1e-3  # m, as parsph.scenes.bouchut
FRONT0 = 2.5  # m, the wedge's front at t = 0
RUNOUT_REF = 4.18  # m, Bouchut et al. 2008 (seed Table 1)
WAVE_REF = 0.439  # m, the same
COS2 = 1.0 / (1.0 + 0.2**2)
QUANTILES = (0.1, 0.5, 0.9, 0.95, 0.99)
TIMES = (1.0, 2.0, 3.0, 4.0)

#: slope factors (K_d, K_p, K_l, K_f as powers of kappa), buoyancy in the friction,
#: the pore water's share of the submerged pressure, the seed's 1/cos^2 in the
#: initial depths
VARIANTS = {
    "baseline": ((1, 2, 1, 1), True, True, True),
    "nopore": ((1, 2, 1, 1), True, False, True),
    "nobuoy": ((1, 2, 1, 1), False, True, True),
    "noic": ((1, 2, 1, 1), True, True, False),
    "nocos": ((0, 0, 0, 0), True, True, True),
}


def bed(x: np.ndarray) -> np.ndarray:
    """b(x) = max(0, 1 - x/5) (seed eq. 32)."""
    return np.maximum(0.0, 1.0 - x / 5.0)


def slope(x: np.ndarray) -> np.ndarray:
    """b'(x): -1/5 on the slope, 0 beyond x = 5 m."""
    return np.where(x < 5.0, -0.2, 0.0)


def grid(
    dx: float, variant: str = "baseline", order: int = 2, delta: float = 10.0, r: float = 0.2
) -> TwoLayerGrid:
    """``bouchut-lake`` at rest on ``L / dx`` cells: the seed's eqs. 32-34."""
    factors, buoyancy, pore, ic_cos2 = VARIANTS[variant]
    n = int(round(LENGTH / dx))
    g = TwoLayerGrid(0.0, n, dx, bed, slope, r, delta, factors, buoyancy, pore, order=order)
    c = COS2 if ic_cos2 else 1.0
    g.hs = g.cell_average(lambda x: np.where((x >= 1.5) & (x <= 2.5), (0.7 - bed(x)) / c, 0.0))
    g.hw = g.cell_average(
        lambda x: (
            np.where((x >= 3.0) & (x <= 5.0), np.maximum(0.4 - bed(x), 0.0) / c, 0.0)
            + np.where(x > 5.0, 0.4, 0.0)
        )
    )
    return g


def front(g: TwoLayerGrid) -> float:
    """Largest x where h_s >= 1 mm, interpolated between cell centres."""
    j = np.flatnonzero(g.hs >= FRONT_DEPTH)[-1]
    if j + 1 == g.n:
        return float(g.x[j])
    h0, h1 = g.hs[j], g.hs[j + 1]
    return float(g.x[j] + g.dx * (h0 - FRONT_DEPTH) / (h0 - h1))


def wave(g: TwoLayerGrid) -> float:
    """Highest eta = Z + h_s + h_w over the wet cells at x >= 3 m."""
    lake = (g.x >= 3.0) & (g.hw > DRY)
    return float(np.max((g.Z + g.hs + g.hw)[lake]))


def quantiles(x: np.ndarray, w: np.ndarray) -> list[float]:
    """The x below which each fraction in ``QUANTILES`` of the weights ``w`` lies."""
    o = np.argsort(x, kind="stable")
    c = np.cumsum(w[o]) / np.sum(w)
    return [float(np.interp(q, c, x[o])) for q in QUANTILES]


def run(
    dx: float, variant: str = "baseline", order: int = 2, t_end: float = 4.0
) -> tuple[dict, list]:
    """One run to ``t_end``: (metrics row, deposit quantiles at ``TIMES``)."""
    s = grid(dx, variant, order)
    v0 = s.hs.sum() * dx
    wave_3s = math.nan
    deposit = []
    t0 = time.perf_counter()
    for t_mark in sorted({3.0, *TIMES, t_end}):
        if t_mark > t_end:
            break
        while s.t < t_mark:
            s.step(t_mark)
        if t_mark == 3.0:
            wave_3s = wave(s)
        if t_mark in TIMES:
            deposit.append(
                {"t_s": t_mark, "solver": f"fv-{variant}-o{order}-dx{dx:g}", **_q(s.x, s.hs)}
            )
    runout = front(s) - FRONT0
    row = {
        "variant": variant,
        "order": order,
        "dx_m": dx,
        "runout_m": runout,
        "runout_rel_error": (runout - RUNOUT_REF) / RUNOUT_REF,
        "max_wave_height_3s_m": wave_3s,
        "wave_rel_error": (wave_3s - WAVE_REF) / WAVE_REF,
        "soil_volume_rel_change": (s.hs.sum() * dx - v0) / v0,
        "steps": s.steps,
        "wall_s": time.perf_counter() - t0,
    }
    return row, deposit


def _q(x: np.ndarray, w: np.ndarray) -> dict:
    return {f"q{round(100 * q)}_m": v for q, v in zip(QUANTILES, quantiles(x, w))}


def parsph_deposit() -> tuple[dict, list]:
    """parsph's own ``bouchut-lake`` (defaults): its metrics and deposit quantiles."""
    from parsph.run import resolve
    from parsph.simulation import Simulation

    r = resolve("bouchut-lake")
    sim = Simulation(r.scene)
    state = r.builtin.start(sim)
    deposit = []
    t0 = time.perf_counter()
    for t_mark in TIMES:
        while sim.t < t_mark:
            sim.step(t_mark)
            r.builtin.on_step(sim, state)
        deposit.append({"t_s": t_mark, "solver": "parsph-sph", **_q(sim.soil.x[:, 0], sim.soil.V)})
    metrics, _ = r.builtin.metrics(sim, state)
    row = {
        "variant": "parsph (SPH, soil 0.0033 m, water 0.02 m)",
        "order": "",
        "dx_m": r.scene.soil.spacing,
        "runout_m": metrics["runout_m"],
        "runout_rel_error": (metrics["runout_m"] - RUNOUT_REF) / RUNOUT_REF,
        "max_wave_height_3s_m": metrics["max_wave_height_3s_m"],
        "wave_rel_error": (metrics["max_wave_height_3s_m"] - WAVE_REF) / WAVE_REF,
        "soil_volume_rel_change": metrics["mass_rel_change"]["soil"],
        "steps": sim.steps,
        "wall_s": time.perf_counter() - t0,
    }
    return row, deposit


def checks() -> None:
    """The solver's own checks (raise if one fails)."""
    # a lake at rest over a soil layer at rest (delta 30 deg > slope), both orders
    for order in (1, 2):
        s = grid(0.01, order=order, delta=30.0)
        s.hs = np.where(
            (s.x > 1.0) & (s.x < 4.0), 0.1 * np.sin(np.pi * (s.x - 1.0) / 3.0) ** 2, 0.0
        )
        s.hw = np.maximum(0.4 - s.Z - s.hs, 0.0)
        while s.t < 2.0:
            s.step(2.0)
        speed = max(np.max(np.abs(s.qw)[s.hw > DRY] / s.hw[s.hw > DRY]), np.max(np.abs(s.qs)))
        assert speed < 1e-12, f"lake at rest moves at {speed} m/s (order {order})"
        print(
            f"check: lake at rest over soil at rest, order {order}: largest speed {speed:.1e} m/s"
        )
    # a thin dry Coulomb layer on the slope: centre-of-mass acceleration
    s = grid(0.005, delta=10.0)
    s.hs = np.where((s.x > 1.0) & (s.x < 2.0), 0.005 * np.sin(np.pi * (s.x - 1.0)) ** 2, 0.0)
    s.hw = np.zeros(s.n)
    c0 = np.sum(s.x * s.hs) / np.sum(s.hs)
    while s.t < 0.5:
        s.step(0.5)
    a = 2.0 * (np.sum(s.x * s.hs) / np.sum(s.hs) - c0) / 0.5**2
    exact = G * COS2 * (0.2 - math.tan(math.radians(10.0)))
    assert abs(a / exact - 1.0) < 1e-3, f"sliding layer: {a} against {exact}"
    print(f"check: dry Coulomb layer on the slope: acceleration {a:.5f} m/s^2, exact {exact:.5f}")
    # a flat-topped wedge under a lake at rest on a 31 deg slope (r = 0.5): away
    # from its ends it is the dry one under (1 - r) g, whose horizontal
    # acceleration is (1 - r) g cos(theta) (sin^3(theta) - cos(theta) tan(delta)),
    # and it stays at rest where that is negative (the equations before the
    # pore-water correction give 0.834 m/s^2 at delta = 5 deg; the grid's
    # second-order error here is 5e-6 of the exact value)
    theta = math.radians(31.0)
    for delta in (5.0, 13.0):
        a, exact = submerged_wedge(theta, delta, 0.5)
        assert abs(a - exact) <= 1e-4 * exact, f"submerged wedge, delta {delta}: {a} vs {exact}"
        print(
            f"check: submerged flat-topped wedge, delta {delta:g} deg: acceleration "
            f"{a:.6f} m/s^2, exact {exact:.6f}"
        )


def submerged_wedge(theta: float, delta: float, r: float, pore: bool = True) -> tuple[float, float]:
    """(measured, exact) horizontal acceleration at the middle of a submerged
    flat-topped wedge on a uniform slope of ``theta`` (rad), over 0.05 s.

    Exact: the dry wedge's under (1 - r) g, :math:`(1 - r) g \\cos\\theta
    (\\sin^3\\theta - \\cos\\theta \\tan\\delta)`, or 0 where that is negative
    (README "Slopes"); ``pore=False`` solves the equations before the correction.
    """
    tan_t = math.tan(theta)
    s = TwoLayerGrid(
        0.0,
        400,
        0.01,
        lambda x: tan_t * (4.0 - x),
        lambda x: np.full_like(x, -tan_t),
        r,
        delta,
        pore=pore,
    )
    top = tan_t * 3.0  # the wedge's flat top, over 1 <= x <= 3
    s.hs = np.where((s.x > 1.0) & (s.x < 3.0), top - s.Z, 0.0)
    s.hw = np.maximum(top + 0.5 - s.Z - s.hs, 0.0)
    while s.t < 0.05:
        s.step(0.05)
    mid = np.argmin(np.abs(s.x - 2.005))
    a = s.qs[mid] / s.hs[mid] / s.t
    sin, cos, tan_d = math.sin(theta), math.cos(theta), math.tan(math.radians(delta))
    exact = (1.0 - r) * G * cos * (sin**3 - cos * tan_d)
    return a, max(exact, 0.0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fine", action="store_true", help="add dx = 0.00125 and 0.000625 m (3 min)")
    ap.add_argument("--parsph", action="store_true", help="parsph's own run beside (about 20 s)")
    ap.add_argument("--checks", action="store_true", help="the solver's own checks first")
    add_threads(ap)
    add_out(ap)
    a = ap.parse_args()
    set_threads(a.threads)
    if a.checks:
        checks()
    grids = [0.02, 0.01, 0.005, 0.0025] + ([0.00125, 0.000625] if a.fine else [])
    cases = [("baseline", 2, dx) for dx in grids]
    cases += [("baseline", 1, dx) for dx in (0.02, 0.01, 0.005)]
    cases += [(v, 2, 0.0025) for v in ("nopore", "nobuoy", "noic", "nocos")]
    rows, deposits = [], []
    for variant, order, dx in cases:
        row, dep = run(dx, variant, order)
        rows.append(row)
        deposits += dep
    if a.parsph:
        row, dep = parsph_deposit()
        rows.append(row)
        deposits += dep
    head = ("variant", "order", "dx m", "runout m", "vs 4.18", "wave m", "vs 0.439", "wall s")
    print("{:>10} {:>5} {:>9} {:>9} {:>8} {:>7} {:>8} {:>7}".format(*head))
    for r in rows:
        print(
            f"{r['variant'][:10]:>10} {r['order']!s:>5} {r['dx_m']:9.6f} {r['runout_m']:9.3f} "
            f"{100 * r['runout_rel_error']:+7.1f}% {r['max_wave_height_3s_m']:7.4f} "
            f"{100 * r['wave_rel_error']:+7.1f}% {r['wall_s']:7.1f}"
        )
    print("\ndeposit: x (m) below which this share of the soil lies")
    print(f"{'t s':>4} {'solver':>28} " + " ".join(f"{round(100 * q):>6}%" for q in QUANTILES))
    for d in sorted(deposits, key=lambda d: d["t_s"]):
        qs = " ".join(f"{d[f'q{round(100 * q)}_m']:7.3f}" for q in QUANTILES)
        print(f"{d['t_s']:4.1f} {d['solver'][:28]:>28} {qs}")
    for name, table, key in (
        ("fv_bouchut.csv", rows, ("variant", "order", "dx_m")),
        ("fv_bouchut_deposit.csv", deposits, ("t_s", "solver")),
    ):
        print(f"wrote {merge_csv(a.out / name, table, key)}")


if __name__ == "__main__":
    main()
