"""``lituya`` solved on a grid: what the equations give when they are resolved.

parsph's five Lituya numbers move with resolution (the wave at 885 m 152 / 172
/ 190 m and the run-up 392 / 412 / 496 m at half / default / double
resolution, README).  This solves the same equations on the same set-up with the
finite-volume scheme of :mod:`fv_two_layer` (nothing shared with parsph but
the equations) on grids from 4 m to 0.25 m, so that what converges, and to
what, is the equations' answer and not SPH's.

Set-up, as :mod:`parsph.scenes.lituya` builds it by default: bed
Z = max(-x, -122, -122 + (x - x_toe) tan 40 deg), the impact point at x = 0,
the floor from x = 122 m, the headland toe at x_toe = 1350 - 122 / tan 40 deg,
the shoreline at 1350 m and the headland to 800 m; walls at both ends (the
left one 4 soil spacings + 20 m behind the slide, snapped so that x = 0 is a
cell face); the slide 92 m thick (130.1 m vertical) and 37 180 m^2 per metre
on the 45 deg slope behind x = 0, launched at 110 m/s along it; r = 1000/1610;
Coulomb delta = 24 deg with buoyancy; the interfacial drag m_f = 0.00170 1/m
(``--drag``, the scene's :func:`parsph.scenes.lituya.form_drag`; rows before
2026-12-25 have 0.0016); still water at level 0.  The submerged soil's pressure has its
pore water's share (:mod:`fv_two_layer`; ``--nopore``: the equations as they
were before 2026-12-22).

Metrics as :mod:`parsph.scenes.lituya` measures them, on cells: the impact
speed of the 1 m deep front at x = 0; the highest wave over wet (>= 1 m) water
in the basin until water first reaches the headland slope; the gauge at
x = 885 m (linear between cells); the run-up, the highest bed under water at
least 1 m deep on the headland until the tongue has stayed below half of it
for 2 s; the energy's largest rise above its running minimum over the energy
released.  Also the deepest soil column, where the non-hyperbolic impact zone
shows.

Writes ``fv_lituya.csv`` in ``--out`` (default ``benchmarks/results``); a grid
run again (same cell, order, drag, pore rule and ``--t-after``) replaces its row.

    python benchmarks/fv_lituya.py [--grids 4,2,1,0.5] [--order 2] [--drag 0.00170]
        [--t-after 40] [--nopore] [--checks]
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
from bench_args import add_out, add_threads, merge_csv, positive_float, positive_floats, set_threads
from fv_two_layer import G, TwoLayerGrid

from parsph.scenes.lituya import Lituya

DEPTH = 122.0  # m, still water over the floor
WIDTH = 1350.0  # m, impact point to the headland shoreline
HEADLAND = 800.0  # m, the headland's height
TAN_SLIDE, COS_SLIDE = math.tan(math.radians(45.0)), math.cos(math.radians(45.0))
TAN_HEAD = math.tan(math.radians(40.0))
X_TOE = WIDTH - DEPTH / TAN_HEAD
THICK = 92.0  # m, slide thickness normal to the slope
AREA = 30.6e6 / 823.0  # m^2 per metre of width
RHO_S, RHO_W = 1610.0, 1000.0
SPEED = 110.0  # m/s along the slope at launch
X_LEFT = -(AREA / THICK) * COS_SLIDE - 4.0 * 2.0 - 20.0
X_RIGHT = WIDTH + HEADLAND / TAN_HEAD
FRONT_DEPTH = RUNUP_DEPTH = WET_DEPTH = 1.0  # m, as parsph.scenes.lituya
RECEDE_S = 2.0
GAUGE_X = 885.0
DRAG = Lituya.defaults["drag"]  # 1/m, the scene's front form drag


def bed(x: np.ndarray) -> np.ndarray:
    return np.maximum(np.maximum(-TAN_SLIDE * x, -DEPTH), -DEPTH + (x - X_TOE) * TAN_HEAD)


def slope(x: np.ndarray) -> np.ndarray:
    """The gradient of the active branch of :func:`bed`."""
    a, b = -TAN_SLIDE * x, np.full_like(x, -DEPTH)
    c = -DEPTH + (x - X_TOE) * TAN_HEAD
    return np.where(c > np.maximum(a, b), TAN_HEAD, np.where(a >= b, -TAN_SLIDE, 0.0))


def grid(
    dx: float, order: int = 2, drag: float = DRAG, delta: float = 24.0, pore: bool = True
) -> TwoLayerGrid:
    """The slide at launch and the still basin on cells of ``dx``."""
    nl, nr = int(round(-X_LEFT / dx)), int(round(X_RIGHT / dx))
    g = TwoLayerGrid(
        -nl * dx, nl + nr, dx, bed, slope, RHO_W / RHO_S, delta, pore=pore, drag=drag,
        right_wall=True, order=order,
    )  # fmt: skip
    lo = -(AREA / THICK) * COS_SLIDE
    g.hs = g.cell_average(lambda x: np.where((x >= lo) & (x <= 0.0), THICK / COS_SLIDE, 0.0))
    g.qs = g.hs * SPEED * COS_SLIDE
    g.hw = np.where(g.x >= 0.0, np.maximum(-g.Z, 0.0), 0.0)
    return g


def energy(g: TwoLayerGrid) -> float:
    """Kinetic (along-bed for the soil) and potential energy, J per metre of width."""
    uw, us = g.speeds()
    e = 0.5 * RHO_S * g.hs * us**2 / g.kappa + 0.5 * RHO_W * g.hw * uw**2
    e += RHO_S * G * g.hs * (g.Z + 0.5 * g.hs) + RHO_W * G * g.hw * (g.Z + g.hs + 0.5 * g.hw)
    return float(np.sum(e)) * g.dx


def front(g: TwoLayerGrid) -> tuple[float, float]:
    """(x, along-slope speed) of the 1 m deep soil front."""
    deep = np.flatnonzero(g.hs >= FRONT_DEPTH)
    if len(deep) == 0:
        return -math.inf, 0.0
    i = deep[-1]
    return float(g.x[i]), float(abs(g.qs[i] / g.hs[i]) / math.sqrt(g.kappa[i]))


def run(
    dx: float, order: int = 2, drag: float = DRAG, t_after: float = 40.0, pore: bool = True
) -> dict:
    """One run to ``t_after`` s after impact: the metrics row."""
    g = grid(dx, order, drag, pore=pore)
    v0 = (g.hs.sum(), g.hw.sum())
    e0 = e_min = energy(g)
    growth = 0.0
    basin = (g.x >= 0.0) & (g.x <= WIDTH)
    head = g.x > WIDTH
    jg = int(np.searchsorted(g.x, GAUGE_X)) - 1
    ag = (GAUGE_X - g.x[jg]) / dx
    t_imp = impact = None
    prev = (0.0, *front(g))
    wave = runup = gauge = (-math.inf, math.nan)
    arrived = receded = False
    low_since = None
    hs_max = 0.0
    t0 = time.perf_counter()
    t_end = math.inf
    while g.t < t_end:
        g.step(min(t_end, g.t + 1.0))
        x1, w1 = front(g)
        tp, xp, wp = prev
        if t_imp is None and xp < 0.0 <= x1:
            a = -xp / (x1 - xp) if x1 > xp else 1.0
            t_imp, impact = tp + a * (g.t - tp), wp + a * (w1 - wp)
            t_end = t_imp + t_after
        prev = (g.t, x1, w1)
        ti = t_imp if t_imp is not None else math.inf
        eta = g.Z + g.hs + g.hw
        wet = g.hw >= WET_DEPTH
        top = float(eta[wet & basin].max(initial=-math.inf))
        up = float(g.Z[wet & head].max(initial=-math.inf))
        arrived = arrived or up > -math.inf
        if top > wave[0] and not arrived:
            wave = (top, g.t - ti)
        if up > runup[0] and not receded:
            runup = (up, g.t - ti)
        if runup[0] > 0.0 and up < 0.5 * runup[0]:
            low_since = g.t if low_since is None else low_since
            receded = receded or g.t - low_since >= RECEDE_S
        else:
            low_since = None
        eg = (1.0 - ag) * eta[jg] + ag * eta[jg + 1]
        if eg > gauge[0]:
            gauge = (float(eg), g.t - ti)
        e = energy(g)
        growth = max(growth, e - e_min)
        e_min = min(e_min, e)
        hs_max = max(hs_max, float(g.hs.max()))
    return {
        "dx_m": dx,
        "order": order,
        "drag": drag,
        "pore": pore,
        "t_after_s": t_after,
        "impact_velocity_mps": impact,
        "max_wave_height_m": wave[0],
        "t_max_wave_s": wave[1],
        "wave_height_885m_m": gauge[0],
        "t_wave_885m_s": gauge[1],
        "runup_m": runup[0],
        "t_runup_s": runup[1],
        "runup_receded": receded,
        "energy_growth_rel": growth / (e0 - e_min),
        "soil_depth_max_m": hs_max,
        "volume_rel_change": max(abs(g.hs.sum() / v0[0] - 1.0), abs(g.hw.sum() / v0[1] - 1.0)),
        "steps": g.steps,
        "wall_s": time.perf_counter() - t0,
    }


def checks() -> None:
    """A lake at rest over the Lituya bed stays at rest (raise if not)."""
    for order in (1, 2):
        g = grid(2.0, order)
        g.hs[:], g.qs[:] = 0.0, 0.0
        g.hw = np.maximum(-g.Z, 0.0)
        while g.t < 10.0:
            g.step(10.0)
        uw, _ = g.speeds()
        assert np.abs(uw).max() < 1e-12, f"lake at rest moves at {np.abs(uw).max()} m/s"
        print(f"check: lake at rest, order {order}: largest speed {np.abs(uw).max():.1e} m/s")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--grids",
        type=positive_floats,
        default="4,2,1,0.5",
        help="cell sizes, m (0.125 m: 5 min)",
    )
    ap.add_argument("--order", type=int, default=2, choices=(1, 2))
    ap.add_argument("--drag", type=float, default=DRAG, help="m_f, 1/m (lituya's default)")
    ap.add_argument("--t-after", type=positive_float, default=40.0, help="s after impact")
    ap.add_argument("--nopore", action="store_true", help="K_p = kappa^2 under water too")
    ap.add_argument("--checks", action="store_true", help="the lake at rest first")
    add_threads(ap)
    add_out(ap)
    a = ap.parse_args()
    set_threads(a.threads)
    if a.checks:
        checks()
    rows = [run(dx, a.order, a.drag, a.t_after, not a.nopore) for dx in a.grids]
    head = ("dx m", "order", "drag", "impact", "wave", "t s", "885 m", "run-up", "h_s max")
    head += ("wall s",)
    print("{:>6} {:>5} {:>7} {:>7} {:>7} {:>5} {:>7} {:>7} {:>7} {:>7}".format(*head))
    for r in rows:
        print(
            f"{r['dx_m']:6.2f} {r['order']:5d} {r['drag']:7.4f} {r['impact_velocity_mps']:7.1f} "
            f"{r['max_wave_height_m']:7.1f} {r['t_max_wave_s']:5.1f} "
            f"{r['wave_height_885m_m']:7.1f} {r['runup_m']:7.1f} {r['soil_depth_max_m']:7.0f} "
            f"{r['wall_s']:7.1f}"
        )
    # rows written before t_after_s was a column ran to the default 40 s
    key = ("dx_m", "order", "drag", "pore", "t_after_s")
    print(f"wrote {merge_csv(a.out / 'fv_lituya.csv', rows, key, {'t_after_s': 40.0})}")


if __name__ == "__main__":
    main()
