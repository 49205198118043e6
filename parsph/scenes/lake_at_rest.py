"""Lake at rest: still water over a bump must stay still (well-balancedness).

Still water at level 0.5 m (``emerged``: 0.1 m, the bump top is dry, an
island with a wet/dry line at rest) over the bump
Z = max(0, 0.2 - 0.05 (x - 10)^2) on [0, 25] m, walls at both ends, 20 s.
The 2D variant (``dim = 2``) uses the radial bump
Z = max(0, 0.2 - 0.05 ((x - 10)^2 + (y - 2.5)^2)) in the walled box
[0, 25] x [0, 5] m.

Run::

    parsph run lake-at-rest
    parsph run lake-at-rest --set params.emerged=true --set params.dim=2
    mpiexec -n 2 parsph run lake-at-rest

Metrics: ``max_speed`` (largest particle speed over the whole run, m/s) and
``max_surface_deviation`` (largest |Z + h - level| over particles and time, m),
both must stay <= 1e-3.  About 5 s (1D) on a laptop core.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from parsph.scenes import BuiltinScene, mass_rel_change

if TYPE_CHECKING:
    from parsph.simulation import Simulation


class LakeAtRest(BuiltinScene):
    name = "lake-at-rest"
    summary = "still water over a bump (submerged or emerged), 1D or 2D: must stay still"
    defaults = {"dim": 1, "emerged": False, "spacing": 0.05, "spacing_2d": 0.2, "t_end": 20.0}

    def scene_dict(self, p: dict[str, Any]) -> dict[str, Any]:
        level = 0.1 if p["emerged"] else 0.5
        if p["dim"] == 1:
            terrain = {"extent": [[0.0, 25.0]], "expr": "max(0, 0.2 - 0.05*(x-10)**2)"}
            walls = [{"points": [[0.0]]}, {"points": [[25.0]]}]
            spacing = p["spacing"]
        else:
            terrain = {
                "extent": [[0.0, 25.0], [0.0, 5.0]],
                "expr": "max(0, 0.2 - 0.05*((x-10)**2 + (y-2.5)**2))",
            }
            walls = [{"points": [[0.0, 0.0], [25.0, 0.0], [25.0, 5.0], [0.0, 5.0], [0.0, 0.0]]}]
            spacing = p["spacing_2d"]
        return {
            "scene": {"name": self.name, "dim": p["dim"], "t_end": p["t_end"]},
            "terrain": terrain,
            "water": {"spacing": spacing, "regions": [{"kind": "all", "level": level}]},
            "walls": walls,
            "params": {"level": level},
        }

    def start(self, sim: Simulation) -> dict[str, Any]:
        state = super().start(sim)
        state.update(level=sim.scene.params["level"], max_speed=0.0, max_dev=0.0)
        self.on_step(sim, state)
        return state

    def on_step(self, sim: Simulation, state: dict[str, Any]) -> None:
        lay = sim.water
        speed = float(np.sqrt(np.sum(lay.v**2, axis=1)).max(initial=0.0))
        dev = float(np.abs(lay.h + sim.elevation(lay.x) - state["level"]).max(initial=0.0))
        state["max_speed"] = max(state["max_speed"], sim.seam.max(speed))
        state["max_dev"] = max(state["max_dev"], sim.seam.max(dev))

    def metrics(self, sim: Simulation, state: dict[str, Any]) -> tuple[dict, dict]:
        m = {
            "max_speed": state["max_speed"],
            "max_surface_deviation": state["max_dev"],
            "mass_rel_change": {"water": mass_rel_change(sim, state)},
        }
        ref = {
            "max_speed": {"max": 1e-3},
            "max_surface_deviation": {"max": 1e-3},
            "mass_rel_change": {"max": 1e-12},
        }
        return m, ref
