"""Lituya Bay 1958: the Gilbert Inlet cross-section of Fritz (2001), at prototype scale.

A 1D depth-integrated section along the slide axis (x horizontal, metres;
x = 0 is the still-water line on the slide side, the impact point; the
experiment's distances and times are measured from it and from the impact).

Geometry (Fritz 2001; Fritz, Hager & Minor 2001, Science of Tsunami Hazards
19(1); seed Figs. 6 and 9), with where each number comes from:

* water depth ``depth`` = 122 m, still-water level 0 (Fritz 2001);
* slide slope ``slide_slope`` = 45 deg above and below water down to the
  floor at x = 122 m (the experiment's slide ramp, Fritz 2001);
* a flat floor to the headland toe, then the headland (run-up) slope
  ``headland_slope`` = 40 deg up to ``top`` = 800 m, above the 524 m trimline.
  The 40 deg and the shoreline-to-shoreline distance ``width`` = 1350 m are
  *reconstructed*, not published numbers we could check: the seed's Fig. 6 and
  the Gilbert Inlet map (about 1.3-1.4 km from the slide's shore to the spur
  ridge along the slide axis, on which the 524 m run-up lies); the sensitivity
  script varies both;
* slide: the experiment's impact characteristics (Fritz 2001; Fritz, Hager & Minor 2001):
  thickness s = 92 m (normal to the slope), volume 30.6e6 m^3 over a width of
  823 m, i.e. 37 180 m^2 per metre of width, so a block 404 m long along the
  slope; granular, bulk density 1610 kg/m^3 (r = 0.62), dynamic basal friction
  24 deg (Coulomb), no pore pressure;
* release (``release``): "launch" (default) reproduces the experiment, where a
  pneumatic generator controlled the impact: the block starts with its front at
  the still-water line (``release_elevation`` = 0) moving down the slope at the
  measured impact speed ``release_speed`` = 110 m/s.  No slide released from
  rest can reach 110 m/s under 24 deg friction on a 45 deg slope from the
  source area (it would need a centroid drop of 1110 m; the source reaches
  914 m), which is why the experiment drove it.  "rest" releases the block from
  rest with its front at ``release_elevation`` (the prototype fall: the
  impact speed is then a prediction of the model, see the sensitivity table);
* interfacial drag ``drag`` = m_f = 0.00170 1/m (Landslide-HySEA's form, README
  "Soil layer"): the form drag of the slide's front face with C_D = 1 spread over
  its length, tau = (1/2) rho_w C_D |dv| dv s / L_s (s = 92 m, L_s = 404 m),
  written as S = m_f h_w h_s / (h_s + r h_w) |dv| dv = tau / rho_w with the
  inlet's depth h_w = 122 m and h_s = s: m_f = C_D s (h_s + r h_w) /
  (2 L_s h_w h_s), r = 1000/1610 (:func:`form_drag`, evaluated with the
  experiment's numbers; ``params.thickness``, ``depth`` or ``density`` set
  otherwise leave it as it is).  Until 2026-12-25 the scene used 0.0016, an
  arithmetic slip in evaluating this formula (row ``drag0.0016`` of the
  sensitivity table).  Not fitted to the measured numbers (the sensitivity
  script shows what other values do);
* numerics for a Froude-3 impact (README, "Numerical method"): Monaghan's
  quadratic viscosity beta = 2, and the soil and water depth safeguards
  ``soil_relax`` / ``water_relax`` = 1;
* three settings that keep the energy from rising (README, "Lituya Bay"):
  ``soil.follow_bed`` (the slide turned onto the bed where its slope changes, a
  perfectly inelastic impact at the headland toe, instead of gaining 70 % of its
  kinetic energy there), ``numerics.water_relax_inside`` (a water depth above its
  summation depth relaxes to it inside the water: the backwash at the foot of a
  steep slope no longer compresses its continuity depths away from the
  particles' spacing) and ``numerics.stretch_cap`` = 4 (a film particle's
  smoothing length grows to at most 4 seeding lengths).  Chosen because the
  energy must not rise, not for the five numbers (the sensitivity table
  switches each off).

All boundaries are walls.  Times in the metrics are measured from the impact
(the moment the slide front reaches x = 0).

Metrics (how they are measured):

* ``impact_velocity_mps``: along-slope speed |v| / cos(theta) of the slide
  front (the soil particle of largest x at least ``FRONT_DEPTH`` = 1 m deep)
  at the step where it reaches x = 0 (linear in time between the two steps
  around it); reference 110 m/s (Fritz 2001), within 15 %;
* ``max_wave_height_m`` and ``t_max_wave_s``: highest free surface above the
  still-water level over the water between the two shorelines (0 <= x <=
  ``width``, particles at least 1 m deep) until the generated wave reaches the
  headland (the first water on its slope), and its time after impact;
  references "> 200 m" and 11 s (reported, not asserted);
* ``wave_height_885m_m``: highest free surface above still water at x = 885 m
  (Shepard interpolation of the water surface each step, as a gauge);
  reference 152 m (seed Table 2), within 15 %;
* ``runup_m``: highest terrain elevation under a water particle at least
  ``RUNUP_DEPTH`` = 1 m deep on the headland slope (x > ``width``) during the
  primary wave's run-up (until its tongue has stayed below half that height
  for 2 s; Fritz's trimline is the primary wave's); reference 524 m, within
  15 %.  ``runup_any_time_m`` is the same over the whole run (later sloshing
  included);
* ``energy_growth_rel``: the largest rise of the total energy
  E = sum rho V (|w|^2/2 + g z_c) (w the along-bed speed, z_c the particle's
  column centre) above its running minimum, relative to E(0) - E_min (the
  energy released so far); ``kinetic_energy_end_rel``, the kinetic energy at
  the end over its maximum (how close the basin is to rest at ``t_end`` =
  240 s); ``mass_rel_change`` per layer;
* ``non_hyperbolic_volume_max``, ``t_non_hyperbolic_volume_max_s`` (after impact)
  and ``interface_growth_max_mps``: where the two-layer system is not hyperbolic
  (:func:`parsph.scenes.hyperbolicity_start`; reported, not asserted).

``lituya-open`` and ``lituya-flat`` (seed Fig. 9, cases A and B): friction
31 deg, the headland removed: an absorbing boundary at the headland toe
(case A) or a flat floor continued to ``flat_length`` (case B); a gauge at
``gauge_x`` = 885 m.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from parsph.scenes import (
    BuiltinScene,
    hyperbolicity_metrics,
    hyperbolicity_start,
    hyperbolicity_update,
    masses,
    particle_energies,
)

if TYPE_CHECKING:
    from pathlib import Path

    from parsph.simulation import Simulation

G = 9.81
FRONT_DEPTH = 1.0
RUNUP_DEPTH = 1.0
WET_DEPTH = 1.0
RECEDE_S = 2.0
SLIDE_AREA = 30.6e6 / 823.0  # m^2 per metre of width
RHO_WATER = 1000.0  # kg/m^3, the scenes' water


def form_drag(thickness: float, depth: float, density: float, c_d: float = 1.0) -> float:
    """Interfacial drag coefficient m_f (1/m) of the slide's front-face form drag.

    The front face, ``thickness`` s high, pushes the water with the stress
    tau = (1/2) rho_w C_D |dv| dv s / L_s spread over the slide's length
    L_s = ``SLIDE_AREA`` / s.  Written in Landslide-HySEA's form
    S = m_f h_w h_s / (h_s + r h_w) |dv| dv = tau / rho_w (README "Soil layer")
    with h_s = s, h_w = ``depth`` and r = rho_w / ``density``:

        m_f = C_D s (h_s + r h_w) / (2 L_s h_w h_s).

    The experiment's numbers (s = 92 m, h_w = 122 m, 1610 kg/m^3) give 0.00170 1/m.
    """
    length = SLIDE_AREA / thickness
    r = RHO_WATER / density
    return c_d * thickness * (thickness + r * depth) / (2.0 * length * depth * thickness)


PROFILE_TIMES = (0.0, 5.0, 10.0, 20.0, 30.0, 40.0)  # after impact, Fig. 7


def _geometry(p) -> dict:
    th = math.radians(p["slide_slope"])
    ts = math.tan(th)
    H = p["depth"]
    return {"ts": ts, "cos": math.cos(th), "H": H, "x_floor": H / ts}


class Lituya(BuiltinScene):
    name = "lituya"
    summary = "Lituya Bay 1958, Gilbert Inlet section of Fritz (2001), two layers, 1D, walls"
    defaults = {
        "depth": 122.0,
        "slide_slope": 45.0,
        "headland_slope": 40.0,
        "width": 1350.0,
        "top": 800.0,
        "thickness": 92.0,
        "density": 1610.0,
        "delta": 24.0,
        "drag": form_drag(92.0, 122.0, 1610.0),
        "release": "launch",
        "release_speed": 110.0,
        "release_elevation": 0.0,
        "soil_spacing": 2.0,
        "water_spacing": 4.0,
        "t_end": 240.0,
    }
    headland = True

    def _check(self, p):
        from parsph.scene import SceneError

        if p["release"] not in ("launch", "rest"):
            raise SceneError("params.release", "must be 'launch' or 'rest'")
        for k in ("depth", "thickness", "width", "density"):
            if p[k] <= 0:
                raise SceneError(f"params.{k}", "must be positive")
        if not 0 < p["slide_slope"] < 90 or not 0 < p["headland_slope"] < 90:
            raise SceneError("params.slide_slope", "slopes must lie in (0, 90) degrees")

    def bed_and_extent(self, p: dict[str, Any]) -> tuple[str, float, list[tuple[str, Any]]]:
        g = _geometry(p)
        tb = math.tan(math.radians(p["headland_slope"]))
        x_toe = p["width"] - g["H"] / tb
        if x_toe <= g["x_floor"]:
            from parsph.scene import SceneError

            raise SceneError("params.width", "too narrow: the two slopes meet above the floor")
        bed = f"max(-{g['ts']!r}*x, -{g['H']!r}, -{g['H']!r} + (x - {x_toe!r})*{tb!r})"
        return bed, p["width"] + p["top"] / tb, []

    def scene_dict(self, p: dict[str, Any]) -> dict[str, Any]:
        self._check(p)
        g = _geometry(p)
        bed, x_right, extra = self.bed_and_extent(p)
        hv = p["thickness"] / g["cos"]  # vertical depth of the block
        length = SLIDE_AREA / p["thickness"] * g["cos"]  # its horizontal length
        front = -p["release_elevation"] / g["ts"]
        lo = front - length
        x_left = lo - 4.0 * p["soil_spacing"] - 20.0
        speed = p["release_speed"] * g["cos"] if p["release"] == "launch" else 0.0
        d = {
            "scene": {"name": self.name, "dim": 1, "t_end": p["t_end"]},
            "terrain": {"extent": [[x_left, x_right]], "expr": bed},
            "soil": {
                "spacing": p["soil_spacing"],
                "density": p["density"],
                "drag": p["drag"],
                "follow_bed": True,
                "rheology": {"law": "coulomb", "delta": p["delta"]},
                "regions": [
                    {"kind": "box", "lo": [lo], "hi": [front], "depth": hv, "velocity": [speed]}
                ],
            },
            "water": {
                "spacing": p["water_spacing"],
                "regions": [{"kind": "box", "lo": [0.0], "hi": [x_right], "level": 0.0}],
            },
            "walls": [{"points": [[x_left]]}, {"points": [[x_right]]}],
            "gauges": [{"name": "x885", "position": [885.0]}],
            "numerics": {
                "beta": 2.0,
                "soil_relax": 1.0,
                "water_relax": 1.0,
                "water_relax_inside": True,
                "stretch_cap": 4.0,
            },
            "params": dict(p),
        }
        for k, v in extra:
            d[k] = v
        return d

    # ------------------------------------------------------------ monitoring
    @staticmethod
    def front(sim: Simulation) -> tuple[float, float]:
        """(x, along-slope speed) of the slide front (largest x at least 1 m deep)."""
        lay = sim.soil
        deep = np.flatnonzero(lay.h >= FRONT_DEPTH)
        if len(deep) == 0:
            xf, wf = -math.inf, 0.0
        else:
            i = deep[np.argmax(lay.x[deep, 0])]
            xf = float(lay.x[i, 0])
            wf = float(abs(lay.v[i, 0]) / math.sqrt(sim.cos2(lay.x[i : i + 1])[0]))
        x = sim.seam.max(xf)
        w = sim.seam.max(wf if xf == x else -math.inf)
        return x, w

    def energies(self, sim: Simulation) -> tuple[float, float]:
        """(total, kinetic) energy of both layers, J per metre of width
        (:func:`parsph.scenes.particle_energies`)."""
        total = kinetic = 0.0
        for name, lay in sim.layers.items():  # in gid order: the same sum on any ranks
            e, k = particle_energies(sim, name)
            total += sim.seam.ordered_total(lay.gid, e)
            kinetic += sim.seam.ordered_total(lay.gid, k)
        return total, kinetic

    def wave(self, sim: Simulation, x_hi: float) -> tuple[float, float]:
        """Highest free surface over wet water in 0 <= x <= x_hi, and the highest run-up."""
        w = sim.water
        eta = sim.surface("water")
        x = w.x[:, 0]
        wet = w.h >= WET_DEPTH
        basin = wet & (x >= 0.0) & (x <= x_hi)
        top = sim.seam.max(float(eta[basin].max(initial=-math.inf)))
        up = wet & (x > x_hi) & (w.h >= RUNUP_DEPTH)
        z = sim.elevation(w.x[up])
        return top, sim.seam.max(float(z.max(initial=-math.inf)))

    def start(self, sim: Simulation) -> dict[str, Any]:
        state = super().start(sim)
        p = sim.scene.params
        xf, wf = self.front(sim)
        e0 = self.energies(sim)[0]
        state.update(
            prev_front=(sim.t, xf, wf),
            t_impact=0.0 if xf >= 0.0 else None,
            impact_speed=wf if xf >= 0.0 else None,
            wave=(-math.inf, 0.0),
            runup=(-math.inf, 0.0),
            gauge=(-math.inf, 0.0),
            hyperbolicity=hyperbolicity_start(sim),
            e0=e0,
            e_min=e0,
            e_growth=0.0,
            profiles=[],
            runup_profile=None,
            gauge_series=[],
            width=p["width"],
        )
        self._keep_profile(sim, state, force=True)
        return state

    def _profile(self, sim) -> dict:
        out = {}
        for name in sim.layers:
            lay = sim.gathered(name)
            if lay is not None:
                x = lay["x"][:, 0]
                o = np.argsort(x)
                out[name] = (x[o], lay["eta"][o] - lay["h"][o], lay["eta"][o])
        return out

    def _keep_profile(self, sim, state, force=False):
        ti = state["t_impact"]
        if ti is None:
            return
        done = len(state["profiles"])
        if done < len(PROFILE_TIMES) and (force or sim.t - ti >= PROFILE_TIMES[done]):
            if not force or PROFILE_TIMES[done] <= sim.t - ti:
                state["profiles"].append((sim.t - ti, self._profile(sim)))

    def _sample_gauges(self, sim, state) -> float:
        """The free surface at x = 885 m (seed Table 2's gauge); collective."""
        return float(sim.sample(np.array([[885.0]]), "water")[0, 0])

    def on_step(self, sim: Simulation, state: dict[str, Any]) -> None:
        t0, x0, w0 = state["prev_front"]
        x1, w1 = self.front(sim)
        if state["t_impact"] is None and x0 < 0.0 <= x1:
            a = (0.0 - x0) / (x1 - x0) if x1 > x0 else 1.0
            state["t_impact"] = t0 + a * (sim.t - t0)
            state["impact_speed"] = w0 + a * (w1 - w0)
        state["prev_front"] = (sim.t, x1, w1)
        ti = state["t_impact"] if state["t_impact"] is not None else math.inf
        top, up = self.wave(sim, state["width"])
        if self.headland and up > -math.inf:
            state["arrived"] = True  # the generated wave has reached the headland
        if top > state["wave"][0] and not state.get("arrived"):
            state["wave"] = (top, sim.t - ti)
        if up > state["runup"][0] and not state.get("receded"):
            state["runup"] = (up, sim.t - ti)
            state["runup_profile"] = (sim.t - ti, self._profile(sim))
        if state["runup"][0] > 0.0 and up < 0.5 * state["runup"][0]:
            # the primary wave's tongue has gone back down, and stayed down 2 s (a
            # tongue thinning below 1 m for a step or two has not receded)
            low = state.setdefault("low_since", sim.t)
            state["receded"] = state.get("receded") or sim.t - low >= RECEDE_S
        else:
            state.pop("low_since", None)
        state["runup_any"] = max(state.get("runup_any", -math.inf), up)
        eta = self._sample_gauges(sim, state)
        if math.isfinite(eta):
            state["gauge_series"].append((sim.t, eta))
            if eta > state["gauge"][0]:
                state["gauge"] = (eta, sim.t - ti)
        hyperbolicity_update(sim, state["hyperbolicity"], state["t_impact"] or 0.0)
        e, ke = self.energies(sim)
        state["ke_max"] = max(state.get("ke_max", 0.0), ke)
        state["ke"] = ke
        state["e_growth"] = max(state["e_growth"], e - state["e_min"])
        state["e_min"] = min(state["e_min"], e)
        self._keep_profile(sim, state)

    def plot(self, sim: Simulation, state: dict[str, Any], out_dir: Path) -> list[Path]:
        """Profiles of both layers and the free surface after impact (seed Fig. 7), at
        the maximum run-up (Fig. 8), and the final state."""
        from parsph.io import plot_profile_1d

        paths = super().plot(sim, state, out_dir)
        xt = np.linspace(*sim.extent[0], 2000)
        zt = sim.elevation(xt[:, None])
        shots = [(f"profile_t{t:05.1f}s.png", t, prof) for t, prof in state["profiles"]]
        if state["runup_profile"] is not None:
            t, prof = state["runup_profile"]
            shots.append(("profile_max_runup.png", t, prof))
        for fname, t, prof in shots:
            paths.append(
                plot_profile_1d(
                    out_dir / fname,
                    x_terrain=xt,
                    z_terrain=zt,
                    layers=prof,
                    title=f"{self.name}, {t:.1f} s after impact",
                    t=None,
                )  # fmt: skip
            )
        return paths

    def metrics(self, sim: Simulation, state: dict[str, Any]) -> tuple[dict, dict]:
        released = state["e0"] - state["e_min"]
        m = {
            "impact_velocity_mps": state["impact_speed"],
            "t_impact_s": state["t_impact"],
            "max_wave_height_m": state["wave"][0],
            "t_max_wave_s": _when(state["wave"]),
            "wave_height_885m_m": state["gauge"][0],
            "t_wave_885m_s": _when(state["gauge"]),
            "runup_m": state["runup"][0],
            "t_runup_s": _when(state["runup"]),
            "runup_any_time_m": state.get("runup_any", -math.inf),
            "energy_released_J_per_m": released,
            "kinetic_energy_end_rel": state.get("ke", 0.0) / state["ke_max"]
            if state.get("ke_max")
            else 0.0,
            "energy_growth_rel": state["e_growth"] / released if released > 0 else 0.0,
            **hyperbolicity_metrics(state["hyperbolicity"]),
            "mass_rel_change": masses(sim, state),
        }
        ref = {
            "impact_velocity_mps": {"value": 110.0, "rel_tol": 0.15},
            "max_wave_height_m": {"min": 200.0},
            "t_max_wave_s": {"value": 11.0},
            "wave_height_885m_m": {"value": 152.0, "rel_tol": 0.15},
            "runup_m": {"value": 524.0, "rel_tol": 0.15},
            "mass_rel_change": {"max": 1e-12},
        }
        return m, ref


def _when(measured: tuple[float, float]) -> float | None:
    """The time after impact of a measured (value, time) pair; None (null in
    ``summary.json``) when nothing was measured (value -inf: no run-up yet in a short
    run) or it was measured before the impact (a time of -inf, not a time)."""
    value, t = measured
    return t if math.isfinite(value) and math.isfinite(t) else None


class LituyaOpen(Lituya):
    """Case A (seed Fig. 9): the headland replaced by an absorbing boundary at its toe."""

    name = "lituya-open"
    summary = "Lituya case A: the run-up slope replaced by an absorbing boundary (31 deg)"
    defaults = Lituya.defaults | {"delta": 31.0, "t_end": 60.0, "gauge_x": 885.0}
    open_end = True
    headland = False

    def toe(self, p: dict[str, Any]) -> float:
        tb = math.tan(math.radians(p["headland_slope"]))
        return p["width"] - p["depth"] / tb

    def bed_and_extent(self, p: dict[str, Any]) -> tuple[str, float, list[tuple[str, Any]]]:
        g = _geometry(p)
        bed = f"max(-{g['ts']!r}*x, -{g['H']!r})"
        x_toe = self.toe(p)
        if self.open_end:
            return bed, x_toe, [("open", [{"points": [[x_toe]], "level": 0.0}])]
        return bed, x_toe + p["flat_length"], []

    def scene_dict(self, p: dict[str, Any]) -> dict[str, Any]:
        d = super().scene_dict(p)
        if self.open_end:  # the open end replaces the right wall
            d["walls"] = d["walls"][:1]
        d["gauges"] = [{"name": "gauge", "position": [p["gauge_x"]]}]
        d["numerics"]["bulk"] = False  # the same forms as case A everywhere
        return d

    def _sample_gauges(self, sim, state) -> float:
        """The 885 m gauge and this case's ``gauge_x`` in one pass (one point when they
        coincide, as by default); records the ``gauge_x`` series."""
        gx = float(sim.scene.params["gauge_x"])
        xs = [885.0] if gx == 885.0 else [885.0, gx]
        eta = sim.sample(np.array(xs)[:, None], "water")[:, 0]
        state.setdefault("gauge_x_series", []).append((sim.t, float(eta[-1])))
        return float(eta[0])

    def metrics(self, sim: Simulation, state: dict[str, Any]) -> tuple[dict, dict]:
        m, ref = super().metrics(sim, state)
        series = np.array(state.get("gauge_x_series", []), float).reshape(-1, 2)
        m["gauge_peak_m"] = float(np.nanmax(series[:, 1])) if len(series) else math.nan
        for k in ("runup_m", "t_runup_s", "runup_any_time_m"):
            m.pop(k, None)
        for k in ("runup_m", "wave_height_885m_m", "impact_velocity_mps", "max_wave_height_m"):
            ref.pop(k, None)
        ref.pop("t_max_wave_s", None)
        return m, ref


class LituyaFlat(LituyaOpen):
    """Case B (seed Fig. 9): a long flat floor instead of the headland, wall far away."""

    name = "lituya-flat"
    summary = "Lituya case B: a long flat bottom instead of the run-up slope (31 deg)"
    defaults = LituyaOpen.defaults | {"flat_length": 12000.0}
    open_end = False


def return_time(p: dict, wave_max: float, speed_max: float) -> float:
    """Earliest time after impact a wave reflected at case B's far wall could be back
    at the gauge: (x_w + x_w - x_g) / (sqrt(g (H + a_max)) + u_max), a bound on every
    signal speed of the run (x_w the wall, x_g the gauge)."""
    tb = math.tan(math.radians(p["headland_slope"]))
    x_w = p["width"] - p["depth"] / tb + p["flat_length"]
    c = math.sqrt(G * (p["depth"] + max(wave_max, 0.0))) + speed_max
    return (2.0 * x_w - p["gauge_x"]) / c


def gauge_difference(a: np.ndarray, b: np.ndarray, t_stop: float, dt: float = 0.05) -> float:
    """RMS of the difference of two gauge series (t, eta) on a common grid up to ``t_stop``,
    relative to the peak |eta| of ``b`` (the reference, case B)."""
    t = np.arange(0.0, t_stop + 0.5 * dt, dt)
    ea = np.interp(t, a[:, 0], a[:, 1])
    eb = np.interp(t, b[:, 0], b[:, 1])
    return float(np.sqrt(np.mean((ea - eb) ** 2)) / np.max(np.abs(eb)))
