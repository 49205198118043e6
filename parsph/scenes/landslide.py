"""Dry landslides with exact solutions: a sliding layer and Mangeney's granular dam break.

Both are 1D Coulomb layers on a uniform slope of angle theta, in parsph's
convention (README, "Slopes"): horizontal coordinate x, bed Z = -x tan(theta),
vertical depth h.  A slope-aligned solution (coordinate s along the bed,
normal thickness h_n, along-slope speed u_s) maps to it by

    x = s cos(theta),   h = h_n / cos(theta),   v = u_s cos(theta),

and the model (gravity projected with kappa = cos^2 theta) is exact for a
uniform layer on a uniform slope.

``sliding-layer``: a layer of normal thickness 0.1 m over s in [5, 25] m /
cos(theta) with 2 m tapered ends.  With delta < theta (default 30 / 20 deg)
it accelerates along the slope at g (sin theta - cos theta tan delta); metric
``acceleration_rel_error``: the mean along-slope acceleration u_s / t of the
particles in the middle third (never reached by the expansion waves of the
ends) against that value, <= 0.01.  With delta >= theta (``--set
params.delta=35``) the layer stays at rest: metric ``max_speed`` over 10 s,
<= 1e-10 m/s.

``granular-dam-break``: Mangeney et al. (2000): a reservoir of normal
thickness h0 = 1 m on s in [-10, 0] m released on a 30 deg slope with delta =
20 deg, compared at t = 1 s with the exact solution (:func:`parsph.exact.mangeney`).
The reservoir is finite: its back edge sends an expansion wave downslope
whose head is at s_b = -10 + c0 t + m t^2 / 2; the metric is taken over the
particles ahead of s_b + 0.5 m, which the infinite-reservoir solution
describes.  Metric ``l1_depth_error_rel`` = sum A |h_n - h_n,exact| / sum A
h_n,exact over those particles, <= 0.05.

Run::

    parsph run sliding-layer
    parsph run sliding-layer --set params.delta=35
    parsph run granular-dam-break --set soil.spacing=0.01
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from parsph import exact
from parsph.scenes import BuiltinScene, l1_rel, masses

if TYPE_CHECKING:
    from parsph.simulation import Simulation

G = 9.81


def _slope_scene(name, p, s_lo, s_hi, s_ext, depth, t_end):
    th = math.radians(p["theta"])
    c = math.cos(th)
    return {
        "scene": {"name": name, "dim": 1, "t_end": t_end},
        "terrain": {"extent": [[s_ext[0] * c, s_ext[1] * c]], "expr": f"-{math.tan(th)!r}*x"},
        "soil": {
            "spacing": p["spacing"],
            "density": 2000.0,
            "rheology": {"law": "coulomb", "delta": p["delta"]},
            "regions": [{"kind": "box", "lo": [s_lo * c], "hi": [s_hi * c], "depth": depth}],
        },
        "params": {"theta": p["theta"], "delta": p["delta"]},
    }


class SlidingLayer(BuiltinScene):
    name = "sliding-layer"
    summary = "Coulomb layer on a uniform slope: exact acceleration (delta < theta) or rest"
    defaults = {"theta": 30.0, "delta": 20.0, "spacing": 0.02, "thickness": 0.1, "t_end": 0.0}

    def scene_dict(self, p: dict[str, Any]) -> dict[str, Any]:
        c = math.cos(math.radians(p["theta"]))
        hv = p["thickness"] / c
        lo, hi, taper = 5.0 * c, 25.0 * c, 2.0 * c
        depth = f"{hv!r}*max(0, min(1, (x - {lo!r})/{taper!r}, ({hi!r} - x)/{taper!r}))"
        moving = p["delta"] < p["theta"]
        t_end = p["t_end"] if p["t_end"] > 0 else (1.0 if moving else 10.0)
        return _slope_scene(self.name, p, 5.0, 25.0, (0.0, 40.0), depth, t_end)

    def exact_acceleration(self, sim: Simulation) -> float:
        th, de = (math.radians(sim.scene.params[k]) for k in ("theta", "delta"))
        return G * (math.sin(th) - math.cos(th) * math.tan(de))

    def start(self, sim: Simulation) -> dict[str, Any]:
        state = super().start(sim)
        state["max_speed"] = 0.0
        state["x0"] = sim.all_sorted("soil", "x")[:, 0]  # gid order, as the end state
        return state

    def on_step(self, sim: Simulation, state: dict[str, Any]) -> None:
        speed = float(np.abs(sim.soil.v).max(initial=0.0))
        state["max_speed"] = max(state["max_speed"], sim.seam.max(speed))

    def metrics(self, sim: Simulation, state: dict[str, Any]) -> tuple[dict, dict]:
        lay = sim.soil.sort_by_gid()  # the order of state["x0"]
        m = {"mass_rel_change": masses(sim, state), "max_speed": state["max_speed"]}
        ref = {"mass_rel_change": {"max": 1e-12}}
        th = math.radians(sim.scene.params["theta"])
        c = math.cos(th)
        m["max_displacement_m"] = float(np.abs(lay["x"][:, 0] - state["x0"]).max()) / c
        if sim.scene.params["delta"] < sim.scene.params["theta"]:
            s0 = state["x0"] / c
            mid = (s0 > 5.0 + 20.0 / 3.0) & (s0 < 25.0 - 20.0 / 3.0)
            a_num = float(np.mean(lay["v"][mid, 0] / c)) / sim.t
            a_ex = self.exact_acceleration(sim)
            m["acceleration_mps2"] = a_num
            m["acceleration_exact_mps2"] = a_ex
            m["acceleration_rel_error"] = abs(a_num - a_ex) / abs(a_ex)
            ref["acceleration_rel_error"] = {"max": 0.01}
        else:
            ref["max_speed"] = {"max": 1e-10}
        return m, ref


class GranularDamBreak(BuiltinScene):
    name = "granular-dam-break"
    summary = "Mangeney et al. (2000) granular dam break on a 30 deg incline, exact at 1 s"
    defaults = {"theta": 30.0, "delta": 20.0, "spacing": 0.02, "h0": 1.0, "t_end": 1.0}
    S_BACK = -10.0

    def scene_dict(self, p: dict[str, Any]) -> dict[str, Any]:
        c = math.cos(math.radians(p["theta"]))
        return _slope_scene(
            self.name, p, self.S_BACK, 0.0, (-12.0, 14.0), p["h0"] / c, p["t_end"]
        ) | {"params": {"theta": p["theta"], "delta": p["delta"], "h0": p["h0"]}}

    def exact_thickness(self, sim: Simulation, s: np.ndarray) -> np.ndarray:
        pr = sim.scene.params
        return exact.mangeney(s, sim.t, pr["h0"], pr["theta"], pr["delta"])[0]

    def metrics(self, sim: Simulation, state: dict[str, Any]) -> tuple[dict, dict]:
        pr = sim.scene.params
        th = math.radians(pr["theta"])
        c = math.cos(th)
        lay = sim.soil
        s = lay.x[:, 0] / c
        hn = lay.h * c
        c0 = math.sqrt(G * pr["h0"] * c)
        mm = G * (math.sin(th) - c * math.tan(math.radians(pr["delta"])))
        s_b = self.S_BACK + c0 * sim.t + 0.5 * mm * sim.t**2
        sel = s > s_b + 0.5
        he = self.exact_thickness(sim, s[sel])
        area = lay.V[sel] / lay.h[sel]
        err = l1_rel(area, hn[sel], he, he)
        m = {"l1_depth_error_rel": err, "mass_rel_change": masses(sim, state)}
        return m, {"l1_depth_error_rel": {"max": 0.05}, "mass_rel_change": {"max": 1e-12}}

    def exact_profile(self, sim: Simulation) -> dict[str, tuple[np.ndarray, np.ndarray]] | None:
        pr = sim.scene.params
        c = math.cos(math.radians(pr["theta"]))
        s = np.linspace(-12.0, 14.0, 2601)
        hn = self.exact_thickness(sim, s)
        x = s * c
        z = -math.tan(math.radians(pr["theta"])) * x
        return {"exact (Mangeney 2000)": (x, z + hn / c)}
