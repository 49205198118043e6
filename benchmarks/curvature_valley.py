"""Energy of a dry slide through a V-valley, with and without ``soil.curvature``.

A thin Coulomb layer (delta = 10 deg, 5 cm deep, 1 m long) released from rest on
a 45 deg slope runs over a 2 m flat floor and up a 40 deg slope (1D, walls far
away).  The total energy :math:`\\sum V (|w|^2/2 + g z_c)` per unit density
(w the along-bed speed) may only fall; the table gives its largest rise above
the running minimum relative to the energy released, with the wall time.
Writes ``benchmarks/results/curvature_valley.csv``.

    python benchmarks/curvature_valley.py [--spacing 0.02] [--t-end 4]
"""

from __future__ import annotations

import argparse
import csv
import math
import time
from pathlib import Path

import numpy as np

from parsph.scene_io import scene_from_dict
from parsph.simulation import Simulation


def valley(curvature: bool, spacing: float, t_end: float) -> dict:
    t40 = math.tan(math.radians(40.0))
    return {
        "scene": {"name": "valley", "dim": 1, "t_end": t_end},
        "terrain": {"extent": [[-6.0, 8.0]], "expr": f"max(-x, 0.0, (x - 2.0)*{t40!r})"},
        "soil": {
            "spacing": spacing,
            "curvature": curvature,
            "rheology": {"law": "coulomb", "delta": 10.0},
            "regions": [{"kind": "box", "lo": [-3.0], "hi": [-2.0], "depth": 0.05}],
        },
        "walls": [{"points": [[-6.0]]}, {"points": [[8.0]]}],
    }


def energy(sim: Simulation) -> float:
    s = sim.soil
    w2 = np.sum(s.v**2, axis=1) / sim.cos2(s.x)
    zc = sim.surface("soil") - 0.5 * s.h
    return float(np.sum(s.V * (0.5 * w2 + sim.g * zc)))


def run(curvature: bool, spacing: float, t_end: float) -> dict:
    sim = Simulation(scene_from_dict(valley(curvature, spacing, t_end)))
    e0 = e_min = energy(sim)
    growth = 0.0
    t0 = time.perf_counter()
    while sim.t < t_end:
        sim.step(t_end)
        e = energy(sim)
        growth = max(growth, e - e_min)
        e_min = min(e_min, e)
    return {
        "curvature": curvature,
        "energy_growth_rel": growth / (e0 - e_min),
        "steps": sim.steps,
        "wall_s": time.perf_counter() - t0,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--spacing", type=float, default=0.02)
    ap.add_argument("--t-end", type=float, default=4.0)
    a = ap.parse_args()
    rows = [run(c, a.spacing, a.t_end) for c in (False, True)]
    print(f"{'curvature':>9} {'energy growth':>14} {'steps':>7} {'wall s':>7}")
    for r in rows:
        c, e = str(r["curvature"]), r["energy_growth_rel"]
        print(f"{c:>9} {e:14.4f} {r['steps']:7d} {r['wall_s']:7.1f}")
    out = Path(__file__).parent / "results" / "curvature_valley.csv"
    with open(out, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
