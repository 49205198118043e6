"""Energy of a dry slide through a V-valley, for the three ways the soil meets a bed.

``bed`` is ``horizontal`` (the particles keep their horizontal velocity over a
change of slope: ``follow_bed = false``), ``follow`` (the default,
``follow_bed``: turned onto the new bed, inelastic at concave kinks) or
``curvature`` (``soil.curvature``: the bed smoothed and its centripetal push).

A Coulomb layer (delta = 10 deg, 1 m long, 5 cm or 30 cm deep) released from
rest on a 45 deg slope runs over a 2 m flat floor and up a 40 deg slope and
back (1D, walls far away).  The total energy per unit density may only fall:
the table gives its largest rise above the running minimum relative to the
energy released, for two potential energies, the vertical column's
:math:`\\sum V (|w|^2/2 + g (Z + h/2))` and the model's (Savage-Hutter, the
column normal to the bed) :math:`\\sum V (|w|^2/2 + g (Z + \\kappa h/2))`
(w the along-bed speed), with the wall time.  ``soil_relax`` is the depth
safeguard of ``[numerics]`` (0 by default, 1 in ``lituya``).  Writes
``benchmarks/results/curvature_valley.csv``.

    python benchmarks/curvature_valley.py [--spacing 0.02] [--t-end 4] [--threads 1]
"""

from __future__ import annotations

import argparse
import csv
import math
import time

import numpy as np
from bench_args import add_out, add_threads, positive_float, set_threads

from parsph.scene import SceneError
from parsph.scene_io import scene_from_dict
from parsph.simulation import Simulation


def valley(bed: str, spacing: float, t_end: float, depth: float, relax: float) -> dict:
    t40 = math.tan(math.radians(40.0))
    return {
        "scene": {"name": "valley", "dim": 1, "t_end": t_end},
        "terrain": {"extent": [[-6.0, 8.0]], "expr": f"max(-x, 0.0, (x - 2.0)*{t40!r})"},
        "soil": {
            "spacing": spacing,
            "curvature": bed == "curvature",
            "follow_bed": bed == "follow",
            "rheology": {"law": "coulomb", "delta": 10.0},
            "regions": [{"kind": "box", "lo": [-3.0], "hi": [-2.0], "depth": depth}],
        },
        "numerics": {"soil_relax": relax},
        "walls": [{"points": [[-6.0]]}, {"points": [[8.0]]}],
    }


def energy(sim: Simulation) -> np.ndarray:
    """(column, Savage-Hutter) energy per unit density."""
    s = sim.soil
    k = sim.cos2(s.x)
    base = 0.5 * np.sum(s.v**2, axis=1) / k + sim.g * (sim.surface("soil") - s.h)
    half = 0.5 * sim.g * s.h
    return np.array([np.sum(s.V * (base + half)), np.sum(s.V * (base + k * half))])


def run(bed: str, spacing: float, t_end: float, depth: float, relax: float) -> dict:
    sim = Simulation(scene_from_dict(valley(bed, spacing, t_end, depth, relax)))
    e0 = e_min = energy(sim)
    growth = np.zeros(2)
    t0 = time.perf_counter()
    while sim.t < t_end:
        sim.step(t_end)
        e = energy(sim)
        growth = np.maximum(growth, e - e_min)
        e_min = np.minimum(e_min, e)
    rel = growth / (e0 - e_min)
    return {
        "depth_m": depth,
        "bed": bed,
        "soil_relax": relax,
        "growth_column_rel": float(rel[0]),
        "growth_sh_rel": float(rel[1]),
        "steps": sim.steps,
        "wall_s": time.perf_counter() - t0,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--spacing", type=positive_float, default=0.02)
    ap.add_argument("--t-end", type=positive_float, default=4.0)
    add_threads(ap)
    add_out(ap)
    a = ap.parse_args()
    # one thread, as parsph run: a second one only spins on 50 particles, and on a busy
    # machine the spinning made a 4 s run take 294 s instead of 4 s
    set_threads(a.threads)
    beds = ("horizontal", "follow", "curvature")
    cases = [(d, b, 0.0) for d in (0.05, 0.3) for b in beds]
    cases += [(0.05, b, 1.0) for b in beds[1:]]
    try:
        rows = [run(b, a.spacing, a.t_end, d, x) for d, b, x in cases]
    except SceneError as e:  # e.g. a spacing too coarse for the layer's region
        ap.error(f"argument --spacing: {a.spacing:g} m: {e}")
    head = ("depth m", "bed", "relax", "column", "SH", "steps", "wall s")
    print("{:>7} {:>10} {:>5} {:>8} {:>8} {:>7} {:>7}".format(*head))
    for r in rows:
        print(
            f"{r['depth_m']:7.2f} {r['bed']:>10} {r['soil_relax']:5.1f} "
            f"{r['growth_column_rel']:8.4f} {r['growth_sh_rel']:8.4f} "
            f"{r['steps']:7d} {r['wall_s']:7.1f}"
        )
    a.out.mkdir(parents=True, exist_ok=True)
    out = a.out / "curvature_valley.csv"
    with open(out, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
