"""Open-boundary scenes: waves leaving through absorbing lines, still water, inflow.

``reflection-1d`` (flat bed, still depth h0 = 1 m, channel [0, 45] m, both
ends open at level 1 m), by ``params.case``:

* ``pulse``: a right-going simple wave (Gaussian, amplitude 5 % of the depth,
  half-width 3 m, centred at x = 15 m; u = 2 (sqrt(g h) - sqrt(g h0))) runs
  into the open right end.  A gauge at x = 30 m records the incident crest
  (before the crest reaches the end, t < 9.6 s) and then any reflected signal.
  ``reflection_coefficient`` = max |eta - h0| after / max |eta - h0| before.
  ``params.amplitude`` < 0 is a trough (u < 0): the water runs away from the
  line while the trough leaves, so water comes in through it.
  A companion run of the same scene with a wall at the right end is stepped
  alongside (``wall_reflection_coefficient``), and ``reflection.png`` shows
  both gauge signals.
* ``bore``: a Stoker dam break (h = 1 m on [0, 10] m against a wall at x = 0,
  0.1 m beyond, open right end at x = 30 m, level 0.1 m): the bore
  (Froude 1.26 behind it) leaves supercritically.  A companion run in a
  channel twice as long is the reference: ``reflection_coefficient`` =
  max |eta - eta_ref| at gauges 2 m and 0.5 m before the end, from 0.5 s after
  the front has passed each gauge (when the reference reaches half the bore
  height there) to the end (12 s), over the bore height at the first gauge:
  nothing may propagate upstream or pile up at the line.
* ``still``: still water, both ends open, 100 s: ``level_change_max`` (m,
  largest |eta - h0| over particles and time) and ``volume_change_rel``.

``reflection-2d`` (2D, flat bed, depth 1 m), by ``params.case``:

* ``line45``: a radially spreading Gaussian hump (amplitude 0.05 m, half-width
  1 m) released at rest at (6, 6) in the square [0, 16]^2 cut by an open line
  x + y = 20 at 45 deg to the particle lattice (the other sides open too).  A
  gauge on the diagonal between source and line records the incident and the
  reflected signal.
* ``curved``: the same hump at the centre of a disc of radius 8 m whose
  whole rim is one curved open polyline (96 segments).
* ``still``: a basin at rest over a bump (level 0.5 m), open lines at x = 0
  and x = 10 m meeting walls at y = 0 and y = 4 m at the corners, 100 s.  It
  needs the 2D default ``numerics.edge_noise`` (0.001): with 0 the free-edge
  force on lattice disorder grows a mode of the lake at rest (with walls
  instead of open lines too; parsph.physics.water.edge_drop).

A radial wave has a trailing trough (no Huygens principle in 2D): after the
crest has passed, the gauge stays below the still level even with a perfect
boundary (linear theory: 27 % (line45) and 12 % (curved) of the crest after
the crest has reached the line), so the gauge alone cannot tell the reflected
wave.  A reference run of the same hump on the same lattice points, in a
square closed by walls too far away to be felt at the gauge before the end
(``params.end=reference``, stepped alongside), gives the incident wave alone;
it computes only the quadrant that holds the gauge, with mirror walls through
the source (the hump is symmetric; the gauge signal is that of the whole
square to 4e-8 m of a 5 mm crest at dx = 0.2 m, a quarter of the cost),
and ``reflection_coefficient`` = max_t |eta - eta_ref| / max_t (eta_ref - h0)
at the gauge.  The first-order (plane-wave) absorbing condition itself is
not exact for a cylindrical wave: a linear finite-difference solution with
the same condition (dx = 0.025 m and dr = 0.005 m) reflects 0.031 (line45)
and 0.044 (curved) by this measure.  ``window_coefficient`` is the gauge
alone after the crest reaches the line (the former measure).

The wall case of ``line45`` (``params.wall_case``, default true;
``params.end=wall`` runs it alone) is stepped alongside and plotted beside the
open run, and ``wall_reflection_coefficient`` is the same measure for it.  It
is closed by walls on all sides (their echoes reach the gauge after the end),
its 45 deg wall half a diagonal lattice row (spacing / 2 sqrt 2) inside the
line, so that particles and their mirror images keep the rows' spacing
across it.  By the method of images a wall there sends back what the
reference records at the gauge's mirror image, ``wall_reflection_images``.
The oblique wall and its 135 deg corners start small waves of their own (the
mirror images are exact only for walls along lattice lines and corners of
90 deg), about 1.2 mm of a 7 mm crest at the gauge at dx = 0.2 m.  The rim
of ``curved`` as a wall (``params.end=wall``) starts larger ones (a 2.7 cm
trough at the gauge, dx = 0.1 m: mirror images across a curved wall leave
gaps and clumps), so it is not stepped beside ``curved``.

``inflow-channel``: constant discharge q into an empty 1D channel of slope
S, Manning n, from an inflow at x = 0 to an open outflow at the lower end;
steady depth and discharge at a gauge are compared with normal flow,
h_n = (q n / sqrt(S))^(3/5).

Every scene reports ``volume_budget_error_rel`` = |V_domain + V_out - V_in - V0|
/ (V0 + V_in) (must be <= 1e-12).

Run::

    parsph run reflection-1d
    parsph run reflection-1d --set params.case=bore
    parsph run reflection-2d --set params.case=curved
    parsph run inflow-channel

About 10 s (1D), 1-3 min (2D) on a laptop core.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from parsph.exact import stoker_state
from parsph.io.summary import atomic_path
from parsph.scenes import BuiltinScene, check_ranges, positive

if TYPE_CHECKING:
    from pathlib import Path

    from parsph.simulation import Simulation

G = 9.81


def volume_budget(sim: Simulation) -> dict:
    """Volume in the domain, out and in, and the relative budget error (global)."""
    v_dom = sim.volume("water")
    v_out, v_in = sim.open_volumes("water")
    v0 = sim.volume0["water"]
    err = abs((v_dom + v_out) - (v_in + v0)) / max(v0 + v_in, 1e-300)
    return {"volume_domain": v_dom, "volume_out": v_out, "volume_in": v_in, "error_rel": err}


class Companion:
    """A second simulation stepped alongside the main one to the same times."""

    def __init__(self, scene_dict: dict):
        from parsph.scene_io import scene_from_dict
        from parsph.simulation import Simulation

        self.sim = Simulation(scene_from_dict(scene_dict))

    def advance(self, t: float) -> None:
        while self.sim.t < t:
            self.sim.step(t)

    def checkpoint_state(self) -> dict:
        """The companion's particles and integrator state, as a checkpoint stores them."""
        layers = {name: lay.arrays() for name, lay in self.sim.layers.items()}
        return {"layers": layers, "simulation": self.sim.checkpoint_state()}

    @classmethod
    def restored(cls, scene_dict: dict, stored: dict) -> Companion:
        """The companion of ``scene_dict`` in the state :meth:`checkpoint_state` stored."""
        comp = cls(scene_dict)
        comp.sim.restore_state(stored["simulation"], stored["layers"])
        return comp


def _check_params(p: dict[str, Any], cases: dict[str, tuple[str, ...]], ranges: dict) -> None:
    """Raise a :class:`~parsph.scene.SceneError` naming the parameter for a
    ``params.case`` not in ``cases``, a ``params.end`` not among that case's ends
    (when ``p`` has one) or a number outside its range (``ranges``: key -> (the range
    in words, its test))."""
    from parsph.scene import SceneError

    if "case" in p and p["case"] not in cases:
        raise SceneError("params.case", f"unknown case '{p['case']}' ({', '.join(cases)})")
    if "end" in p:
        ends = cases[p["case"]]
        if p["end"] not in ends:
            raise SceneError(
                "params.end",
                f"unknown end '{p['end']}' of case '{p['case']}' (one of {', '.join(ends)})",
            )
    check_ranges(p, ranges)


def _gauge_eta(sim, pts) -> np.ndarray:
    return sim.sample(np.asarray(pts, float))[:, 0]


class _OpenScene(BuiltinScene):
    """Shared monitoring: gauge series of the run and of its companion."""

    gauge_names: tuple[str, ...] = ()

    def companion(self, p: dict[str, Any]) -> dict | None:
        """Scene of the run the metrics compare with (``eta_c``), or None."""
        return None

    def second_companion(self, p: dict[str, Any]) -> dict | None:
        """Scene of a run shown beside the others in the plot only (``eta_c2``), or None."""
        return None

    def companion_points(self, p: dict[str, Any]) -> list:
        """Points sampled in the companion run besides the gauges (``eta_cx``)."""
        return []

    def labels(self, p: dict[str, Any]) -> dict[str, str]:
        """Legend of the plot: the run, the companion and the second companion."""
        return {"main": "open boundary", "comp": "wall", "comp2": ""}

    def start(self, sim: Simulation) -> dict[str, Any]:
        p = self.params(dict(sim.scene.params))
        state = super().start(sim)
        state.update(p=p, t=[], eta=[], eta_c=[], eta_c2=[], labels=self.labels(p))
        comp, comp2 = self.companion(p), self.second_companion(p)
        state["comp"] = Companion(comp) if comp is not None else None
        state["comp2"] = Companion(comp2) if comp2 is not None else None
        state["gauges"] = [list(g.position) for g in sim.scene.gauges]
        state["comp_points"] = [list(q) for q in self.companion_points(p)]
        state["eta_cx"] = []
        state["level0"] = p.get("h0", 0.0)
        state["level_dev"] = 0.0
        self.on_step(sim, state)
        return state

    def monitor_operators(self, state: dict[str, Any]) -> list[str]:
        """Each companion run's steps, to the main run's times (its own operators)."""
        return [
            f"{label}.step"
            for key, label in (("comp", "companion"), ("comp2", "companion2"))
            if state.get(key) is not None and state["gauges"]
        ]

    def checkpoint_state(self, state: dict[str, Any]) -> dict[str, Any]:
        """The state with each companion simulation as its particles and integrator
        state (:meth:`Companion.checkpoint_state`)."""
        out = dict(state)
        for key in ("comp", "comp2"):
            if state.get(key) is not None:
                out[key] = state[key].checkpoint_state()
        return out

    def restore_state(self, sim: Simulation, stored: dict[str, Any]) -> dict[str, Any]:
        state = dict(stored)
        p = state["p"]
        for key, scene in (("comp", self.companion(p)), ("comp2", self.second_companion(p))):
            if state.get(key) is not None:
                state[key] = Companion.restored(scene, state[key])
        return state

    def on_step(self, sim: Simulation, state: dict[str, Any]) -> None:
        if not state["gauges"]:
            return
        state["t"].append(sim.t)
        state["eta"].append(_gauge_eta(sim, state["gauges"]))
        ng = len(state["gauges"])
        for comp, series in (("comp", "eta_c"), ("comp2", "eta_c2")):
            if state[comp] is not None:
                state[comp].advance(sim.t)
                extra = state["comp_points"] if comp == "comp" else []
                values = _gauge_eta(state[comp].sim, state["gauges"] + extra)  # one search
                state[series].append(values[:ng])
                if extra:
                    state["eta_cx"].append(values[ng:])

    @staticmethod
    def track_level(sim: Simulation, state: dict[str, Any], level: float) -> None:
        """Running maximum of |eta - level| over the water (still-water cases)."""
        lay = sim.water
        if state["p"]["case"] == "still" and lay.n:
            dev = float(np.abs(lay.h + sim.elevation(lay.x) - level).max())
            state["level_dev"] = max(state["level_dev"], sim.seam.max(dev))

    def budget_metrics(self, sim: Simulation, state: dict[str, Any]) -> tuple[dict, dict, dict]:
        """Volume budget metrics of every case: ``(metrics, references, budget)``."""
        bud = volume_budget(sim)
        m = {
            "volume_budget_error_rel": bud["error_rel"],
            "volume_out": bud["volume_out"],
            "volume_in": bud["volume_in"],
        }
        return m, {"volume_budget_error_rel": {"max": 1e-12}}, bud

    @staticmethod
    def still_metrics(
        sim: Simulation, state: dict[str, Any], bud: dict, m: dict, ref: dict
    ) -> None:
        """Level and volume change of a reservoir at rest between open lines."""
        v0 = sim.volume0["water"]
        m.update(
            level_change_max=state["level_dev"],
            volume_change_rel=abs(bud["volume_domain"] - v0) / v0,
        )
        ref.update(level_change_max={"max": 1e-3}, volume_change_rel={"max": 1e-4})

    def series(self, state: dict[str, Any]) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        t = np.asarray(state["t"])
        eta = np.asarray(state["eta"])
        eta_c = np.asarray(state["eta_c"]) if state["eta_c"] else None
        return t, eta, eta_c

    @staticmethod
    def series2(state: dict[str, Any]) -> np.ndarray | None:
        """Gauge series of the second companion, or None."""
        return np.asarray(state["eta_c2"]) if state.get("eta_c2") else None

    def plot(self, sim: Simulation, state: dict[str, Any], out_dir: Path) -> list[Path]:
        paths = super().plot(sim, state, out_dir)
        if not state["t"]:
            return paths
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        t, eta, eta_c = self.series(state)
        fig, ax = plt.subplots(figsize=(8, 4))
        lvl, label = state["level0"], state["labels"]
        ax.plot(t, eta[:, 0] - lvl, label=f"{label['main']} (gauge {self.gauge_names[0]})")
        if eta_c is not None:
            ax.plot(t, eta_c[:, 0] - lvl, "--", label=label["comp"])
        eta_c2 = self.series2(state)
        if eta_c2 is not None:
            ax.plot(t, eta_c2[:, 0] - lvl, ":", label=label["comp2"])
        if state.get("eta_cx") and eta_c is not None:
            ax.plot(t, eta_c[:, 0] + np.asarray(state["eta_cx"])[:, 0] - 2 * lvl, "-.", lw=0.8,
                    label="wall by images: reference + its value at the gauge's image")  # fmt: skip
        if "t_split" in state:
            ax.axvline(state["t_split"], color="0.6", lw=0.8)
            ax.text(state["t_split"], ax.get_ylim()[1], " reflected ->", va="top", fontsize=8)
            ax.text(state["t_split"], ax.get_ylim()[1], "<- incident ", va="top", ha="right",
                    fontsize=8)  # fmt: skip
        ax.set_xlabel("t (s)")
        ax.set_ylabel("surface elevation eta - level (m)")
        ax.set_title(f"{self.name} ({state['p']['case']}): incident and reflected signal")
        ax.legend(fontsize=8, loc="lower left")
        ax.grid(alpha=0.3)
        path = out_dir / "reflection.png"
        fig.tight_layout()
        try:
            with atomic_path(path) as tmp:
                fig.savefig(tmp, dpi=120)
        finally:
            plt.close(fig)
        return paths + [path]


# ---------------------------------------------------------------------------
# 1D
# ---------------------------------------------------------------------------


class Reflection1D(_OpenScene):
    name = "reflection-1d"
    summary = "waves leaving through an open end (pulse, supercritical bore, still water), 1D"
    defaults = {
        "case": "pulse",
        "end": "open",
        "spacing": 0.05,
        "h0": 1.0,
        "amplitude": 0.05,
        "width": 3.0,
        "compare": True,
        "t_still": 100.0,
    }
    gauge_names = ("G1", "G2")
    # the ends of each case: the pulse's right end open or a wall (its companion), the
    # bore's channel open at 30 m or the 60 m reference (its companion)
    CASES = {"pulse": ("open", "wall"), "bore": ("open", "long"), "still": ("open",)}
    RANGES = {
        "spacing": ("> 0 m", positive),
        "h0": ("> 0 m (the still depth)", positive),
        "amplitude": ("!= 0 m (the incident crest; < 0: a trough)", lambda v: v != 0),
        "width": ("> 0 m", positive),
        "t_still": ("> 0 s", positive),
    }

    def scene_dict(self, p: dict[str, Any]) -> dict[str, Any]:
        _check_params(p, self.CASES, self.RANGES)
        case = p["case"]
        h0 = p["h0"]
        if case == "pulse":
            L, x0, xg = 45.0, 15.0, 30.0
            c0 = math.sqrt(G * h0)
            eta = f"{p['amplitude']}*exp(-((x-{x0})/{p['width']})**2)"
            depth = f"{h0} + {eta}"
            vel = f"2*(sqrt({G}*({depth})) - {c0!r})"
            regions = [{"kind": "all", "depth": depth, "velocity": [vel]}]
            right = (
                {"walls": [{"points": [[L]]}]}
                if p["end"] == "wall"
                else {"open": [{"points": [[L]], "level": h0}]}
            )
            t_end = (L - x0) / c0 + (L - xg) / c0 + 2.5 * p["width"] / c0
            d = {
                "terrain": {"extent": [[0.0, L]], "expr": "0"},
                "water": {"spacing": p["spacing"], "regions": regions},
                "open": [{"points": [[0.0]], "level": h0}] + right.get("open", []),
                "walls": right.get("walls", []),
                "gauges": [{"name": "G1", "position": [xg]}],
            }
        elif case == "bore":
            L = 60.0 if p["end"] == "long" else 30.0
            regions = [
                {"kind": "box", "lo": [0.0], "hi": [10.0], "depth": h0},
                {"kind": "all", "depth": 0.1 * h0},
            ]
            d = {
                "terrain": {"extent": [[0.0, L]], "expr": "0"},
                "water": {"spacing": p["spacing"], "regions": regions},
                "walls": [{"points": [[0.0]]}],
                "open": [{"points": [[L]], "level": 0.1 * h0}],
                "gauges": [
                    {"name": "G1", "position": [28.0]},
                    {"name": "G2", "position": [29.5]},
                ],
            }
            t_end = 12.0
        elif case == "still":
            L = 20.0
            d = {
                "terrain": {"extent": [[0.0, L]], "expr": "0.2*exp(-(x-10)**2)"},
                "water": {"spacing": p["spacing"], "regions": [{"kind": "all", "level": h0}]},
                "open": [{"points": [[0.0]], "level": h0}, {"points": [[L]], "level": h0}],
            }
            t_end = p["t_still"]
        else:
            from parsph.scene import SceneError

            raise SceneError("params.case", f"unknown case '{case}' (pulse, bore, still)")
        d["scene"] = {"name": self.name, "dim": 1, "t_end": t_end}
        d["params"] = {k: v for k, v in p.items()}
        return d

    def companion(self, p: dict[str, Any]) -> dict | None:
        if not p["compare"] or p["case"] == "still":
            return None
        q = dict(p, compare=False, end="wall" if p["case"] == "pulse" else "long")
        return self.scene_dict(q)

    def start(self, sim: Simulation) -> dict[str, Any]:
        state = super().start(sim)
        p = state["p"]
        if p["case"] == "pulse":
            c0 = math.sqrt(G * p["h0"])
            state["t_split"] = (45.0 - 15.0) / c0
        return state

    def labels(self, p: dict[str, Any]) -> dict[str, str]:
        if p["case"] == "bore":
            return {"main": "open end at x = 30 m", "comp": "reference: channel 60 m", "comp2": ""}
        return {"main": "open end", "comp": "wall", "comp2": ""}

    def on_step(self, sim: Simulation, state: dict[str, Any]) -> None:
        super().on_step(sim, state)
        self.track_level(sim, state, state["p"]["h0"])

    def metrics(self, sim: Simulation, state: dict[str, Any]) -> tuple[dict, dict]:
        p = state["p"]
        m, ref, bud = self.budget_metrics(sim, state)
        t, eta, eta_c = self.series(state)
        if p["case"] == "pulse":
            rc, inc, refl = _window_reflection(t, eta[:, 0] - p["h0"], state["t_split"])
            m.update(reflection_coefficient=rc, incident_amplitude=inc, reflected_amplitude=refl)
            if p["end"] == "open":
                ref["reflection_coefficient"] = {"max": 0.03}
            else:
                ref["reflection_coefficient"] = {"min": 0.9}
            if eta_c is not None:
                m["wall_reflection_coefficient"] = _window_reflection(
                    t, eta_c[:, 0] - p["h0"], state["t_split"]
                )[0]
        elif p["case"] == "bore":
            if eta_c is not None:
                height = float(np.nanmax(eta_c[:, 0]) - 0.1 * p["h0"])
                # after the front has passed each gauge (0.5 s after the reference reaches
                # half the bore height there): the flow behind it must not feel the line;
                # NaN at a gauge the front has not passed 0.5 s before the run's end (a
                # shortened run), and at both before half Stoker's jump reached the first
                h_m = stoker_state(p["h0"], 0.1 * p["h0"], G)[0]
                arrived = height >= 0.5 * (h_m - 0.1 * p["h0"])
                dev = np.full(eta.shape[1], math.nan)
                for k in range(eta.shape[1]):
                    passed = eta_c[:, k] > 0.1 * p["h0"] + 0.5 * height
                    if not (arrived and passed.any()):
                        continue
                    late = t >= t[np.argmax(passed)] + 0.5
                    if late.any():
                        dev[k] = np.nanmax(np.abs(eta[late, k] - eta_c[late, k]))
                m.update(
                    reflection_coefficient=float(dev.max() / height),
                    deviation_G1=float(dev[0]),
                    deviation_G2=float(dev[1]),
                    bore_height=height,
                )
                ref["reflection_coefficient"] = {"max": 0.03}
        else:
            self.still_metrics(sim, state, bud, m, ref)
        return m, ref


def _finite_mean(values: np.ndarray) -> float:
    """Mean of the finite values; NaN if none (a gauge the water has not reached)."""
    values = values[np.isfinite(values)]
    return float(values.mean()) if len(values) else math.nan


def _window_reflection(t, signal, t_split):
    """(reflected / incident, incident, reflected): the largest |signal| before
    ``t_split`` and after it; NaN when a run ends before
    ``t_split`` (nothing reflected measured yet)."""
    before, after = signal[t < t_split], signal[t >= t_split]
    if not len(before) or not len(after):
        return math.nan, math.nan, math.nan
    inc = float(np.nanmax(np.abs(before)))
    refl = float(np.nanmax(np.abs(after)))
    return refl / inc, inc, refl


# ---------------------------------------------------------------------------
# 2D
# ---------------------------------------------------------------------------


def _circle(c, r, n):
    a = np.linspace(0.0, 2.0 * np.pi, n + 1)
    a[-1] = 0.0
    return [[c[0] + r * math.cos(t), c[1] + r * math.sin(t)] for t in a]


class Reflection2D(_OpenScene):
    name = "reflection-2d"
    summary = "radial wave through a 45 deg open line or a curved open line; still basin, 2D"
    defaults = {
        "case": "line45",
        "end": "open",
        "spacing": 0.1,
        "h0": 1.0,
        "amplitude": 0.05,
        "width": 1.0,
        "t_still": 100.0,
        "spacing_still": 0.2,
        "segments": 96,
        "wall_case": True,
    }
    gauge_names = ("G1",)
    # the ends of each case: the wave's line (or rim) open, a wall, or the reference run
    CASES = {
        "line45": ("open", "wall", "reference"),
        "curved": ("open", "wall", "reference"),
        "still": ("open",),
    }
    RANGES = {
        **Reflection1D.RANGES,
        "spacing_still": ("> 0 m", positive),
        "segments": (">= 3 (the curved rim, a closed polyline)", lambda v: v >= 3),
    }

    def scene_dict(self, p: dict[str, Any]) -> dict[str, Any]:
        _check_params(p, self.CASES, self.RANGES)
        case, h0 = p["case"], p["h0"]
        hump = f"{h0} + {p['amplitude']}*exp(-((x-XC)**2 + (y-YC)**2)/{p['width']}**2)"
        if case in ("line45", "curved") and p["end"] == "reference":
            return self._reference(p, hump)
        if case == "line45":
            xc = yc = 6.0
            d = {
                "terrain": {"extent": [[0.0, 16.0], [0.0, 16.0]], "expr": "0"},
                "water": {
                    "spacing": p["spacing"],
                    "regions": [
                        {
                            "kind": "polygon",
                            "vertices": [[0, 0], [16, 0], [16, 4], [4, 16], [0, 16]],
                            "depth": hump.replace("XC", str(xc)).replace("YC", str(yc)),
                        }
                    ],
                },
                "gauges": [{"name": "G1", "position": [8.5, 8.5]}],
            }
            diag = [[16.0, 4.0], [4.0, 16.0]]
            sides = [
                [[0.0, 16.0], [0.0, 0.0]],
                [[0.0, 0.0], [16.0, 0.0]],
                [[16.0, 0.0], [16.0, 4.0]],
                [[4.0, 16.0], [0.0, 16.0]],
            ]
            if p["end"] == "wall":
                # the wall case: x + y = wall_sum(p), half a diagonal lattice row (spacing /
                # 2 sqrt 2) inside the line, so that the particles and their images keep
                # the rows' spacing across it (on the line x + y = 20 the wall would run
                # through a row of lattice points: without them the images leave a gap,
                # with them each sits on its own image).  All sides are walls: a 45 deg
                # wall meeting an open line squeezes the particles in their 135 deg corner
                # (blow-up at 3.4 s, dx 0.1 m), and the other sides' echoes reach the
                # gauge after t_end (14.7 m from the image sources less 2.5 half-widths of
                # leading edge, against c0 t_end = 10.8 m)
                c = self.wall_sum(p)
                ring = [[0.0, 16.0], [0.0, 0.0], [16.0, 0.0], [16.0, c - 16.0]]
                ring += [[c - 16.0, 16.0], [0.0, 16.0]]
                d["walls"] = [{"points": ring}]
                d["water"]["regions"][0]["vertices"] = ring[:-1]
                d["numerics"] = {"bulk": False}  # the forms of the open run and the reference
            else:
                d["open"] = [{"points": s, "level": h0} for s in sides + [diag]]
            c0 = math.sqrt(G * h0)
            dist_line = (20.0 - 12.0) / math.sqrt(2.0)  # source to the 45 deg line
            dist_g = dist_line - math.hypot(2.5, 2.5)
            t_end = (dist_line + dist_g + 3.0 * p["width"]) / c0
        elif case == "curved":
            R = 8.0
            d = {
                "terrain": {"extent": [[0.0, 16.0], [0.0, 16.0]], "expr": "0"},
                "water": {
                    "spacing": p["spacing"],
                    "regions": [
                        {
                            "kind": "circle",
                            "center": [8.0, 8.0],
                            "radius": R - 1e-9,
                            "depth": hump.replace("XC", "8.0").replace("YC", "8.0"),
                        }
                    ],
                },
                "gauges": [{"name": "G1", "position": [8.0 + 0.6 * R, 8.0]}],
            }
            ring = _circle((8.0, 8.0), R, p["segments"])
            if p["end"] == "wall":
                d["walls"] = [{"points": ring}]
                d["numerics"] = {"bulk": False}  # the forms of the open run and the reference
            else:
                d["open"] = [{"points": ring, "level": h0}]
            c0 = math.sqrt(G * h0)
            t_end = (R + 0.4 * R + 3.0 * p["width"]) / c0
        elif case == "still":
            d = {
                "terrain": {
                    "extent": [[0.0, 10.0], [0.0, 4.0]],
                    "expr": "0.1*exp(-((x-5)**2 + (y-2)**2)) + 0.02*x",
                },
                "water": {
                    "spacing": p["spacing_still"],
                    "regions": [{"kind": "all", "level": 0.5}],
                },
                "walls": [
                    {"points": [[0.0, 0.0], [10.0, 0.0]]},
                    {"points": [[10.0, 4.0], [0.0, 4.0]]},
                ],
                "open": [
                    {"points": [[10.0, 0.0], [10.0, 4.0]], "level": 0.5},
                    {"points": [[0.0, 4.0], [0.0, 0.0]], "level": 0.5},
                ],
            }
            t_end = p["t_still"]
        else:
            from parsph.scene import SceneError

            raise SceneError("params.case", f"unknown case '{case}' (line45, curved, still)")
        d["scene"] = {"name": self.name, "dim": 2, "t_end": t_end}
        d["params"] = dict(p)
        return d

    # the reference run: the same hump at the same lattice points in a square closed by
    # walls so far away that nothing they reflect reaches the gauge before t_end, leading
    # edge (2.5 half-widths) included; both the offset and the width are multiples of
    # 0.6 m, so of every spacing the tests use (0.1, 0.15, 0.2, 0.3 m).  The hump is
    # symmetric about the lines x = XC and y = YC: where such a line lies between two
    # lattice rows (XC / spacing an integer, the main runs' lattice starting at 0), a
    # wall on it is a mirror that gives the same solution, and the reference only
    # computes the quadrant (a quarter of the particles) that holds the gauge
    REF_BOX = {"line45": (-3.6, 15.6), "curved": (-3.6, 19.8)}
    SOURCE = {"line45": (6.0, 6.0), "curved": (8.0, 8.0)}

    def _reference(self, p, hump):
        """Scene of the reference run of ``line45`` / ``curved`` (``params.end=reference``)."""
        from parsph.scene import SceneError

        case = p["case"]
        main = self.scene_dict(dict(p, end="open"))
        (xc, yc), (lo, hi) = self.SOURCE[case], self.REF_BOX[case]
        for length in (-lo, hi - lo):
            k = length / p["spacing"]
            if abs(k - round(k)) > 1e-9:
                raise SceneError(
                    "params.spacing",
                    f"the reference run needs {length:g} m / spacing to be an integer",
                )
        g = main["gauges"][0]["position"]
        lead = 2.5 * p["width"]
        c0 = math.sqrt(G * p["h0"])
        half = min(xc - lo, yc - lo, hi - xc, hi - yc)
        back = 2.0 * half - math.hypot(g[0] - xc, g[1] - yc) - lead  # earliest echo path
        assert back >= c0 * main["scene"]["t_end"], "reference square too small"
        # the gauge is at or beyond the source in x and y: the upper quadrant holds it
        assert g[0] >= xc and g[1] >= yc
        mirror = all(abs(c / p["spacing"] - round(c / p["spacing"])) < 1e-9 for c in (xc, yc))
        x0, y0 = (xc, yc) if mirror else (lo, lo)
        depth = hump.replace("XC", str(xc)).replace("YC", str(yc))
        ring = [[x0, y0], [hi, y0], [hi, hi], [x0, hi], [x0, y0]]
        return {
            "scene": dict(main["scene"]),
            "terrain": {"extent": [[x0, hi], [y0, hi]], "expr": "0"},
            "water": {"spacing": p["spacing"], "regions": [{"kind": "all", "depth": depth}]},
            "walls": [{"points": ring}],
            "gauges": main["gauges"],
            "numerics": {"bulk": False},  # the forms the open run uses (Simulation.bulk)
            "params": dict(p),
        }

    def companion(self, p: dict[str, Any]) -> dict | None:
        """The reference run (line45, curved): the incident wave alone at the gauge."""
        if p["case"] == "still" or p["end"] == "reference":
            return None
        return self.scene_dict(dict(p, end="reference"))

    def second_companion(self, p: dict[str, Any]) -> dict | None:
        """The wall case (line45, ``params.wall_case``): the line as a wall.

        Not for ``curved``: mirror images across a curved rim of a Cartesian lattice
        leave gaps and clumps, and the rim as a wall starts waves of its own (a
        2.7 cm trough at the gauge at dx = 0.1 m) larger than the 6 mm incident
        crest; ``params.end=wall`` runs it alone.
        """
        if p["case"] != "line45" or p["end"] != "open" or not p["wall_case"]:
            return None
        return self.scene_dict(dict(p, end="wall"))

    def start(self, sim: Simulation) -> dict[str, Any]:
        state = super().start(sim)
        p = state["p"]
        state["level0"] = p["h0"] if p["case"] != "still" else 0.5
        c0 = math.sqrt(G * p["h0"])
        if p["case"] == "line45":
            state["t_split"] = (20.0 - 12.0) / math.sqrt(2.0) / c0
        elif p["case"] == "curved":
            state["t_split"] = 8.0 / c0
        return state

    def labels(self, p: dict[str, Any]) -> dict[str, str]:
        return {
            "main": "open line" if p["end"] == "open" else p["end"],
            "comp": "reference: walls far away (incident wave alone)",
            "comp2": "wall case: the line as a wall",
        }

    @staticmethod
    def wall_sum(p: dict[str, Any]) -> float:
        """The wall case's 45 deg wall is x + y = this (half a diagonal row inside 20)."""
        return 20.0 - 0.5 * p["spacing"]

    def companion_points(self, p: dict[str, Any]) -> list:
        """line45: the mirror image of the gauge (8.5, 8.5) in the wall case's wall, where
        the reference records what a wall sends back by the method of images."""
        if p["case"] != "line45" or p["end"] == "reference":
            return []
        c = self.wall_sum(p) - 8.5
        return [(c, c)]

    def on_step(self, sim: Simulation, state: dict[str, Any]) -> None:
        super().on_step(sim, state)
        self.track_level(sim, state, 0.5)

    def metrics(self, sim: Simulation, state: dict[str, Any]) -> tuple[dict, dict]:
        p = state["p"]
        m, ref, bud = self.budget_metrics(sim, state)
        t, eta, eta_c = self.series(state)
        if state.get("eta_cx"):
            # the wall case by images: eta_wall - eta_ref = eta_ref(image of the gauge) - h0
            img = np.abs(np.asarray(state["eta_cx"])[:, 0] - p["h0"])
            m["wall_reflection_images"] = float(np.nanmax(img) / np.nanmax(eta_c[:, 0] - p["h0"]))
        if p["case"] in ("line45", "curved") and eta_c is not None:
            # reflected signal = this run minus the reference (the incident wave alone: a
            # radial wave has a trailing trough, so the gauge alone cannot separate them)
            inc = float(np.nanmax(eta_c[:, 0] - p["h0"]))
            refl = float(np.nanmax(np.abs(eta[:, 0] - eta_c[:, 0])))
            m.update(
                reflection_coefficient=refl / inc,
                incident_amplitude=inc,
                reflected_amplitude=refl,
                window_coefficient=_window_reflection(t, eta[:, 0] - p["h0"], state["t_split"])[0],
            )
            eta_w = self.series2(state)
            if eta_w is not None:
                # the same measure for the wall case
                m["wall_reflection_coefficient"] = (
                    float(np.nanmax(np.abs(eta_w[:, 0] - eta_c[:, 0]))) / inc
                )
            if p["end"] == "open":  # (a wall's value by this measure depends on the geometry)
                ref["reflection_coefficient"] = {"max": 0.05}
        elif p["case"] == "still":
            self.still_metrics(sim, state, bud, m, ref)
        return m, ref


# ---------------------------------------------------------------------------
# Inflow
# ---------------------------------------------------------------------------


class InflowChannel(_OpenScene):
    name = "inflow-channel"
    summary = "constant discharge into an empty sloping channel: normal depth and discharge"
    defaults = {
        "discharge": 0.1,
        "slope": 0.05,
        "manning": 0.03,
        "length": 20.0,
        "spacing": 0.01,
        "t_end": 30.0,
        "gauge": 12.0,
        "compare": False,
    }
    gauge_names = ("G1",)

    def normal_depth(self, p: dict[str, Any]) -> float:
        return (p["discharge"] * p["manning"] / math.sqrt(p["slope"])) ** 0.6

    RANGES = {
        "discharge": ("> 0 m^2/s", positive),
        "slope": ("> 0 (the bed falls towards the outflow)", positive),
        "manning": ("> 0 s/m^(1/3)", positive),
        "length": ("> 0 m", positive),
        "spacing": ("> 0 m", positive),
        "t_end": ("> 0 s", positive),
    }

    def scene_dict(self, p: dict[str, Any]) -> dict[str, Any]:
        _check_params(p, {}, self.RANGES)
        if not 0 < p["gauge"] < p["length"]:
            from parsph.scene import SceneError

            raise SceneError(
                "params.gauge",
                f"must lie in the channel, (0, {p['length']:g}) m, got {p['gauge']:g}",
            )
        L = p["length"]
        return {
            "scene": {"name": self.name, "dim": 1, "t_end": p["t_end"]},
            "terrain": {"extent": [[0.0, L]], "expr": f"{p['slope']}*({L} - x)"},
            "water": {
                "spacing": p["spacing"],
                "manning": p["manning"],
                "regions": [{"kind": "all", "depth": 0.0}],
            },
            "inflow": [{"points": [[0.0]], "discharge": p["discharge"]}],
            "open": [{"points": [[L]], "level": 0.0}],
            "gauges": [{"name": "G1", "position": [p["gauge"]]}],
            "params": dict(p),
        }

    def on_step(self, sim: Simulation, state: dict[str, Any]) -> None:
        if not state["gauges"]:
            return
        s = sim.sample(np.asarray(state["gauges"], float))[0]
        state["t"].append(sim.t)
        state["eta"].append(s[:1])
        state.setdefault("q", []).append(s[1] * s[2] if np.isfinite(s[1]) else np.nan)
        state.setdefault("h", []).append(s[1])

    def metrics(self, sim: Simulation, state: dict[str, Any]) -> tuple[dict, dict]:
        p = state["p"]
        bud = volume_budget(sim)
        t = np.asarray(state["t"])
        # the last fifth of the run as it ran (--set scene.t_end, restart --until), not of
        # params.t_end: at scene.t_end = 15 s the mean took 6 s, before the flow was
        # steady (discharge off by 6.1 % against 1.5 % with params.t_end = 15)
        late = t >= t[-1] - 0.2 * sim.scene.t_end
        h, q = (_finite_mean(np.asarray(state[k])[late]) for k in ("h", "q"))
        hn = self.normal_depth(p)
        m = {
            "volume_budget_error_rel": bud["error_rel"],
            "depth_gauge": h,
            "normal_depth": hn,
            "depth_error_rel": abs(h - hn) / hn,
            "discharge_gauge": q,
            "discharge_error_rel": abs(q - p["discharge"]) / p["discharge"],
            "volume_in": bud["volume_in"],
            "volume_out": bud["volume_out"],
        }
        ref = {
            "volume_budget_error_rel": {"max": 1e-12},
            "depth_error_rel": {"max": 0.02},
            "discharge_error_rel": {"max": 0.02},
        }
        return m, ref

    def plot(self, sim: Simulation, state: dict[str, Any], out_dir: Path) -> list[Path]:
        return BuiltinScene.plot(self, sim, state, out_dir)


__all__ = ["InflowChannel", "Reflection1D", "Reflection2D", "volume_budget"]
