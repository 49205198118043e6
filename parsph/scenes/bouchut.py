"""Landslide impinging a lake (Fernández-Nieto, Bouchut et al. 2008; seed Table 1).

A 10 m channel, bed b(x) = 1 - x/5 on 0 <= x <= 5 and 0 beyond (slope
11.31 deg); soil h_s = (0.7 - b)/cos^2(theta) on 1.5 <= x <= 2.5 (seed eq. 33),
water h_w = (0.4 - b)/cos^2(theta) on 3 <= x <= 5 and 0.4 m beyond (eq. 34), both
taken as parsph's vertical depths at horizontal x (the seed's model, like
parsph, is written in horizontal coordinates); density ratio r = 0.2 as the
seed states it (soil density 5000 kg/m^3), Coulomb friction delta = 10 deg, no
interfacial drag; 300 soil particles (spacing 0.0033 m) and 0.02 m water
spacing as in the seed.  The water's depth safeguard ``numerics.water_relax``
is on (README "Stiff-impact safeguards"): at water spacings of 0.01 m and
finer a stranded shoreline particle on the slope behind the slide is squeezed
into a column 0.2 mm wide and 0.47 m deep near t = 2.3 s, and without it the
step falls from 1.3e-3 s to 3e-5 s (a 4 s run takes over 14 minutes instead
of 18 s).  At the seed's spacings it moves the metrics in the fifth digit.

The right end is absorbing, as in the paper: an open line at x = ``length``
(10 m) with the lake's still-water level 0.4 m (:mod:`parsph.open_boundaries`).
``params.right_end=wall`` puts a wall there instead; with ``length`` = 30 m a
wave leaving x = 5 at sqrt(g 0.4) ~ 2 m/s needs about 25 s to come back, so
nothing reflected reaches the measured region during the run (the set-up used
before the absorbing boundary existed, kept for comparison).

Metrics (definitions; the seed does not state them):

* ``runout_m``: the horizontal distance travelled by the soil front, x_f(t_end)
  - x_f(0), where the front x_f is the largest x of a soil particle at least
  1 mm deep, after the front has stopped (``t_end`` = 4 s, the front stops near
  3 s; ``soil_max_speed_end`` is the largest soil speed left, in the deposit
  under the water); reference 4.18 m (Bouchut et al.),
  within 3 %.  ``front_final_m`` is the front position itself;
  ``runout_rel_error`` is :math:`|runout - 4.18| / 4.18`.
* ``max_wave_height_3s_m``: the highest free-surface elevation
  eta = Z + h_s + h_w over the water particles in the lake, x >= 3 m (where the
  water stood at rest), at t = 3 s (linear in time between the two steps
  around 3 s); reference 0.439 m, within 1 %.  Water above the still-water
  shoreline is run-up on the beach, not the wave: at water spacings of
  0.0025 m and finer a film 2 mm deep at x = 2.7 m is the highest water
  there (0.485 m at 3 s), while the crest is at x = 9 m.  The highest particle
  is taken, not a surface interpolated over the kernels, so particle noise
  counts: at 0.00125 m one of two water particles at the same x = 3.17 m over
  the deposit stands at 0.436 m, its partner at 0.385 m (CHANGELOG);
  ``wave_rel_error`` is :math:`|\\eta_{max} - 0.439| / 0.439`.
* ``max_wave_height_3s_smooth_m`` (reported, not asserted): the same, of the
  surface interpolated over the kernels (:meth:`parsph.simulation.Simulation.sample`,
  Shepard) every 5 mm on x >= 3 m, sampled over the last three steps before 3 s
  and taken linear in time to 3 s: a single particle's noise does not set it.
* ``non_hyperbolic_volume_max``, ``t_non_hyperbolic_volume_max_s`` and
  ``interface_growth_max_mps``: where the two-layer system is not hyperbolic
  (:func:`parsph.scenes.hyperbolicity_start`; reported, not asserted).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from parsph.scenes import (
    BuiltinScene,
    check_ranges,
    hyperbolicity_metrics,
    hyperbolicity_start,
    hyperbolicity_update,
    masses,
    positive,
)

if TYPE_CHECKING:
    from parsph.simulation import Simulation

COS2 = 1.0 / (1.0 + 0.2**2)  # cos^2 of the 1:5 slope (11.31 deg)
SHORE = 3.0  # m, the still-water shoreline: b(3) = 0.4
FRONT_DEPTH = 1e-3
PROFILE_DX = 0.005  # m, where the interpolated surface is sampled
RUNOUT_REF = 4.18  # m, Bouchut et al. 2008 (seed Table 1)
WAVE_REF = 0.439  # m, the same


class BouchutLake(BuiltinScene):
    name = "bouchut-lake"
    summary = "landslide impinging a lake (Bouchut et al. 2008, seed Table 1), two layers, 1D"
    defaults = {
        "soil_spacing": 0.0033,
        "water_spacing": 0.02,
        "delta": 10.0,
        "r": 0.2,
        "length": 10.0,
        "right_end": "open",
        "t_end": 4.0,
        "drag": 0.0,
    }

    # (the allowed range in words, the test) of each numeric parameter
    RANGES = {
        "soil_spacing": ("> 0 m", positive),
        "water_spacing": ("> 0 m", positive),
        "delta": ("in [0, 90) degrees", lambda v: 0 <= v < 90),
        "r": ("in (0, 1) (water / soil density: the soil is the heavier)", lambda v: 0 < v < 1),
        "length": ("> 8 m (the lake reaches from x = 5 m, gauges at 6 and 8 m)", lambda v: v > 8),
        "t_end": ("> 0 s", positive),
        "drag": (">= 0", lambda v: v >= 0),
    }

    def _check(self, p: dict[str, Any]) -> None:
        from parsph.scene import SceneError

        if p["right_end"] not in ("open", "wall"):
            raise SceneError("params.right_end", "must be 'open' or 'wall'")
        check_ranges(p, self.RANGES)

    def scene_dict(self, p: dict[str, Any]) -> dict[str, Any]:
        self._check(p)
        bed = "max(0, 1 - x/5)"
        c2 = repr(COS2)
        return {
            "scene": {"name": self.name, "dim": 1, "t_end": p["t_end"]},
            "numerics": {"water_relax": 1.0},
            "terrain": {"extent": [[0.0, p["length"]]], "expr": bed},
            "soil": {
                "spacing": p["soil_spacing"],
                "density": 1000.0 / p["r"],
                "drag": p["drag"],
                "rheology": {"law": "coulomb", "delta": p["delta"]},
                "regions": [
                    {"kind": "box", "lo": [1.5], "hi": [2.5], "depth": f"(0.7 - {bed})/{c2}"}
                ],
            },
            "water": {
                "spacing": p["water_spacing"],
                "regions": [
                    {"kind": "box", "lo": [3.0], "hi": [5.0], "depth": f"(0.4 - {bed})/{c2}"},
                    {"kind": "box", "lo": [5.0], "hi": [p["length"]], "depth": 0.4},
                ],
            },
            "walls": [{"points": [[0.0]]}]
            + ([{"points": [[p["length"]]]}] if p["right_end"] == "wall" else []),
            "open": [{"points": [[p["length"]]], "level": 0.4}] if p["right_end"] == "open" else [],
            "gauges": [{"name": "x6", "position": [6.0]}, {"name": "x8", "position": [8.0]}],
        }

    @staticmethod
    def front(sim: Simulation) -> float:
        lay = sim.soil
        deep = lay.h >= FRONT_DEPTH
        return sim.seam.max(float(lay.x[deep, 0].max(initial=-math.inf)))

    def start(self, sim: Simulation) -> dict[str, Any]:
        state = super().start(sim)
        state.update(
            front0=self.front(sim),
            wave3=None,
            prev=(sim.t, self._eta_max(sim)),
            wave3_smooth=None,
            prev_smooth=None,
            hyperbolicity=hyperbolicity_start(sim),
        )
        return state

    @staticmethod
    def _eta_max(sim) -> float:
        """Highest free surface over the water in the lake (x >= ``SHORE``)."""
        lake = sim.water.x[:, 0] >= SHORE
        return sim.seam.max(float(sim.surface("water")[lake].max(initial=-math.inf)))

    @staticmethod
    def _eta_max_smooth(sim) -> float:
        """Highest free surface over the lake, interpolated over the kernels
        (:meth:`Simulation.sample`, Shepard) every ``PROFILE_DX`` on x >= ``SHORE``.
        Collective."""
        xs = np.arange(SHORE, sim.extent[0][1] + 0.5 * PROFILE_DX, PROFILE_DX)
        eta = sim.sample(xs[:, None], "water")[:, 0]
        return float(np.nanmax(eta)) if np.isfinite(eta).any() else -math.inf

    def on_step(self, sim: Simulation, state: dict[str, Any]) -> None:
        t0, e0 = state["prev"]
        e1 = self._eta_max(sim)
        if state["wave3"] is None and t0 < 3.0 <= sim.t:
            state["wave3"] = e0 + (e1 - e0) * (3.0 - t0) / (sim.t - t0)
        state["prev"] = (sim.t, e1)
        # the same, of the interpolated surface: sampled only over the last few
        # steps before 3 s (the same on every rank: t and dt are global)
        if state["wave3_smooth"] is None and sim.t >= 3.0 - 3.0 * sim.dt:
            s1 = self._eta_max_smooth(sim)
            prev = state["prev_smooth"]
            if sim.t >= 3.0 and prev is not None and prev[0] == t0 < 3.0:
                state["wave3_smooth"] = prev[1] + (s1 - prev[1]) * (3.0 - t0) / (sim.t - t0)
            elif sim.t >= 3.0:
                state["wave3_smooth"] = math.nan  # the step before 3 s was not sampled
            state["prev_smooth"] = (sim.t, s1)
        hyperbolicity_update(sim, state["hyperbolicity"])

    def metrics(self, sim: Simulation, state: dict[str, Any]) -> tuple[dict, dict]:
        front = self.front(sim)
        speed = sim.seam.max(float(np.abs(sim.soil.v).max(initial=0.0)))
        runout = front - state["front0"]
        m = {
            "runout_m": runout,
            "runout_rel_error": abs(runout - RUNOUT_REF) / RUNOUT_REF,
            "front_final_m": front,
            "soil_max_speed_end": speed,
            "mass_rel_change": masses(sim, state),
            **hyperbolicity_metrics(state["hyperbolicity"]),
        }
        ref = {
            "runout_m": {"value": RUNOUT_REF, "rel_tol": 0.03},
            "mass_rel_change": {"max": 1e-12},
        }
        if state["wave3"] is not None:
            m["max_wave_height_3s_m"] = state["wave3"]
            m["wave_rel_error"] = abs(state["wave3"] - WAVE_REF) / WAVE_REF
            ref["max_wave_height_3s_m"] = {"value": WAVE_REF, "rel_tol": 0.01}
        if state.get("wave3_smooth") is not None:  # reported, not asserted
            m["max_wave_height_3s_smooth_m"] = state["wave3_smooth"]
        return m, ref
