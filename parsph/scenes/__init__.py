"""Built-in scenes, by name (``parsph list``).

Each scene module defines a :class:`BuiltinScene` subclass: its default
parameters, the scene it builds from them (the same tables as a TOML scene
file), what it monitors during the run, and the metrics it reports in
``summary.json`` next to the reference values they are compared against.
"""

from __future__ import annotations

import copy
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from pathlib import Path

    from parsph.simulation import Simulation


class BuiltinScene:
    """Base class of the built-in scenes."""

    name: str = ""
    summary: str = ""
    defaults: dict[str, Any] = {}

    def params(self, overrides: dict[str, Any] | None = None) -> dict[str, Any]:
        p = copy.deepcopy(self.defaults)
        for k, v in (overrides or {}).items():
            if k not in p:
                import difflib

                from parsph.scene import SceneError

                close = difflib.get_close_matches(k, list(p), n=1)
                hint = f" (did you mean '{close[0]}'?)" if close else ""
                raise SceneError(
                    f"params.{k}",
                    f"unknown parameter of scene '{self.name}'"
                    f"{hint}; known: {', '.join(sorted(p))}",
                )
            p[k] = _typed(f"params.{k}", p[k], v)
        return p

    def scene_dict(self, p: dict[str, Any]) -> dict[str, Any]:
        """The scene tables (as in a TOML file) for parameters ``p``."""
        raise NotImplementedError

    def start(self, sim: Simulation) -> dict[str, Any]:
        """Monitoring state at t = 0."""
        return {"volume0": {name: sim.volume(name) for name in sim.layers}}

    def on_step(self, sim: Simulation, state: dict[str, Any]) -> None:
        """Called after every step."""

    def monitor_operators(self, state: dict[str, Any]) -> list[str]:
        """What :meth:`on_step` runs besides measuring the run (summary.json's
        ``operators`` follow the step's with it); default: nothing."""
        return []

    def checkpoint_state(self, state: dict[str, Any]) -> dict[str, Any]:
        """The monitoring state as a checkpoint stores it (a tree of dicts, lists,
        arrays and scalars, :mod:`parsph.io.checkpoint`); default: ``state`` itself."""
        return state

    def restore_state(self, sim: Simulation, stored: dict[str, Any]) -> dict[str, Any]:
        """The monitoring state of a restarted run, from what :meth:`checkpoint_state`
        stored; default: ``stored`` itself."""
        return stored

    def metrics(self, sim: Simulation, state: dict[str, Any]) -> tuple[dict, dict]:
        """``(metrics, references)`` at the end of the run."""
        return {"mass_rel_change": masses(sim, state)}, {"mass_rel_change": {"max": 1e-12}}

    def plot(self, sim: Simulation, state: dict[str, Any], out_dir: Path) -> list[Path]:
        """PNG plots of the final state (``state``: the monitoring state); default: a
        profile of every layer (1D, ``profile.png``) or a depth map per layer over the
        terrain's contours (2D: ``map.png`` of the water, or of the soil when there is
        no water, and ``map_soil.png`` of the soil under water)."""
        from parsph.io import plot_map_2d, plot_profile_1d

        title = self.name or sim.scene.name
        if sim.dim == 1:
            xt = np.linspace(*sim.extent[0], 1000)
            zt = sim.elevation(xt[:, None])
            profiles = {}
            for name, layer in sim.layers.items():
                o = np.argsort(layer.x[:, 0])
                top = sim.surface(name)[o]
                profiles[name] = (layer.x[o, 0], top - layer.h[o], top)
            path = plot_profile_1d(
                out_dir / "profile.png",
                x_terrain=xt,
                z_terrain=zt,
                layers=profiles,
                exact=self.exact_profile(sim),
                title=title,
                t=sim.t,
            )
            return [path]
        (x0, x1), (y0, y1) = sim.extent
        gx, gy = np.meshgrid(np.linspace(x0, x1, 120), np.linspace(y0, y1, 120))
        grid = np.column_stack([gx.ravel(), gy.ravel()])
        terrain = (grid[:, 0], grid[:, 1], sim.elevation(grid))
        paths = []
        for name, layer in sim.layers.items():
            first = name == ("water" if sim.water is not None else "soil")
            paths.append(
                plot_map_2d(
                    out_dir / ("map.png" if first else f"map_{name}.png"),
                    x=layer.x[:, 0],
                    y=layer.x[:, 1],
                    values=layer.h,
                    label=f"{name} depth h (m)",
                    title=f"{title}, {name}, t = {sim.t:.3g} s",
                    terrain=terrain,
                )
            )
        return paths

    def exact_profile(self, sim: Simulation) -> dict[str, tuple[np.ndarray, np.ndarray]] | None:
        return None


def _typed(field: str, default: Any, value: Any) -> Any:
    """``value`` of a built-in scene parameter, of its default's type (an integer
    stands for a float); a :class:`~parsph.scene.SceneError` naming ``field`` if not."""
    from parsph.scene import SceneError

    number = isinstance(value, (int, float)) and not isinstance(value, bool)
    if isinstance(default, bool):
        ok, kind = isinstance(value, bool), "true or false"
    elif isinstance(default, int):
        ok, kind = number and isinstance(value, int), "an integer"
    elif isinstance(default, float):
        ok, kind = number, "a number"
        value = float(value) if ok else value
    elif isinstance(default, str):
        ok, kind = isinstance(value, str), "a word"
    else:
        ok, kind = True, ""
    if not ok:
        raise SceneError(field, f"must be {kind}, got {value!r}")
    return value


def positive(v: float) -> bool:
    """The test of a parameter that must be > 0 (for :func:`check_ranges`)."""
    return v > 0


def check_ranges(p: dict[str, Any], ranges: dict[str, tuple[str, Any]]) -> None:
    """Raise a :class:`~parsph.scene.SceneError` naming the first parameter of ``p``
    outside its range; ``ranges``: key -> (the range in words, its test)."""
    from parsph.scene import SceneError

    for key, (text, ok) in ranges.items():
        if not ok(p[key]):
            raise SceneError(f"params.{key}", f"must be {text}, got {p[key]:g}")


def mass_rel_change(sim: Simulation, state: dict[str, Any], name: str = "water") -> float:
    """Relative error of the volume (mass) budget of layer ``name`` since the start.

    :math:`|V + V_{out} - V_{in} - V_0| / (V_0 + V_{in})`, with the volumes that left
    through open lines and entered through inflows (both zero in a closed scene,
    where this is the relative volume change).
    """
    v0 = state["volume0"][name]
    v_out, v_in = sim.open_volumes(name)
    ref = v0 + v_in
    return abs(sim.volume(name) + v_out - v_in - v0) / ref if ref > 0 else 0.0


def masses(sim: Simulation, state: dict[str, Any]) -> dict[str, float]:
    """:func:`mass_rel_change` of every layer of the run."""
    return {name: mass_rel_change(sim, state, name) for name in sim.layers}


def hyperbolicity_start(sim: Simulation) -> dict:
    """Monitoring state of :func:`hyperbolicity_update` (a plain dict: checkpointed).

    Tracks, step by step, where the two-layer system is not hyperbolic; metrics
    (:func:`hyperbolicity_metrics`, reported, not asserted):
    ``non_hyperbolic_volume_max``, the largest fraction of the soil's volume where
    the local two-layer state has complex characteristic speeds (the
    Kelvin-Helmholtz regime of the interface,
    :meth:`parsph.simulation.Simulation.interface_growth`), and
    ``t_non_hyperbolic_volume_max_s``, when; ``interface_growth_max_mps``, the
    largest imaginary part of a speed.  Where they are positive the layered model
    does not describe the flow (a real interface mixes there), and its solution
    need not converge with resolution.
    """
    return {
        "volume": sim.seam.ordered_total(sim.soil.gid, sim.soil.V),
        "fraction": 0.0,
        "t_fraction": 0.0,
        "growth": 0.0,
    }


def hyperbolicity_update(sim: Simulation, h: dict, t0: float = 0.0) -> None:
    """Measure the state of ``sim`` into ``h`` (collective); times from ``t0``."""
    growth = sim.interface_growth()
    h["growth"] = max(h["growth"], sim.seam.max(float(growth.max(initial=0.0))))
    # in gid order, so that the fraction (and the time of its maximum) is the same
    # on any number of ranks
    frac = sim.seam.ordered_total(sim.soil.gid, np.where(growth > 0.0, sim.soil.V, 0.0))
    frac /= h["volume"]
    if frac > h["fraction"]:
        h["fraction"], h["t_fraction"] = frac, sim.t - t0


def hyperbolicity_metrics(h: dict) -> dict[str, float]:
    """The metrics of :func:`hyperbolicity_start`."""
    return {
        "non_hyperbolic_volume_max": h["fraction"],
        "t_non_hyperbolic_volume_max_s": h["t_fraction"],
        "interface_growth_max_mps": h["growth"],
    }


def particle_energies(sim: Simulation, name: str) -> tuple[np.ndarray, np.ndarray]:
    """(total, kinetic) energy of each particle of a layer, J (per metre of width in 1D).

    Total :math:`\\rho V (|w|^2/2 + g z_c)`, with w the along-bed speed (the soil's
    |v| / cos(theta)) and z_c the particle's column centre (its surface minus h/2)
    (:meth:`Simulation.particle_energies`).
    """
    return sim.particle_energies(name)


def l1_rel(area: np.ndarray, value: np.ndarray, exact: np.ndarray, norm: np.ndarray) -> float:
    """Area-weighted relative L1 error :math:`\\sum A_i|f_i - f^e_i| / \\sum A_i |n_i|`."""
    return float(np.sum(area * np.abs(value - exact)) / np.sum(area * np.abs(norm)))


def registry() -> dict[str, BuiltinScene]:
    """All built-in scenes by name, in ``parsph list`` order."""
    from parsph.scenes import (
        bouchut,
        dam_break,
        lake_at_rest,
        landslide,
        lituya,
        reflection,
        river_bend,
        thacker,
    )

    scenes = [
        lake_at_rest.LakeAtRest(),
        dam_break.DamBreakDry(),
        dam_break.DamBreakWet(),
        thacker.Thacker(),
        landslide.SlidingLayer(),
        landslide.GranularDamBreak(),
        bouchut.BouchutLake(),
        reflection.Reflection1D(),
        reflection.Reflection2D(),
        reflection.InflowChannel(),
        lituya.Lituya(),
        lituya.LituyaOpen(),
        lituya.LituyaFlat(),
        river_bend.RiverBend(),
    ]
    return {s.name: s for s in scenes}
