"""Dam breaks on a flat frictionless bed: Ritter (dry) and Stoker (wet).

A reservoir of depth h_l = 1 m on [-10, 0] m is released at t = 0 into a
channel that is dry (``dam-break-dry``, Ritter 1892) or at depth h_r = 0.1 m
(``dam-break-wet``, Stoker 1957, depth ratio 0.1), walls at x = -10 m and
x = 20 m; compared at t = 2 s, before any wave reaches a wall.

Run::

    parsph run dam-break-dry
    parsph run dam-break-wet --set water.spacing=0.01

Metric ``l1_depth_error_rel``: the area-weighted relative L1 error of the
particle depths against the exact depth at the particle positions,
sum_i A_i |h_i - h(x_i, t)| / sum_i A_i h(x_i, t), with particle areas
A_i = V_i / h_i (must be <= 0.03).  About 5 s (dry) and 15 s (wet) on a laptop core.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from parsph import exact
from parsph.scenes import BuiltinScene, l1_rel, mass_rel_change

if TYPE_CHECKING:
    from parsph.simulation import Simulation


class _DamBreak(BuiltinScene):
    h_right = 0.0
    defaults = {"spacing": 0.02, "t_end": 2.0, "h_left": 1.0}

    def scene_dict(self, p: dict[str, Any]) -> dict[str, Any]:
        regions = [{"kind": "box", "lo": [-10.0], "hi": [0.0], "depth": p["h_left"]}]
        if self.h_right > 0:
            regions.append({"kind": "all", "depth": self.h_right * p["h_left"]})
        return {
            "scene": {"name": self.name, "dim": 1, "t_end": p["t_end"]},
            "terrain": {"extent": [[-10.0, 20.0]], "expr": "0"},
            "water": {"spacing": p["spacing"], "regions": regions},
            "walls": [{"points": [[-10.0]]}, {"points": [[20.0]]}],
            "gauges": [{"name": "dam", "position": [0.0]}, {"name": "G5", "position": [5.0]}],
            "params": {"h_left": p["h_left"]},
        }

    def exact_depth(self, sim: Simulation, x: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def metrics(self, sim: Simulation, state: dict[str, Any]) -> tuple[dict, dict]:
        lay = sim.water
        he = self.exact_depth(sim, lay.x[:, 0])
        area = lay.V / lay.h
        err = l1_rel(area, lay.h, he, he)
        m = {"l1_depth_error_rel": err, "mass_rel_change": {"water": mass_rel_change(sim, state)}}
        return m, {"l1_depth_error_rel": {"max": 0.03}, "mass_rel_change": {"max": 1e-12}}

    def exact_profile(self, sim: Simulation) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        x = np.linspace(-10.0, 20.0, 3001)
        return {"exact": (x, self.exact_depth(sim, x))}


class DamBreakDry(_DamBreak):
    name = "dam-break-dry"
    summary = "Ritter dam break on a dry bed, 1D, compared with the exact solution at 2 s"

    def exact_depth(self, sim: Simulation, x: np.ndarray) -> np.ndarray:
        return exact.ritter(x, sim.t, sim.scene.params["h_left"])[0]


class DamBreakWet(_DamBreak):
    name = "dam-break-wet"
    summary = "Stoker dam break on a wet bed (depth ratio 0.1), 1D, exact solution at 2 s"
    h_right = 0.1

    def exact_depth(self, sim: Simulation, x: np.ndarray) -> np.ndarray:
        hl = sim.scene.params["h_left"]
        return exact.stoker(x, sim.t, hl, self.h_right * hl)[0]
