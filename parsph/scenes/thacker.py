"""Thacker's planar oscillation in a paraboloid basin (2D, moving shoreline).

Bed z = -h0 (1 - r^2 / a^2) with a = 1 m, h0 = 0.1 m, centred in the box
[0, 4] x [0, 4] m; the free surface is a tilted plane whose wet disk
circles the basin with period T = 2 pi a / sqrt(2 g h0) = 4.486 s (SWASHES,
Delestre et al. 2013, eta = 0.5).  No walls: the water never reaches the box.
One period is simulated and compared with the exact surface.

Run::

    parsph run thacker
    parsph run thacker --set water.spacing=0.04

Metric ``l1_surface_error_rel``: sum_i A_i |eta_i - eta_s(x_i, T)| / sum_i A_i h(x_i, T)
over the particles (A_i = V_i / h_i), the free-surface error relative to the
mean depth (must be <= 0.05).  About 20 s on a laptop core at the default 0.02 m.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from parsph import exact
from parsph.scenes import BuiltinScene, l1_rel, mass_rel_change

if TYPE_CHECKING:
    from parsph.simulation import Simulation

A, H0, ETA = 1.0, 0.1, 0.5


class Thacker(BuiltinScene):
    name = "thacker"
    summary = "planar surface oscillating in a paraboloid (2D, moving shoreline), one period"
    defaults = {"spacing": 0.02, "periods": 1.0}

    def scene_dict(self, p: dict[str, Any]) -> dict[str, Any]:
        om = np.sqrt(2 * 9.81 * H0) / A
        bed = f"-{H0}*(1 - ((x-2)**2 + (y-2)**2)/{A}**2)"
        surf0 = f"{ETA * H0 / A**2}*(2*(x-2) - {ETA})"
        return {
            "scene": {
                "name": self.name,
                "dim": 2,
                "t_end": p["periods"] * exact.thacker_period(A, H0),
            },
            "terrain": {"extent": [[0.0, 4.0], [0.0, 4.0]], "expr": bed},
            "water": {
                "spacing": p["spacing"],
                "regions": [
                    {
                        "kind": "all",
                        "depth": f"max(0, {surf0} - ({bed}))",
                        "velocity": [0.0, float(ETA * om)],
                    }
                ],
            },
            "gauges": [{"name": "centre", "position": [2.0, 2.0]}],
        }

    def metrics(self, sim: Simulation, state: dict[str, Any]) -> tuple[dict, dict]:
        lay = sim.water
        surf, he, _, _ = exact.thacker_planar(lay.x[:, 0], lay.x[:, 1], sim.t, A, H0, ETA)
        area = lay.V / lay.h
        eta = lay.h + sim.elevation(lay.x)
        err = l1_rel(area, eta, surf, he)
        m = {"l1_surface_error_rel": err, "mass_rel_change": {"water": mass_rel_change(sim, state)}}
        return m, {"l1_surface_error_rel": {"max": 0.05}, "mass_rel_change": {"max": 1e-12}}
