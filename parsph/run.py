"""Run a scene: build it, step it to the end, write outputs and summary.json.

Output folder layout (``--out DIR``, default ``runs/<scene>``)::

    summary.json          the run's interface (DESIGN.md section 7)
    snapshots/snap_NNNNN.h5   particle snapshots (every ``output.every`` s, and the end)
    particles_water.pvd + vtk/   VTK series for ParaView (``output.vtk = true``)
    gauges.csv            gauge time series (eta, h, velocity)
    profile.png / map.png plots of the final state
    failure.h5            diagnostic snapshot when a run fails
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from parsph import __version__
from parsph.parallel import Seam, SerialSeam
from parsph.progress import Progress
from parsph.scene import Scene, SceneError
from parsph.scenes import BuiltinScene, mass_rel_change, registry
from parsph.simulation import Simulation, SimulationError


@dataclass
class Resolved:
    """A scene ready to run, with its built-in scene object (or a generic one)."""

    scene: Scene
    builtin: BuiltinScene
    base_dir: Path | None = None
    overrides: dict = field(default_factory=dict)


def check_runtime(scene: Scene) -> None:
    """Fail before anything is written if the scene asks for a missing optional package."""
    if scene.output.vtk:
        try:
            import pyvista  # noqa: F401
        except ImportError as err:
            raise SceneError(
                "output.vtk",
                "VTK output needs pyvista: pip install 'parsph[vtk]' (or set output.vtk = false)",
            ) from err


def resolve(ref: str, overrides: dict[str, str] | None = None) -> Resolved:
    """A built-in scene name or a TOML file, with ``--set`` overrides applied."""
    from parsph.scene_io import load_scene, parse_overrides, scene_from_dict, scene_to_toml

    overrides = dict(overrides or {})
    scenes = registry()
    if ref in scenes:
        b = scenes[ref]
        pset = {k[len("params.") :]: v for k, v in overrides.items() if k.startswith("params.")}
        rest = {k: v for k, v in overrides.items() if not k.startswith("params.")}
        p = b.params(parse_overrides(pset))
        scene = scene_from_dict(b.scene_dict(p), overrides=rest)
        import dataclasses

        scene = dataclasses.replace(scene, source=scene_to_toml(scene))
        check_runtime(scene)
        return Resolved(scene, b, None, overrides)
    path = Path(ref)
    if path.suffix != ".toml" and not path.exists():
        import difflib

        close = difflib.get_close_matches(ref, list(scenes), n=1)
        hint = f"; did you mean '{close[0]}'?" if close else ""
        raise SceneError(
            "SCENE",
            f"'{ref}' is neither a built-in scene nor a TOML file{hint} (see 'parsph list')",
        )
    if not path.exists():
        raise SceneError("SCENE", f"scene file '{ref}' does not exist")
    scene = load_scene(path, overrides=overrides, base_dir=path.parent)
    check_runtime(scene)
    return Resolved(scene, BuiltinScene(), path.parent, overrides)


def _layers_out(sim: Simulation) -> dict | None:
    """Every layer of all ranks, sorted by gid, with Z and eta, on rank 0 (collective)."""
    out = {}
    for name in sim.layers:
        lay = sim.gathered(name)
        if lay is None:
            continue
        lay["Z"] = sim.elevation(lay["x"])
        out[name] = lay
    return out if sim.seam.is_root else None


def run(
    resolved: Resolved,
    out_dir: Path,
    *,
    seam: Seam | None = None,
    progress: bool = True,
    threads: int = 1,
) -> dict:
    """Run ``resolved`` to its end time; returns the summary (also written to disk)."""
    from parsph.io import GaugeRecorder, VtkSeries, make_summary, write_summary
    from parsph.io.snapshots import write_snapshot_h5

    seam = seam or SerialSeam()
    scene, b = resolved.scene, resolved.builtin
    out_dir = Path(out_dir)
    wall0 = time.perf_counter()
    sim = Simulation(scene, seam=seam, base_dir=resolved.base_dir)
    root = seam.is_root
    if root:
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / "snapshots").mkdir(exist_ok=True)
    out = scene.output
    gauges = [g.position for g in scene.gauges]
    rec = (
        GaugeRecorder([g.name for g in scene.gauges], ["eta", "h"] + ["u", "v"][: scene.dim])
        if gauges
        else None
    )
    vtk = VtkSeries(out_dir) if (out.vtk and root) else None
    snap_index = 0

    def write_output():
        nonlocal snap_index
        layers = _layers_out(sim)
        if root and out.hdf5:
            write_snapshot_h5(
                out_dir / "snapshots" / f"snap_{snap_index:05d}.h5",
                t=sim.t,
                step=sim.steps,
                dim=sim.dim,
                layers=layers,
            )
        if vtk is not None:
            for name, lay in layers.items():
                vtk.add(sim.t, name, lay["x"], {k: lay[k] for k in ("v", "h", "eta", "gid")})
        snap_index += 1

    def sample():
        if rec is not None:
            rec.record(sim.t, sim.sample(np.asarray(gauges)))

    state = b.start(sim)
    bar = Progress(scene.t_end, enabled=progress and root)
    status, message = "completed", None
    next_out = out.every if out.every > 0 else np.inf
    write_output() if out.every > 0 else None
    sample()
    try:
        while sim.t < scene.t_end:
            sim.step(min(next_out, scene.t_end))
            b.on_step(sim, state)
            sample()
            if sim.t >= next_out and sim.t < scene.t_end:
                write_output()
                next_out += out.every
            bar.update(sim.t, sim.dt, sim.particle_count(), sim.steps)
        bar.update(sim.t, sim.dt, sim.particle_count(), sim.steps, force=True)
        write_output()
    except SimulationError as err:
        status, message = "failed", str(err)
        if root:
            write_snapshot_h5(
                out_dir / "failure.h5",
                t=sim.t,
                step=sim.steps,
                dim=sim.dim,
                layers=_layers_out(sim),
                attrs={"message": message},
            )
    finally:
        bar.close()
    wall = time.perf_counter() - wall0
    sim.globalise()  # all particles on every rank: metrics and plots as in a serial run
    seam = sim.seam
    if status == "completed":
        metrics, refs = b.metrics(sim, state)
    else:
        metrics = {"mass_rel_change": {k: mass_rel_change(sim, state, k) for k in sim.layers}}
        refs = {}
    summary = make_summary(
        scene=scene.name,
        version=__version__,
        ranks=seam.size,
        threads=threads,
        particles={k: int(seam.sum(lay.n)) for k, lay in sim.layers.items()},
        steps=sim.steps,
        t_end=sim.t,
        wall_s=wall,
        status=status,
        metrics=metrics,
        references=refs,
        message=message,
    )
    summary["dt_min"] = sim.dt_min if np.isfinite(sim.dt_min) else sim.dt
    summary["operators"] = list(sim.operators)
    if root:
        if rec is not None:
            rec.to_csv(out_dir / "gauges.csv")
        if vtk is not None:
            vtk.close()
        if out.plots and status == "completed":
            b.plot(sim, out_dir)
        write_summary(out_dir, summary)
    return summary
